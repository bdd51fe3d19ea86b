//! The embedded VLA as an [`adanav::NavModel`]: per episode slot it keeps the instruction
//! tokens, the visual tokens of every frame seen (encoded once, when the frame arrives),
//! and the reasoning memory; `act` writes an action text from the last few frames,
//! `reason` writes a reasoning text from frames sampled over the whole episode and keeps
//! it in the memory, where every later call reads it.
//!
//! The action entropy is exact: every generated token's full-vocabulary logits are
//! returned (`TokenDistributions::FullLogits`) for the action text's tokens (EOS
//! excluded). Decoding is greedy unless a temperature is set, in which case each slot
//! samples from its rollout seed. Slots run in parallel on [`slot_threads`] OS threads,
//! each doing its candle work single-threaded ([`configure_inference_threads`]).

use std::time::Instant;

use adanav::{
    ActOutput, ActRequest, EpisodeStart, FeatureDims, NavModel, ReasonOutput, ReasonRequest,
    TokenDistributions,
};
use candle_core::{IndexOp, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::LoadedVla;
use super::prompt::{
    action_history_ids, action_window, build_prompt, history_indices, prompt_len, FrameRef, Memory,
    Task, INSTRUCTION_START,
};
use super::span::SpanConstraint;
use super::trajectory::{PolicyEpisode, RolloutPolicy};
use super::vision::FrameTokens;
use super::vla::CopySpan;
use crate::error::{ModelError, Result};
use crate::parse::{parse_action, ParserConfig};
use crate::sim_env::RgbFrame;
use adanav_sim::Action;

/// Decoding settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GenerationConfig {
    /// Sampling temperature; 0 = greedy (default 0, as NaVILA / NaVid evaluate).
    pub temperature: f64,
    /// Reasoning texts name their clause after "now :" as a verbatim span of the
    /// instruction ([`super::span`]: the model picks the span; default false, free
    /// decoding).
    pub instruction_spans: bool,
}

impl Default for GenerationConfig {
    fn default() -> Self {
        GenerationConfig {
            temperature: 0.0,
            instruction_spans: false,
        }
    }
}

#[derive(Debug)]
struct CachedFrame {
    /// History tokens `[history_tokens, d]` (`None`: not encoded, see [`ReasonerFrames`]).
    hist: Option<Tensor>,
    step: usize,
}

/// One network's visual tokens of a slot's frames.
#[derive(Debug, Default)]
struct FrameCache {
    frames: Vec<CachedFrame>,
    /// Current-frame tokens of the newest frame, `[1, current_tokens, d]`.
    current: Option<Tensor>,
}

/// The reasoner's view of a slot's frames: every frame as seen, encoded only when a
/// reasoning call first reads it, so action decisions cost what they cost without a
/// reasoner and a reasoning call pays for the frames it reads.
#[derive(Debug, Default)]
struct ReasonerFrames {
    raw: Vec<RgbFrame>,
    /// History tokens of the frames encoded so far.
    hist: Vec<Option<Tensor>>,
}

#[derive(Debug)]
struct Slot {
    episode_id: String,
    instruction: Vec<u32>,
    instr_features: Vec<f32>,
    /// The action network's tokens of every frame.
    seen: FrameCache,
    /// The frames for the reasoner (empty without a separate reasoner).
    reasoner_frames: ReasonerFrames,
    obs_features: Vec<f32>,
    memory: Memory,
    /// The [`action_history_ids`] of the executed actions, oldest first.
    executed: Vec<Vec<u32>>,
    /// The latest action text's history ids at the current decision (the last act before
    /// the next frame is the one executed: act -> reason -> act re-decides).
    pending: Option<Vec<u32>>,
    /// A reasoning call happened since the last act: the next act re-decides at the same
    /// step (the agent's act -> reason -> act), so its frame is already in the history.
    reasoned: bool,
    rng: ChaCha8Rng,
    active: bool,
}

/// Totals over one kind of call (see [`EmbeddedModel::call_stats`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CallTotals {
    /// Calls.
    pub calls: u64,
    /// Prompt positions read (text tokens plus visual tokens), summed over calls.
    pub prompt_tokens: u64,
    /// Tokens decoded (EOS included), summed over calls.
    pub generated_tokens: u64,
    /// Wall time inside the calls, seconds (slots run in parallel, so this sums the
    /// threads' times).
    pub wall_s: f64,
}

impl CallTotals {
    /// Mean prompt positions per call.
    pub fn prompt_per_call(&self) -> f64 {
        self.prompt_tokens as f64 / self.calls as f64
    }

    /// Mean decoded tokens per call.
    pub fn generated_per_call(&self) -> f64 {
        self.generated_tokens as f64 / self.calls as f64
    }

