//! The base-model interface the agent loop drives: a batch of episodes advanced in
//! lock-step, so that a batched model runs one forward per step and an HTTP backend can
//! issue its requests concurrently.
//!
//! Per episode slot the model keeps a context: the instruction, past observations, and
//! every reasoning text it produced. [`NavModel::begin`] starts an episode in a slot (the
//! agent's continuous batching starts the next episode in a slot as soon as the slot's
//! episode ends); [`NavModel::act`] generates an action text for the current observation;
//! [`NavModel::reason`] generates a reasoning text in a mode, and that text stays in the
//! slot's context for later `act` calls (AdaNav's reasoning persists).

use adanav_eval::ReasoningMode;
use adanav_sim::Action;
use candle_core::Var;

use crate::entropy::TokenDistributions;
use crate::error::Result;

/// Sizes of the features a model hands to the UAR block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeatureDims {
    /// Length of the pooled observation features o_t.
    pub obs: usize,
    /// Length of the instruction features I.
    pub instr: usize,
}

/// One episode starting in a slot.
#[derive(Debug, Clone)]
pub struct EpisodeStart {
    /// Episode id.
    pub episode_id: String,
    /// Instruction text.
    pub instruction: String,
    /// Seed of this rollout (derived from root seed, episode id and rollout index); a
    /// sampling model must draw its randomness from it.
    pub seed: u64,
}

/// One `act` request.
#[derive(Debug)]
pub struct ActRequest<'a, O> {
    /// The episode slot.
    pub slot: usize,
    /// The current observation.
    pub obs: &'a O,
}

/// What `act` returns for one slot.
#[derive(Debug, Clone)]
pub struct ActOutput {
    /// The generated action text.
    pub text: String,
    /// The primitive actions the text parses to, in execution order (empty if it did not
    /// parse; the agent then takes its fallback).
    pub actions: Vec<Action>,
    /// Per-token distributions of the generated tokens (for the action entropy).
    pub distributions: TokenDistributions,
    /// Pooled observation features o_t (detached; length [`FeatureDims::obs`]).
    pub obs_features: Vec<f32>,
    /// Instruction features I (detached; length [`FeatureDims::instr`]).
    pub instr_features: Vec<f32>,
    /// Tokens decoded.
    pub tokens: u32,
    /// Wall time of the call for this slot, milliseconds.
    pub wall_ms: f64,
}

/// One `reason` request.
#[derive(Debug, Clone, Copy)]
pub struct ReasonRequest {
    /// The episode slot.
    pub slot: usize,
    /// The reasoning mode.
    pub mode: ReasoningMode,
}

/// What `reason` returns for one slot.
#[derive(Debug, Clone)]
pub struct ReasonOutput {
    /// The reasoning text (kept in the slot's context by the model).
    pub text: String,
    /// Tokens decoded.
    pub tokens: u32,
    /// Wall time of the call for this slot, milliseconds.
    pub wall_ms: f64,
}

/// A base navigation model (embedded VLA, HTTP-served VLM, mock).
pub trait NavModel {
    /// The observation type (RGB frames, a synthetic task's state, ...).
    type Obs;

    /// Sizes of the features `act` returns.
    fn feature_dims(&self) -> FeatureDims;

    /// Starts `episode` in `slot`, dropping whatever context the slot held. The agent uses
    /// slots 0, 1, ... in order: `slot` is at most the number of slots begun so far.
    fn begin(&mut self, slot: usize, episode: &EpisodeStart) -> Result<()>;

    /// Starts `episodes[i]` in slot `i` for every `i`: a batch from scratch.
    fn begin_all(&mut self, episodes: &[EpisodeStart]) -> Result<()> {
        for (i, e) in episodes.iter().enumerate() {
            self.begin(i, e)?;
        }
        Ok(())
    }

    /// Generates an action for each request; the output order follows the requests.
    fn act(&mut self, requests: &[ActRequest<'_, Self::Obs>]) -> Result<Vec<ActOutput>>;

    /// Generates a reasoning text for each request and keeps it in that slot's context.
    fn reason(&mut self, requests: &[ReasonRequest]) -> Result<Vec<ReasonOutput>>;

    /// Sees the observation after an env step at which the model is not called because
    /// primitives of an earlier action text are still queued. A model that keeps a frame
    /// history records it here (NaVILA samples its history from every step's frame, not
    /// only from the frames of action calls); the default ignores it.
    fn observe(&mut self, slot: usize, obs: &Self::Obs) -> Result<()> {
        let _ = (slot, obs);
        Ok(())
    }

    /// [`NavModel::observe`] for several slots at once (the agent's call: one per env step
    /// round), so that a model can encode the frames in parallel; the default observes
    /// them one by one.
    fn observe_all(&mut self, requests: &[ActRequest<'_, Self::Obs>]) -> Result<()> {
        for r in requests {
            self.observe(r.slot, r.obs)?;
        }
        Ok(())
    }

    /// Ends the episodes of these slots (they receive no further calls until `begin`).
    fn end(&mut self, slots: &[usize]) -> Result<()>;

    /// Trainable base-model parameters for the optional base fine-tuning (default: none).
    fn trainable_parameters(&self) -> Vec<Var> {
        Vec::new()
    }
}
