//! Pretraining of the embedded VLA by behaviour cloning with DAgger-style perturbations:
//! the shortest-path expert is rolled out with random macro-actions injected
//! ([`super::trajectory`]), and every decision is labelled with the expert's action text
//! and the oracle's reasoning texts. The model learns, with teacher forcing:
//!
//! 1. action texts, with the reasoning memory sampled per example (empty, or texts of
//!    each mode from this or an earlier decision), so it acts in every trigger regime;
//! 2. reasoning texts of every mode, from the long frame history.
//!
//! Loss = CE(action tokens, inflection-weighted like VLN-CE's behaviour cloning) +
//! `reason_loss_weight` * CE(reasoning tokens) + `aux_vision_weight` * the frame encoder's
//! per-patch log-depth and scene-class loss on the simulator's privileged channels
//! ([`super::vision::FrameEncoder::aux_loss`]; the model never reads them at inference).
//! Only the frames some example reads are rendered. AdamW with linear
//! warm-up and cosine decay, global-norm gradient clipping. Batches are groups of whole
//! trajectories so each rendered frame is encoded once per batch. Resumable: weights,
//! optimizer moments and the batch counter are checkpointed; every random choice is
//! derived from (seed, epoch, batch), so an interrupted and resumed run equals an
//! uninterrupted one.
//!
//! Read top to bottom: config, data, batch building, the loop.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use adanav::adamw::{AdamW, AdamWParams};
use adanav_eval::ReasoningMode;
use adanav_sim::config::AgentConfig;
use adanav_sim::housegen::HouseConfig;
use adanav_sim::render::Camera;
use candle_core::{Tensor, Var};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{
    init_random, load_checkpoint, load_checkpoint_as, save_checkpoint, LoadedVla, WEIGHTS_FILE,
};
use super::config::VlaConfig;
use super::policy::EmbeddedPolicy;
use super::prompt::{
    action_history_ids, action_window, build_prompt, history_indices, prompt_len, FrameRef, Memory,
    Task, INSTRUCTION_START,
};
use super::self_taught::{self_taught_pass, ActionCheck, SelfTaughtConfig, SelfTaughtExample};
use super::span::SpanConstraint;
use super::tokenizer::VlaTokenizer;
use super::train_decoder::HostDecoder;
use super::trajectory::{rollouts, RolloutPolicy, RolloutSource, Trajectory, TrajectoryConfig};
use super::vision::{AuxTargets, FrameTokens, AUX_CLASSES};
use super::vla::{CopySpan, Piece, Sequence};
use adanav_model::error::{ModelError, Result};
use adanav_model::sim_env::RgbFrame;
use adanav_sim::house::{ColorName, RoomKind};
use adanav_sim::render::semantic::Semantic;
use adanav_sim::render::Frame;
use adanav_sim::House;

/// Optimizer state file of a pretraining run.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// Progress file of a pretraining run.
pub const STATE_FILE: &str = "pretrain_state.json";
/// Training log (one JSON object per logged batch).
pub const LOG_FILE: &str = "pretrain_log.jsonl";
/// Stream constant of the self-taught samples' generator (apart from the batch's).
const SELF_TAUGHT_STREAM: u64 = 0x5e1f_7a06_c0de_0001;

/// Settings of `adanav pretrain` (`configs/pretrain.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PretrainConfig {
    /// Root seed of initialisation, perturbations and batch order (default 0).
    pub seed: u64,
    /// Episodes file to learn from (default `data/default/r2r/train/train.json.gz`).
    pub episodes: PathBuf,
    /// Use only the first N episodes of the file (default: all).
    pub max_episodes: Option<usize>,
    /// Start from this checkpoint's weights and tokenizer instead of a random
    /// initialisation (a second training phase; its architecture must equal `model`;
    /// default: none).
    pub init_from: Option<PathBuf>,
    /// DAgger's learner: the checkpoint whose greedy macros the rollouts execute at the
    /// `trajectory.policy_levels` share of decisions, labelled by the expert (see
    /// [`super::trajectory`]; default: none, expert and noise only).
    pub policy_from: Option<PathBuf>,
    /// Always include a trajectory's STOP decision among its action samples (stops are 1 in
    /// ~60 decisions, so uniform sampling sees one in ~5 trajectories; default false).
    pub sample_stop: bool,
    /// Architecture.
    pub model: VlaConfig,
    /// Expert rollouts and oracle texts.
    pub trajectory: TrajectoryConfig,
    /// Passes over the trajectories (default 1).
    pub epochs: usize,
    /// Trajectories per batch (default 4).
    pub trajectories_per_batch: usize,
    /// Action examples per trajectory per batch: decisions sampled without replacement
    /// (default 12; all decisions when fewer).
    pub action_samples: usize,
    /// Reasoning examples per trajectory per batch (default 3).
    pub reason_samples: usize,
    /// Weight of the reasoning loss (default 0.5).
    pub reason_loss_weight: f64,
    /// Share of error-correction reasoning examples drawn from the trajectory's off-track
    /// decisions (where the oracle says "off track"), when it has any, in (0, 1]; unset:
    /// decisions uniformly, as for the other modes (default). Why: off-track decisions are
    /// ~12 % of the perturbed expert rollouts but ~60 % of the poses where an evaluated
    /// agent reasons, so the uniform draw teaches the generator to say "on track".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason_off_track_share: Option<f64>,
    /// Weight of action examples at inflection points, where the expert's action text
    /// differs from the one at the previous decision (VLN-CE's inflection weighting against
    /// collapsing onto the majority action; 1 disables; default 3.2, VLN-CE's R2R value).
    pub inflection_weight: f64,
    /// Probability that an action example has no reasoning memory at all: the regime of an
    /// agent that never reasons (default 0.4).
    pub memory_none_prob: f64,
    /// Otherwise, probability that the memory holds no text of a given mode (default 0.5).
    pub memory_empty_prob: f64,
    /// Probability that a kept memory text is from the example's own decision rather than
    /// an earlier one (default 0.5).
    pub memory_current_prob: f64,
    /// Probability that a reasoning example's memory text of the mode it generates comes
    /// from the decision just before rather than a uniformly drawn earlier one, in [0, 1];
    /// unset: uniformly (default). Why: an agent that reasons at every step has its last
    /// text of that mode in memory, so the generator can learn to update it (copy the
    /// clause count, or advance it by one) instead of re-deriving it from the frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason_memory_previous_prob: Option<f64>,
    /// Probability that a kept memory text is replaced by the same mode's text at a
    /// uniformly drawn decision of the trajectory (earlier or later), in [0, 1]; unset:
    /// never (default). Why: at inference the memory holds the model's own texts, which are
    /// wrong about half the time (a clause count off by one, the stop clause far from the
    /// goal, "on track" off the path), while teacher-forced memory texts are always right;
    /// an action head trained only on right texts trusts a wrong one, e.g. stops at a false
    /// stop clause. Swapped texts are wrong in the same ways, so the head learns to check a
    /// text against its frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub memory_swap_prob: Option<f64>,
    /// On-policy memory: probability that a kept memory text of an action example is
    /// replaced by the model's *own* text at the same decision, generated by the weights
    /// being trained (greedy, instruction-span decoding as the default pairing's, no
    /// gradient), in [0, 1]; unset: never (default). Why: at inference the action head
    /// reads the texts its own reasoner wrote, with that reasoner's systematic errors; a
    /// head trained on the oracle's (or swapped oracle) texts alone trusts them as if they
    /// were right. Reading its own, with the expert's label as the target, it learns how far
    /// to trust them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub memory_own_prob: Option<f64>,
    /// Most own texts generated per batch (default 16): bounds the generation's cost (each
    /// is a prefill and up to `max_reason_tokens` decoding steps).
    pub memory_own_per_batch: usize,
    /// The modes whose memory texts may be the model's own (default all four; the default
    /// pairing reasons in the summary mode only, so its memory holds only summaries).
    pub memory_own_modes: Vec<ReasoningMode>,
    /// Self-taught reasoning targets (`[self_taught]`, see [`super::self_taught`]): some
    /// reasoning examples learn the model's own sampled text instead of the oracle's when
    /// the action head acts at least as well reading it; unset: never (default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub self_taught: Option<SelfTaughtConfig>,
    /// Weight of the auxiliary per-patch depth and scene-class loss on the frame encoder
    /// (privileged simulator channels, training only; 0 disables; default 0.5).
    pub aux_vision_weight: f64,
    /// Weight of the auxiliary action loss: at every frame in an example's context, predict
    /// the expert's next primitive from the hidden state at the frame's last visual token
    /// (dense action supervision; 0 disables; default 0.5).
    pub aux_action_weight: f64,
    /// Peak learning rate (default 1.5e-3).
    pub lr: f64,
    /// Warm-up batches (default 100).
    pub warmup_batches: usize,
    /// Final learning rate as a fraction of the peak (cosine decay; default 0.05).
    pub min_lr_ratio: f64,
    /// AdamW weight decay (default 0.01).
    pub weight_decay: f64,
    /// Global gradient-norm clip (default 1.0).
    pub grad_clip: f64,
    /// Checkpoint every N batches (default 200).
    pub checkpoint_every: usize,
    /// Log every N batches (default 20).
    pub log_every: usize,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        PretrainConfig {
            seed: 0,
            episodes: PathBuf::from("data/default/r2r/train/train.json.gz"),
            max_episodes: None,
            init_from: None,
            policy_from: None,
            sample_stop: false,
            model: VlaConfig::default(),
            trajectory: TrajectoryConfig::default(),
            epochs: 1,
            trajectories_per_batch: 4,
            action_samples: 12,
            reason_samples: 3,
            reason_loss_weight: 0.5,
            reason_off_track_share: None,
            inflection_weight: 3.2,
            memory_none_prob: 0.4,
            memory_empty_prob: 0.5,
            memory_current_prob: 0.5,
            reason_memory_previous_prob: None,
            memory_swap_prob: None,
            memory_own_prob: None,
            memory_own_per_batch: 16,
            memory_own_modes: ReasoningMode::ALL.to_vec(),
            self_taught: None,
            aux_vision_weight: 0.5,
            aux_action_weight: 0.5,
            lr: 1.5e-3,
            warmup_batches: 100,
            min_lr_ratio: 0.05,
            weight_decay: 0.01,
            grad_clip: 1.0,
            checkpoint_every: 200,
            log_every: 20,
        }
    }
}