    /// Mean wall time per call, milliseconds.
    pub fn ms_per_call(&self) -> f64 {
        1e3 * self.wall_s / self.calls as f64
    }
}

/// What the model's calls cost since the last [`EmbeddedModel::reset_call_stats`]: action
/// calls (on the action network) and reasoning calls (on the reasoner when there is one).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CallStats {
    /// Action calls.
    pub act: CallTotals,
    /// Reasoning calls.
    pub reason: CallTotals,
}

/// Lock-free counters behind [`CallStats`] (slot threads add to them concurrently).
#[derive(Debug, Default)]
struct CallCounters {
    act: [std::sync::atomic::AtomicU64; 4],
    reason: [std::sync::atomic::AtomicU64; 4],
}

impl CallCounters {
    fn add(&self, task: Task, prompt: usize, generated: usize, t0: Instant) {
        use std::sync::atomic::Ordering::Relaxed;
        let c = match task {
            Task::Act => &self.act,
            Task::Reason(_) => &self.reason,
        };
        c[0].fetch_add(1, Relaxed);
        c[1].fetch_add(prompt as u64, Relaxed);
        c[2].fetch_add(generated as u64, Relaxed);
        c[3].fetch_add(t0.elapsed().as_nanos() as u64, Relaxed);
    }

    fn totals(c: &[std::sync::atomic::AtomicU64; 4]) -> CallTotals {
        use std::sync::atomic::Ordering::Relaxed;
        CallTotals {
            calls: c[0].load(Relaxed),
            prompt_tokens: c[1].load(Relaxed),
            generated_tokens: c[2].load(Relaxed),
            wall_s: c[3].load(Relaxed) as f64 * 1e-9,
        }
    }

    fn reset(&self) {
        use std::sync::atomic::Ordering::Relaxed;
        for a in self.act.iter().chain(&self.reason) {
            a.store(0, Relaxed);
        }
    }
}

/// The embedded model.
#[derive(Debug)]
pub struct EmbeddedModel {
    counters: CallCounters,
    net: LoadedVla,
    /// The separate reasoner: reasoning calls go to this network (`None`: to `net`).
    reasoner: Option<LoadedVla>,
    parser: ParserConfig,
    gen: GenerationConfig,
    /// The ids of "now", ":" and "." for instruction-span decoding (`None` where the
    /// vocabulary lacks one), looked up once.
    span_ids: Option<SpanIds>,
    slots: Vec<Slot>,
}

/// The ids [`SpanConstraint`] needs: "now", ":" (the trigger) and "." (the end).
type SpanIds = ([u32; 2], u32);

fn core_err(call: &'static str, episode_id: &str, e: ModelError) -> adanav::CoreError {
    e.into_core(call, episode_id)
}

impl EmbeddedModel {
    /// Wraps a loaded network; `parser` turns its action texts into primitives.
    pub fn new(net: LoadedVla, parser: ParserConfig, gen: GenerationConfig) -> EmbeddedModel {
        let span_ids = span_tokens(&net);
        EmbeddedModel {
            counters: CallCounters::default(),
            net,
            reasoner: None,
            parser,
            gen,
            span_ids,
            slots: Vec::new(),
        }
    }

    /// Loads a checkpoint directory (`adanav pretrain --out`) with the NaVILA parser at the
    /// VLN-CE primitives (0.25 m, 15 deg) and greedy decoding. A checkpoint with a
    /// [`REASONER_DIR`] subdirectory sends its reasoning calls to that network.
    pub fn from_checkpoint(dir: &std::path::Path) -> Result<EmbeddedModel> {
        let net = super::checkpoint::load_checkpoint(dir)?;
        let model = EmbeddedModel::new(net, ParserConfig::default(), GenerationConfig::default());
        let reasoner = dir.join(REASONER_DIR);
        if reasoner.join(super::checkpoint::CONFIG_FILE).is_file() {
            return model.with_reasoner_dir(&reasoner);
        }
        Ok(model)
    }

    /// Sends reasoning calls to the checkpoint in `dir` (see [`EmbeddedModel::with_reasoner`]).
    pub fn with_reasoner_dir(self, dir: &std::path::Path) -> Result<EmbeddedModel> {
        let r = super::checkpoint::load_checkpoint(dir)?;
        self.with_reasoner(r).map_err(|e| ModelError::Checkpoint {
            path: dir.to_path_buf(),
            problem: format!("cannot serve as this model's reasoner: {e}"),
        })
    }

