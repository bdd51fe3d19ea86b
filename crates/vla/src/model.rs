//! The embedded VLA as an [`adanav::NavModel`]: per episode slot it keeps the instruction
//! tokens, the visual tokens of every frame seen (encoded once, when the frame arrives),
//! and the reasoning memory; `act` writes an action text from the last few frames,
//! `reason` writes a reasoning text from frames sampled over the whole episode and keeps
//! it in the memory, where every later call reads it.
//!
//! The action entropy is exact: every generated token's full-vocabulary logits are
//! returned (`TokenDistributions::FullLogits`) for the action text's tokens (EOS
//! excluded). Decoding is greedy unless a temperature is set, in which case each slot
//! samples from its rollout seed. Slots run in parallel on [`crate::slot_threads`] OS threads,
//! each doing its candle work single-threaded ([`crate::configure_inference_threads`]).
//! Beside it: the call counters ([`crate::calls`]), the slot scheduler ([`crate::slots`])
//! and the DAgger learner over a checkpoint ([`crate::policy`]).

use std::time::Instant;

use adanav::{
    ActOutput, ActRequest, EpisodeStart, FeatureDims, NavModel, ReasonOutput, ReasonRequest,
    TokenDistributions,
};
use candle_core::{IndexOp, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::calls::{CallCounters, CallStats};
use super::checkpoint::LoadedVla;
use super::engine::{EncodedFrame, Engine, HostFrames, Scratch, Segment, SeqCache};
use super::prompt::{
    action_history_ids, action_window, build_prompt, history_indices, prompt_len, FrameRef, Memory,
    Task, INSTRUCTION_START,
};
use super::slots::run_slot_batches;
use super::span::SpanConstraint;
use super::vision::FrameTokens;
use super::vla::{CopySpan, Piece};
use adanav_model::error::{ModelError, Result};
use adanav_model::parse::{parse_action, ParserConfig};
use adanav_model::sim_env::RgbFrame;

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
    hist: Option<Vec<f32>>,
    step: usize,
}

/// One network's visual tokens of a slot's frames, on the host.
#[derive(Debug, Default)]
struct FrameCache {
    frames: Vec<CachedFrame>,
    /// Current-frame tokens of the newest frame, `[current_tokens, d]`.
    current: Option<Vec<f32>>,
}

/// The reasoner's view of a slot's frames: every frame as seen, encoded only when a
/// reasoning call first reads it, so action decisions cost what they cost without a
/// reasoner and a reasoning call pays for the frames it reads.
#[derive(Debug, Default)]
struct ReasonerFrames {
    raw: Vec<RgbFrame>,
    /// History tokens of the frames encoded so far.
    hist: Vec<Option<Vec<f32>>>,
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
    /// The action network's key/value cache (the prompt prefix between calls).
    cache: SeqCache,
    /// The reasoner's.
    reasoner_cache: SeqCache,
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

impl Slot {
    /// The key/value cache of calls on `role`'s network.
    fn cache(&self, role: Role) -> &SeqCache {
        match role {
            Role::Action => &self.cache,
            Role::Reasoner => &self.reasoner_cache,
        }
    }

    /// [`Slot::cache`], mutable.
    fn cache_mut(&mut self, role: Role) -> &mut SeqCache {
        match role {
            Role::Action => &mut self.cache,
            Role::Reasoner => &mut self.reasoner_cache,
        }
    }

    /// Appends an encoded frame as the newest one (and, with a separate reasoner, the raw
    /// frame for it to encode when it reads it); a new frame means the pending action was
    /// executed.
    fn append_frame(&mut self, enc: EncodedFrame, frame: &RgbFrame, keep_raw: bool) {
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
enum Role {
    /// The action network (also the reasoner when there is no separate one).
    Action,
    /// The separate reasoner.
    Reasoner,
}

/// One network as a call runs it: its weights (candle, the reference decoder) and their
/// host copies for the engine.
#[derive(Clone, Copy)]
struct Network<'a> {
    net: &'a LoadedVla,
    engine: &'a Engine,
}

/// A network the model owns: its weights (candle: the reference decoder, the identity) and
/// their host copies for the batched engine.
#[derive(Debug)]
struct OwnedNetwork {
    net: LoadedVla,
    engine: Engine,
}

impl OwnedNetwork {
    fn new(net: LoadedVla) -> Result<OwnedNetwork> {
        let engine = Engine::new(&net)?;
        Ok(OwnedNetwork { net, engine })
    }