/// What is saved between calls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainState {
    /// Batches finished.
    pub batches_done: usize,
    /// Total batches of the run.
    pub total_batches: usize,
    /// Wall time spent so far over all calls, seconds.
    pub wall_s: f64,
}

/// One line of `pretrain_log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainLog {
    /// Batch index (1-based count of batches done).
    pub batch: usize,
    /// Epoch.
    pub epoch: usize,
    /// Mean action-token cross-entropy over the logged batches.
    pub action_loss: f64,
    /// Mean reasoning-token cross-entropy over the logged batches.
    pub reason_loss: f64,
    /// Mean auxiliary vision loss over the logged batches (0 when off).
    #[serde(default)]
    pub aux_loss: f64,
    /// Mean auxiliary frame-action loss over the logged batches (0 when off).
    #[serde(default)]
    pub aux_action_loss: f64,
    /// Learning rate of the last batch.
    pub lr: f64,
    /// Examples per second over the logged batches.
    pub examples_per_s: f64,
    /// Wall time so far, seconds (all calls).
    pub wall_s: f64,
    /// On-policy memory: own texts generated over the logged batches (0 when
    /// `memory_own_prob` is unset).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub own_texts: usize,
    /// How many of them differ from the oracle's text they replaced.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub own_texts_differ: usize,
    /// Self-taught texts: reasoning examples whose own samples were scored over the logged
    /// batches (0 when `[self_taught]` is unset).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub self_taught: usize,
    /// How many of them kept an own text as the target.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub self_taught_kept: usize,
    /// How many kept texts differ from the oracle's.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub self_taught_differ: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Progress events for a progress bar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PretrainProgress {
    /// Expert rollouts: done of total.
    Rollouts(usize, usize),
    /// Training batches: done of total, with the last losses.
    Batch {
        /// Batches done.
        done: usize,
        /// Total batches.
        total: usize,
        /// Action loss of the batch.
        action_loss: f64,
        /// Reasoning loss of the batch.
        reason_loss: f64,
    },
}

/// Options of one call.
pub struct PretrainOptions<'a> {
    /// Run directory (the checkpoint directory).
    pub out: PathBuf,
    /// Continue a run in `out`.
    pub resume: bool,
    /// Stop after this many batches in this call (tests, time-boxed runs).
    pub max_batches_this_call: Option<usize>,
    /// Progress callback.
    pub progress: &'a (dyn Fn(PretrainProgress) + Sync),
    /// Free-form description of the run kept in `config.json` (command, data).
    pub provenance: serde_json::Value,
}

/// What a call did.
#[derive(Debug, Clone, PartialEq)]
pub struct PretrainOutcome {
    /// Batches finished over the whole run.
    pub batches_done: usize,
    /// Batches of the whole run.
    pub total_batches: usize,
    /// Trajectories learned from.
    pub trajectories: usize,
    /// Whether the run is complete.
    pub finished: bool,
    /// Wall time over all calls, seconds.
    pub wall_s: f64,
    /// Where this call's time went (the batches it trained).
    pub stages: PretrainStages,
}

/// Seconds of one call's training batches by stage, and the work they did: what
/// `adanav bench-pretrain` reports.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PretrainStages {
    /// Batches trained in this call.
    pub batches: usize,
    /// Examples (action and reasoning sequences) trained on.
    pub examples: usize,
    /// Sequence positions the decoder ran over, padding included.
    pub positions: usize,
    /// Positions that hold a token or a visual token (the rest is right padding).
    pub real_positions: usize,
    /// Frames rendered and encoded.
    pub frames: usize,
    /// Drawing the examples and rendering their frames.
    pub build_s: f64,
    /// The frame encoder and its auxiliary loss, forward.
    pub vision_s: f64,
    /// Embedding, decoder and losses, forward.
    pub forward_s: f64,
    /// The backward pass through everything.
    pub backward_s: f64,
    /// Gradient clipping and the AdamW step.
    pub step_s: f64,
    /// Checkpoints and log lines.
    pub save_s: f64,
}

fn file_err(path: &Path, problem: impl std::fmt::Display) -> ModelError {
    ModelError::Checkpoint {
        path: path.to_path_buf(),
        problem: problem.to_string(),
    }
}

/// The training examples' tokens of a trajectory (tokenised once).
struct TokTrajectory {
    instruction: Vec<u32>,
    /// Per decision: pose index, action ids, oracle ids per mode (ReasoningMode::ALL order).
    decisions: Vec<(usize, Vec<u32>, [Vec<u32>; 4])>,
    /// The [`action_history_ids`] of the executed macros that moved, in decision order.
    executed: Vec<Vec<u32>>,
    /// Per decision: how many of `executed` come before it.
    executed_before: Vec<usize>,
}

impl TokTrajectory {
    /// The executed actions a reasoning call at decision `j` reads (oldest first).
    fn executed_before(&self, j: usize) -> &[Vec<u32>] {
        &self.executed[..self.executed_before[j]]
    }
}

