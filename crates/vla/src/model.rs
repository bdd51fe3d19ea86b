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
//! Beside it: a slot's state ([`crate::slot_state`]), the decoding of a batch of calls
//! ([`crate::decode`]), the call counters ([`crate::calls`]), the slot scheduler
//! ([`crate::slots`]) and the DAgger learner over a checkpoint ([`crate::policy`]).

use std::time::Instant;

use adanav::{
    ActOutput, ActRequest, EpisodeStart, FeatureDims, NavModel, ReasonOutput, ReasonRequest,
    TokenDistributions,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::calls::{CallCounters, CallStats};
use super::checkpoint::LoadedVla;
use super::decode::{
    self, core_err, encode_frame, span_tokens, vision_flops, Decoding, GenerationConfig, Network,
    OwnedNetwork, SpanIds,
};
use super::engine::{Engine, SeqCache};
use super::prompt::{action_history_ids, Memory, Task};
use super::slot_state::{FrameCache, ReasonerFrames, Role, Slot};
use super::slots::run_slot_batches;
use adanav_model::error::{ModelError, Result};
use adanav_model::parse::{parse_action, ParserConfig};
use adanav_model::sim_env::RgbFrame;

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

    /// What this model is, for run identities (`adanav_run::run_identity`): the digest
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

impl NavModel for EmbeddedModel {
    type Obs = RgbFrame;

    fn feature_dims(&self) -> FeatureDims {
        let d = self.action.net.vla.config().d_model;
        FeatureDims { obs: d, instr: d }
    }

    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> adanav::Result<()> {
        let cfg = self.action.net.vla.config().clone();
        if slot > self.slots.len() {
            return Err(adanav::CoreError::Request {
                call: "begin",
                problem: format!(
                    "episode {} begins in slot {slot}, but only {} slots are in use: slots \
                     are begun in order",
                    e.episode_id,
                    self.slots.len()
                ),
            });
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
            let outs = decode::run_calls(network, counters, dec, &mut items, Role::Action)?;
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
            let outs = decode::run_calls(network, counters, dec, &mut items, role)?;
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
