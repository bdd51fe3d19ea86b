//! Camera frames from requests: JPEG or PNG bytes, checked before decoding (format, size,
//! memory), decoded, and resized to the model's input. Whatever the bytes, the result is a
//! frame or a 4xx [`ApiError`], never a panic or an unbounded allocation.

use std::io::Cursor;

use adanav_model::RgbFrame;
use image::{ImageFormat, ImageReader, Limits};

use crate::error::ApiError;

/// Largest accepted frame side, pixels (a camera frame; larger headers are refused before
/// any pixel is decoded).
pub const MAX_SIDE: u32 = 8192;

/// Decodes a JPEG or PNG frame and resizes it to `width` x `height` (a frame already of that
/// size is taken as is, so a lossless PNG reaches the model bit for bit).
pub fn decode_frame(bytes: &[u8], width: u32, height: u32) -> Result<RgbFrame, ApiError> {
    if bytes.is_empty() {
        return Err(ApiError::bad_request(
            "empty_frame",
            "the request has no frame: post the JPEG or PNG bytes as the body or as the multipart part `image`",
        ));
    }
    let reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| ApiError::bad_request("bad_image", format!("reading the frame: {e}")))?;
    match reader.format() {
        Some(ImageFormat::Jpeg) | Some(ImageFormat::Png) => {}
        Some(f) => {
            return Err(ApiError::new(
                415,
                "unsupported_image",
                format!("frames must be JPEG or PNG, not {f:?}"),
            ))
        }
        None => {
            return Err(ApiError::new(
                415,
                "unsupported_image",
                "the body is not a JPEG or PNG image",
            ))
        }
    }
    // The JPEG decoder fills a truncated scan with grey instead of failing: a complete
    // JPEG ends with the EOI marker (allowing a little padding after it).
    if reader.format() == Some(ImageFormat::Jpeg) {
        let tail = &bytes[bytes.len().saturating_sub(32)..];
        if !tail.windows(2).any(|w| w == [0xff, 0xd9]) {
            return Err(ApiError::bad_request(
                "bad_image",
                "the JPEG is truncated (no end-of-image marker): send the whole frame",
            ));
        }
    }
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    // RGBA8 of the largest accepted frame, plus the decoder's own buffers.
    limits.max_alloc = Some(4 * MAX_SIDE as u64 * MAX_SIDE as u64 + (16 << 20));
    let mut reader = reader;
    reader.limits(limits);
    let image = reader.decode().map_err(|e| {
        let msg = e.to_string();
        match e {
            image::ImageError::Limits(_) => ApiError::new(
                413,
                "image_too_large",
                format!("the frame exceeds {MAX_SIDE} x {MAX_SIDE} pixels: {msg}"),
            ),
            _ => ApiError::bad_request(
                "bad_image",
                format!("the frame does not decode ({msg}): send a complete JPEG or PNG"),
            ),
        }
    })?;
    if image.width() == 0 || image.height() == 0 {
        return Err(ApiError::bad_request(
            "empty_image",
            format!("the frame is {} x {} pixels", image.width(), image.height()),
        ));
    }
    let rgb = image.into_rgb8();
    let rgb = if rgb.width() == width && rgb.height() == height {
        rgb
    } else {
        image::imageops::resize(&rgb, width, height, image::imageops::FilterType::Triangle)
    };
    Ok(RgbFrame {
        width,
        height,
        rgb: rgb.into_raw(),
    })
}

/// A frame as PNG bytes (fast compression: frames go over loopback or a LAN, and the PNG is
/// lossless, so the server sees exactly the rendered frame).
pub fn encode_png(frame: &RgbFrame) -> Result<Vec<u8>, image::ImageError> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let mut out = Vec::with_capacity(frame.rgb.len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub).write_image(
        &frame.rgb,
        frame.width,
        frame.height,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(out)
}

/// A frame as JPEG bytes (what a real camera sends).
pub fn encode_jpeg(frame: &RgbFrame, quality: u8) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality).encode(
        &frame.rgb,
        frame.width,
        frame.height,
        image::ExtendedColorType::Rgb8,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: u32, h: u32) -> RgbFrame {
        RgbFrame {
            width: w,
            height: h,
            rgb: (0..w * h * 3).map(|i| (i * 7 % 251) as u8).collect(),
        }
    }

    #[test]
    fn png_round_trips_exactly_and_other_sizes_are_resized() {
        let f = frame(32, 24);
        let png = encode_png(&f).unwrap();
        assert_eq!(decode_frame(&png, 32, 24).unwrap(), f);
        let big = decode_frame(&encode_jpeg(&frame(100, 60), 90).unwrap(), 32, 24).unwrap();
        assert_eq!(
            (big.width, big.height, big.rgb.len()),
            (32, 24, 32 * 24 * 3)
        );
    }

    #[test]
    fn bad_frames_are_client_errors() {
        let status = |b: &[u8]| decode_frame(b, 32, 24).unwrap_err().status;
        assert_eq!(status(b""), 400);
        assert_eq!(status(b"hello, not an image"), 415);
        let jpeg = encode_jpeg(&frame(64, 64), 90).unwrap();
        assert_eq!(status(&jpeg[..jpeg.len() / 3]), 400);
        let png = encode_png(&frame(64, 64)).unwrap();
        assert_eq!(status(&png[..png.len() / 2]), 400);
    }
}