fn tokenize_trajectory(
    tok: &VlaTokenizer,
    t: &Trajectory,
    max_instr: usize,
) -> Result<TokTrajectory> {
    let mut instruction = tok.encode(&t.instruction)?;
    instruction.truncate(max_instr);
    let mut decisions = Vec::with_capacity(t.decisions.len());
    let mut executed = Vec::new();
    let mut executed_before = Vec::with_capacity(t.decisions.len());
    for d in &t.decisions {
        let texts = ReasoningMode::ALL.map(|m| tok.encode(d.oracle.get(m)));
        let [a, b, c, e] = texts;
        decisions.push((d.pose_index, tok.encode(&d.action_text)?, [a?, b?, c?, e?]));
        executed_before.push(executed.len());
        executed.extend(action_history_ids(tok, &d.executed_text)?);
    }
    Ok(TokTrajectory {
        instruction,
        decisions,
        executed,
        executed_before,
    })
}

fn mode_slot(m: ReasoningMode) -> usize {
    ReasoningMode::ALL.iter().position(|x| *x == m).unwrap_or(0)
}

/// Samples the reasoning memory of an example at decision `j` (`exclude`: a mode whose
/// text may only come from earlier decisions, the one a reasoning example is generating).
fn sample_memory(
    t: &TokTrajectory,
    j: usize,
    exclude: Option<ReasoningMode>,
    cfg: &PretrainConfig,
    rng: &mut ChaCha8Rng,
) -> Memory {
    sample_memory_from(t, j, exclude, cfg, rng).0
}

/// [`sample_memory`] with the decision each mode's text came from.
fn sample_memory_from(
    t: &TokTrajectory,
    j: usize,
    exclude: Option<ReasoningMode>,
    cfg: &PretrainConfig,
    rng: &mut ChaCha8Rng,
) -> (Memory, [Option<usize>; 4]) {
    let mut mem = Memory::default();
    let mut from = [None; 4];
    // Reasoning examples always see what was reasoned before (if anything); action
    // examples also train the no-reasoning regime.
    if exclude.is_none() && rng.random::<f64>() < cfg.memory_none_prob {
        return (mem, from);
    }
    for m in ReasoningMode::ALL {
        if rng.random::<f64>() < cfg.memory_empty_prob {
            continue;
        }
        let current_ok = exclude != Some(m);
        let src = if current_ok && (j == 0 || rng.random::<f64>() < cfg.memory_current_prob) {
            j
        } else if j == 0 {
            continue;
        } else if !current_ok
            && cfg
                .reason_memory_previous_prob
                .is_some_and(|p| rng.random::<f64>() < p)
        {
            j - 1
        } else {
            rng.random_range(0..j)
        };
        // The random draws only happen when the option is set, so runs without it repeat.
        let src = match cfg.memory_swap_prob {
            Some(p) if rng.random::<f64>() < p => rng.random_range(0..t.decisions.len()),
            _ => src,
        };
        mem.set(m, t.decisions[src].2[mode_slot(m)].clone());
        from[mode_slot(m)] = Some(src);
    }
    (mem, from)
}

/// Sequences, their targets, per-sequence weights and the auxiliary frame-action targets.
type Examples = (
    Vec<Sequence>,
    Vec<Vec<(usize, u32)>>,
    Vec<f32>,
    Vec<Vec<(usize, u32)>>,
);

/// `(position of the frame's last visual token, expert primitive id)` for every frame
/// piece of `seq` whose pose has an expert label.
fn frame_action_targets(
    net: &LoadedVla,
    seq: &Sequence,
    labels: &[Option<adanav_sim::Action>],
) -> Vec<(usize, u32)> {
    let cfg = net.vla.config();
    let mut pos = 0usize;
    let mut out = Vec::new();
    for piece in seq {
        let (len, step) = match piece {
            Piece::Text(ids) => (ids.len(), None),
            Piece::Current { step, .. } => (cfg.current_tokens(), Some(*step)),
            Piece::History { step, .. } => (cfg.history_tokens(), Some(*step)),
        };
        pos += len;
        if let Some(a) = step.and_then(|s| labels.get(s).copied().flatten()) {
            out.push((pos - 1, a.id() as u32));
        }
    }
    out
}

/// One built batch: examples for actions and for reasoning.
struct Batch {
    frames: Vec<RgbFrame>,
    /// Auxiliary targets of `frames` (empty when the auxiliary loss is off).
    aux: AuxTargets,
    act: Examples,
    reason: Examples,
    /// Per reasoning example: the index of its trajectory, whose instruction is the copy
    /// head's source.
    reason_traj: Vec<usize>,
    /// The own texts to generate before the loss (on-policy memory, `memory_own_prob`).
    own: Vec<OwnText>,
    /// The reasoning examples that may learn an own text (`self_taught`).
    taught: Vec<SelfTaughtExample>,
}

/// One memory text of an action example to be replaced by the model's own.
struct OwnText {
    /// Index of the action example.
    act: usize,
    /// Its trajectory.
    traj: usize,
    /// The memory mode replaced.
    mode: ReasoningMode,
    /// The reasoning prompt at the decision the text came from.
    prompt: Sequence,
    /// What the action example is rebuilt from: its memory, frames and target ids.
    memory: Memory,
    history: Vec<FrameRef>,
    current: FrameRef,
    target: Vec<u32>,
}

fn with_targets(net: &LoadedVla, mut seq: Sequence, out: &[u32]) -> (Sequence, Vec<(usize, u32)>) {
    let eos = net.tokenizer.special().eos;
    let start = net.vla.seq_len(&seq);
    let mut ids = out.to_vec();
    ids.push(eos);
    // The hidden state at the last prompt position predicts the first output token.
    let targets = ids
        .iter()
        .enumerate()
        .map(|(k, &id)| (start - 1 + k, id))
        .collect();
    seq.push(Piece::Text(out.to_vec()));
    (seq, targets)
}

