//! The embedded model's architecture and context settings (saved as `config.json` in every
//! checkpoint, so a checkpoint always loads with the shapes it was trained with).
//!
//! The context layout follows the NaVid / NaVILA recipe scaled down: few visual tokens per
//! history frame, more for the current frame (NaVid: 4 and 64; here 4 and 16), and a
//! longer frame history for reasoning calls than for action calls (a reasoning call
//! summarises the video so far; an action call looks at the last few frames).

use serde::{Deserialize, Serialize};

use adanav_model::error::{ModelError, Result};

/// Architecture and context sizes of the embedded VLA.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VlaConfig {
    /// Width of the model's RGB input, pixels (default 64).
    pub image_width: u32,
    /// Height of the model's RGB input, pixels (default 64).
    pub image_height: u32,
    /// Horizontal field of view of the camera the model was trained with, degrees (90).
    pub hfov_deg: f64,
    /// Side of the square pixel patches the encoder embeds (default 8).
    pub patch: usize,
    /// Widths of the patch MLP's two layers (default [96, 96]).
    pub patch_dims: [usize; 2],
    /// Transformer width (default 96).
    pub d_model: usize,
    /// Decoder layers (default 3).
    pub n_layers: usize,
    /// Attention heads (default 3).
    pub n_heads: usize,
    /// MLP hidden width as a multiple of `d_model` (default 4).
    pub mlp_ratio: usize,
    /// Longest sequence (prompt + generated tokens) the position table covers (default 384).
    pub max_seq: usize,
    /// Visual tokens of the current frame: a `g x g` grid with `g = current_grid` (4 -> 16).
    pub current_grid: usize,
    /// Visual tokens of a history frame: a `g x g` grid (2 -> 4).
    pub history_grid: usize,
    /// History frames an action call reads: the last N frames before the current one (4).
    pub action_history: usize,
    /// History frames a reasoning call reads: N frames sampled evenly over the whole
    /// episode so far (8).
    pub reason_history: usize,
    /// Executed actions a reasoning call reads: the agent's own last N action texts, two
    /// words each ("forward 75", "left 30"), after the memory (0: none, the layout of
    /// checkpoints before this field; default 0). A context setting, not a weight shape.
    pub reason_actions: usize,
    /// A copy head on reasoning calls (a pointer-generator, See et al. 2017): each reasoning
    /// token's distribution mixes the vocabulary softmax with attention over the
    /// instruction's tokens, so a summary can name the active clause word for word. Action
    /// calls never copy (their entropy stays the vocabulary softmax's). Adds weights;
    /// default false.
    pub copy_head: bool,
    /// Most tokens an action text may decode, EOS included (default 6).
    pub max_action_tokens: usize,
    /// Most tokens a reasoning text may decode, EOS included (default 48).
    pub max_reason_tokens: usize,
    /// Most instruction tokens kept (longer instructions are cut at the end; default 160).
    pub max_instruction_tokens: usize,
}

impl Default for VlaConfig {
    fn default() -> Self {
        VlaConfig {
            image_width: 64,
            image_height: 64,
            hfov_deg: 90.0,
            patch: 8,
            patch_dims: [96, 96],
            d_model: 96,
            n_layers: 3,
            n_heads: 3,
            mlp_ratio: 4,
            max_seq: 384,
            current_grid: 4,
            history_grid: 2,
            action_history: 4,
            reason_history: 8,
            reason_actions: 0,
            copy_head: false,
            max_action_tokens: 6,
            max_reason_tokens: 48,
            max_instruction_tokens: 160,
        }
    }
}

impl VlaConfig {
    /// A tiny configuration for tests (random weights load and run in milliseconds).
    pub fn tiny() -> VlaConfig {
        VlaConfig {
            image_width: 32,
            image_height: 32,
            patch_dims: [8, 8],
            d_model: 16,
            n_layers: 2,
            n_heads: 2,
            mlp_ratio: 2,
            max_seq: 512,
            action_history: 2,
            reason_history: 4,
            max_reason_tokens: 12,
            ..VlaConfig::default()
        }
    }