    /// Sends reasoning calls to `reasoner`, a network of its own (larger, reading more of
    /// the episode) while action calls stay on this one. Both must read the same frames and
    /// share the vocabulary (the reasoning memory passes between them as token ids) and the
    /// instruction length.
    pub fn with_reasoner(mut self, reasoner: LoadedVla) -> Result<EmbeddedModel> {
        let (a, r) = (self.net.vla.config(), reasoner.vla.config());
        let mismatch =
            |field: &'static str, problem: String| Err(ModelError::Config { field, problem });
        if (a.image_width, a.image_height, a.hfov_deg)
            != (r.image_width, r.image_height, r.hfov_deg)
        {
            return mismatch(
                "image_width",
                format!(
                    "the reasoner reads {}x{} frames at {} deg, the action model {}x{} at {} deg",
                    r.image_width,
                    r.image_height,
                    r.hfov_deg,
                    a.image_width,
                    a.image_height,
                    a.hfov_deg
                ),
            );
        }
        if a.max_instruction_tokens != r.max_instruction_tokens {
            return mismatch(
                "max_instruction_tokens",
                format!(
                    "the reasoner keeps {} instruction tokens, the action model {}",
                    r.max_instruction_tokens, a.max_instruction_tokens
                ),
            );
        }
        if !self.net.tokenizer.same_vocabulary(&reasoner.tokenizer) {
            return mismatch(
                "tokenizer",
                "the reasoner's tokenizer.json differs from the action model's".into(),
            );
        }
        self.span_ids = span_tokens(&reasoner);
        self.reasoner = Some(reasoner);
        Ok(self)
    }

    /// The separate reasoner, if any.
    pub fn reasoner(&self) -> Option<&LoadedVla> {
        self.reasoner.as_ref()
    }

    /// What the calls since the last [`EmbeddedModel::reset_call_stats`] cost (tokens read
    /// and decoded, time), by kind of call.
    pub fn call_stats(&self) -> CallStats {
        CallStats {
            act: CallCounters::totals(&self.counters.act),
            reason: CallCounters::totals(&self.counters.reason),
        }
    }

    /// Zeroes [`EmbeddedModel::call_stats`].
    pub fn reset_call_stats(&self) {
        self.counters.reset();
    }

    /// The simulator settings this model needs: VLN-CE agent, camera at the checkpoint's
    /// image size and field of view.
    pub fn sim_config(&self) -> crate::sim_env::SimEnvConfig {
        crate::sim_env::SimEnvConfig {
            camera: self.net.vla.config().camera(),
            ..Default::default()
        }
    }

    /// What this model is, for run identities ([`crate::eval_run::run_identity`]): the digest
    /// of every weight and of the checkpoint config (architecture, tokenizer size).
    pub fn identity(&self) -> Result<serde_json::Value> {
        let (weights, config) = net_identity(&self.net)?;
        let mut id = serde_json::json!({
            "kind": "embedded",
            "weights": weights,
            "config": config,
        });
        // Only a present reasoner enters, so identities of earlier runs are unchanged.
        if let Some(r) = &self.reasoner {
            let (weights, config) = net_identity(r)?;
            id["reasoner"] = serde_json::json!({ "weights": weights, "config": config });
        }
        // Only non-default decoding enters, so identities of earlier runs are unchanged.
        if self.gen != GenerationConfig::default() {
            id["generation"] = serde_json::to_value(self.gen)
                .map_err(|e| ModelError::Tensor(format!("generation config: {e}")))?;
        }
        Ok(id)
    }

    /// Replaces the decoding settings (for the calls that follow).
    pub fn set_generation(&mut self, gen: GenerationConfig) {
        self.gen = gen;
    }

    /// The network.
    pub fn net(&self) -> &LoadedVla {
        &self.net
    }

    /// The reasoning memory of a slot as text (mode, text), for tests and reports.
    pub fn memory_texts(&self, slot: usize) -> Result<Vec<(adanav_eval::ReasoningMode, String)>> {
        let s = self.slot(slot)?;
        let mut out = Vec::new();
        for m in adanav_eval::ReasoningMode::ALL {
            if let Some(ids) = s.memory.get(m) {
                out.push((m, self.net.tokenizer.decode(ids)?));
            }
        }
        Ok(out)
    }

    fn slot(&self, slot: usize) -> Result<&Slot> {
        self.slots
            .get(slot)
            .ok_or_else(|| ModelError::Tensor(format!("no slot {slot}")))
    }

    fn slot_mut(&mut self, slot: usize) -> Result<&mut Slot> {
        self.slots
            .get_mut(slot)
            .ok_or_else(|| ModelError::Tensor(format!("no slot {slot}")))
    }

    /// The executed actions a slot's next reasoning call can read (their two history words,
    /// oldest first), for tests and reports.
    pub fn executed_actions(&self, slot: usize) -> Result<Vec<String>> {
        self.slot(slot)?
            .executed
            .iter()
            .map(|ids| self.net.tokenizer.decode(ids))
            .collect()
    }