/// The decision and mode of one reasoning example among `n` decisions: both uniform, unless
/// `off_track_share` is set, when an error-correction example comes from `off_track` (the
/// off-track decisions) with that probability (see `reason_off_track_share`).
fn draw_reason_example(
    n: usize,
    off_track: &[usize],
    off_track_share: Option<f64>,
    rng: &mut ChaCha8Rng,
) -> (usize, ReasoningMode) {
    let mode_of =
        |rng: &mut ChaCha8Rng| ReasoningMode::ALL[rng.random_range(0..ReasoningMode::ALL.len())];
    match off_track_share {
        // The original draw order, so configs without the knob are unchanged.
        None => {
            let j = rng.random_range(0..n);
            (j, mode_of(rng))
        }
        Some(share) => {
            let mode = mode_of(rng);
            let j = if mode == ReasoningMode::ErrorCorrection
                && !off_track.is_empty()
                && rng.random_bool(share)
            {
                off_track[rng.random_range(0..off_track.len())]
            } else {
                rng.random_range(0..n)
            };
            (j, mode)
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn build_batch(
    net: &LoadedVla,
    cfg: &PretrainConfig,
    source: &RolloutSource,
    trajs: &[Trajectory],
    toks: &[TokTrajectory],
    members: &[usize],
    camera: &Camera,
    rng: &mut ChaCha8Rng,
) -> Result<Batch> {
    let special = *net.tokenizer.special();
    let vcfg = net.vla.config();
    // (trajectory, pose) of every frame the batch's examples read, in first-use order.
    let mut wanted: Vec<(usize, usize)> = Vec::new();
    let mut act: Examples = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut reason: Examples = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut reason_traj = Vec::new();
    let mut own = Vec::new();
    let mut taught = Vec::new();
    for &ti in members {
        let tt = &toks[ti];
        let n = tt.decisions.len();
        if n == 0 {
            continue;
        }
        // Only the frames some example reads are rendered and encoded (a trajectory has
        // several times more poses than the examples of a batch read).
        let mut slot_of: HashMap<usize, usize> = HashMap::new();
        let mut frame_at = |pose: usize| -> usize {
            *slot_of.entry(pose).or_insert_with(|| {
                wanted.push((ti, pose));
                wanted.len() - 1
            })
        };
        // The frames of a prompt at decision `j` (they do not depend on its memory).
        let mut refs_at = |j: usize, task: Task| -> (Vec<FrameRef>, FrameRef) {
            let p = tt.decisions[j].0;
            let hist: Vec<FrameRef> = history_indices(vcfg, task, p)
                .into_iter()
                .map(|i| FrameRef {
                    frame: frame_at(i),
                    step: i,
                })
                .collect();
            let cur = FrameRef {
                frame: frame_at(p),
                step: p,
            };
            (hist, cur)
        };
        let assemble = |j: usize, task: Task, mem: &Memory, hist: &[FrameRef], cur: FrameRef| {
            let fixed = prompt_len(vcfg, tt.instruction.len(), mem.token_len(), hist.len());
            let actions = action_window(vcfg, task, fixed, tt.executed_before(j));
            build_prompt(&special, &tt.instruction, mem, &actions, hist, cur, task)
        };
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(rng);
        if cfg.sample_stop {
            if let Some(k) = order
                .iter()
                .position(|&j| trajs[ti].decisions[j].action_text == "stop")
            {
                order.swap(0, k);
            }
        }
        for &j in order.iter().take(cfg.action_samples) {
            let (mem, from) = sample_memory_from(tt, j, None, cfg, rng);
            let (hist, cur) = refs_at(j, Task::Act);
            let target = &tt.decisions[j].1;
            let (s, tg) = with_targets(net, assemble(j, Task::Act, &mem, &hist, cur), target);
            // On-policy memory: some of the texts will be the model's own, generated at the
            // decision they came from once the batch's frames are encoded.
            if let Some(p) = cfg.memory_own_prob {
                for m in ReasoningMode::ALL {
                    let Some(src) = from[mode_slot(m)] else {
                        continue;
                    };
                    if !cfg.memory_own_modes.contains(&m) {
                        continue;
                    }
                    // Drawn for every kept text, so the draws do not depend on the cap.
                    if rng.random::<f64>() >= p || own.len() >= cfg.memory_own_per_batch {
                        continue;
                    }
                    let task = Task::Reason(m);
                    let rmem = sample_memory(tt, src, Some(m), cfg, rng);
                    let (rh, rc) = refs_at(src, task);
                    own.push(OwnText {
                        act: act.0.len(),
                        traj: ti,
                        mode: m,
                        prompt: assemble(src, task, &rmem, &rh, rc),
                        memory: mem.clone(),
                        history: hist.clone(),
                        current: cur,
                        target: target.clone(),
                    });
                }
            }
            let inflection = j == 0 || tt.decisions[j].1 != tt.decisions[j - 1].1;
            act.3
                .push(frame_action_targets(net, &s, &trajs[ti].pose_labels));
            act.0.push(s);
            act.1.push(tg);
            act.2.push(if inflection {
                cfg.inflection_weight as f32
            } else {
                1.0
            });
        }
        let off_track: Vec<usize> = match cfg.reason_off_track_share {
            Some(_) => (0..n)
                .filter(|&j| trajs[ti].decisions[j].oracle.off_track())
                .collect(),
            None => Vec::new(),
        };
        for _ in 0..cfg.reason_samples {
            let (j, mode) = draw_reason_example(n, &off_track, cfg.reason_off_track_share, rng);
            let mem = sample_memory(tt, j, Some(mode), cfg, rng);
            let target = &tt.decisions[j].2[mode_slot(mode)];
            let task = Task::Reason(mode);
            let (hist, cur) = refs_at(j, task);
            let prompt = assemble(j, task, &mem, &hist, cur);
            // Self-taught: no draw from `rng`, so the batch is the one built without it.
            if let Some(st) = &cfg.self_taught {
                if st.modes.contains(&mode) && taught.len() < st.per_batch {
                    let checks = (j..n.min(j + st.horizon + 1))
                        .map(|d| {
                            let (history, current) = refs_at(d, Task::Act);
                            ActionCheck {
                                history,
                                current,
                                target: tt.decisions[d].1.clone(),
                            }
                        })
                        .collect();
                    taught.push(SelfTaughtExample {
                        reason: reason.0.len(),
                        instruction: tt.instruction.clone(),
                        mode,
                        prompt: prompt.clone(),
                        oracle: target.clone(),
                        checks,
                    });
                }
            }
            let (s, tg) = with_targets(net, prompt, target);
            reason
                .3
                .push(frame_action_targets(net, &s, &trajs[ti].pose_labels));
            reason.0.push(s);
            reason.1.push(tg);
            reason.2.push(1.0);
            reason_traj.push(ti);
        }
    }
    let mut frames = Vec::with_capacity(wanted.len());
    let mut aux = AuxTargets::default();
    let with_aux = cfg.aux_vision_weight > 0.0;
    let mut scene_of = None;
    for (ti, pose) in wanted {
        let t = &trajs[ti];
        let (renderer, house) = match &scene_of {
            Some((i, r, h)) if *i == ti => (r, h),
            _ => {
                let (_, r, h) = scene_of.insert((
                    ti,
                    source.renderer(t.episode_index)?,
                    source.house(t.episode_index)?,
                ));
                (&*r, &*h)
            }
        };
        let data_err = |e: adanav_sim::SimError| ModelError::Data {
            episode_id: t.episode_id.clone(),
            problem: e.to_string(),
        };
        frames.push(if with_aux {
            let f = renderer
                .render_full(&t.poses[pose], camera)
                .map_err(data_err)?;
            aux_targets(&f, house, vcfg.patch, &mut aux);
            RgbFrame {
                width: camera.width,
                height: camera.height,
                rgb: f.rgb,
            }
        } else {
            RgbFrame::render(renderer, &t.poses[pose], camera).map_err(data_err)?
        });
    }
    Ok(Batch {
        frames,
        aux,
        act,
        reason,
        reason_traj,
        own,
        taught,
    })
}

/// The on-policy memory pass: generates every [`OwnText`] of `batch` with the current
/// weights (no gradient; greedy with the copy head over the instruction and, as the default
/// pairing decodes, the instruction-span constraint) and rebuilds each action example that
/// reads one, so its memory holds the model's own text where the oracle's was. Returns how
/// many texts were generated and how many differ from the oracle's they replace.
fn own_memory_pass(
    net: &LoadedVla,
    batch: &mut Batch,
    frames: &FrameTokens,
    toks: &[TokTrajectory],
    trajs: &[Trajectory],
) -> Result<(usize, usize)> {
    if batch.own.is_empty() {
        return Ok((0, 0));
    }
    let frames = FrameTokens {
        current: frames.current.detach(),
        history: frames.history.detach(),
    };
    let special = *net.tokenizer.special();
    let max = net.vla.config().max_reason_tokens;
    let spans = super::decode::span_tokens(net);
    // Per action example: its memory with every own text so far.
    let mut rebuilt: Vec<(usize, Memory, &OwnText)> = Vec::new();
    let mut differ = 0;
    for o in &batch.own {
        let instruction = &toks[o.traj].instruction;
        let mut span = spans.map(|(t, e)| SpanConstraint::new(instruction, t, e));
        let mut pick = |logits: &[f32]| -> u32 {
            let masked = span.as_ref().and_then(|c| c.masked(logits));
            let t = super::decode::argmax(masked.as_deref().unwrap_or(logits));
            if let Some(c) = span.as_mut() {
                c.advance(t);
            }
            t
        };
        let copy = CopySpan {
            start: INSTRUCTION_START,
            ids: instruction,
        };
        let (ids, _) = net.vla.generate_copy(
            &o.prompt,
            Some(&frames),
            special.eos,
            max,
            &mut pick,
            Some(copy),
        )?;
        if o.memory.get(o.mode) != Some(ids.as_slice()) {
            differ += 1;
        }
        match rebuilt.iter_mut().find(|r| r.0 == o.act) {
            Some(r) => r.1.set(o.mode, ids),
            None => {
                let mut m = o.memory.clone();
                m.set(o.mode, ids);
                rebuilt.push((o.act, m, o));
            }
        }
    }
    for (k, mem, o) in rebuilt {
        let prompt = build_prompt(
            &special,
            &toks[o.traj].instruction,
            &mem,
            &[],
            &o.history,
            o.current,
            Task::Act,
        );
        let (s, tg) = with_targets(net, prompt, &o.target);
        batch.act.3[k] = frame_action_targets(net, &s, &trajs[o.traj].pose_labels);
        batch.act.0[k] = s;
        batch.act.1[k] = tg;
    }
    Ok((batch.own.len(), differ))
}

/// The auxiliary class of a pixel's semantic id (see [`AUX_CLASSES`]).
fn aux_class(s: Semantic, house: &House) -> usize {
    let room_kind = |r: usize| {
        house
            .rooms
            .get(r)
            .and_then(|room| RoomKind::ALL.iter().position(|k| *k == room.kind))
    };
    match s {
        Semantic::Void | Semantic::Ceiling => 0,
        Semantic::Door(_) => 2,
        Semantic::Landmark(j) => house
            .landmarks
            .get(j)
            .and_then(|l| ColorName::ALL.iter().position(|c| *c == l.color))
            .map_or(0, |c| 3 + c),
        Semantic::Floor(r) | Semantic::Wall(Some(r)) => room_kind(r).map_or(1, |k| 13 + k),
        Semantic::Wall(None) => 1,
    }
}

/// Appends the per-patch targets of frame `f` (cells in [`FrameEncoder::pixels`] order).
fn aux_targets(f: &Frame, house: &House, patch: usize, out: &mut AuxTargets) {
    let (w, h) = (f.width as usize, f.height as usize);
    let (gw, gh) = (w / patch, h / patch);
    let per = (patch * patch) as f32;
    for cy in 0..gh {
        for cx in 0..gw {
            let mut depth = 0f32;
            let mut classes = [0f32; AUX_CLASSES];
            for y in cy * patch..(cy + 1) * patch {
                for x in cx * patch..(cx + 1) * patch {
                    let i = y * w + x;
                    let d = f.depth[i];
                    depth += if d.is_finite() {
                        d.clamp(0.0, 10.0)
                    } else {
                        10.0
                    }
                    .ln_1p();
                    classes[aux_class(Semantic::decode(f.semantic[i]), house)] += 1.0;
                }
            }
            out.log_depth.push(depth / per);
            out.classes.extend(classes.iter().map(|c| c / per));
        }
    }
}

/// Learning rate at batch `b` (0-based) of `total`: linear warm-up, cosine decay.
pub fn lr_at(cfg: &PretrainConfig, b: usize, total: usize) -> f64 {
    if b < cfg.warmup_batches {
        return cfg.lr * (b + 1) as f64 / cfg.warmup_batches as f64;
    }
    let span = total.saturating_sub(cfg.warmup_batches).max(1) as f64;
    let x = ((b - cfg.warmup_batches) as f64 / span).min(1.0);
    let lo = cfg.lr * cfg.min_lr_ratio;
    lo + 0.5 * (cfg.lr - lo) * (1.0 + (std::f64::consts::PI * x).cos())
}

fn sorted_vars(net: &LoadedVla) -> Result<Vec<Var>> {
    let data = net
        .varmap
        .data()
        .lock()
        .map_err(|_| ModelError::Tensor("variable map lock poisoned".into()))?;
    let mut named: Vec<(&String, &Var)> = data.iter().collect();
    named.sort_by(|a, b| a.0.cmp(b.0));
    Ok(named.into_iter().map(|(_, v)| v.clone()).collect())
}

fn clip_grads(
    grads: &mut candle_core::backprop::GradStore,
    vars: &[Var],
    max_norm: f64,
) -> Result<f64> {
    let mut sq = 0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = sq.sqrt();
    if max_norm > 0.0 && norm > max_norm {
        let s = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * s)?);
            }
        }
    }
    Ok(norm)
}

