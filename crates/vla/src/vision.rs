//! The embedded model's image encoder, a patch encoder in the ViT style: the frame is cut
//! into `patch x patch` pixel patches, each embedded by a two-layer MLP (ReLU) into a
//! feature map of `(H / patch) x (W / patch)` cells, then average-pooled to a coarse grid per
//! frame role: many tokens for the current frame, few for a history frame (NaVid's 64
//! current / 4 history tokens, scaled down), each projected to the transformer width with a
//! learned per-cell position embedding. (A conv stack was tried first: candle's CPU conv
//! backward made it 5x slower to train than this matmul-only encoder.)

use candle_core::{Device, Tensor};
use candle_nn::VarBuilder;

use super::transformer::Dense;

use super::config::VlaConfig;
use adanav_model::error::{ModelError, Result};
use adanav_model::sim_env::RgbFrame;

/// Visual tokens of a batch of frames (the two roles may hold different frames: at
/// inference the current frame is one and the history frames are the cached ones).
#[derive(Debug, Clone)]
pub struct FrameTokens {
    /// Current-frame tokens, `[Nc, current_tokens, d]`.
    pub current: Tensor,
    /// History-frame tokens, `[Nh, history_tokens, d]`.
    pub history: Tensor,
}

/// The patch encoder.
#[derive(Debug, Clone)]
pub struct FrameEncoder {
    patch1: Dense,
    patch2: Dense,
    cur_proj: Dense,
    hist_proj: Dense,
    cur_pos: Tensor,
    hist_pos: Tensor,
    aux: Dense,
    cfg: VlaConfig,
}

/// Outputs of the auxiliary per-patch head: log-depth plus the [`AUX_CLASSES`] scene
/// classes.
pub const AUX_OUTPUTS: usize = 1 + AUX_CLASSES;

/// Scene classes the auxiliary head predicts per patch: void or ceiling, a wall facing no
/// room, a door, a landmark of each of the 10 colours, a floor or wall of each of the 8
/// room kinds.
pub const AUX_CLASSES: usize = 3 + 10 + 8;

/// Per-patch targets of the auxiliary loss for a batch of frames, cells in the order of
/// [`FrameEncoder::pixels`].
#[derive(Debug, Clone, Default)]
pub struct AuxTargets {
    /// Mean `ln(1 + depth)` of each cell's pixels (depth capped at 10 m).
    pub log_depth: Vec<f32>,
    /// Fraction of each cell's pixels in each class, `cells x AUX_CLASSES`.
    pub classes: Vec<f32>,
}

impl FrameEncoder {
    /// A new encoder with weights from `vb`.
    pub fn new(cfg: &VlaConfig, vb: VarBuilder) -> Result<FrameEncoder> {
        let p = cfg.patch;
        let [a, c] = cfg.patch_dims;
        let d = cfg.d_model;
        Ok(FrameEncoder {
            patch1: Dense::new(3 * p * p, a, vb.pp("patch1"))?,
            patch2: Dense::new(a, c, vb.pp("patch2"))?,
            cur_proj: Dense::new(c, d, vb.pp("cur_proj"))?,
            hist_proj: Dense::new(c, d, vb.pp("hist_proj"))?,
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
            aux: Dense::new(c, AUX_OUTPUTS, vb.pp("aux"))?,
            cfg: cfg.clone(),
        })
    }

    /// Frames as patches `[N * cells, 3 * patch * patch]` scaled to [-0.5, 0.5], cells in
    /// row-major order. Every frame must have the configured size (the error says which
    /// one does not).
    pub fn pixels(&self, frames: &[&RgbFrame], device: &Device) -> Result<Tensor> {
        let data = patches(&self.cfg, frames)?;
        let p = self.cfg.patch;
        let cells = (self.cfg.image_width as usize / p) * (self.cfg.image_height as usize / p);
        Ok(Tensor::from_vec(
            data,
            (frames.len() * cells, 3 * p * p),
            device,
        )?)
    }

    /// Encodes patches (from [`FrameEncoder::pixels`]) into current and history tokens.
    pub fn forward(&self, patches: &Tensor) -> Result<FrameTokens> {
        self.tokens(&self.feature_map(patches)?)
    }

    /// The per-patch feature map `[cells, c]` of patches.
    pub fn feature_map(&self, patches: &Tensor) -> Result<Tensor> {
        Ok(self
            .patch2
            .forward(&self.patch1.forward(patches)?.relu()?)?
            .relu()?)
    }

