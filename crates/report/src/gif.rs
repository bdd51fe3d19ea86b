//! An animated GIF of one episode, like the qualitative trajectories of the paper's Fig. 5:
//! each frame shows the egocentric RGB view at the step's pose ([`Renderer::render_rgb`]),
//! the top-down map ([`draw_map`]) with the reference path, the goal and the path so far,
//! and a text panel with the instruction, the step index and action, and — when the step
//! reasoned — the reasoning mode and text (word-wrapped, held for a few steps so it can be
//! read). The GIF loops forever; long episodes are subsampled to at most `max_frames`.

use std::path::Path;

use adanav_eval::{EpisodeRecord, StepRecord};
use adanav_sim::map::{draw_map, MapOverlay, MapStyle};
use adanav_sim::render::{Camera, Renderer};
use adanav_sim::{House, Pose};
use image::codecs::gif::{GifEncoder, Repeat};
use image::{Delay, Frame, RgbImage, RgbaImage};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{ReportError, Result};
use crate::font::{ensure_font, FAMILY};

/// How the episode GIF is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GifOptions {
    /// Egocentric camera (default: 160 x 160 pixels, HFOV 90 deg, 1.25 m).
    pub camera: Camera,
    /// Height of the top-down map, pixels (default: 240); its width follows the house, at
    /// most twice the height.
    pub map_height: u32,
    /// Time each frame is shown, milliseconds (default: 500; GIF stores 10 ms units).
    pub frame_delay_ms: u32,
    /// Most frames; longer episodes are subsampled evenly, first and last step kept
    /// (default: 150).
    pub max_frames: usize,
    /// Lines of the text panel (default: 6).
    pub text_lines: usize,
    /// Text size, pixels (default: 14).
    pub font_px: u32,
    /// Steps after a reasoning call during which its text stays on screen (default: 3).
    pub hold_steps: usize,
    /// Colour quantisation speed of the GIF encoder, 1 (best) to 30 (fastest) (default: 10).
    pub quantize_speed: i32,
}

impl Default for GifOptions {
    fn default() -> Self {
        GifOptions {
            camera: Camera::with_size(160, 160),
            map_height: 240,
            frame_delay_ms: 500,
            max_frames: 150,
            text_lines: 6,
            font_px: 14,
            hold_steps: 3,
            quantize_speed: 10,
        }
    }
}

/// What the record does not hold about its episode.
#[derive(Debug, Clone, Copy, Default)]
pub struct GifEpisode<'a> {
    /// The reference path (drawn in green on the map).
    pub reference_path: &'a [[f64; 3]],
    /// The goal and the success radius, metres.
    pub goal: Option<([f64; 3], f64)>,
    /// The instruction text (its first line is shown on every frame).
    pub instruction: Option<&'a str>,
}

const PAD: u32 = 6;
const MAP_MARGIN: u32 = 6;
const TEXT_RGB: RGBColor = RGBColor(20, 20, 20);
const REASON_RGB: RGBColor = RGBColor(20, 70, 160);
const DIM_RGB: RGBColor = RGBColor(90, 90, 90);

/// Indices of the steps that get a frame: all of them, or `max` spread evenly over
/// `0..n` with the first and last kept.
pub fn frame_steps(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    if max <= 1 {
        return vec![n - 1];
    }
    let mut v: Vec<usize> = (0..max)
        .map(|k| ((k * (n - 1)) as f64 / (max - 1) as f64).round() as usize)
        .collect();
    v.dedup();
    v
}

/// Short text of the step's action: the model's action text, else the primitive's name.
fn action_text(s: &StepRecord) -> String {
    if let Some(t) = s
        .action_text
        .as_deref()
        .map(str::trim)
        .filter(|t| !t.is_empty())
    {
        return t.split_whitespace().collect::<Vec<_>>().join(" ");
    }
    match s.action {
        Some(0) => "stop",
        Some(1) => "move forward",
        Some(2) => "turn left",
        Some(3) => "turn right",
        Some(_) => "unknown action",
        None if s.stop => "stop",
        None => "(no action recorded)",
    }
    .to_string()
}