/// The trajectories of a run (deterministic in the config).
pub fn build_trajectories(
    cfg: &PretrainConfig,
    progress: &(dyn Fn(PretrainProgress) + Sync),
) -> Result<(RolloutSource, Vec<Trajectory>)> {
    let file = adanav_sim::read_episodes(&cfg.episodes)
        .map_err(|e| file_err(&cfg.episodes, format!("cannot read the episodes: {e}")))?;
    let mut episodes = file.episodes;
    if let Some(n) = cfg.max_episodes {
        episodes.truncate(n);
    }
    if episodes.is_empty() {
        return Err(file_err(&cfg.episodes, "no episodes to learn from"));
    }
    let source = RolloutSource::new(episodes, AgentConfig::default(), &HouseConfig::default())?;
    let n = source.episodes().len();
    let indices: Vec<usize> = (0..n).collect();
    let learner = match &cfg.policy_from {
        Some(dir) => Some(EmbeddedPolicy::load(dir)?),
        None => None,
    };
    let policy = learner.as_ref().map(|p| p as &dyn RolloutPolicy);
    let trajs = rollouts(
        &source,
        &indices,
        &cfg.trajectory,
        cfg.seed,
        policy,
        &|done| progress(PretrainProgress::Rollouts(done, n)),
    )?;
    Ok((source, trajs))
}