    /// The network as a call runs it.
    fn view(&self) -> Network<'_> {
        Network {
            net: &self.net,
            engine: &self.engine,
        }
    }
}

/// How calls decode: sampling settings, the instruction-span ids (reasoning calls with
/// spans on), and whether the candle reference decoder runs instead of the engine.
#[derive(Clone, Copy)]
struct Decoding {
    gen: GenerationConfig,
    spans: Option<SpanIds>,
    reference: bool,
}

/// The embedded model.
#[derive(Debug)]
pub struct EmbeddedModel {
    counters: CallCounters,
    /// The action network (it also reasons when there is no separate reasoner).
    action: OwnedNetwork,
    /// The separate reasoner: reasoning calls go to this network (`None`: to `action`).
    reasoner: Option<OwnedNetwork>,
    /// Decode with candle's [`super::vla::Vla::generate_copy`], slot by slot, instead of the
    /// engine (the reference the engine is checked against).
    reference: bool,
    parser: ParserConfig,
    gen: GenerationConfig,
    /// The ids of "now", ":" and "." for instruction-span decoding (`None` where the
    /// vocabulary lacks one), looked up once.
    span_ids: Option<SpanIds>,
    slots: Vec<Slot>,
}

/// One call's generated ids (EOS excluded) and the logits of every decoded position.
type Generated = (Vec<u32>, Vec<Vec<f32>>);

/// The ids [`SpanConstraint`] needs: "now", ":" (the trigger) and "." (the end).
type SpanIds = ([u32; 2], u32);

fn core_err(call: &'static str, episode_id: &str, e: ModelError) -> adanav::CoreError {
    e.into_core(call, episode_id)
}

impl EmbeddedModel {
    /// Wraps a loaded network; `parser` turns its action texts into primitives.
    /// Decoding runs on the batched [`Engine`] unless `ADANAV_REFERENCE_DECODER=1` (or
    /// [`EmbeddedModel::set_reference_decoding`]) asks for the candle reference.
    pub fn new(
        net: LoadedVla,
        parser: ParserConfig,
        gen: GenerationConfig,
    ) -> Result<EmbeddedModel> {
        let span_ids = span_tokens(&net);
        Ok(EmbeddedModel {
            counters: CallCounters::default(),
            action: OwnedNetwork::new(net)?,
            reasoner: None,
            reference: std::env::var("ADANAV_REFERENCE_DECODER").is_ok_and(|v| v == "1"),
            parser,
            gen,
            span_ids,
            slots: Vec::new(),
        })
    }

    /// Decode slot by slot with candle's [`super::vla::Vla::generate_copy`] (`true`) or with
    /// the batched engine (`false`, the default). The two agree to float rounding (tests).
    pub fn set_reference_decoding(&mut self, on: bool) {
        self.reference = on;
    }

    /// Loads a checkpoint directory (`adanav pretrain --out`) with the NaVILA parser at the
    /// VLN-CE primitives (0.25 m, 15 deg) and greedy decoding. A checkpoint with a
    /// [`REASONER_DIR`] subdirectory sends its reasoning calls to that network.
    pub fn from_checkpoint(dir: &std::path::Path) -> Result<EmbeddedModel> {
        let net = super::checkpoint::load_checkpoint(dir)?;
        let model = EmbeddedModel::new(net, ParserConfig::default(), GenerationConfig::default())?;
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
        let (a, r) = (self.action.net.vla.config(), reasoner.vla.config());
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
        if !self
            .action
            .net
            .tokenizer
            .same_vocabulary(&reasoner.tokenizer)
        {
            return mismatch(
                "tokenizer",
                "the reasoner's tokenizer.json differs from the action model's".into(),
            );
        }
        self.span_ids = span_tokens(&reasoner);
        self.reasoner = Some(OwnedNetwork::new(reasoner)?);
        Ok(self)
    }

    /// The separate reasoner, if any.
    pub fn reasoner(&self) -> Option<&LoadedVla> {
        self.reasoner.as_ref().map(|r| &r.net)
    }

    /// What the calls since the last [`EmbeddedModel::reset_call_stats`] cost (tokens read
    /// and decoded, time), by kind of call.
    pub fn call_stats(&self) -> CallStats {
        self.counters.stats()
    }

    /// Zeroes [`EmbeddedModel::call_stats`].
    pub fn reset_call_stats(&self) {
        self.counters.reset();
    }

    /// The simulator settings this model needs: VLN-CE agent, camera at the checkpoint's
    /// image size and field of view.
    pub fn sim_config(&self) -> adanav_model::sim_env::SimEnvConfig {
        adanav_model::sim_env::SimEnvConfig {
            camera: self.action.net.vla.config().camera(),
            ..Default::default()
        }
    }

