//! Any OpenAI-compatible server (vLLM, SGLang, llama.cpp `llama-server`, Ollama) as the
//! base navigation model: [`OpenAiModel`] implements [`adanav::NavModel`] over
//! `POST /v1/chat/completions`.
//!
//! Per slot it keeps the instruction, the JPEG data URIs of every step's frame (those of
//! `act` calls and those passed to `observe` while queued primitives run) and every
//! reasoning text (the paper's r_<=t, rendered into later prompts). An `act`
//! prompt shows `history_frames` frames sampled from history the NaVILA way
//! ([`request::sample_history`]) plus the current frame. The re-act after a reasoning call
//! is at the same env step, so it reuses the current frame instead of adding it to the
//! history. Action calls request `top_logprobs = k`; the action phrase's tokens give the
//! top-k distributions the core brackets ([`response`]). A batch's requests go out
//! concurrently ([`client::run_concurrent`]).
//!
//! UAR features come from [`crate::features`] (the server gives no embeddings).

pub mod client;
pub mod config;
pub mod request;
pub mod response;

use std::sync::Arc;
use std::time::Instant;

use adanav::{
    action_entropy, ActOutput, ActRequest, ActionEntropy, EntropyBound, EpisodeStart, FeatureDims,
    NavModel, ReasonOutput, ReasonRequest, TokenDistributions,
};
use adanav_eval::ReasoningMode;

use crate::error::{ModelError, Result};
use crate::features::{instr_features, obs_features, INSTR_DIM, OBS_DIM};
use crate::parse::{parse_action, ParseOutcome};
use crate::sim_env::RgbFrame;
pub use client::{Client, ClientStats};
pub use config::{OpenAiConfig, Prompts};
use request::{chat_body, content_parts, fill, jpeg_data_uri, sample_history, BodyOptions};
pub use response::Completion;

#[derive(Debug, Clone)]
struct Slot {
    episode_id: String,
    instruction: String,
    instr: Vec<f32>,
    seed: u64,
    history: Vec<Arc<str>>,
    current: Option<Arc<str>>,
    current_obs: Vec<f32>,
    size: (u32, u32),
    black: Option<Arc<str>>,
    reasoning: Vec<(ReasoningMode, String)>,
    reasoned_since_act: bool,
    calls: u64,
}

/// The last action call of a slot, for inspection and tests.
#[derive(Debug, Clone)]
pub struct ActDetail {
    /// The parser's outcome.
    pub parse: ParseOutcome,
    /// The bracket over the action span (lower, upper, missing mass).
    pub entropy: ActionEntropy,
    /// Number of tokens in the action span.
    pub span_tokens: usize,
    /// Whether the phrase was found in the token bytes.
    pub span_found: bool,
    /// The text rebuilt from token bytes.
    pub token_text: String,
}

/// An OpenAI-compatible server as the base navigation model.
#[derive(Debug)]
pub struct OpenAiModel {
    cfg: OpenAiConfig,
    client: Client,
    slots: Vec<Option<Slot>>,
    last: Vec<Option<ActDetail>>,
}

fn seed_of(seed: u64, call: u64) -> u64 {
    // splitmix64's finaliser of (episode seed, call index): a distinct, reproducible seed
    // per call.
    adanav_sim::hash::mix64(seed ^ call.wrapping_mul(adanav_sim::hash::GOLDEN))
}

impl OpenAiModel {
    /// A backend from a validated config.
    pub fn new(cfg: OpenAiConfig) -> Result<OpenAiModel> {
        cfg.validate()?;
        let client = Client::new(&cfg)?;
        Ok(OpenAiModel {
            cfg,
            client,
            slots: Vec::new(),
            last: Vec::new(),
        })
    }

    /// The config.
    pub fn config(&self) -> &OpenAiConfig {
        &self.cfg
    }

    /// Request and token counters.
    pub fn stats(&self) -> ClientStats {
        self.client.stats()
    }

    /// Details of slot `slot`'s last action call.
    pub fn last_act(&self, slot: usize) -> Option<&ActDetail> {
        self.last.get(slot).and_then(|d| d.as_ref())
    }

    fn slot(&self, call: &'static str, i: usize) -> adanav::Result<&Slot> {
        self.slots
            .get(i)
            .and_then(|s| s.as_ref())
            .ok_or_else(|| ModelError::Config {
                field: "slot",
                problem: format!("slot {i} has no episode (call begin first)"),
            })
            .map_err(|e| e.into_core(call, ""))
    }

    fn reasoning_text(&self, s: &Slot) -> String {
        s.reasoning
            .iter()
            .map(|(m, t)| {
                fill(
                    &self.cfg.prompts.reasoning_item,
                    &[("mode", m.name()), ("text", t.trim())],
                )
            })
            .collect()
    }