    /// Records `text` as the action a slot executes at its current decision, in place of the
    /// one it generated: for a controller that overrides the model (a robot's safety stop,
    /// teleoperation), so that later reasoning calls read what was done. `None` words
    /// ("stop", no movement) record nothing.
    pub fn set_executed_action(&mut self, slot: usize, text: &str) -> Result<()> {
        let ids = action_history_ids(&self.net.tokenizer, text)?;
        self.slot_mut(slot)?.pending = ids;
        Ok(())
    }

    /// Puts a given reasoning text into a slot's memory in place of a generated one, exactly
    /// where [`NavModel::reason`] would put its own (the next `act` re-decides at the same
    /// step with it in context). For the oracle-reasoning diagnostic
    /// ([`crate::oracle_reasoning`]); returns the text's token count (truncated to the
    /// checkpoint's `max_reason_tokens`, as a generated text would be).
    pub fn insert_reasoning(
        &mut self,
        slot: usize,
        mode: adanav_eval::ReasoningMode,
        text: &str,
    ) -> Result<u32> {
        let max = self.net.vla.config().max_reason_tokens;
        let mut ids = self.net.tokenizer.encode(text)?;
        ids.truncate(max);
        let s = self.slot_mut(slot)?;
        if s.seen.current.is_none() {
            return Err(ModelError::Tensor(
                "reasoning inserted before any frame was seen".into(),
            ));
        }
        let n = ids.len() as u32;
        s.memory.set(mode, ids);
        s.reasoned = true;
        Ok(n + 1)
    }

    /// Encodes a frame and appends it to the slot's history as the newest frame (in the
    /// reasoner's cache too, when there is one).
    fn push_frame(
        net: &LoadedVla,
        reasoner: Option<&LoadedVla>,
        slot: &mut Slot,
        frame: &RgbFrame,
    ) -> Result<()> {
        // A new frame means the pending action was executed.
        if let Some(ids) = slot.pending.take() {
            slot.executed.push(ids);
        }
        let current = encode_frame(net, &mut slot.seen, frame)?;
        slot.obs_features = current.i(0)?.mean(0)?.to_vec1::<f32>()?;
        if reasoner.is_some() {
            slot.reasoner_frames.raw.push(frame.clone());
            slot.reasoner_frames.hist.push(None);
        }
        Ok(())
    }

    /// The reasoner's frame cache for a call of `task`: the frames it reads, encoded by the
    /// reasoner's vision encoder in one batch where not yet encoded.
    fn reasoner_view(r: &LoadedVla, slot: &mut Slot, task: Task) -> Result<FrameCache> {
        let rf = &mut slot.reasoner_frames;
        let n = rf.raw.len();
        if n == 0 {
            return Err(ModelError::Tensor(
                "a call before any frame was seen".into(),
            ));
        }
        let idx = history_indices(r.vla.config(), task, n - 1);
        let missing: Vec<usize> = idx
            .iter()
            .copied()
            .filter(|&i| rf.hist[i].is_none())
            .collect();
        let mut batch: Vec<&RgbFrame> = missing.iter().map(|&i| &rf.raw[i]).collect();
        batch.push(&rf.raw[n - 1]);
        let vla = &r.vla;
        let px = vla.vision().pixels(&batch, vla.device())?;
        let tok = vla.vision().forward(&px)?;
        for (k, &i) in missing.iter().enumerate() {
            rf.hist[i] = Some(tok.history.i(k)?);
        }
        let last = missing.len();
        if rf.hist[n - 1].is_none() {
            rf.hist[n - 1] = Some(tok.history.i(last)?);
        }
        // The call reads only `idx` and the current frame; the others stay unencoded.
        let frames = (0..n)
            .map(|i| CachedFrame {
                hist: rf.hist[i].clone(),
                step: i,
            })
            .collect();
        Ok(FrameCache {
            frames,
            current: Some(tok.current.narrow(0, last, 1)?),
        })
    }