    /// What this model is, for run identities (`adanav_run::eval_run::run_identity`): the digest
    /// of every weight and of the checkpoint config (architecture, tokenizer size).
    pub fn identity(&self) -> Result<serde_json::Value> {
        let (weights, config) = net_identity(&self.action.net)?;
        let mut id = serde_json::json!({
            "kind": "embedded",
            "weights": weights,
            "config": config,
        });
        // Only a present reasoner enters, so identities of earlier runs are unchanged.
        if let Some(r) = &self.reasoner {
            let (weights, config) = net_identity(&r.net)?;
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
        &self.action.net
    }

    /// The reasoning memory of a slot as text (mode, text), for tests and reports.
    pub fn memory_texts(&self, slot: usize) -> Result<Vec<(adanav_eval::ReasoningMode, String)>> {
        let s = self.slot(slot)?;
        let mut out = Vec::new();
        for m in adanav_eval::ReasoningMode::ALL {
            if let Some(ids) = s.memory.get(m) {
                out.push((m, self.action.net.tokenizer.decode(ids)?));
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
            .map(|ids| self.action.net.tokenizer.decode(ids))
            .collect()
    }

    /// Records `text` as the action a slot executes at its current decision, in place of the
    /// one it generated: for a controller that overrides the model (a robot's safety stop,
    /// teleoperation), so that later reasoning calls read what was done. `None` words
    /// ("stop", no movement) record nothing.
    pub fn set_executed_action(&mut self, slot: usize, text: &str) -> Result<()> {
        let ids = action_history_ids(&self.action.net.tokenizer, text)?;
        self.slot_mut(slot)?.pending = ids;
        Ok(())
    }

    /// Puts a given reasoning text into a slot's memory in place of a generated one, exactly
    /// where [`NavModel::reason`] would put its own (the next `act` re-decides at the same
    /// step with it in context). For the oracle-reasoning diagnostic
    /// (`adanav_run::oracle_reasoning`); returns the text's token count (truncated to the
    /// checkpoint's `max_reason_tokens`, as a generated text would be).
    pub fn insert_reasoning(
        &mut self,
        slot: usize,
        mode: adanav_eval::ReasoningMode,
        text: &str,
    ) -> Result<u32> {
        let max = self.action.net.vla.config().max_reason_tokens;
        let mut ids = self.action.net.tokenizer.encode(text)?;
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
        counters: &CallCounters,
        slot: &mut Slot,
        frame: &RgbFrame,
    ) -> Result<()> {
        let enc = encode_frame(net, frame)?;
        counters.add_flops(Task::Act, vision_flops(net.vla.config(), 1));
        slot.append_frame(enc, frame, reasoner.is_some());
        Ok(())
    }

    /// Encodes the new frame of every entry (on the engine in one batch, or with
    /// `reference` frame by frame on candle) and appends it to its slot as
    /// [`EmbeddedModel::push_frame`] does.
    fn push_frames(
        net: &LoadedVla,
        engine: &Engine,
        reasoner: Option<&LoadedVla>,
        counters: &CallCounters,
        reference: bool,
        items: Vec<(&mut Slot, &RgbFrame)>,
        call: &'static str,
    ) -> adanav::Result<()> {
        if reference {
            for (slot, frame) in items {
                Self::push_frame(net, reasoner, counters, slot, frame)
                    .map_err(|e| core_err(call, &slot.episode_id, e))?;
            }
            return Ok(());
        }
        if items.is_empty() {
            return Ok(());
        }
        let frames: Vec<&RgbFrame> = items.iter().map(|(_, f)| *f).collect();
        let f0 = Engine::thread_flops();
        let encoded = engine.encode(&frames).map_err(|e| {
            let who = if items.len() == 1 { "" } else { "one of " };
            core_err(call, &format!("{who}{}", items[0].0.episode_id), e)
        })?;
        counters.add_flops(Task::Act, Engine::thread_flops() - f0);
        for ((slot, frame), enc) in items.into_iter().zip(encoded) {
            slot.append_frame(enc, frame, reasoner.is_some());
        }
        Ok(())
    }

    /// The reasoner's frame cache for a call of `task`: the frames it reads, encoded by the
    /// reasoner's vision encoder in one batch where not yet encoded.
    fn reasoner_view(
        r: &LoadedVla,
        counters: &CallCounters,
        slot: &mut Slot,
        task: Task,
    ) -> Result<FrameCache> {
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
        counters.add_flops(task, vision_flops(vla.config(), batch.len()));
        for (k, &i) in missing.iter().enumerate() {
            rf.hist[i] = Some(host_vec(&tok.history.i(k)?)?);
        }
        let last = missing.len();
        if rf.hist[n - 1].is_none() {
            rf.hist[n - 1] = Some(host_vec(&tok.history.i(last)?)?);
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
            current: Some(host_vec(&tok.current.i(last)?)?),
        })
    }

    /// The prompt of one call of `task` for `slot` over the frames `seen`, and the
    /// history frames it reads (by index into `seen`).
    fn prompt(
        net: &LoadedVla,
        slot: &Slot,
        seen: &FrameCache,
        task: Task,
    ) -> Result<(super::vla::Sequence, Vec<usize>)> {
        let cfg = net.vla.config();
        if seen.current.is_none() {
            return Err(ModelError::Tensor(
                "a call before any frame was seen".into(),
            ));
        }
        let n_prev = seen.frames.len().saturating_sub(1);
        let idx = history_indices(cfg, task, n_prev);
        let refs: Vec<FrameRef> = idx
            .iter()
            .enumerate()
            .map(|(k, &i)| FrameRef {
                frame: k,
                step: seen.frames[i].step,
            })
            .collect();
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
            net.tokenizer.special(),
            &slot.instruction,
            &slot.memory,
            &actions,
            &refs,
            now,
            task,
        );
        Ok((prompt, idx))
    }

    /// The history-frame tokens `idx` of `seen`.
    fn history_of<'f>(seen: &'f FrameCache, idx: &[usize]) -> Result<Vec<&'f [f32]>> {
        idx.iter()
            .map(|&i| {
                seen.frames[i]
                    .hist
                    .as_deref()
                    .ok_or_else(|| ModelError::Tensor(format!("frame {i} was not encoded")))
            })
            .collect()
    }