    /// Prompt parts for slot `s` with `template`.
    fn parts(&self, s: &Slot, template: &str, mode: &str) -> Result<Vec<serde_json::Value>> {
        let current = s.current.clone().ok_or_else(|| ModelError::Config {
            field: "slot",
            problem: format!(
                "episode {} has no observation yet (act before reason)",
                s.episode_id
            ),
        })?;
        let black: Arc<str> = match &s.black {
            Some(b) => b.clone(),
            None => {
                jpeg_data_uri(&RgbFrame::black(s.size.0, s.size.1), self.cfg.jpeg_quality)?.into()
            }
        };
        let hist: Vec<Arc<str>> = sample_history(s.history.len(), self.cfg.history_frames)
            .into_iter()
            .map(|i| match i {
                Some(i) => s.history[i].clone(),
                None => black.clone(),
            })
            .collect();
        let hist_refs: Vec<&str> = hist.iter().map(|u| u.as_ref()).collect();
        let reasoning = self.reasoning_text(s);
        let text = fill(
            template,
            &[
                ("instruction", &s.instruction),
                ("reasoning", &reasoning),
                ("mode", mode),
            ],
        );
        Ok(content_parts(&text, &hist_refs, &current))
    }

    fn template(&self, mode: ReasoningMode) -> &str {
        let p = &self.cfg.prompts;
        match mode {
            ReasoningMode::Description => &p.description,
            ReasoningMode::Summary => &p.summary,
            ReasoningMode::ErrorCorrection => &p.error_correction,
            ReasoningMode::Generic => &p.generic,
        }
    }

    /// Turns one completion into the agent's output and the call's details.
    fn act_output(&self, c: &Completion, s: &Slot, wall_ms: f64) -> (ActOutput, ActDetail) {
        let parse = parse_action(&c.content, &self.cfg.parser);
        let phrase = parse.phrase(&c.content).to_string();
        let found = c.span_tokens(&phrase);
        let span_found = found.is_some();
        let dists = if c.tokens.is_empty() {
            TokenDistributions::TopK {
                logprobs: Vec::new(),
                vocab_size: self.cfg.vocab_size,
            }
        } else {
            c.distributions(found.as_deref(), self.cfg.vocab_size)
        };
        let entropy = action_entropy(&dists, EntropyBound::Lower);
        let detail = ActDetail {
            span_tokens: dists.num_tokens(),
            span_found,
            token_text: c.token_text(),
            entropy,
            parse: parse.clone(),
        };
        let out = ActOutput {
            text: c.content.clone(),
            actions: parse.actions,
            distributions: dists,
            obs_features: s.current_obs.clone(),
            instr_features: s.instr.clone(),
            tokens: c.completion_tokens.min(u32::MAX as u64) as u32,
            wall_ms,
        };
        (out, detail)
    }
}

impl NavModel for OpenAiModel {
    type Obs = RgbFrame;

    fn feature_dims(&self) -> FeatureDims {
        FeatureDims {
            obs: OBS_DIM,
            instr: INSTR_DIM,
        }
    }

    fn begin(&mut self, slot: usize, e: &EpisodeStart) -> adanav::Result<()> {
        if self.slots.len() <= slot {
            self.slots.resize_with(slot + 1, || None);
            self.last.resize(slot + 1, None);
        }
        self.slots[slot] = Some(Slot {
            episode_id: e.episode_id.clone(),
            instruction: e.instruction.clone(),
            instr: instr_features(&e.instruction),
            seed: e.seed,
            history: Vec::new(),
            current: None,
            current_obs: vec![0.0; OBS_DIM],
            size: (1, 1),
            black: None,
            reasoning: Vec::new(),
            reasoned_since_act: false,
            calls: 0,
        });
        self.last[slot] = None;
        Ok(())
    }

