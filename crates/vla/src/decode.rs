//! Decoding one batch of calls on a network: the prompt of each call (instruction, memory,
//! the action window and the frames it reads), then the batched engine's stages (the prompt
//! prefixes a slot's cache lacks, every prompt's remaining rows, the decoding steps, each one
//! forward over the slots still decoding), or, as the reference the engine is checked
//! against, candle's decoder slot by slot. Token choice is greedy or sampled at a
//! temperature from the slot's seed, optionally held to an instruction span
//! ([`crate::span`]).

use std::time::Instant;

use candle_core::{IndexOp, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::calls::CallCounters;
use super::checkpoint::LoadedVla;
use super::engine::{EncodedFrame, Engine, HostFrames, Scratch, Segment, SeqCache};
use super::prompt::{
    action_window, build_prompt, history_indices, prompt_len, FrameRef, Task, INSTRUCTION_START,
};
use super::slot_state::{CachedFrame, FrameCache, Role, Slot};
use super::span::SpanConstraint;
use super::vision::FrameTokens;
use super::vla::{CopySpan, Piece};
use adanav_model::error::{ModelError, Result};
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

/// One network as a call runs it: its weights (candle, the reference decoder) and their
/// host copies for the engine.
#[derive(Clone, Copy)]
pub(crate) struct Network<'a> {
    pub(crate) net: &'a LoadedVla,
    pub(crate) engine: &'a Engine,
}

/// A network the model owns: its weights (candle: the reference decoder, the identity) and
/// their host copies for the batched engine.
#[derive(Debug)]
pub(crate) struct OwnedNetwork {
    pub(crate) net: LoadedVla,
    pub(crate) engine: Engine,
}

impl OwnedNetwork {
    pub(crate) fn new(net: LoadedVla) -> Result<OwnedNetwork> {
        let engine = Engine::new(&net)?;
        Ok(OwnedNetwork { net, engine })
    }

    /// The network as a call runs it.
    pub(crate) fn view(&self) -> Network<'_> {
        Network {
            net: &self.net,
            engine: &self.engine,
        }
    }
}

/// How calls decode: sampling settings, the instruction-span ids (reasoning calls with
/// spans on), and whether the candle reference decoder runs instead of the engine.
#[derive(Clone, Copy)]
pub(crate) struct Decoding {
    pub(crate) gen: GenerationConfig,
    pub(crate) spans: Option<SpanIds>,
    pub(crate) reference: bool,
}

/// One call's generated ids (EOS excluded) and the logits of every decoded position.
type Generated = (Vec<u32>, Vec<Vec<f32>>);

/// The ids [`SpanConstraint`] needs: "now", ":" (the trigger) and "." (the end).
pub(crate) type SpanIds = ([u32; 2], u32);

pub(crate) fn core_err(call: &'static str, episode_id: &str, e: ModelError) -> adanav::CoreError {
    e.into_core(call, episode_id)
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

/// Runs one batch of calls on the engine ([`call_batch`]) or, with
/// `reference`, slot by slot on candle; errors name the episode.
pub(crate) fn run_calls(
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
                call_reference(network.net, counters, dec, slot, *task, role)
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
            call_batch(network, counters, dec, items, role, &mut scratch)
        })
        .map_err(|(eid, e)| core_err(call, eid.as_deref().unwrap_or(&episode), e))
}

/// Runs the calls of one batch (one task kind, each slot once) on the engine: the
/// prompt prefixes each slot's cache lacks, then every prompt's remaining rows, then the
/// decoding steps, each stage one batched forward over the slots still decoding.
/// Returns each call's generated ids and per-token logits.
/// `dec.spans`: constrain the clause after "now :" to an instruction span.
/// `role`: which network's cache and view of the frames the calls read.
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
                    view = reasoner_view(net, counters, slot, *task)?;
                    &view
                }
                Role::Action => &slot.seen,
            };
            let (prompt, idx) = prompt(net, slot, seen, *task)?;
            let hist = history_of(seen, &idx)?;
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
    let instructions: Vec<Vec<u32>> = items.iter().map(|(s, _)| s.instruction.clone()).collect();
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
                if let Some(mixed) = engine.copy_mixture(&last[k], keys, &instructions[k], &lg) {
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
            view = reasoner_view(net, counters, slot, task)?;
            &view
        }
        Role::Action => &slot.seen,
    };
    let (prompt, idx) = prompt(net, slot, seen, task)?;
    let d = cfg.d_model;
    let dev = vla.device();
    let hist: Vec<f32> = history_of(seen, &idx)?.concat();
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
    let mut span = spans.map(|(trigger, end)| SpanConstraint::new(&slot.instruction, trigger, end));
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

/// Every item's cache, each taken at most once.
fn caches_of<'s>(items: &'s mut [(&mut Slot, Task)], role: Role) -> Vec<Option<&'s mut SeqCache>> {
    items
        .iter_mut()
        .map(|(s, _)| Some(s.cache_mut(role)))
        .collect()
}

/// Floating-point operations of encoding `frames` frames (patch MLP, pooling, the two
/// projections).
pub(crate) fn vision_flops(cfg: &super::config::VlaConfig, frames: usize) -> u64 {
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

/// Encodes `frame` with `net`'s candle vision encoder (the reference path): its tokens and
/// the mean of its current-frame tokens (the UAR block's observation features).
pub(crate) fn encode_frame(net: &LoadedVla, frame: &RgbFrame) -> Result<EncodedFrame> {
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