    /// Runs one batch of calls on the engine ([`EmbeddedModel::call_batch`]) or, with
    /// `reference`, slot by slot on candle; errors name the episode.
    fn run_calls(
        network: Network<'_>,
        counters: &CallCounters,
        dec: Decoding,
        items: &mut [(&mut Slot, Task)],
        role: Role,
    ) -> adanav::Result<Vec<Generated>> {
        let call = match items.first().map(|i| i.1) {
            Some(Task::Reason(_)) => "reason",
            _ => "act",
        };
        if dec.reference {
            return items
                .iter_mut()
                .map(|(slot, task)| {
                    Self::call_reference(network.net, counters, dec, slot, *task, role)
                        .map_err(|e| core_err(call, &slot.episode_id, e))
                })
                .collect();
        }
        let episode = items
            .first()
            .map(|i| i.0.episode_id.clone())
            .unwrap_or_default();
        SCRATCH
            .with(|s| {
                let mut scratch = s.borrow_mut();
                Self::call_batch(network, counters, dec, items, role, &mut scratch)
            })
            .map_err(|(eid, e)| core_err(call, eid.as_deref().unwrap_or(&episode), e))
    }

    /// Runs the calls of one batch (one task kind, each slot once) on the engine: the
    /// prompt prefixes each slot's cache lacks, then every prompt's remaining rows, then the
    /// decoding steps, each stage one batched forward over the slots still decoding.
    /// Returns each call's generated ids and per-token logits.
    /// `spans`: constrain the clause after "now :" to an instruction span.
    /// `reasoner`: the calls run on the separate reasoner `net` and read its view of
    /// the frames.
    fn call_batch(
        network: Network<'_>,
        counters: &CallCounters,
        dec: Decoding,
        items: &mut [(&mut Slot, Task)],
        role: Role,
        scratch: &mut Scratch,
    ) -> std::result::Result<Vec<Generated>, (Option<String>, ModelError)> {
        let Network { net, engine } = network;
        let Decoding { gen, spans, .. } = dec;
        let batch = |e: ModelError| (None, e);
        let t0 = Instant::now();
        let flops0 = Engine::thread_flops();
        let cfg = net.vla.config();
        let d = engine.d();
        let special = net.tokenizer.special();
        let eos = special.eos;
        let n = items.len();
        // Stage 1: prompts; prefix rows where a slot's cache lacks them.
        let mut suffixes: Vec<Vec<f32>> = Vec::with_capacity(n);
        let mut positions = Vec::with_capacity(n);
        let mut prefix_rows: Vec<(usize, Vec<u32>, Vec<f32>)> = Vec::new();
        for (k, (slot, task)) in items.iter_mut().enumerate() {
            let eid = slot.episode_id.clone();
            let mut stage1 = || -> Result<()> {
                let view;
                let seen = match role {
                    Role::Reasoner => {
                        view = Self::reasoner_view(net, counters, slot, *task)?;
                        &view
                    }
                    Role::Action => &slot.seen,
                };
                let (prompt, idx) = Self::prompt(net, slot, seen, *task)?;
                let hist = Self::history_of(seen, &idx)?;
                let current = seen.current.as_deref().unwrap_or_default();
                let frames = HostFrames {
                    current,
                    history: &hist,
                };
                positions.push(net.vla.seq_len(&prompt));
                // The prefix: <bos> instruction <mem> memory, the head of the first piece.
                let plen = 2 + slot.instruction.len() + slot.memory.token_len();
                let mut pieces = prompt;
                let head = match pieces.first_mut() {
                    Some(Piece::Text(ids)) if ids.len() >= plen => ids,
                    _ => {
                        return Err(ModelError::Tensor(
                            "a prompt that does not start with its text prefix".into(),
                        ))
                    }
                };
                let rest = head.split_off(plen);
                let prefix = std::mem::replace(head, rest);
                // Field by field: `frames` still borrows the slot's frame view.
                let cache = match role {
                    Role::Action => &mut slot.cache,
                    Role::Reasoner => &mut slot.reasoner_cache,
                };
                let todo = cache.sync_prefix(&prefix, d);
                if !todo.is_empty() {
                    let mut x = Vec::new();
                    engine.embed(&[Piece::Text(todo.clone())], &frames, cache.len(), &mut x)?;
                    prefix_rows.push((k, todo, x));
                }
                let mut x = Vec::new();
                engine.embed(&pieces, &frames, plen, &mut x)?;
                suffixes.push(x);
                Ok(())
            };
            stage1().map_err(|e| (Some(eid), e))?;
        }
        if !prefix_rows.is_empty() {
            let mut caches = caches_of(items, role);
            let mut segs: Vec<Segment> = prefix_rows
                .into_iter()
                .filter_map(|(k, ids, x)| {
                    caches[k].take().map(|cache| Segment {
                        cache,
                        x,
                        prefix_ids: Some(ids),
                    })
                })
                .collect();
            engine.forward(&mut segs, scratch).map_err(batch)?;
        }
        // Stage 2: the rest of every prompt; each slot's last row starts its decoding.
        let lens: Vec<usize> = suffixes.iter().map(|x| x.len() / d).collect();
        let out = {
            let caches = caches_of(items, role);
            let mut segs: Vec<Segment> = caches
                .into_iter()
                .zip(suffixes)
                .filter_map(|(c, x)| {
                    c.map(|cache| Segment {
                        cache,
                        x,
                        prefix_ids: None,
                    })
                })
                .collect();
            engine.forward(&mut segs, scratch).map_err(batch)?
        };
        let mut last: Vec<Vec<f32>> = Vec::with_capacity(n);
        let mut end = 0;
        for len in lens {
            end += len;
            if len == 0 {
                return Err(batch(ModelError::Tensor("an empty prompt".into())));
            }
            last.push(out[(end - 1) * d..end * d].to_vec());
        }
        // The copy source of reasoning calls: the instruction's final hidden states.
        let instructions: Vec<Vec<u32>> =
            items.iter().map(|(s, _)| s.instruction.clone()).collect();
        let mut copy: Vec<Option<Vec<f32>>> = Vec::with_capacity(n);
        for ((slot, task), ids) in items.iter().zip(&instructions) {
            let c = slot.cache(role);
            copy.push(
                (matches!(task, Task::Reason(_)) && engine.has_copy_head() && !ids.is_empty())
                    .then(|| c.prefix_hidden(INSTRUCTION_START, ids.len(), d))
                    .flatten()
                    .map(<[f32]>::to_vec),
            );
        }
        let mut constraint: Vec<Option<SpanConstraint>> = instructions
            .iter()
            .map(|ids| spans.map(|(trigger, end)| SpanConstraint::new(ids, trigger, end)))
            .collect();
        let max: Vec<usize> = items
            .iter()
            .map(|(_, task)| match task {
                Task::Act => cfg.max_action_tokens,
                Task::Reason(_) => cfg.max_reason_tokens,
            })
            .collect();
        let mut ids: Vec<Vec<u32>> = vec![Vec::new(); n];
        let mut logits_of: Vec<Vec<Vec<f32>>> = vec![Vec::new(); n];
        let mut live: Vec<usize> = (0..n).filter(|&k| max[k] > 0).collect();
        // Stage 3: decoding, all live slots' next tokens in one forward per step.
        while !live.is_empty() {
            let rows: Vec<f32> = live.iter().flat_map(|&k| last[k].iter().copied()).collect();
            let vocab = engine.logits(&rows);
            let v = engine.vocab();
            let mut fed: Vec<(usize, u32)> = Vec::with_capacity(live.len());
            for (a, &k) in live.iter().enumerate() {
                let mut lg = vocab[a * v..(a + 1) * v].to_vec();
                if let Some(keys) = &copy[k] {
                    if let Some(mixed) = engine.copy_mixture(&last[k], keys, &instructions[k], &lg)
                    {
                        lg = mixed;
                    }
                }
                let masked = constraint[k].as_ref().and_then(|c| c.masked(&lg));
                let pickfrom = masked.as_deref().unwrap_or(&lg);
                let next = if gen.temperature <= 0.0 {
                    argmax(pickfrom)
                } else {
                    sample(pickfrom, gen.temperature, &mut items[k].0.rng)
                };
                if let Some(c) = constraint[k].as_mut() {
                    c.advance(next);
                }
                logits_of[k].push(lg);
                if next == eos {
                    continue;
                }
                ids[k].push(next);
                let pos = items[k].0.cache_mut(role).len();
                if ids[k].len() < max[k] && pos < cfg.max_seq {
                    fed.push((k, next));
                }
            }
            if fed.is_empty() {
                break;
            }
            let mut xs = Vec::with_capacity(fed.len());
            for &(k, next) in &fed {
                let mut x = Vec::with_capacity(d);
                let pos = items[k].0.cache_mut(role).len();
                let frames = HostFrames {
                    current: &[],
                    history: &[],
                };
                engine
                    .embed(&[Piece::Text(vec![next])], &frames, pos, &mut x)
                    .map_err(batch)?;
                xs.push(x);
            }
            let mut caches = caches_of(items, role);
            let mut segs: Vec<Segment> = fed
                .iter()
                .zip(xs)
                .filter_map(|(&(k, _), x)| {
                    caches[k].take().map(|cache| Segment {
                        cache,
                        x,
                        prefix_ids: None,
                    })
                })
                .collect();
            let h = engine.forward(&mut segs, scratch).map_err(batch)?;
            drop(segs);
            for (a, &(k, _)) in fed.iter().enumerate() {
                last[k] = h[a * d..(a + 1) * d].to_vec();
            }
            live = fed.iter().map(|f| f.0).collect();
        }
        // The prompts' rows leave the caches; the prefixes stay for the next call.
        for (slot, _) in items.iter_mut() {
            slot.cache_mut(role).rewind(d);
        }
        let secs = t0.elapsed().as_secs_f64() / n.max(1) as f64;
        let flops = (Engine::thread_flops() - flops0) / n.max(1) as u64;
        for (k, (_, task)) in items.iter().enumerate() {
            // Decoded tokens: the text and its EOS (a text cut at `max` has none).
            let decoded = (ids[k].len() + 1).min(max[k]);
            counters.add(*task, positions[k], decoded, secs, flops);
        }
        Ok(ids.into_iter().zip(logits_of).collect())
    }