    /// Runs one call for one slot: the generated ids and per-token logits.
    /// `spans`: constrain the clause after "now :" to an instruction span.
    /// `reasoner`: the call runs on the separate reasoner `net` and reads its view of
    /// the frames.
    #[allow(clippy::too_many_arguments)]
    fn call(
        net: &LoadedVla,
        counters: &CallCounters,
        gen: GenerationConfig,
        spans: Option<SpanIds>,
        slot: &mut Slot,
        task: Task,
        reasoner: bool,
    ) -> Result<(Vec<u32>, Vec<Vec<f32>>)> {
        let t0 = Instant::now();
        let vla = &net.vla;
        let cfg = vla.config();
        let special = net.tokenizer.special();
        let view;
        let seen = if reasoner {
            view = Self::reasoner_view(net, slot, task)?;
            &view
        } else {
            &slot.seen
        };
        let current = seen
            .current
            .clone()
            .ok_or_else(|| ModelError::Tensor("a call before any frame was seen".into()))?;
        let n_prev = seen.frames.len().saturating_sub(1);
        let idx = history_indices(cfg, task, n_prev);
        let (hist_tokens, refs): (Tensor, Vec<FrameRef>) = if idx.is_empty() {
            let d = cfg.d_model;
            (
                Tensor::zeros(
                    (0, cfg.history_tokens(), d),
                    candle_core::DType::F32,
                    vla.device(),
                )?,
                Vec::new(),
            )
        } else {
            let hs: Vec<&Tensor> = idx
                .iter()
                .map(|&i| {
                    seen.frames[i]
                        .hist
                        .as_ref()
                        .ok_or_else(|| ModelError::Tensor(format!("frame {i} was not encoded")))
                })
                .collect::<Result<_>>()?;
            let refs = idx
                .iter()
                .enumerate()
                .map(|(k, &i)| FrameRef {
                    frame: k,
                    step: seen.frames[i].step,
                })
                .collect();
            (Tensor::stack(&hs, 0)?, refs)
        };
        let now = FrameRef {
            frame: 0,
            step: seen.frames.len().saturating_sub(1),
        };
        let fixed = prompt_len(
            cfg,
            slot.instruction.len(),
            slot.memory.token_len(),
            refs.len(),
        );
        let actions = action_window(cfg, task, fixed, &slot.executed);
        let prompt = build_prompt(
            special,
            &slot.instruction,
            &slot.memory,
            &actions,
            &refs,
            now,
            task,
        );
        let frames = FrameTokens {
            current,
            history: hist_tokens,
        };
        let max = match task {
            Task::Act => cfg.max_action_tokens,
            Task::Reason(_) => cfg.max_reason_tokens,
        };
        let temperature = gen.temperature;
        let rng = &mut slot.rng;
        let mut span =
            spans.map(|(trigger, end)| SpanConstraint::new(&slot.instruction, trigger, end));
        let mut pick = |logits: &[f32]| -> u32 {
            let masked = span.as_ref().and_then(|c| c.masked(logits));
            let logits = masked.as_deref().unwrap_or(logits);
            let t = if temperature <= 0.0 {
                argmax(logits)
            } else {
                sample(logits, temperature, rng)
            };
            if let Some(c) = span.as_mut() {
                c.advance(t);
            }
            t
        };
        // Reasoning calls may copy from the instruction.
        let copy = matches!(task, Task::Reason(_)).then_some(CopySpan {
            start: INSTRUCTION_START,
            ids: &slot.instruction,
        });
        let prompt_positions = vla.seq_len(&prompt);
        let out = vla.generate_copy(&prompt, Some(&frames), special.eos, max, &mut pick, copy)?;
        // Decoded tokens: the text and its EOS (a text cut at `max` has none).
        let decoded = (out.0.len() + 1).min(max);
        counters.add(task, prompt_positions, decoded, t0);
        Ok(out)
    }
}

/// Subdirectory of a checkpoint that holds its separate reasoner (a checkpoint of its own).
pub const REASONER_DIR: &str = "reasoner";

/// The digests of a network's weights and of its checkpoint config.
fn net_identity(net: &LoadedVla) -> Result<(String, String)> {
    let tensors: std::collections::HashMap<String, candle_core::Tensor> = net
        .varmap
        .data()
        .lock()
        .map_err(|_| ModelError::Tensor("the weights' lock is poisoned".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let weights = crate::digest::tensors_digest(&tensors)?;
    let mut d = crate::digest::Digest::default();
    d.update(
        serde_json::to_string(&net.config)
            .map_err(|e| ModelError::Tensor(format!("checkpoint config: {e}")))?
            .as_bytes(),
    );
    Ok((weights, d.hex()))
}

/// Encodes `frame` with `net`'s vision encoder and appends it to `cache` as the newest
/// frame; returns its current-frame tokens.
fn encode_frame(net: &LoadedVla, cache: &mut FrameCache, frame: &RgbFrame) -> Result<Tensor> {
    let vla = &net.vla;
    let px = vla.vision().pixels(&[frame], vla.device())?;
    let tok = vla.vision().forward(&px)?;
    let step = cache.frames.len();
    cache.frames.push(CachedFrame {
        hist: Some(tok.history.i(0)?),
        step,
    });
    cache.current = Some(tok.current.clone());
    Ok(tok.current)
}

/// The ids of "now", ":" and "." that [`SpanConstraint`] needs, `None` where the vocabulary
/// lacks one (a tokenizer built without oracle summaries: decoding stays free). Encoding
/// this fixed text fails only where it lacks the words, which is the same case.
fn span_tokens(net: &LoadedVla) -> Option<SpanIds> {
    let ids = net.tokenizer.encode("now : .").ok()?;
    let unk = net.tokenizer.special().unk;
    match ids[..] {
        [now, colon, end] if ![now, colon, end].contains(&unk) => Some(([now, colon], end)),
        _ => None,
    }
}

fn argmax(v: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best as u32
}

fn sample(logits: &[f32], temperature: f64, rng: &mut ChaCha8Rng) -> u32 {
    let m = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
    let w: Vec<f64> = logits
        .iter()
        .map(|&l| ((l as f64 - m) / temperature).exp())
        .collect();
    let total: f64 = w.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, x) in w.iter().enumerate() {
        u -= x;
        if u <= 0.0 {
            return i as u32;
        }
    }
    (w.len() - 1) as u32
}

/// Threads that run slots in parallel: `ADANAV_SLOT_THREADS` when set to a positive number,
/// otherwise the machine's available parallelism.
/// Read once per process (every model call asks).
pub fn slot_threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(|| {
        std::env::var("ADANAV_SLOT_THREADS")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&n| n > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    })
}

