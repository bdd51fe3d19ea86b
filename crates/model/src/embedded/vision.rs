//! The embedded model's image encoder: three stride-2 convolutions over the RGB frame, then
//! average pooling to a coarse grid per frame role: many tokens for the current frame, few
//! for a history frame (NaVid's 64 current / 4 history tokens, scaled down), each projected
//! to the transformer width with a learned per-cell position embedding.

use candle_core::{Device, Module, Tensor};
use candle_nn::{conv2d, linear, Conv2d, Conv2dConfig, Linear, VarBuilder};

use super::config::VlaConfig;
use crate::error::{ModelError, Result};
use crate::sim_env::RgbFrame;

/// Visual tokens of a batch of frames (the two roles may hold different frames: at
/// inference the current frame is one and the history frames are the cached ones).
#[derive(Debug, Clone)]
pub struct FrameTokens {
    /// Current-frame tokens, `[Nc, current_tokens, d]`.
    pub current: Tensor,
    /// History-frame tokens, `[Nh, history_tokens, d]`.
    pub history: Tensor,
}

/// The conv encoder.
#[derive(Debug, Clone)]
pub struct FrameEncoder {
    c1: Conv2d,
    c2: Conv2d,
    c3: Conv2d,
    cur_proj: Linear,
    hist_proj: Linear,
    cur_pos: Tensor,
    hist_pos: Tensor,
    cfg: VlaConfig,
}

impl FrameEncoder {
    /// A new encoder with weights from `vb`.
    pub fn new(cfg: &VlaConfig, vb: VarBuilder) -> Result<FrameEncoder> {
        let conv = Conv2dConfig {
            padding: 1,
            stride: 2,
            ..Default::default()
        };
        let [a, b, c] = cfg.conv_channels;
        let d = cfg.d_model;
        Ok(FrameEncoder {
            c1: conv2d(3, a, 4, conv, vb.pp("conv1"))?,
            c2: conv2d(a, b, 4, conv, vb.pp("conv2"))?,
            c3: conv2d(b, c, 4, conv, vb.pp("conv3"))?,
            cur_proj: linear(c, d, vb.pp("cur_proj"))?,
            hist_proj: linear(c, d, vb.pp("hist_proj"))?,
            cur_pos: vb.get_with_hints(
                (cfg.current_tokens(), d),
                "cur_pos",
                candle_nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            hist_pos: vb.get_with_hints(
                (cfg.history_tokens(), d),
                "hist_pos",
                candle_nn::Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
            cfg: cfg.clone(),
        })
    }

    /// Frames as a `[N, 3, H, W]` tensor scaled to [-0.5, 0.5]. Every frame must have the
    /// configured size (the error says which one does not).
    pub fn pixels(&self, frames: &[&RgbFrame], device: &Device) -> Result<Tensor> {
        let (w, h) = (self.cfg.image_width, self.cfg.image_height);
        let mut data = Vec::with_capacity(frames.len() * (w * h * 3) as usize);
        for (i, f) in frames.iter().enumerate() {
            if f.width != w || f.height != h || f.rgb.len() != (w * h * 3) as usize {
                return Err(ModelError::Config {
                    field: "camera",
                    problem: format!(
                        "frame {i} is {}x{} but the embedded model reads {w}x{h} frames: render at the checkpoint's image size",
                        f.width, f.height
                    ),
                });
            }
            data.extend(f.rgb.iter().map(|&v| v as f32 / 255.0 - 0.5));
        }
        let t = Tensor::from_vec(data, (frames.len(), h as usize, w as usize, 3), device)?;
        Ok(t.permute((0, 3, 1, 2))?.contiguous()?)
    }

    /// Encodes pixels `[N, 3, H, W]` into current and history tokens.
    pub fn forward(&self, pixels: &Tensor) -> Result<FrameTokens> {
        let x = self.c1.forward(pixels)?.relu()?;
        let x = self.c2.forward(&x)?.relu()?;
        let fmap = self.c3.forward(&x)?.relu()?; // [N, C, H/8, W/8]
        let (n, c, fh, _fw) = fmap.dims4()?;
        let tokens = |grid: usize, proj: &Linear, pos: &Tensor| -> Result<Tensor> {
            let k = fh / grid;
            let pooled = if k > 1 {
                fmap.avg_pool2d(k)?
            } else {
                fmap.clone()
            };
            let t = pooled
                .reshape((n, c, grid * grid))?
                .transpose(1, 2)?
                .contiguous()?; // [N, g*g, C]
            Ok(proj.forward(&t)?.broadcast_add(pos)?)
        };
        Ok(FrameTokens {
            current: tokens(self.cfg.current_grid, &self.cur_proj, &self.cur_pos)?,
            history: tokens(self.cfg.history_grid, &self.hist_proj, &self.hist_pos)?,
        })
    }
}

/// A deterministic test frame of the given size.
pub fn test_frame(width: u32, height: u32, seed: u8) -> RgbFrame {
    let rgb = (0..width * height * 3)
        .map(|i| {
            (i as u8)
                .wrapping_mul(31)
                .wrapping_add(seed.wrapping_mul(17))
        })
        .collect();
    RgbFrame { width, height, rgb }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;
    use candle_nn::VarMap;

    #[test]
    fn token_shapes() {
        let cfg = VlaConfig::tiny();
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let enc = FrameEncoder::new(&cfg, vb).unwrap();
        let f1 = test_frame(32, 32, 1);
        let f2 = test_frame(32, 32, 2);
        let px = enc.pixels(&[&f1, &f2], &Device::Cpu).unwrap();
        let t = enc.forward(&px).unwrap();
        assert_eq!(t.current.dims(), &[2, 16, cfg.d_model]);
        assert_eq!(t.history.dims(), &[2, 4, cfg.d_model]);
        let bad = test_frame(16, 16, 0);
        assert!(enc.pixels(&[&bad], &Device::Cpu).is_err());
    }
}