    /// Runs one call for one slot with candle's [`super::vla::Vla::generate_copy`] (the
    /// reference the engine is checked against): the generated ids and per-token logits.
    fn call_reference(
        net: &LoadedVla,
        counters: &CallCounters,
        dec: Decoding,
        slot: &mut Slot,
        task: Task,
        role: Role,
    ) -> Result<(Vec<u32>, Vec<Vec<f32>>)> {
        let Decoding { gen, spans, .. } = dec;
        let t0 = Instant::now();
        let vla = &net.vla;
        let cfg = vla.config();
        let special = net.tokenizer.special();
        let view;
        let seen = match role {
            Role::Reasoner => {
                view = Self::reasoner_view(net, counters, slot, task)?;
                &view
            }
            Role::Action => &slot.seen,
        };
        let (prompt, idx) = Self::prompt(net, slot, seen, task)?;
        let d = cfg.d_model;
        let dev = vla.device();
        let hist: Vec<f32> = Self::history_of(seen, &idx)?.concat();
        let frames = FrameTokens {
            current: Tensor::from_vec(
                seen.current.clone().unwrap_or_default(),
                (1, cfg.current_tokens(), d),
                dev,
            )?,
            history: Tensor::from_vec(hist, (idx.len(), cfg.history_tokens(), d), dev)?,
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
        let decoded = (out.0.len() + 1).min(max);
        counters.add(
            task,
            prompt_positions,
            decoded,
            t0.elapsed().as_secs_f64(),
            0,
        );
        Ok(out)
    }
}

/// Every item's cache, each taken at most once.
fn caches_of<'s>(items: &'s mut [(&mut Slot, Task)], role: Role) -> Vec<Option<&'s mut SeqCache>> {
    items
        .iter_mut()
        .map(|(s, _)| Some(s.cache_mut(role)))
        .collect()
}