/// Runs `f` for each `(slot, request)` on [`slot_threads`] threads (slots are disjoint, so
/// each call owns its slot) and returns the outputs in request order. A slot requested twice or out
/// of range is an error of `call`; a failing slot's error names its episode.
fn run_slots<T, O, F>(
    slots: &mut [Slot],
    requests: Vec<(usize, T)>,
    call: &'static str,
    f: F,
) -> adanav::Result<Vec<O>>
where
    T: Send,
    O: Send,
    F: Fn(&mut Slot, T) -> Result<O> + Sync,
{
    let n = requests.len();
    let mut order: Vec<(usize, usize, T)> = requests
        .into_iter()
        .enumerate()
        .map(|(k, (slot, t))| (slot, k, t))
        .collect();
    order.sort_by_key(|o| o.0);
    if order.windows(2).any(|w| w[0].0 == w[1].0) {
        return Err(adanav::CoreError::config(
            call,
            "a slot was requested twice in one call",
        ));
    }
    if let Some(o) = order.iter().find(|o| o.0 >= slots.len()) {
        return Err(adanav::CoreError::config(call, format!("no slot {}", o.0)));
    }
    let mut work = Vec::with_capacity(n);
    let mut it = order.into_iter().peekable();
    for (i, s) in slots.iter_mut().enumerate() {
        if it.peek().is_some_and(|o| o.0 == i) {
            if let Some((_, k, t)) = it.next() {
                work.push((s, k, t));
            }
        }
    }
    let run = |chunk: Vec<(&mut Slot, usize, T)>| -> Vec<(usize, adanav::Result<O>)> {
        chunk
            .into_iter()
            .map(|(slot, k, t)| {
                let eid = slot.episode_id.clone();
                (k, f(slot, t).map_err(|e| core_err(call, &eid, e)))
            })
            .collect()
    };
    // Contiguous chunks of slots on scoped OS threads; candle's own products stay on one
    // thread each (see `configure_inference_threads`), so the cores serve whole slots.
    let threads = slot_threads().min(work.len()).max(1);
    let per = work.len().div_ceil(threads);
    let mut chunks: Vec<Vec<(&mut Slot, usize, T)>> = Vec::with_capacity(threads);
    let mut rest = work.into_iter();
    for _ in 0..threads {
        chunks.push(rest.by_ref().take(per).collect());
    }
    let results: Vec<(usize, adanav::Result<O>)> = if chunks.len() <= 1 {
        chunks.into_iter().flat_map(run).collect()
    } else {
        std::thread::scope(|scope| {
            let mut chunks = chunks.into_iter();
            let first = chunks.next().unwrap_or_default();
            let handles: Vec<_> = chunks.map(|c| scope.spawn(|| run(c))).collect();
            let mut all = run(first);
            for h in handles {
                match h.join() {
                    Ok(r) => all.extend(r),
                    Err(p) => std::panic::resume_unwind(p),
                }
            }
            all
        })
    };
    let mut outs: Vec<Option<O>> = (0..n).map(|_| None).collect();
    for (k, r) in results {
        outs[k] = Some(r?);
    }
    outs.into_iter()
        .map(|o| o.ok_or_else(|| adanav::CoreError::config(call, "a request got no output")))
        .collect()
}

impl NavModel for EmbeddedModel {
    type Obs = RgbFrame;