    /// Auxiliary loss of a feature map (pretraining only; inference never reads depth or
    /// semantics): squared error of the log-depth plus the cross-entropy of the scene-class
    /// fractions, per patch. Dense supervision from the simulator's privileged channels
    /// that teaches the encoder free space, doors, landmark colours and room kinds far
    /// faster than the sparse action labels (the auxiliary depth task of Mirowski et al.,
    /// "Learning to Navigate in Complex Environments", ICLR 2017).
    pub fn aux_loss(&self, fmap: &Tensor, targets: &AuxTargets) -> Result<Tensor> {
        let cells = fmap.dim(0)?;
        if targets.log_depth.len() != cells || targets.classes.len() != cells * AUX_CLASSES {
            return Err(ModelError::Tensor(format!(
                "auxiliary targets for {} cells, feature map of {cells}",
                targets.log_depth.len()
            )));
        }
        let dev = fmap.device();
        let out = self.aux.forward(fmap)?;
        let depth = out.narrow(1, 0, 1)?.squeeze(1)?;
        let logits = out.narrow(1, 1, AUX_CLASSES)?;
        let td = Tensor::new(targets.log_depth.as_slice(), dev)?;
        let mse = (depth - td)?.sqr()?.mean_all()?;
        let tc = Tensor::from_vec(targets.classes.clone(), (cells, AUX_CLASSES), dev)?;
        let logp = candle_nn::ops::log_softmax(&logits, candle_core::D::Minus1)?;
        let ce = ((logp * tc)?.sum_all()? * (-1.0 / cells as f64))?;
        Ok((mse + ce)?)
    }

    /// Current and history tokens of a feature map (from [`FrameEncoder::feature_map`]).
    pub fn tokens(&self, fmap: &Tensor) -> Result<FrameTokens> {
        let (w, h) = (
            self.cfg.image_width as usize,
            self.cfg.image_height as usize,
        );
        let p = self.cfg.patch;
        let (gw, gh) = (w / p, h / p);
        let cells = fmap.dim(0)?;
        let n = cells / (gw * gh);
        let c = fmap.dim(1)?;
        let fmap = fmap.reshape((n, gh, gw, c))?;
        let tokens = |grid: usize, proj: &Dense, pos: &Tensor| -> Result<Tensor> {
            let (ky, kx) = (gh / grid, gw / grid);
            // Average pooling by reshaping the cell grid into blocks.
            let pooled = fmap
                .reshape((n, grid, ky, grid, kx, c))?
                .sum(4)?
                .sum(2)?
                .affine(1.0 / (ky * kx) as f64, 0.0)?
                .reshape((n, grid * grid, c))?;
            // The cell position embedding is a bias over each frame's flattened tokens.
            let t = proj.forward(&pooled)?;
            let d = t.dim(2)?;
            Ok(
                super::ops::add_bias(&t.reshape((n, grid * grid * d))?, &pos.flatten_all()?)?
                    .reshape((n, grid * grid, d))?,
            )
        };
        Ok(FrameTokens {
            current: tokens(self.cfg.current_grid, &self.cur_proj, &self.cur_pos)?,
            history: tokens(self.cfg.history_grid, &self.hist_proj, &self.hist_pos)?,
        })
    }
}

/// [`FrameEncoder::pixels`] on the host: the patches of `frames` for an encoder of `cfg`,
/// `[N * cells, 3 * patch * patch]` row-major.
pub fn patches(cfg: &VlaConfig, frames: &[&RgbFrame]) -> Result<Vec<f32>> {
    let (w, h) = (cfg.image_width as usize, cfg.image_height as usize);
    let p = cfg.patch;
    let (gw, gh) = (w / p, h / p);
    let dim = 3 * p * p;
    let mut data = vec![0f32; frames.len() * gh * gw * dim];
    for (i, f) in frames.iter().enumerate() {
        if f.width as usize != w || f.height as usize != h || f.rgb.len() != w * h * 3 {
            return Err(ModelError::Config {
                field: "camera",
                problem: format!(
                    "frame {i} is {}x{} but the embedded model reads {w}x{h} frames: render at the checkpoint's image size",
                    f.width, f.height
                ),
            });
        }
        let base = i * gh * gw * dim;
        for y in 0..h {
            for x in 0..w {
                let cell = (y / p) * gw + x / p;
                let within = (y % p) * p + x % p;
                let src = (y * w + x) * 3;
                let dst = base + cell * dim + within * 3;
                for c in 0..3 {
                    data[dst + c] = f.rgb[src + c] as f32 / 255.0 - 0.5;
                }
            }
        }
    }
    Ok(data)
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