/// Runs (or continues) pretraining into `opts.out`.
pub fn pretrain(cfg: &PretrainConfig, opts: &PretrainOptions<'_>) -> Result<PretrainOutcome> {
    let t_call = Instant::now();
    cfg.model.validate()?;
    if cfg.trajectories_per_batch == 0 || cfg.epochs == 0 {
        return Err(ModelError::Config {
            field: "trajectories_per_batch",
            problem: "trajectories_per_batch and epochs must be positive".into(),
        });
    }
    for (field, p) in [
        (
            "reason_memory_previous_prob",
            cfg.reason_memory_previous_prob,
        ),
        ("memory_swap_prob", cfg.memory_swap_prob),
        ("memory_own_prob", cfg.memory_own_prob),
    ] {
        if let Some(p) = p {
            if !(0.0..=1.0).contains(&p) {
                return Err(ModelError::Config {
                    field,
                    problem: format!("{p}: give a probability in [0, 1], or leave it out"),
                });
            }
        }
    }
    if let Some(st) = &cfg.self_taught {
        st.validate()?;
    }
    if let Some(share) = cfg.reason_off_track_share {
        if !(share > 0.0 && share <= 1.0) {
            return Err(ModelError::Config {
                field: "reason_off_track_share",
                problem: format!("{share}: give a share in (0, 1], or leave it out"),
            });
        }
    }
    let out = &opts.out;
    let state_path = out.join(STATE_FILE);
    let exists = state_path.is_file();
    if exists && !opts.resume {
        return Err(file_err(
            out,
            "holds a pretraining run already: pass --resume to continue it, or choose another --out",
        ));
    }
    let (source, trajs) = build_trajectories(cfg, opts.progress)?;
    let per_epoch = trajs.len().div_ceil(cfg.trajectories_per_batch);
    let total = per_epoch * cfg.epochs;

    // Model, optimizer and progress: fresh or restored.
    let (net, mut state) = if exists {
        let text = std::fs::read_to_string(&state_path).map_err(|e| file_err(&state_path, e))?;
        let state: PretrainState =
            serde_json::from_str(&text).map_err(|e| file_err(&state_path, e))?;
        if state.total_batches != total {
            return Err(file_err(
                &state_path,
                format!(
                    "the run has {} batches but this config gives {total}: resume with the config it was started with",
                    state.total_batches
                ),
            ));
        }
        (load_checkpoint(out)?, state)
    } else {
        let texts = trajs.iter().flat_map(|t| {
            std::iter::once(t.instruction.as_str()).chain(t.decisions.iter().flat_map(|d| {
                std::iter::once(d.action_text.as_str())
                    .chain(ReasoningMode::ALL.iter().map(|m| d.oracle.get(*m)))
            }))
        });
        let net = match &cfg.init_from {
            Some(dir) => {
                // Context settings (reason_actions) may change between phases, and a
                // copy head may be added.
                load_checkpoint_as(dir, Some(&cfg.model))
                    .map_err(|e| file_err(dir, format!("init_from: {e} (the config's [model])")))?
            }
            None => {
                let tok = VlaTokenizer::build(texts)?;
                init_random(&cfg.model, tok, cfg.seed, serde_json::Value::Null)?
            }
        };
        (
            net,
            PretrainState {
                batches_done: 0,
                total_batches: total,
                wall_s: 0.0,
            },
        )
    };
    let vars = sorted_vars(&net)?;
    let mut opt = AdamW::new(
        vars.clone(),
        AdamWParams {
            lr: cfg.lr,
            beta1: 0.9,
            beta2: 0.95,
            eps: 1e-8,
            weight_decay: cfg.weight_decay,
        },
    )
    .map_err(|e| ModelError::Tensor(e.to_string()))?;
    if exists {
        let p = out.join(OPTIMIZER_FILE);
        let tensors = candle_core::safetensors::load(&p, &candle_core::Device::Cpu)
            .map_err(|e| file_err(&p, format!("cannot read the optimizer state: {e}")))?;
        opt.load_state(&tensors, state.batches_done as u64, &p)
            .map_err(|e| file_err(&p, e))?;
    }
    let toks: Vec<TokTrajectory> = trajs
        .iter()
        .map(|t| tokenize_trajectory(&net.tokenizer, t, cfg.model.max_instruction_tokens))
        .collect::<Result<_>>()?;
    let camera = cfg.model.camera();
    let wall_before = state.wall_s;
    let save = |net: &mut LoadedVla, opt: &AdamW, state: &PretrainState| -> Result<()> {
        net.config.training = serde_json::json!({
            "provenance": opts.provenance,
            "pretrain": cfg,
            "batches_done": state.batches_done,
            "total_batches": state.total_batches,
            "trajectories": trajs.len(),
            "wall_s": state.wall_s,
        });
        save_checkpoint(out, net)?;
        let p = out.join(OPTIMIZER_FILE);
        adanav_sim::write_atomic_with(&p, |tmp| {
            candle_core::safetensors::save(&opt.state_tensors(), tmp).map_err(std::io::Error::other)
        })
        .map_err(|e| file_err(&p, e))?;
        let json = serde_json::to_string_pretty(state).map_err(|e| file_err(&state_path, e))?;
        adanav_sim::write_atomic(&state_path, json.as_bytes()).map_err(|e| file_err(&state_path, e))
    };
    let mut net = net;
    if exists {
        // Log lines written after the last checkpoint belong to batches that will rerun.
        truncate_log(&out.join(LOG_FILE), state.batches_done)?;
    } else {
        save(&mut net, &opt, &state)?;
    }

    let mut calls_batches = 0usize;
    let mut stages = PretrainStages::default();
    let (mut acc_a, mut acc_r, mut acc_n, mut acc_ex) = (0f64, 0f64, 0usize, 0usize);
    let (mut acc_aux, mut acc_aux_act) = (0f64, 0f64);
    let mut acc_own = (0usize, 0usize);
    let mut acc_taught = (0usize, 0usize, 0usize);
    let mut t_log = Instant::now();
    let mut order: Vec<usize> = Vec::new();
    let mut order_epoch: Option<usize> = None;
    while state.batches_done < total {
        if opts
            .max_batches_this_call
            .is_some_and(|m| calls_batches >= m)
        {
            break;
        }
        let b = state.batches_done;
        let epoch = b / per_epoch;
        let within = b % per_epoch;
        // The epoch's trajectory order (shuffled once per epoch), then this batch's members.
        if order_epoch != Some(epoch) {
            order = (0..trajs.len()).collect();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(
                cfg.seed ^ (0x9e37_79b9_7f4a_7c15u64.wrapping_mul(epoch as u64 + 1)),
            ));
            order_epoch = Some(epoch);
        }
        let lo = within * cfg.trajectories_per_batch;
        let members = &order[lo..(lo + cfg.trajectories_per_batch).min(order.len())];
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(1_000_003 * (b as u64 + 1)));
        let t_stage = Instant::now();
        let mut batch = build_batch(
            &net, cfg, &source, &trajs, &toks, members, &camera, &mut rng,
        )?;
        stages.build_s += t_stage.elapsed().as_secs_f64();
        if batch.act.0.is_empty() && batch.reason.0.is_empty() {
            state.batches_done += 1;
            continue;
        }
        let t_stage = Instant::now();
        for ex in [&batch.act, &batch.reason] {
            let lens: Vec<usize> = ex.0.iter().map(|s| net.vla.seq_len(s)).collect();
            stages.positions += lens.len() * lens.iter().copied().max().unwrap_or(0);
            stages.real_positions += lens.iter().sum::<usize>();
        }
        stages.frames += batch.frames.len();
        let refs: Vec<&RgbFrame> = batch.frames.iter().collect();
        let px = net.vla.vision().pixels(&refs, net.vla.device())?;
        let fmap = net.vla.vision().feature_map(&px)?;
        let ft = net.vla.vision().tokens(&fmap)?;
        let (generated, differ) = own_memory_pass(&net, &mut batch, &ft, &toks, &trajs)?;
        acc_own = (acc_own.0 + generated, acc_own.1 + differ);
        if let Some(st) = &cfg.self_taught {
            // Its own generator, so the batch's draws stay those of a run without it.
            let mut st_rng = ChaCha8Rng::seed_from_u64(adanav_sim::hash::mix64(
                cfg.seed ^ SELF_TAUGHT_STREAM.wrapping_mul(b as u64 + 1),
            ));
            let outcomes = self_taught_pass(&net, st, &batch.taught, &ft, &mut st_rng)?;
            for (ex, o) in batch.taught.iter().zip(outcomes) {
                acc_taught.0 += 1;
                let Some(text) = o.kept else { continue };
                acc_taught.1 += 1;
                if text != ex.oracle {
                    acc_taught.2 += 1;
                }
                let ti = batch.reason_traj[ex.reason];
                let (s, tg) = with_targets(&net, ex.prompt.clone(), &text);
                batch.reason.3[ex.reason] = frame_action_targets(&net, &s, &trajs[ti].pose_labels);
                batch.reason.0[ex.reason] = s;
                batch.reason.1[ex.reason] = tg;
            }
        }
        let aux_loss = if cfg.aux_vision_weight > 0.0 {
            Some(net.vla.vision().aux_loss(&fmap, &batch.aux)?)
        } else {
            None
        };
        stages.vision_s += t_stage.elapsed().as_secs_f64();
        let t_stage = Instant::now();
        let pad = net.tokenizer.special().pad;
        let fa_on = cfg.aux_action_weight > 0.0;
        let (mut la_v, mut lr_v, mut aux_act_v, mut aux_v) = (0f64, 0f64, 0f64, 0f64);
        let mut terms = Vec::new();
        let mut frame_terms: Vec<Tensor> = Vec::new();
        // The decoder runs on the host (this step's weights); the rest in candle.
        let host = HostDecoder::from_decoder(net.vla.decoder())?;
        let mut passes = Vec::with_capacity(2);
        // A reasoner's phase (`action_samples = 0`) has no action examples.
        if !batch.act.0.is_empty() {
            let p = net.vla.loss_copy_host(
                &host,
                &batch.act.0,
                &batch.act.1,
                &batch.act.2,
                Some(&ft),
                pad,
                fa_on.then_some(batch.act.3.as_slice()),
                None,
            )?;
            la_v = p.loss.to_scalar::<f32>()? as f64;
            terms.push(p.loss.clone());
            frame_terms.extend(p.aux.clone());
            passes.push(p);
        }
        if !batch.reason.0.is_empty() {
            // Reasoning texts may copy from their instruction (with a copy head).
            let spans: Vec<CopySpan> = batch
                .reason_traj
                .iter()
                .map(|&ti| CopySpan {
                    start: INSTRUCTION_START,
                    ids: &toks[ti].instruction,
                })
                .collect();
            let p = net.vla.loss_copy_host(
                &host,
                &batch.reason.0,
                &batch.reason.1,
                &batch.reason.2,
                Some(&ft),
                pad,
                fa_on.then_some(batch.reason.3.as_slice()),
                Some(&spans),
            )?;
            lr_v = p.loss.to_scalar::<f32>()? as f64;
            terms.push((&p.loss * cfg.reason_loss_weight)?);
            frame_terms.extend(p.aux.clone());
            passes.push(p);
        }
        if !frame_terms.is_empty() {
            let mean = Tensor::stack(&frame_terms, 0)?.mean_all()?;
            aux_act_v = mean.to_scalar::<f32>()? as f64;
            terms.push((mean * cfg.aux_action_weight)?);
        }
        if let Some(a) = aux_loss {
            aux_v = a.to_scalar::<f32>()? as f64;
            terms.push((a * cfg.aux_vision_weight)?);
        }
        let total_loss = Tensor::stack(&terms, 0)?.sum_all()?;
        stages.forward_s += t_stage.elapsed().as_secs_f64();
        let t_stage = Instant::now();
        let mut grads = total_loss.backward()?;
        net.vla.host_backward(&host, passes, &mut grads)?;
        stages.backward_s += t_stage.elapsed().as_secs_f64();
        let t_stage = Instant::now();
        clip_grads(&mut grads, &vars, cfg.grad_clip)?;
        let lr_val = lr_at(cfg, b, total);
        opt.set_lr(lr_val);
        opt.step(Some(&grads))
            .map_err(|e| ModelError::Tensor(e.to_string()))?;
        stages.step_s += t_stage.elapsed().as_secs_f64();
        let t_stage = Instant::now();
        state.batches_done += 1;
        calls_batches += 1;
        stages.batches += 1;
        stages.examples += batch.act.0.len() + batch.reason.0.len();
        acc_a += la_v;
        acc_r += lr_v;
        acc_aux += aux_v;
        acc_aux_act += aux_act_v;
        acc_n += 1;
        acc_ex += batch.act.0.len() + batch.reason.0.len();
        state.wall_s = wall_before + t_call.elapsed().as_secs_f64();
        (opts.progress)(PretrainProgress::Batch {
            done: state.batches_done,
            total,
            action_loss: la_v,
            reason_loss: lr_v,
        });
        if state.batches_done % cfg.log_every.max(1) == 0 || state.batches_done == total {
            let line = PretrainLog {
                batch: state.batches_done,
                epoch,
                action_loss: acc_a / acc_n as f64,
                reason_loss: acc_r / acc_n as f64,
                aux_loss: acc_aux / acc_n as f64,
                aux_action_loss: acc_aux_act / acc_n as f64,
                lr: lr_val,
                examples_per_s: acc_ex as f64 / t_log.elapsed().as_secs_f64().max(1e-9),
                wall_s: state.wall_s,
                own_texts: acc_own.0,
                own_texts_differ: acc_own.1,
                self_taught: acc_taught.0,
                self_taught_kept: acc_taught.1,
                self_taught_differ: acc_taught.2,
            };
            append_log(&out.join(LOG_FILE), &line)?;
            (acc_a, acc_r, acc_n, acc_ex) = (0.0, 0.0, 0, 0);
            acc_own = (0, 0);
            acc_taught = (0, 0, 0);
            (acc_aux, acc_aux_act) = (0.0, 0.0);
            t_log = Instant::now();
        }
        if state.batches_done % cfg.checkpoint_every.max(1) == 0 || state.batches_done == total {
            save(&mut net, &opt, &state)?;
        }
        stages.save_s += t_stage.elapsed().as_secs_f64();
    }
    state.wall_s = wall_before + t_call.elapsed().as_secs_f64();
    save(&mut net, &opt, &state)?;
    debug_assert!(out.join(WEIGHTS_FILE).is_file());
    Ok(PretrainOutcome {
        batches_done: state.batches_done,
        total_batches: total,
        trajectories: trajs.len(),
        finished: state.batches_done >= total,
        wall_s: state.wall_s,
        stages,
    })
}