    fn feature_dims(&self) -> FeatureDims {
        let d = self.net.vla.config().d_model;
        FeatureDims { obs: d, instr: d }
    }

    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> adanav::Result<()> {
        let cfg = self.net.vla.config().clone();
        if slot > self.slots.len() {
            return Err(adanav::CoreError::config(
                "slot",
                format!(
                    "episode {} begins in slot {slot}, but only {} slots are in use: slots \
                     are begun in order",
                    e.episode_id,
                    self.slots.len()
                ),
            ));
        }
        let mut ids = self
            .net
            .tokenizer
            .encode(&e.instruction)
            .map_err(|err| core_err("begin", &e.episode_id, err))?;
        ids.truncate(cfg.max_instruction_tokens);
        let instr_features = if ids.is_empty() {
            vec![0.0; cfg.d_model]
        } else {
            self.net
                .vla
                .embed_tokens(&ids)
                .and_then(|t| Ok(t.mean(0)?.to_vec1::<f32>()?))
                .map_err(|err| core_err("begin", &e.episode_id, err))?
        };
        let fresh = Slot {
            episode_id: e.episode_id.clone(),
            instruction: ids,
            instr_features,
            seen: FrameCache::default(),
            reasoner_frames: ReasonerFrames::default(),
            obs_features: vec![0.0; cfg.d_model],
            memory: Memory::default(),
            executed: Vec::new(),
            pending: None,
            reasoned: false,
            rng: ChaCha8Rng::seed_from_u64(e.seed),
            active: true,
        };
        match self.slots.get_mut(slot) {
            Some(s) => *s = fresh,
            None => self.slots.push(fresh),
        }
        Ok(())
    }

    fn act(&mut self, requests: &[ActRequest<'_, RgbFrame>]) -> adanav::Result<Vec<ActOutput>> {
        let net = &self.net;
        let counters = &self.counters;
        let reasoner = self.reasoner.as_ref();
        let gen = self.gen;
        let parser = &self.parser;
        let reqs = requests.iter().map(|r| (r.slot, r.obs)).collect();
        run_slots(&mut self.slots, reqs, "act", |slot, obs| {
            let t0 = Instant::now();
            if slot.reasoned {
                slot.reasoned = false;
            } else {
                Self::push_frame(net, reasoner, slot, obs)?;
            }
            let (ids, logits) = Self::call(net, counters, gen, None, slot, Task::Act, false)?;
            let text = net.tokenizer.decode(&ids)?;
            let parsed = parse_action(&text, parser);
            // What a failed parse leaves unexecuted is not history.
            slot.pending = if parsed.failed {
                None
            } else {
                action_history_ids(&net.tokenizer, &text)?
            };
            let dists: Vec<Vec<f32>> = logits.into_iter().take(ids.len().max(1)).collect();
            Ok(ActOutput {
                actions: if parsed.failed {
                    Vec::new()
                } else {
                    parsed.actions
                },
                text,
                distributions: TokenDistributions::FullLogits(dists),
                obs_features: slot.obs_features.clone(),
                instr_features: slot.instr_features.clone(),
                tokens: (ids.len() + 1) as u32,
                wall_ms: t0.elapsed().as_secs_f64() * 1e3,
            })
        })
    }

    fn reason(&mut self, requests: &[ReasonRequest]) -> adanav::Result<Vec<ReasonOutput>> {
        // A separate reasoner writes the text; the memory it updates is the slot's, which
        // both networks read.
        let (net, on_reasoner) = match &self.reasoner {
            Some(r) => (r, true),
            None => (&self.net, false),
        };
        let counters = &self.counters;
        let gen = self.gen;
        let spans = self.span_ids.filter(|_| gen.instruction_spans);
        let reqs = requests.iter().map(|r| (r.slot, r.mode)).collect();
        run_slots(&mut self.slots, reqs, "reason", |slot, mode| {
            let t0 = Instant::now();
            let task = Task::Reason(mode);
            let (ids, _) = Self::call(net, counters, gen, spans, slot, task, on_reasoner)?;
            let text = net.tokenizer.decode(&ids)?;
            let tokens = (ids.len() + 1) as u32;
            slot.memory.set(mode, ids);
            slot.reasoned = true;
            Ok(ReasonOutput {
                text,
                tokens,
                wall_ms: t0.elapsed().as_secs_f64() * 1e3,
            })
        })
    }

    fn observe(&mut self, slot: usize, obs: &RgbFrame) -> adanav::Result<()> {
        self.observe_all(&[ActRequest { slot, obs }])
    }

    fn observe_all(&mut self, requests: &[ActRequest<'_, RgbFrame>]) -> adanav::Result<()> {
        let net = &self.net;
        let reasoner = self.reasoner.as_ref();
        let reqs = requests.iter().map(|r| (r.slot, r.obs)).collect();
        run_slots(&mut self.slots, reqs, "observe", |s, obs| {
            s.reasoned = false;
            Self::push_frame(net, reasoner, s, obs)
        })
        .map(|_| ())
    }

    fn end(&mut self, slots: &[usize]) -> adanav::Result<()> {
        for &i in slots {
            if let Some(s) = self.slots.get_mut(i) {
                // Drop the cached tensors; the slot is reused only after `begin`.
                s.seen = FrameCache::default();
                s.reasoner_frames = ReasonerFrames::default();
                s.executed.clear();
                s.pending = None;
                s.active = false;
            }
        }
        Ok(())
    }
}

/// A checkpoint as DAgger's learner ([`RolloutPolicy`]): greedy, without reasoning, reading
/// frames at the checkpoint's camera, exactly as `adanav eval --reasoning none` runs it.
/// Episodes roll out in parallel; each takes a model from a pool (loading another copy when
/// the pool is empty, so at most one per worker thread) and puts it back when it ends.
#[derive(Debug)]
pub struct EmbeddedPolicy {
    dir: std::path::PathBuf,
    camera: adanav_sim::render::Camera,
    pool: std::sync::Mutex<Vec<EmbeddedModel>>,
}

impl EmbeddedPolicy {
    /// Loads the checkpoint directory `dir` (errors name it).
    pub fn load(dir: &std::path::Path) -> Result<EmbeddedPolicy> {
        let model = EmbeddedModel::from_checkpoint(dir)?;
        Ok(EmbeddedPolicy {
            dir: dir.to_path_buf(),
            camera: model.sim_config().camera,
            pool: std::sync::Mutex::new(vec![model]),
        })
    }

    fn take(&self) -> Result<EmbeddedModel> {
        let pooled = self
            .pool
            .lock()
            .map_err(|_| ModelError::Tensor("learner pool lock poisoned".into()))?
            .pop();
        match pooled {
            Some(m) => Ok(m),
            None => EmbeddedModel::from_checkpoint(&self.dir),
        }
    }
}

/// One episode of an [`EmbeddedPolicy`]: slot 0 of a pooled model.
struct PolicyRun<'a> {
    policy: &'a EmbeddedPolicy,
    model: Option<EmbeddedModel>,
    episode_id: String,
}

impl PolicyRun<'_> {
    fn model(&mut self) -> Result<&mut EmbeddedModel> {
        self.model
            .as_mut()
            .ok_or_else(|| ModelError::Tensor("learner used after its episode ended".into()))
    }