/// Floating-point operations of encoding `frames` frames (patch MLP, pooling, the two
/// projections).
fn vision_flops(cfg: &super::config::VlaConfig, frames: usize) -> u64 {
    let p = cfg.patch;
    let cells = (cfg.image_width as usize / p) * (cfg.image_height as usize / p);
    let [a, c] = cfg.patch_dims;
    let per = 2 * cells * (3 * p * p * a + a * c)
        + cells * c * 2
        + 2 * (cfg.current_tokens() + cfg.history_tokens()) * c * cfg.d_model;
    (frames * per) as u64
}

fn host_vec(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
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
    let weights = adanav_model::digest::tensors_digest(&tensors)?;
    let mut d = adanav_model::digest::Digest::default();
    d.update(
        serde_json::to_string(&net.config)
            .map_err(|e| ModelError::Tensor(format!("checkpoint config: {e}")))?
            .as_bytes(),
    );
    Ok((weights, d.hex()))
}

/// Encodes `frame` with `net`'s candle vision encoder (the reference path): its tokens and
/// the mean of its current-frame tokens (the UAR block's observation features).
fn encode_frame(net: &LoadedVla, frame: &RgbFrame) -> Result<EncodedFrame> {
    let vla = &net.vla;
    let px = vla.vision().pixels(&[frame], vla.device())?;
    let tok = vla.vision().forward(&px)?;
    let current = tok.current.i(0)?;
    Ok(EncodedFrame {
        history: host_vec(&tok.history.i(0)?)?,
        features: current.mean(0)?.to_vec1::<f32>()?,
        current: host_vec(&current)?,
    })
}