fn append_log(path: &Path, line: &PretrainLog) -> Result<()> {
    adanav_sim::jsonl::append_line(path, line).map_err(|e| file_err(path, e))
}

fn truncate_log(path: &Path, batches_done: usize) -> Result<()> {
    adanav_sim::jsonl::retain_lines(path, |l: &PretrainLog| l.batch <= batches_done)
        .map_err(|e| file_err(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use adanav_sim::housegen::generate_house;
    use adanav_sim::render::Renderer;
    use adanav_sim::Pose;

    /// Which decision each mode's memory text came from, over many draws at decision `j`
    /// of a 10-decision trajectory whose texts are their decision's index.
    fn memory_sources(
        cfg: &PretrainConfig,
        j: usize,
        exclude: Option<ReasoningMode>,
    ) -> Vec<[Option<u32>; 4]> {
        let decisions = (0..10u32)
            .map(|i| (i as usize, vec![i], std::array::from_fn(|_| vec![i])))
            .collect();
        let t = TokTrajectory {
            instruction: Vec::new(),
            decisions,
            executed: Vec::new(),
            executed_before: vec![0; 10],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        (0..400)
            .map(|_| {
                let mem = sample_memory(&t, j, exclude, cfg, &mut rng);
                ReasoningMode::ALL.map(|m| mem.get(m).map(|ids| ids[0]))
            })
            .collect()
    }

    #[test]
    fn memory_texts_come_from_the_previous_decision_or_any_swapped_one() {
        let summary = mode_slot(ReasoningMode::Summary);
        let base = PretrainConfig {
            memory_none_prob: 0.0,
            memory_empty_prob: 0.0,
            ..PretrainConfig::default()
        };
        // Default: never from a later decision, and a reasoning example's own mode never
        // from its own decision.
        let draws = memory_sources(&base, 5, Some(ReasoningMode::Summary));
        assert!(draws.iter().flatten().all(|s| s.is_some_and(|s| s <= 5)));
        assert!(draws.iter().all(|d| d[summary].is_some_and(|s| s < 5)));
        assert!(draws.iter().any(|d| d[summary] != Some(4)));
        // The previous decision, always, for the generated mode only.
        let prev = PretrainConfig {
            reason_memory_previous_prob: Some(1.0),
            ..base.clone()
        };
        let draws = memory_sources(&prev, 5, Some(ReasoningMode::Summary));
        assert!(draws.iter().all(|d| d[summary] == Some(4)));
        let desc = mode_slot(ReasoningMode::Description);
        assert!(draws
            .iter()
            .any(|d| d[desc] != Some(4) && d[desc] != Some(5)));
        // Swaps reach later decisions too, for action examples as well.
        let swap = PretrainConfig {
            memory_swap_prob: Some(1.0),
            ..base.clone()
        };
        let draws = memory_sources(&swap, 5, None);
        assert!(draws.iter().any(|d| d[summary].is_some_and(|s| s > 5)));
        assert!(draws.iter().flatten().all(|s| s.is_some_and(|s| s < 10)));
    }

    #[test]
    fn memory_probabilities_outside_0_1_are_refused_by_name() {
        for (cfg, name) in [
            (
                PretrainConfig {
                    memory_swap_prob: Some(1.5),
                    ..PretrainConfig::default()
                },
                "memory_swap_prob",
            ),
            (
                PretrainConfig {
                    reason_memory_previous_prob: Some(-0.1),
                    ..PretrainConfig::default()
                },
                "reason_memory_previous_prob",
            ),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let opts = PretrainOptions {
                out: dir.path().join("run"),
                resume: false,
                max_batches_this_call: None,
                progress: &|_| {},
                provenance: serde_json::Value::Null,
            };
            let err = pretrain(&cfg, &opts).unwrap_err().to_string();
            assert!(err.contains(name), "{err}");
        }
    }

    #[test]
    fn each_decision_reads_the_executed_macros_before_it() {
        use super::super::oracle::OracleTexts;
        use super::super::trajectory::{Decision, Executor};
        let executed = [
            "move forward 75 cm",
            "turn left 30 degrees",
            "move forward 25 cm",
            "stop",
        ];
        let decisions: Vec<Decision> = executed
            .iter()
            .enumerate()
            .map(|(i, e)| Decision {
                pose_index: i,
                // The label differs from what was executed (a perturbation).
                action_text: "turn right 15 degrees".into(),
                executed_text: e.to_string(),
                executor: Executor::Noise,
                oracle: OracleTexts {
                    description: String::new(),
                    summary: String::new(),
                    error_correction: String::new(),
                    generic: String::new(),
                },
            })
            .collect();
        let t = Trajectory {
            episode_index: 0,
            episode_id: "e".into(),
            instruction: "walk forward .".into(),
            poses: Vec::new(),
            decisions,
            pose_labels: Vec::new(),
            noise: 0.0,
            policy_share: 0.0,
            success: false,
        };
        let words = executed
            .iter()
            .chain(std::iter::once(&"turn right 15 degrees"))
            .chain(std::iter::once(&"walk forward ."));
        let tok = VlaTokenizer::build(words.copied()).unwrap();
        let tt = tokenize_trajectory(&tok, &t, 160).unwrap();
        let text = |j: usize| -> Vec<String> {
            tt.executed_before(j)
                .iter()
                .map(|ids| tok.decode(ids).unwrap())
                .collect()
        };
        assert!(text(0).is_empty());
        assert_eq!(text(1), vec!["forward 75"]);
        assert_eq!(text(3), vec!["forward 75", "left 30", "forward 25"]);
    }

    #[test]
    fn off_track_share_draws_error_corrections_from_off_track_decisions() {
        let off = [3usize, 7];
        // Unset: the original draws (decision, then mode), whatever the off-track list.
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(1), ChaCha8Rng::seed_from_u64(1));
        for _ in 0..50 {
            let j = a.random_range(0..10);
            let m = ReasoningMode::ALL[a.random_range(0..ReasoningMode::ALL.len())];
            assert_eq!(draw_reason_example(10, &off, None, &mut b), (j, m));
        }
        // Share 1: every error correction comes from an off-track decision; other modes and
        // trajectories without off-track decisions stay uniform over all ten.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (mut ec, mut other) = (0, std::collections::BTreeSet::new());
        for _ in 0..400 {
            match draw_reason_example(10, &off, Some(1.0), &mut rng) {
                (j, ReasoningMode::ErrorCorrection) => {
                    assert!(off.contains(&j), "{j}");
                    ec += 1;
                }
                (j, _) => {
                    other.insert(j);
                }
            }
            let (j, _) = draw_reason_example(10, &[], Some(1.0), &mut rng);
            assert!(j < 10);
        }
        assert!(ec > 50 && other.len() == 10, "{ec} {other:?}");
        // Share 0.5: about half of them.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut hit, mut all) = (0, 0);
        for _ in 0..4000 {
            if let (j, ReasoningMode::ErrorCorrection) =
                draw_reason_example(100, &off, Some(0.5), &mut rng)
            {
                all += 1;
                hit += off.contains(&j) as usize;
            }
        }
        let share = hit as f64 / all as f64;
        assert!((0.45..0.56).contains(&share), "{share}");
    }

    #[test]
    fn frame_action_targets_point_at_each_labelled_frames_last_visual_token() {
        let tok = VlaTokenizer::build(["turn left and stop", "move forward 25 cm"]).unwrap();
        let net = init_random(&VlaConfig::tiny(), tok, 0, serde_json::Value::Null).unwrap();
        let (h, c) = (
            net.vla.config().history_tokens(),
            net.vla.config().current_tokens(),
        );
        let seq: Sequence = vec![
            Piece::Text(vec![1, 2, 3]),
            Piece::History {
                frame: 0,
                step: 0,
                slot: 1,
            },
            Piece::History {
                frame: 1,
                step: 1,
                slot: 0,
            },
            Piece::Current { frame: 2, step: 2 },
            Piece::Text(vec![4]),
        ];
        let labels = [
            None,
            Some(adanav_sim::Action::TurnLeft),
            Some(adanav_sim::Action::MoveForward),
        ];
        let got = frame_action_targets(&net, &seq, &labels);
        assert_eq!(got, vec![(3 + 2 * h - 1, 2), (3 + 2 * h + c - 1, 1)]);
    }

    #[test]
    fn aux_targets_are_per_cell_distributions_matching_the_semantic_channel() {
        let house = generate_house(7, &HouseConfig::default());
        let renderer = Renderer::new(&house);
        let c = house.rooms[0].rect.center();
        let pose = Pose {
            position: [c[0], 0.0, c[1]],
            heading: 0.3,
        };
        let cam = Camera::with_size(32, 32);
        let f = renderer.render_full(&pose, &cam).unwrap();
        let mut t = AuxTargets::default();
        aux_targets(&f, &house, 8, &mut t);
        assert_eq!(t.log_depth.len(), 16);
        assert_eq!(t.classes.len(), 16 * AUX_CLASSES);
        for (cell, row) in t.classes.chunks(AUX_CLASSES).enumerate() {
            let s: f32 = row.iter().sum();
            assert!((s - 1.0).abs() < 1e-5, "cell {cell} sums to {s}");
            assert!(t.log_depth[cell].is_finite() && t.log_depth[cell] >= 0.0);
        }
        // The bottom-left cell looks at the floor of the room the agent stands in.
        let kind = RoomKind::ALL
            .iter()
            .position(|k| *k == house.rooms[0].kind)
            .unwrap();
        let bottom = &t.classes[12 * AUX_CLASSES..13 * AUX_CLASSES];
        assert!(
            bottom[13 + kind] > 0.5,
            "floor class share {}",
            bottom[13 + kind]
        );
        // Nearer surfaces (the floor below) are shallower than the view's far cells.
        let top_row: f32 = t.log_depth[4..8].iter().sum();
        let bottom_row: f32 = t.log_depth[12..16].iter().sum();
        assert!(bottom_row < top_row, "{bottom_row} vs {top_row}");
    }
}