    fn err(&self, e: adanav::CoreError) -> ModelError {
        ModelError::Data {
            episode_id: self.episode_id.clone(),
            problem: format!("learner: {e}"),
        }
    }
}

impl Drop for PolicyRun<'_> {
    fn drop(&mut self) {
        if let Some(mut m) = self.model.take() {
            // Ending a slot only drops cached tensors; a poisoned pool just loses the copy.
            let _ = m.end(&[0]);
            if let Ok(mut pool) = self.policy.pool.lock() {
                pool.push(m);
            }
        }
    }
}

impl PolicyEpisode for PolicyRun<'_> {
    fn observe(&mut self, frame: &RgbFrame) -> Result<()> {
        let r = self.model()?.observe(0, frame);
        r.map_err(|e| self.err(e))
    }

    fn decide(&mut self, frame: &RgbFrame) -> Result<Vec<Action>> {
        let r = self.model()?.act(&[ActRequest {
            slot: 0,
            obs: frame,
        }]);
        let mut out = r.map_err(|e| self.err(e))?;
        Ok(out.pop().map(|o| o.actions).unwrap_or_default())
    }
}

impl RolloutPolicy for EmbeddedPolicy {
    fn camera(&self) -> adanav_sim::render::Camera {
        self.camera
    }

    fn start(
        &self,
        episode_id: &str,
        instruction: &str,
        seed: u64,
    ) -> Result<Box<dyn PolicyEpisode + '_>> {
        let mut model = self.take()?;
        let begun = model.begin_all(&[EpisodeStart {
            episode_id: episode_id.to_string(),
            instruction: instruction.to_string(),
            seed,
        }]);
        let run = PolicyRun {
            policy: self,
            model: Some(model),
            episode_id: episode_id.to_string(),
        };
        begun.map_err(|e| run.err(e))?;
        Ok(Box::new(run))
    }
}

/// Configures the process for in-process inference: everything on one thread (the global
/// rayon pool with one thread, and `RAYON_NUM_THREADS=1`, which candle reads on every
/// matrix product). At inference the tensors are tiny (one token at a time) and candle's
/// internal parallel loops cost more in thread wake-ups than they save: measured with
/// `adanav bench-model` on the 2-core reference machine, one thread gave 236 decisions/s at
/// batch 1 and 258 at batch 16, against 111 and 223 with a 2-thread pool. Parallelism
/// comes from whole slots on OS threads instead ([`slot_threads`]); inference code keeps
/// off the pool altogether (e.g. [`super::ops::softmax_last_dim_inference`]), since a
/// call into it from a slot thread waits on its one worker. Call it first thing in
/// `main`, before any other thread exists; a no-op after the first call.
pub fn configure_inference_threads() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // An error means a pool exists already (then its size stays).
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build_global();
        std::env::set_var("RAYON_NUM_THREADS", "1");
    });
}