/// The reasoning shown at step `s`: the latest step `r <= s` with a reasoning mode or
/// text, if `s - r <= hold`.
fn held_reasoning(steps: &[StepRecord], s: usize, hold: usize) -> Option<(usize, &StepRecord)> {
    (s.saturating_sub(hold)..=s)
        .rev()
        .find(|&r| steps[r].mode.is_some() || steps[r].reasoning_text.is_some())
        .map(|r| (r, &steps[r]))
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawError = Box<dyn std::error::Error>;

/// Split `text` into at most `max_lines` lines no wider than `width` pixels (words longer
/// than a line are broken); text past the last line is cut with an ellipsis.
fn wrap(
    area: &Area,
    text: &str,
    style: &TextStyle,
    width: u32,
    max_lines: usize,
) -> std::result::Result<Vec<String>, DrawError> {
    let fits = |s: &str| -> std::result::Result<bool, DrawError> {
        Ok(area.estimate_text_size(s, style)?.0 <= width)
    };
    let mut lines: Vec<String> = Vec::new();
    let mut cur = String::new();
    let mut cut = false;
    'words: for word in text.split_whitespace() {
        let cand = if cur.is_empty() {
            word.to_string()
        } else {
            format!("{cur} {word}")
        };
        if fits(&cand)? {
            cur = cand;
            continue;
        }
        if !cur.is_empty() {
            lines.push(std::mem::take(&mut cur));
        }
        // Break an over-long word by characters.
        for ch in word.chars() {
            if lines.len() >= max_lines {
                cut = true;
                break 'words;
            }
            let mut cand = cur.clone();
            cand.push(ch);
            if !cur.is_empty() && !fits(&cand)? {
                lines.push(std::mem::take(&mut cur));
                cur.push(ch);
            } else {
                cur = cand;
            }
        }
        if lines.len() >= max_lines {
            cut = true;
            break;
        }
    }
    if !cur.is_empty() {
        lines.push(cur);
    }
    if lines.len() > max_lines {
        lines.truncate(max_lines);
        cut = true;
    }
    if cut {
        if let Some(last) = lines.last_mut() {
            while !last.is_empty() && !fits(&format!("{last}…"))? {
                last.pop();
            }
            last.push('…');
        }
    }
    Ok(lines)
}

/// The text panel of one frame, as `(line, colour)` pairs.
fn panel_lines(
    area: &Area,
    style: &TextStyle,
    width: u32,
    ep: &GifEpisode,
    record: &EpisodeRecord,
    s: Option<usize>,
    opts: &GifOptions,
) -> std::result::Result<Vec<(String, RGBColor)>, DrawError> {
    let mut out = Vec::new();
    let budget = opts.text_lines;
    if let Some(instr) = ep.instruction.filter(|i| !i.trim().is_empty()) {
        for l in wrap(area, &format!("Instruction: {instr}"), style, width, 1)? {
            out.push((l, DIM_RGB));
        }
    }
    let n = record.steps.len();
    let Some(s) = s else {
        out.push((
            format!("Episode {}: no steps recorded", record.episode_id),
            TEXT_RGB,
        ));
        out.truncate(budget);
        return Ok(out);
    };
    let step = &record.steps[s];
    let mut head = format!("Step {}/{n}: {}", s + 1, action_text(step));
    if let Some(d) = step.distance_to_goal.filter(|d| d.is_finite()) {
        head.push_str(&format!("   |   {d:.2} m to goal"));
    }
    if let Some(h) = step.entropy.filter(|h| h.is_finite()) {
        head.push_str(&format!("   |   H = {h:.2} nats"));
    }
    for l in wrap(area, &head, style, width, 1)? {
        out.push((l, TEXT_RGB));
    }
    let left = budget.saturating_sub(out.len());
    if let Some((r, rs)) = held_reasoning(&record.steps, s, opts.hold_steps) {
        if left > 0 {
            let mode = rs.mode.map_or("reasoning", |m| m.name());
            let text = rs.reasoning_text.as_deref().unwrap_or("(no text recorded)");
            let t = format!("Reasoning [{mode}] at step {}: {text}", r + 1);
            for l in wrap(area, &t, style, width, left)? {
                out.push((l, REASON_RGB));
            }
        }
    }
    out.truncate(budget);
    Ok(out)
}

/// Pixels per metre that fit the house into `map_height` (and at most twice as wide).
fn map_style(house: &House, map_height: u32) -> MapStyle {
    let b = &house.bounds;
    let (w, d) = (
        (b.max[0] - b.min[0]).max(0.1),
        (b.max[1] - b.min[1]).max(0.1),
    );
    let inner = map_height.saturating_sub(2 * MAP_MARGIN).max(1) as f64;
    MapStyle {
        px_per_m: (inner / d).min(2.0 * inner / w).max(1.0),
        margin_px: MAP_MARGIN,
        legend: false,
    }
}

/// Copy an RGB8 image `src` (`sw` x `sh`) into `dst` (`dw` wide) at `(x, y)`.
fn blit(dst: &mut [u8], dw: u32, src: &[u8], sw: u32, sh: u32, x: u32, y: u32) {
    for row in 0..sh {
        let d = (((y + row) * dw + x) * 3) as usize;
        let s = (row * sw * 3) as usize;
        dst[d..d + sw as usize * 3].copy_from_slice(&src[s..s + sw as usize * 3]);
    }
}