    fn act(&mut self, requests: &[ActRequest<'_, RgbFrame>]) -> adanav::Result<Vec<ActOutput>> {
        // 1. Encode the new frames (in parallel), then update the slot contexts.
        let new_frames: Vec<Option<&RgbFrame>> = requests
            .iter()
            .map(|r| {
                let s = self.slot("act", r.slot)?;
                Ok((!s.reasoned_since_act || s.current.is_none()).then_some(r.obs))
            })
            .collect::<adanav::Result<_>>()?;
        let q = self.cfg.jpeg_quality;
        let encoded = client::run_concurrent(&new_frames, self.cfg.concurrency, |f| {
            f.map(|f| {
                jpeg_data_uri(f, q)
                    .map(|u| (Arc::<str>::from(u), obs_features(&f.rgb, f.width, f.height)))
            })
            .transpose()
        });
        for (r, e) in requests.iter().zip(encoded) {
            let id = self.slot("act", r.slot)?.episode_id.clone();
            let e = e.map_err(|e| e.into_core("act", &id))?;
            let Some(s) = self.slots.get_mut(r.slot).and_then(|s| s.as_mut()) else {
                continue;
            };
            if let Some((uri, feats)) = e {
                if let Some(prev) = s.current.take() {
                    s.history.push(prev);
                }
                s.current = Some(uri);
                s.current_obs = feats;
                if s.size != (r.obs.width, r.obs.height) || s.black.is_none() {
                    s.size = (r.obs.width, r.obs.height);
                    // One black padding frame per episode (and size), encoded once.
                    let b = jpeg_data_uri(&RgbFrame::black(s.size.0, s.size.1), q)
                        .map_err(|e| e.into_core("act", &id))?;
                    s.black = Some(b.into());
                }
            }
            s.reasoned_since_act = false;
            s.calls += 1;
        }
        // 2. Build the bodies.
        let top = self.cfg.top_logprobs;
        let mut bodies = Vec::with_capacity(requests.len());
        for r in requests {
            let s = self.slot("act", r.slot)?;
            let parts = self
                .parts(s, &self.cfg.prompts.action, "")
                .map_err(|e| e.into_core("act", &s.episode_id))?;
            bodies.push(chat_body(
                parts,
                BodyOptions {
                    model: &self.cfg.model_name,
                    max_tokens: self.cfg.action_max_tokens,
                    temperature: self.cfg.temperature,
                    top_logprobs: Some(top),
                    seed: self.cfg.send_seed.then(|| seed_of(s.seed, s.calls)),
                },
            ));
        }
        // 3. Send them concurrently.
        let client = &self.client;
        let replies = client::run_concurrent(&bodies, self.cfg.concurrency, |b| {
            let t = Instant::now();
            client.chat(b).map(|c| (c, t.elapsed().as_secs_f64() * 1e3))
        });
        // 4. Parse.
        let mut outs = Vec::with_capacity(requests.len());
        for (r, rep) in requests.iter().zip(replies) {
            let s = self.slot("act", r.slot)?;
            let (c, ms) = rep.map_err(|e| e.into_core("act", &s.episode_id))?;
            let (out, detail) = self.act_output(&c, s, ms);
            self.client.update(|st| {
                st.action_calls += 1;
                st.parse_failures += detail.parse.failed as u64;
                st.missing_logprobs += c.tokens.is_empty() as u64;
                st.span_misses +=
                    (!detail.parse.failed && !c.tokens.is_empty() && !detail.span_found) as u64;
            });
            if let Some(l) = self.last.get_mut(r.slot) {
                *l = Some(detail);
            }
            outs.push(out);
        }
        Ok(outs)
    }

    fn reason(&mut self, requests: &[ReasonRequest]) -> adanav::Result<Vec<ReasonOutput>> {
        let mut bodies = Vec::with_capacity(requests.len());
        for r in requests {
            let s = self.slot("reason", r.slot)?;
            let parts = self
                .parts(s, self.template(r.mode), r.mode.name())
                .map_err(|e| e.into_core("reason", &s.episode_id))?;
            bodies.push(chat_body(
                parts,
                BodyOptions {
                    model: &self.cfg.model_name,
                    max_tokens: self.cfg.reasoning_max_tokens,
                    temperature: self.cfg.temperature,
                    // Reasoning text needs no entropy: full top-k lists would only cost bandwidth.
                    top_logprobs: None,
                    seed: self
                        .cfg
                        .send_seed
                        .then(|| seed_of(s.seed, s.calls ^ 0x5245_4153)),
                },
            ));
        }
        let client = &self.client;
        let replies = client::run_concurrent(&bodies, self.cfg.concurrency, |b| {
            let t = Instant::now();
            client.chat(b).map(|c| (c, t.elapsed().as_secs_f64() * 1e3))
        });
        let mut outs = Vec::with_capacity(requests.len());
        for (r, rep) in requests.iter().zip(replies) {
            let id = self.slot("reason", r.slot)?.episode_id.clone();
            let (c, ms) = rep.map_err(|e| e.into_core("reason", &id))?;
            self.client.update(|st| st.reasoning_calls += 1);
            if let Some(s) = self.slots.get_mut(r.slot).and_then(|s| s.as_mut()) {
                s.reasoning.push((r.mode, c.content.clone()));
                s.reasoned_since_act = true;
            }
            outs.push(ReasonOutput {
                text: c.content,
                tokens: c.completion_tokens.min(u32::MAX as u64) as u32,
                wall_ms: ms,
            });
        }
        Ok(outs)
    }

    fn observe(&mut self, slot: usize, obs: &RgbFrame) -> adanav::Result<()> {
        // A frame of a step that only drained queued primitives: it joins the history the
        // next prompt samples from, as in NaVILA's harness (which keeps every step's frame).
        let id = self.slot("observe", slot)?.episode_id.clone();
        let uri =
            jpeg_data_uri(obs, self.cfg.jpeg_quality).map_err(|e| e.into_core("observe", &id))?;
        if let Some(s) = self.slots.get_mut(slot).and_then(|s| s.as_mut()) {
            if let Some(prev) = s.current.take() {
                s.history.push(prev);
            }
            s.current = Some(uri.into());
            s.current_obs = obs_features(&obs.rgb, obs.width, obs.height);
            s.reasoned_since_act = false;
        }
        Ok(())
    }

    fn end(&mut self, slots: &[usize]) -> adanav::Result<()> {
        for &i in slots {
            if let Some(s) = self.slots.get_mut(i) {
                *s = None;
            }
        }
        Ok(())
    }
}