/// The ids of "now", ":" and "." that [`SpanConstraint`] needs, `None` where the vocabulary
/// lacks one (a tokenizer built without oracle summaries: decoding stays free). Encoding
/// this fixed text fails only where it lacks the words, which is the same case.
pub(crate) fn span_tokens(net: &LoadedVla) -> Option<SpanIds> {
    let ids = net.tokenizer.encode("now : .").ok()?;
    let unk = net.tokenizer.special().unk;
    match ids[..] {
        [now, colon, end] if ![now, colon, end].contains(&unk) => Some(([now, colon], end)),
        _ => None,
    }
}

pub(crate) fn argmax(v: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best as u32
}

/// A token drawn from `softmax(logits / temperature)` (entries at -inf are never drawn): a
/// slot's temperature decoding and the self-taught texts' samples.
pub(crate) fn sample(logits: &[f32], temperature: f64, rng: &mut ChaCha8Rng) -> u32 {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let w: Vec<f64> = logits
        .iter()
        .map(|&l| ((l as f64 - m) / temperature).exp())
        .collect();
    let total: f64 = w.iter().sum();
    let mut u = rng.random::<f64>() * total;
    for (i, &x) in w.iter().enumerate() {
        // A masked entry (-inf, weight 0) is never drawn, even for u = 0.
        if x > 0.0 && u < x {
            return i as u32;
        }
        u -= x;
    }
    // Rounding left `u` past the end: the last drawable token.
    w.iter().rposition(|&x| x > 0.0).unwrap_or(0) as u32
}

