//! A slot's state in the embedded model: the episode's instruction tokens, each network's
//! visual tokens of the frames seen (the action network's encoded on arrival, the separate
//! reasoner's on first read), both networks' key/value caches of the prompt prefix, the
//! reasoning memory and the executed actions. [`crate::model`] keeps one per episode slot;
//! [`crate::decode`] reads and extends them.

use super::engine::{EncodedFrame, SeqCache};
use super::prompt::Memory;
use adanav_model::sim_env::RgbFrame;
use rand_chacha::ChaCha8Rng;

#[derive(Debug)]
pub(crate) struct CachedFrame {
    /// History tokens `[history_tokens, d]` (`None`: not encoded, see [`ReasonerFrames`]).
    pub(crate) hist: Option<Vec<f32>>,
    pub(crate) step: usize,
}

/// One network's visual tokens of a slot's frames, on the host.
#[derive(Debug, Default)]
pub(crate) struct FrameCache {
    pub(crate) frames: Vec<CachedFrame>,
    /// Current-frame tokens of the newest frame, `[current_tokens, d]`.
    pub(crate) current: Option<Vec<f32>>,
}

/// The reasoner's view of a slot's frames: every frame as seen, encoded only when a
/// reasoning call first reads it, so action decisions cost what they cost without a
/// reasoner and a reasoning call pays for the frames it reads.
#[derive(Debug, Default)]
pub(crate) struct ReasonerFrames {
    pub(crate) raw: Vec<RgbFrame>,
    /// History tokens of the frames encoded so far.
    pub(crate) hist: Vec<Option<Vec<f32>>>,
}

#[derive(Debug)]
pub(crate) struct Slot {
    pub(crate) episode_id: String,
    pub(crate) instruction: Vec<u32>,
    pub(crate) instr_features: Vec<f32>,
    /// The action network's tokens of every frame.
    pub(crate) seen: FrameCache,
    /// The frames for the reasoner (empty without a separate reasoner).
    pub(crate) reasoner_frames: ReasonerFrames,
    /// The action network's key/value cache (the prompt prefix between calls).
    pub(crate) cache: SeqCache,
    /// The reasoner's.
    pub(crate) reasoner_cache: SeqCache,
    pub(crate) obs_features: Vec<f32>,
    pub(crate) memory: Memory,
    /// The [`action_history_ids`] of the executed actions, oldest first.
    pub(crate) executed: Vec<Vec<u32>>,
    /// The latest action text's history ids at the current decision (the last act before
    /// the next frame is the one executed: act -> reason -> act re-decides).
    pub(crate) pending: Option<Vec<u32>>,
    /// A reasoning call happened since the last act: the next act re-decides at the same
    /// step (the agent's act -> reason -> act), so its frame is already in the history.
    pub(crate) reasoned: bool,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) active: bool,
}

impl Slot {
    /// The key/value cache of calls on `role`'s network.
    pub(crate) fn cache(&self, role: Role) -> &SeqCache {
        match role {
            Role::Action => &self.cache,
            Role::Reasoner => &self.reasoner_cache,
        }
    }

    /// [`Slot::cache`], mutable.
    pub(crate) fn cache_mut(&mut self, role: Role) -> &mut SeqCache {
        match role {
            Role::Action => &mut self.cache,
            Role::Reasoner => &mut self.reasoner_cache,
        }
    }

    /// Appends an encoded frame as the newest one (and, with a separate reasoner, the raw
    /// frame for it to encode when it reads it); a new frame means the pending action was
    /// executed.
    pub(crate) fn append_frame(&mut self, enc: EncodedFrame, frame: &RgbFrame, keep_raw: bool) {
        if let Some(ids) = self.pending.take() {
            self.executed.push(ids);
        }
        let step = self.seen.frames.len();
        self.seen.frames.push(CachedFrame {
            hist: Some(enc.history),
            step,
        });
        self.seen.current = Some(enc.current);
        self.obs_features = enc.features;
        if keep_raw {
            self.reasoner_frames.raw.push(frame.clone());
            self.reasoner_frames.hist.push(None);
        }
    }
}

/// Which network a call runs on, and so which of a slot's caches and frame views it uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    /// The action network (also the reasoner when there is no separate one).
    Action,
    /// The separate reasoner.
    Reasoner,
}