    /// Visual tokens of the current frame.
    pub fn current_tokens(&self) -> usize {
        self.current_grid * self.current_grid
    }

    /// The camera this architecture reads: its image size and field of view (the simulator
    /// renders at it for inference and for pretraining alike).
    pub fn camera(&self) -> adanav_sim::render::Camera {
        adanav_sim::render::Camera {
            hfov_deg: self.hfov_deg,
            ..adanav_sim::render::Camera::with_size(self.image_width, self.image_height)
        }
    }

    /// Visual tokens of one history frame.
    pub fn history_tokens(&self) -> usize {
        self.history_grid * self.history_grid
    }

    /// The settings that fix the weights: this config without its context settings
    /// (`reason_actions`, which reads existing weights differently).
    pub(crate) fn weight_settings(&self) -> VlaConfig {
        VlaConfig {
            reason_actions: 0,
            ..self.clone()
        }
    }

    /// Whether `other` has the same weight shapes and differs at most in context settings.
    pub fn same_weights_as(&self, other: &VlaConfig) -> bool {
        self.weight_settings() == other.weight_settings()
    }

    /// Whether a checkpoint of architecture `from` can start a training phase of this one:
    /// the same weights, except context settings, a copy head this one adds (its weights
    /// start at a fixed initialisation) and growth (see [`VlaConfig::grows`]).
    pub fn can_start_from(&self, from: &VlaConfig) -> bool {
        let mut from = from.weight_settings();
        from.copy_head |= self.copy_head;
        if self.grows(&from) {
            from.n_layers = self.n_layers;
            from.max_seq = self.max_seq;
            from.action_history = self.action_history;
            from.reason_history = self.reason_history;
        }
        self.weight_settings() == from
    }

    /// Whether this architecture is `from` grown: at least as many decoder layers, position
    /// rows and history frames. A grown network starts as the same function as `from`: new
    /// blocks have zero output projections (each is the identity on its residual stream,
    /// as in zero-initialised residual branches) and new table rows repeat the last trained
    /// one, which is what the smaller network's recency clamp read. How the separate
    /// reasoner starts from a trained action model.
    pub fn grows(&self, from: &VlaConfig) -> bool {
        self.n_layers >= from.n_layers
            && self.max_seq >= from.max_seq
            && self.action_history.max(self.reason_history)
                >= from.action_history.max(from.reason_history)
    }

    /// Checks the shapes fit together.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, problem: String| Err(ModelError::Config { field, problem });
        if self.d_model == 0 || self.n_heads == 0 || !self.d_model.is_multiple_of(self.n_heads) {
            return bad(
                "d_model",
                format!(
                    "{} must be a positive multiple of n_heads = {}",
                    self.d_model, self.n_heads
                ),
            );
        }
        // The feature map has one cell per patch.
        let p = self.patch as u32;
        if p == 0
            || !self.image_width.is_multiple_of(p)
            || !self.image_height.is_multiple_of(p)
            || self.image_width == 0
            || self.image_height == 0
        {
            return bad(
                "image_width",
                format!(
                    "{}x{} must be positive multiples of patch = {p}",
                    self.image_width, self.image_height
                ),
            );
        }
        let (fw, fh) = (self.image_width / p, self.image_height / p);
        for (field, g) in [
            ("current_grid", self.current_grid),
            ("history_grid", self.history_grid),
        ] {
            if g == 0 || !(fw as usize).is_multiple_of(g) || !(fh as usize).is_multiple_of(g) {
                return bad(
                    field,
                    format!("{g} must divide the {fw}x{fh} feature map (image / patch)"),
                );
            }
        }
        if self.n_layers == 0 || self.mlp_ratio == 0 {
            return bad("n_layers", "n_layers and mlp_ratio must be positive".into());
        }
        if self.max_action_tokens == 0 || self.max_reason_tokens == 0 {
            return bad(
                "max_action_tokens",
                "max_action_tokens and max_reason_tokens must be positive".into(),
            );
        }
        Ok(())
    }
}