/// Write an animated GIF of `record` in `house` to `path` (atomically).
pub fn episode_gif(
    path: &Path,
    house: &House,
    episode: &GifEpisode,
    record: &EpisodeRecord,
    opts: &GifOptions,
) -> Result<()> {
    ensure_font()?;
    if opts.max_frames == 0 || opts.text_lines == 0 || opts.font_px == 0 {
        return Err(ReportError::Invalid {
            what: "GIF options",
            problem: format!(
                "max_frames {}, text_lines {}, font_px {}: each must be at least 1",
                opts.max_frames, opts.text_lines, opts.font_px
            ),
        });
    }
    if !(1..=30).contains(&opts.quantize_speed) {
        return Err(ReportError::Invalid {
            what: "GIF options",
            problem: format!("quantize_speed {}; must be 1..=30", opts.quantize_speed),
        });
    }
    let draw_err = |e: DrawError| ReportError::Draw {
        path: path.to_path_buf(),
        detail: e.to_string(),
    };
    let cam = opts.camera;
    let renderer = Renderer::new(house);
    let style = map_style(house, opts.map_height);
    let n = record.steps.len();
    // One frame per selected step; an episode without steps gets one frame at its start.
    let selected: Vec<Option<usize>> = if n == 0 {
        vec![None]
    } else {
        frame_steps(n, opts.max_frames)
            .into_iter()
            .map(Some)
            .collect()
    };
    let start = Pose {
        position: record.start_position,
        heading: record.start_heading,
    };
    let line_h = (opts.font_px as f64 * 1.35).ceil() as u32;
    let mut size: Option<(u32, u32, u32)> = None;
    let mut bytes = Vec::new();
    {
        let mut enc = GifEncoder::new_with_speed(&mut bytes, opts.quantize_speed);
        let enc_err = |e: image::ImageError| ReportError::Encode {
            path: path.to_path_buf(),
            detail: e.to_string(),
        };
        enc.set_repeat(Repeat::Infinite).map_err(enc_err)?;
        let mut rgb = vec![0u8; cam.pixels() * 3];
        for s in selected {
            let pose = s.map_or(start, |s| Pose {
                position: record.steps[s].position,
                heading: record.steps[s].heading,
            });
            renderer.render_rgb(&pose, &cam, &mut rgb).map_err(|e| {
                let at = s.map_or("the start".to_string(), |s| format!("step {}", s + 1));
                ReportError::sim(
                    format!("rendering {at} of episode {:?}", record.episode_id),
                    e,
                )
            })?;
            let mut traj = vec![record.start_position];
            if let Some(s) = s {
                traj.extend(record.steps[..=s].iter().map(|st| st.position));
            }
            let overlay = MapOverlay {
                reference_path: episode.reference_path,
                trajectory: &traj,
                agent: Some(pose),
                goal: episode.goal,
            };
            let map = draw_map(house, &overlay, &style);
            let (w, top, h) = *size.get_or_insert_with(|| {
                let top = cam.height.max(map.height());
                let w = PAD + cam.width + PAD + map.width() + PAD;
                (
                    w,
                    top,
                    PAD + top + PAD + opts.text_lines as u32 * line_h + PAD,
                )
            });
            let mut buf = vec![255u8; w as usize * h as usize * 3];
            blit(&mut buf, w, &rgb, cam.width, cam.height, PAD, PAD);
            // Same house and style give the same map size on every frame.
            let (mw, mh) = (
                map.width().min(w - 2 * PAD - cam.width),
                map.height().min(top),
            );
            let map = image::imageops::crop_imm(&map, 0, 0, mw, mh).to_image();
            blit(&mut buf, w, map.as_raw(), mw, mh, 2 * PAD + cam.width, PAD);
            {
                let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
                let font = (FAMILY, opts.font_px).into_font();
                let text_w = w - 2 * PAD;
                let lines = panel_lines(
                    &root,
                    &font.color(&TEXT_RGB),
                    text_w,
                    episode,
                    record,
                    s,
                    opts,
                )
                .map_err(draw_err)?;
                for (i, (line, c)) in lines.iter().enumerate() {
                    let y = (PAD + top + PAD + i as u32 * line_h) as i32;
                    root.draw_text(line, &font.color(c), (PAD as i32, y))
                        .map_err(|e| draw_err(e.into()))?;
                }
                root.present().map_err(|e| draw_err(e.into()))?;
            }
            let img = RgbImage::from_raw(w, h, buf).ok_or_else(|| ReportError::Encode {
                path: path.to_path_buf(),
                detail: "frame buffer has the wrong size".into(),
            })?;
            let rgba: RgbaImage = image::DynamicImage::ImageRgb8(img).to_rgba8();
            let delay = Delay::from_numer_denom_ms(opts.frame_delay_ms, 1);
            enc.encode_frame(Frame::from_parts(rgba, 0, 0, delay))
                .map_err(enc_err)?;
        }
        // Dropping the encoder writes the GIF trailer.
    }
    adanav_sim::write_atomic(path, &bytes).map_err(|e| ReportError::sim("writing a GIF", e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use adanav_eval::ReasoningMode;
    use adanav_sim::render::test_house;
    use image::AnimationDecoder;

    #[test]
    fn frames_are_subsampled_evenly() {
        assert_eq!(frame_steps(4, 10), vec![0, 1, 2, 3]);
        assert_eq!(frame_steps(10, 4), vec![0, 3, 6, 9]);
        assert_eq!(frame_steps(10, 1), vec![9]);
        assert_eq!(frame_steps(0, 3), Vec::<usize>::new());
    }

    fn record() -> EpisodeRecord {
        let h = -std::f64::consts::FRAC_PI_2; // facing +x, towards the kitchen doorway
        let steps = (0..5)
            .map(|i| StepRecord {
                position: [1.5 + 0.5 * i as f64, 0.0, 2.0],
                heading: h,
                action: Some(if i == 4 { 0 } else { 1 }),
                stop: i == 4,
                entropy: Some(0.5),
                distance_to_goal: Some(4.0 - 0.5 * i as f64),
                mode: (i == 1).then_some(ReasoningMode::Summary),
                reasoning_text: (i == 1).then(|| {
                    "done: leave the living room; next: walk through the doorway into the \
                     kitchen and stop by the white fridge"
                        .to_string()
                }),
                ..Default::default()
            })
            .collect();
        EpisodeRecord {
            episode_id: "ep-1".into(),
            start_position: [1.0, 0.0, 2.0],
            start_heading: h,
            steps,
            ..Default::default()
        }
    }

    fn opts() -> GifOptions {
        GifOptions {
            camera: Camera::with_size(48, 48),
            map_height: 60,
            font_px: 10,
            text_lines: 4,
            quantize_speed: 30,
            ..Default::default()
        }
    }

    fn decode(path: &Path) -> Vec<image::Frame> {
        let f = std::fs::File::open(path).unwrap();
        let dec = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(f)).unwrap();
        dec.into_frames().collect_frames().unwrap()
    }

    #[test]
    fn gif_has_one_looping_frame_per_step() {
        let dir = tempfile::tempdir().unwrap();
        let house = test_house::two_rooms();
        let path_pts = [[1.0, 0.0, 2.0], [7.0, 0.0, 2.0]];
        let ep = GifEpisode {
            reference_path: &path_pts,
            goal: Some(([7.0, 0.0, 2.0], 3.0)),
            instruction: Some("Walk into the kitchen and stop by the fridge."),
        };
        let p = dir.path().join("gifs/ep-1.gif");
        episode_gif(&p, &house, &ep, &record(), &opts()).unwrap();
        let frames = decode(&p);
        assert_eq!(frames.len(), 5);
        let (w, h) = frames[0].buffer().dimensions();
        assert!(w > 48 && h > 60, "{w}x{h}");
        assert!(frames.iter().all(|f| f.buffer().dimensions() == (w, h)));
        assert_eq!(frames[0].delay().numer_denom_ms(), (500, 1));
        // Infinite loop: the NETSCAPE2.0 application extension is present.
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.windows(11).any(|x| x == b"NETSCAPE2.0"));
        // Frames differ (the agent moves).
        assert_ne!(frames[0].buffer().as_raw(), frames[4].buffer().as_raw());
        // Deterministic: the same inputs give the same bytes.
        let again = dir.path().join("again.gif");
        episode_gif(&again, &house, &ep, &record(), &opts()).unwrap();
        assert_eq!(std::fs::read(&again).unwrap(), bytes);

        let sub = GifOptions {
            max_frames: 3,
            ..opts()
        };
        episode_gif(&p, &house, &ep, &record(), &sub).unwrap();
        assert_eq!(decode(&p).len(), 3);

        let mut empty = record();
        empty.steps.clear();
        episode_gif(&p, &house, &GifEpisode::default(), &empty, &opts()).unwrap();
        assert_eq!(decode(&p).len(), 1);

        let bad = GifOptions {
            max_frames: 0,
            ..opts()
        };
        assert!(episode_gif(&p, &house, &ep, &record(), &bad).is_err());
    }

    #[test]
    fn reasoning_is_held_for_a_few_steps() {
        let r = record();
        assert_eq!(held_reasoning(&r.steps, 0, 3).map(|x| x.0), None);
        assert_eq!(held_reasoning(&r.steps, 1, 3).map(|x| x.0), Some(1));
        assert_eq!(held_reasoning(&r.steps, 4, 3).map(|x| x.0), Some(1));
        assert_eq!(held_reasoning(&r.steps, 4, 2).map(|x| x.0), None);
    }
}