thread_local! {
    /// Each slot thread's engine buffers, reused across calls.
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

impl NavModel for EmbeddedModel {
    type Obs = RgbFrame;

    fn feature_dims(&self) -> FeatureDims {
        let d = self.action.net.vla.config().d_model;
        FeatureDims { obs: d, instr: d }
    }

    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> adanav::Result<()> {
        let cfg = self.action.net.vla.config().clone();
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
            .action
            .net
            .tokenizer
            .encode(&e.instruction)
            .map_err(|err| core_err("begin", &e.episode_id, err))?;
        ids.truncate(cfg.max_instruction_tokens);
        let instr_features = if ids.is_empty() {
            vec![0.0; cfg.d_model]
        } else {
            self.action
                .net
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
            cache: SeqCache::default(),
            reasoner_cache: SeqCache::default(),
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
        let net = &self.action.net;
        let engine = &self.action.engine;
        let counters = &self.counters;
        let reasoner = self.reasoner.as_ref().map(|r| &r.net);
        let gen = self.gen;
        let parser = &self.parser;
        let reference = self.reference;
        let reqs = requests.iter().map(|r| (r.slot, r.obs)).collect();
        run_slot_batches(&mut self.slots, reqs, "act", |mut batch| {
            let t0 = Instant::now();
            // A slot that reasoned since its last act re-decides on the frame it has.
            let fresh: Vec<(&mut Slot, &RgbFrame)> = batch
                .iter_mut()
                .filter_map(|(slot, obs)| {
                    let again = std::mem::replace(&mut slot.reasoned, false);
                    (!again).then_some((&mut **slot, *obs))
                })
                .collect();
            Self::push_frames(net, engine, reasoner, counters, reference, fresh, "act")?;
            let mut items: Vec<(&mut Slot, Task)> = batch
                .into_iter()
                .map(|(slot, _)| (slot, Task::Act))
                .collect();
            let dec = Decoding {
                gen,
                spans: None,
                reference,
            };
            let network = Network { net, engine };
            let outs = Self::run_calls(network, counters, dec, &mut items, Role::Action)?;
            let wall_ms = t0.elapsed().as_secs_f64() * 1e3 / items.len().max(1) as f64;
            items
                .into_iter()
                .zip(outs)
                .map(|((slot, _), (ids, logits))| {
                    let err = |e| core_err("act", &slot.episode_id, e);
                    let text = net.tokenizer.decode(&ids).map_err(err)?;
                    let parsed = parse_action(&text, parser);
                    // What a failed parse leaves unexecuted is not history.
                    slot.pending = if parsed.failed {
                        None
                    } else {
                        action_history_ids(&net.tokenizer, &text)
                            .map_err(|e| core_err("act", &slot.episode_id, e))?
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
                        wall_ms,
                    })
                })
                .collect()
        })
    }

    fn reason(&mut self, requests: &[ReasonRequest]) -> adanav::Result<Vec<ReasonOutput>> {
        // A separate reasoner writes the text; the memory it updates is the slot's, which
        // both networks read.
        let (network, role) = match &self.reasoner {
            Some(r) => (r.view(), Role::Reasoner),
            None => (self.action.view(), Role::Action),
        };
        let net = network.net;
        let counters = &self.counters;
        let gen = self.gen;
        let reference = self.reference;
        let spans = self.span_ids.filter(|_| gen.instruction_spans);
        let reqs = requests.iter().map(|r| (r.slot, r.mode)).collect();
        run_slot_batches(&mut self.slots, reqs, "reason", |batch| {
            let t0 = Instant::now();
            let modes: Vec<_> = batch.iter().map(|(_, m)| *m).collect();
            let mut items: Vec<(&mut Slot, Task)> = batch
                .into_iter()
                .map(|(s, mode)| (s, Task::Reason(mode)))
                .collect();
            let dec = Decoding {
                gen,
                spans,
                reference,
            };
            let outs = Self::run_calls(network, counters, dec, &mut items, role)?;
            let wall_ms = t0.elapsed().as_secs_f64() * 1e3 / items.len().max(1) as f64;
            items
                .into_iter()
                .zip(outs)
                .zip(modes)
                .map(|(((slot, _), (ids, _)), mode)| {
                    let text = net
                        .tokenizer
                        .decode(&ids)
                        .map_err(|e| core_err("reason", &slot.episode_id, e))?;
                    let tokens = (ids.len() + 1) as u32;
                    slot.memory.set(mode, ids);
                    slot.reasoned = true;
                    Ok(ReasonOutput {
                        text,
                        tokens,
                        wall_ms,
                    })
                })
                .collect()
        })
    }

    fn observe(&mut self, slot: usize, obs: &RgbFrame) -> adanav::Result<()> {
        self.observe_all(&[ActRequest { slot, obs }])
    }

    fn observe_all(&mut self, requests: &[ActRequest<'_, RgbFrame>]) -> adanav::Result<()> {
        let net = &self.action.net;
        let engine = &self.action.engine;
        let reasoner = self.reasoner.as_ref().map(|r| &r.net);
        let counters = &self.counters;
        let reference = self.reference;
        let reqs = requests.iter().map(|r| (r.slot, r.obs)).collect();
        run_slot_batches(&mut self.slots, reqs, "observe", |mut batch| {
            let n = batch.len();
            let items = batch
                .iter_mut()
                .map(|(s, obs)| {
                    s.reasoned = false;
                    (&mut **s, *obs)
                })
                .collect();
            Self::push_frames(net, engine, reasoner, counters, reference, items, "observe")?;
            Ok(vec![(); n])
        })
        .map(|_| ())
    }

    fn end(&mut self, slots: &[usize]) -> adanav::Result<()> {
        for &i in slots {
            if let Some(s) = self.slots.get_mut(i) {
                // Drop the cached tensors; the slot is reused only after `begin`.
                s.seen = FrameCache::default();
                s.reasoner_frames = ReasonerFrames::default();
                s.cache = SeqCache::default();
                s.reasoner_cache = SeqCache::default();
                s.executed.clear();
                s.pending = None;
                s.active = false;
            }
        }
        Ok(())
    }
}
