//! The embedded vision-language-action network: token embeddings (tied with the output
//! head), the frame encoder, learned position / time / history-slot embeddings and the
//! causal decoder, plus the prompt layout every call uses:
//!
//! ```text
//! <bos> instruction <mem> (<mode> reasoning text)* <hist> history frames <img> current frame <task> output <eos>
//! ```
//!
//! `<task>` is `<act>` for an action call or the mode token for a reasoning call. History
//! frames carry 4 visual tokens each, the current frame 16; every visual token gets the
//! embedding of its frame's time bucket (env step / 4) and history tokens that of their
//! recency slot (0 = most recent). The same layout serves training (teacher forcing over a
//! padded batch) and inference (prefill, then cached decoding).
//!
//! With `copy_head`, a reasoning token's distribution is a pointer-generator mixture (See
//! et al. 2017, Eq. 9): `p(w) = g p_vocab(w) + (1 - g) sum_{i: x_i = w} a_i`, where `a` is
//! an attention of the token's hidden state over the final hidden states of the
//! instruction's tokens `x_i` and `g = sigmoid(w_g . h)`. Training ([`CopySpan`] in the
//! loss) and decoding ([`Vla::generate_copy`]) compute the same mixture.

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, IndexOp, Tensor, Var, D};
use candle_nn::{VarBuilder, VarMap};

use super::attention::SeqRows;
use super::config::VlaConfig;
use super::train_decoder::{HostDecoder, Tape};
use super::transformer::{Decoder, Dense, KvCache};
use super::vision::{FrameEncoder, FrameTokens};
use adanav_model::error::{ModelError, Result};

/// Time buckets of the time embedding (frame step / [`TIME_BUCKET_STEPS`], capped).
pub const TIME_BUCKETS: usize = 64;
/// Env steps per time bucket.
pub const TIME_BUCKET_STEPS: usize = 4;

/// The time bucket of a frame taken at env step `step`.
pub fn time_bucket(step: usize) -> usize {
    (step / TIME_BUCKET_STEPS).min(TIME_BUCKETS - 1)
}

/// One piece of a prompt.
#[derive(Debug, Clone, PartialEq)]
pub enum Piece {
    /// Text token ids.
    Text(Vec<u32>),
    /// The current-frame tokens of frame `frame` (an index into the call's frame batch).
    Current {
        /// Frame index in the batch.
        frame: usize,
        /// Env step the frame was taken at.
        step: usize,
    },
    /// The history tokens of frame `frame` at recency slot `slot` (0 = most recent).
    History {
        /// Frame index in the batch.
        frame: usize,
        /// Env step the frame was taken at.
        step: usize,
        /// Recency slot.
        slot: usize,
    },
}

/// A sequence as pieces.
pub type Sequence = Vec<Piece>;

/// Where a sequence's copy source lies: `ids` at positions `start..start + ids.len()`
/// (the instruction, right after `<bos>`).
#[derive(Debug, Clone, Copy)]
pub struct CopySpan<'a> {
    /// Position of the first source token.
    pub start: usize,
    /// The source token ids.
    pub ids: &'a [u32],
}

/// The copy head's layers: the attention query and the generate-or-copy gate.
#[derive(Debug)]
struct CopyHead {
    query: Dense,
    gate: Dense,
}

/// Variable-name prefix of the copy head.
pub const COPY_HEAD_PREFIX: &str = "copy.";

/// A training forward pass whose decoder ran on the host ([`Vla::loss_copy_host`]): its
/// losses, and what [`Vla::host_backward`] needs.
pub struct HostPass {
    /// The target loss (as [`Vla::loss_copy`]'s).
    pub loss: Tensor,
    /// The auxiliary frame-action loss, when asked for.
    pub aux: Option<Tensor>,
    /// The embeddings `[B, t, d]` (candle graph up to the frame encoder).
    x: Tensor,
    /// The hidden states `[B * t, d]`, a leaf whose gradient the losses' backward gives.
    h: Var,
    tape: Tape,
    rows: Vec<SeqRows>,
    t: usize,
}

/// The network.
#[derive(Debug)]
pub struct Vla {
    cfg: VlaConfig,
    vocab: usize,
    tok_emb: Tensor,
    pos_emb: Tensor,
    time_emb: Tensor,
    slot_emb: Tensor,
    vision: FrameEncoder,
    decoder: Decoder,
    /// Auxiliary head: the expert's next primitive from the hidden state at a frame's last
    /// visual token (pretraining only).
    aux_action: Dense,
    copy: Option<CopyHead>,
    device: Device,
}

/// Classes of the auxiliary action head: the primitive action ids (stop, forward, left,
/// right).
pub const AUX_ACTIONS: usize = 4;

impl Vla {
    /// Builds the network over the variables of `varmap` (created, randomly initialised,
    /// when absent: load weights into the varmap afterwards to restore a checkpoint).
    pub fn new(cfg: &VlaConfig, vocab: usize, varmap: &VarMap, device: &Device) -> Result<Vla> {
        cfg.validate()?;
        let vb = VarBuilder::from_varmap(varmap, DType::F32, device);
        let d = cfg.d_model;
        let small = candle_nn::Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        let slots = cfg.action_history.max(cfg.reason_history) + 1;
        Ok(Vla {
            cfg: cfg.clone(),
            vocab,
            tok_emb: vb.get_with_hints((vocab, d), "tok_emb", small)?,
            pos_emb: vb.get_with_hints((cfg.max_seq, d), "pos_emb", small)?,
            // Row 0 of the time / slot tables is the "text token" row.
            time_emb: vb.get_with_hints((TIME_BUCKETS + 1, d), "time_emb", small)?,
            slot_emb: vb.get_with_hints((slots + 1, d), "slot_emb", small)?,
            vision: FrameEncoder::new(cfg, vb.pp("vision"))?,
            decoder: Decoder::new(
                d,
                cfg.n_layers,
                cfg.n_heads,
                cfg.mlp_ratio,
                vb.pp("decoder"),
            )?,
            aux_action: Dense::new(d, AUX_ACTIONS, vb.pp("aux_action"))?,
            copy: if cfg.copy_head {
                Some(CopyHead {
                    query: Dense::new(d, d, vb.pp("copy").pp("query"))?,
                    gate: Dense::new(d, 1, vb.pp("copy").pp("gate"))?,
                })
            } else {
                None
            },
            device: device.clone(),
        })
    }

    /// Replaces the context settings (the caller checked the weight shapes agree).
    pub(crate) fn set_config(&mut self, cfg: VlaConfig) {
        self.cfg = cfg;
    }

    /// The architecture and context settings.
    pub fn config(&self) -> &VlaConfig {
        &self.cfg
    }

    /// Vocabulary size.
    pub fn vocab(&self) -> usize {
        self.vocab
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The frame encoder.
    pub fn vision(&self) -> &FrameEncoder {
        &self.vision
    }

    /// Token embeddings of `ids`, `[n, d]`.
    pub fn embed_tokens(&self, ids: &[u32]) -> Result<Tensor> {
        let idx = Tensor::new(ids, &self.device)?;
        Ok(self.tok_emb.index_select(&idx, 0)?)
    }

    /// Positions of `seq` once expanded.
    pub fn seq_len(&self, seq: &Sequence) -> usize {
        let (cur, hist) = (self.cfg.current_tokens(), self.cfg.history_tokens());
        seq.iter()
            .map(|p| match p {
                Piece::Text(ids) => ids.len(),
                Piece::Current { .. } => cur,
                Piece::History { .. } => hist,
            })
            .sum()
    }

    /// Embeds a batch of sequences (right-padded with `pad` to the longest, which is
    /// harmless under the causal mask) into `[B, T, d]` with positions from `offset`.
    /// `frames` holds the visual tokens the pieces index.
    pub fn embed(
        &self,
        seqs: &[Sequence],
        frames: Option<&FrameTokens>,
        pad: u32,
        offset: usize,
    ) -> Result<Tensor> {
        let (cur_n, hist_n) = (self.cfg.current_tokens(), self.cfg.history_tokens());
        let n_cur = frames.map(|f| f.current.dim(0)).transpose()?.unwrap_or(0);
        let n_hist = frames.map(|f| f.history.dim(0)).transpose()?.unwrap_or(0);
        // Pool rows: [vocab | current-frame tokens | history-frame tokens].
        let cur_base = self.vocab;
        let hist_base = cur_base + n_cur * cur_n;
        let t_max = seqs.iter().map(|s| self.seq_len(s)).max().unwrap_or(0);
        if offset + t_max > self.cfg.max_seq {
            return Err(ModelError::Config {
                field: "max_seq",
                problem: format!(
                    "a sequence of {} positions exceeds max_seq = {}: shorten the instruction or the reasoning memory",
                    offset + t_max,
                    self.cfg.max_seq
                ),
            });
        }
        let total = seqs.len() * t_max;
        let mut pool_idx = Vec::with_capacity(total);
        let mut time_idx = Vec::with_capacity(total);
        let mut slot_idx = Vec::with_capacity(total);
        let check = |frame: usize, n: usize| -> Result<()> {
            if frame >= n {
                return Err(ModelError::Tensor(format!(
                    "piece references frame {frame} of a batch of {n}"
                )));
            }
            Ok(())
        };
        for s in seqs {
            let mut len = 0;
            for p in s {
                match p {
                    Piece::Text(ids) => {
                        for &id in ids {
                            if id as usize >= self.vocab {
                                return Err(ModelError::Tokenizer(format!(
                                    "token id {id} outside the vocabulary of {}",
                                    self.vocab
                                )));
                            }
                            pool_idx.push(id);
                            time_idx.push(0u32);
                            slot_idx.push(0u32);
                        }
                        len += ids.len();
                    }
                    Piece::Current { frame, step } => {
                        check(*frame, n_cur)?;
                        for j in 0..cur_n {
                            pool_idx.push((cur_base + frame * cur_n + j) as u32);
                            time_idx.push(1 + time_bucket(*step) as u32);
                            slot_idx.push(0);
                        }
                        len += cur_n;
                    }
                    Piece::History { frame, step, slot } => {
                        check(*frame, n_hist)?;
                        let slot = (*slot).min(self.slot_emb.dim(0)? - 2);
                        for j in 0..hist_n {
                            pool_idx.push((hist_base + frame * hist_n + j) as u32);
                            time_idx.push(1 + time_bucket(*step) as u32);
                            slot_idx.push(1 + slot as u32);
                        }
                        len += hist_n;
                    }
                }
            }
            for _ in len..t_max {
                pool_idx.push(pad);
                time_idx.push(0);
                slot_idx.push(0);
            }
        }
        let d = self.cfg.d_model;
        let pool = match frames {
            Some(f) => Tensor::cat(
                &[
                    self.tok_emb.clone(),
                    f.current.reshape((n_cur * cur_n, d))?,
                    f.history.reshape((n_hist * hist_n, d))?,
                ],
                0,
            )?,
            None => self.tok_emb.clone(),
        };
        let dev = &self.device;
        let x = pool.index_select(&Tensor::new(pool_idx.as_slice(), dev)?, 0)?;
        let x = (x + self
            .time_emb
            .index_select(&Tensor::new(time_idx.as_slice(), dev)?, 0)?)?;
        let x = (x + self
            .slot_emb
            .index_select(&Tensor::new(slot_idx.as_slice(), dev)?, 0)?)?;
        // Positions as a bias over each sequence's flattened rows (the broadcast add's
        // gradient would go through candle's slow strided reduction).
        let pos = self.pos_emb.narrow(0, offset, t_max)?.flatten_all()?;
        let x = super::ops::add_bias(&x.reshape((seqs.len(), t_max * d))?, &pos)?;
        Ok(x.reshape((seqs.len(), t_max, d))?)
    }

    /// Runs the decoder over embeddings `[B, T, d]`: hidden states `[B, T, d]`.
    pub fn hidden(&self, x: &Tensor, cache: Option<&mut KvCache>, train: bool) -> Result<Tensor> {
        self.decoder.forward(x, cache, train)
    }

    /// Logits `[n, V]` of hidden rows `[n, d]` (output head tied to the token embeddings).
    pub fn logits(&self, h: &Tensor) -> Result<Tensor> {
        Ok(h.matmul(&self.tok_emb.t()?)?)
    }

    /// A fresh cache for incremental decoding.
    pub fn new_cache(&self) -> KvCache {
        KvCache::new(self.decoder.n_layers())
    }

    /// Greedy (or sampled) decoding for one prompt: prefill `prompt`, then feed back each
    /// generated token until `eos` or `max_tokens`. Returns the generated ids (EOS
    /// excluded) and the full logit vector of every generated position (EOS included).
    /// `pick` chooses the next id from a logit vector.
    pub fn generate(
        &self,
        prompt: &Sequence,
        frames: Option<&FrameTokens>,
        eos: u32,
        max_tokens: usize,
        pick: &mut dyn FnMut(&[f32]) -> u32,
    ) -> Result<(Vec<u32>, Vec<Vec<f32>>)> {
        self.generate_copy(prompt, frames, eos, max_tokens, pick, None)
    }

    /// [`Vla::generate`] with the copy head over `copy` when the network has one: each
    /// returned vector is then the log of the mixture distribution (so a softmax of it is
    /// the distribution the token was picked from). Without a copy head or span it equals
    /// [`Vla::generate`].
    pub fn generate_copy(
        &self,
        prompt: &Sequence,
        frames: Option<&FrameTokens>,
        eos: u32,
        max_tokens: usize,
        pick: &mut dyn FnMut(&[f32]) -> u32,
        copy: Option<CopySpan<'_>>,
    ) -> Result<(Vec<u32>, Vec<Vec<f32>>)> {
        let mut cache = self.new_cache();
        let x = self.embed(std::slice::from_ref(prompt), frames, eos, 0)?;
        let t = x.dim(1)?;
        let h = self.hidden(&x, Some(&mut cache), false)?;
        // The copy source's final hidden states, kept for every generated token.
        let source = match (&self.copy, copy) {
            (Some(head), Some(span))
                if !span.ids.is_empty() && span.start + span.ids.len() <= t =>
            {
                Some((
                    head,
                    h.i((0, span.start..span.start + span.ids.len()))?,
                    span.ids,
                ))
            }
            _ => None,
        };
        let mut last = h.i((0, t - 1))?.unsqueeze(0)?;
        let mut out = Vec::new();
        let mut all_logits = Vec::new();
        for _ in 0..max_tokens {
            let mut logits = self.logits(&last)?.squeeze(0)?.to_vec1::<f32>()?;
            if let Some((head, keys, ids)) = &source {
                logits = self.copy_mixture(head, &last, keys, ids, &logits)?;
            }
            let next = pick(&logits);
            all_logits.push(logits);
            if next == eos {
                break;
            }
            out.push(next);
            let pos = cache.len();
            if pos + 1 > self.cfg.max_seq {
                break;
            }
            let e = self.embed(&[vec![Piece::Text(vec![next])]], None, eos, pos)?;
            let h = self.hidden(&e, Some(&mut cache), false)?;
            last = h.i((0, 0))?.unsqueeze(0)?;
        }
        Ok((out, all_logits))
    }

    /// The log of the copy mixture at one position: `h` `[1, d]`, the source's hidden states
    /// `keys` `[L, d]` and ids, and the vocabulary logits.
    fn copy_mixture(
        &self,
        head: &CopyHead,
        h: &Tensor,
        keys: &Tensor,
        ids: &[u32],
        logits: &[f32],
    ) -> Result<Vec<f32>> {
        let (attn, gate) = self.copy_attention(head, h, keys, false)?;
        let attn = attn.squeeze(0)?.to_vec1::<f32>()?;
        let g = gate.squeeze(0)?.to_vec1::<f32>()?[0];
        let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let z: f32 = logits.iter().map(|l| (l - m).exp()).sum();
        let mut p: Vec<f32> = logits.iter().map(|l| g * (l - m).exp() / z).collect();
        for (a, &id) in attn.iter().zip(ids) {
            if let Some(slot) = p.get_mut(id as usize) {
                *slot += (1.0 - g) * a;
            }
        }
        Ok(p.into_iter().map(|x| x.max(1e-30).ln()).collect())
    }

    /// The copy attention `[n, L]` of hidden rows `h` `[n, d]` over `keys` `[L, d]`, and the
    /// gate `[n, 1]` (the probability of generating from the vocabulary); `train`: keep the
    /// softmax differentiable.
    fn copy_attention(
        &self,
        head: &CopyHead,
        h: &Tensor,
        keys: &Tensor,
        train: bool,
    ) -> Result<(Tensor, Tensor)> {
        let scale = 1.0 / (self.cfg.d_model as f64).sqrt();
        let q = head.query.forward(h)?;
        let scores = (q.matmul(&keys.t()?)? * scale)?;
        let attn = if train {
            candle_nn::ops::softmax_last_dim(&scores)?
        } else {
            super::ops::softmax_last_dim_inference(&scores)?
        };
        let gate = candle_nn::ops::sigmoid(&head.gate.forward(h)?)?;
        Ok((attn, gate))
    }

    /// Teacher-forced next-token loss over a batch: `seqs[b]` is prompt + target ids (all
    /// as pieces) and `targets[b]` lists `(position, id)` pairs: the hidden state at
    /// `position` must predict `id`. `weights[b]` weighs every target of sequence `b`
    /// (VLN-CE's inflection weighting); the loss is the weighted mean cross-entropy.
    pub fn loss(
        &self,
        seqs: &[Sequence],
        targets: &[Vec<(usize, u32)>],
        weights: &[f32],
        frames: Option<&FrameTokens>,
        pad: u32,
    ) -> Result<Tensor> {
        Ok(self
            .loss_with_frame_actions(seqs, targets, weights, frames, pad, None)?
            .0)
    }

    /// [`Vla::loss`] plus, when `frame_actions` is given, the auxiliary action loss: for
    /// sequence `b`, each `(position, action id)` of `frame_actions[b]` asks the hidden state
    /// at a frame's last visual token to predict the expert's next primitive there (mean
    /// cross-entropy over all such targets). Every frame in context then carries an action
    /// label, several per sequence instead of the one action text.
    pub fn loss_with_frame_actions(
        &self,
        seqs: &[Sequence],
        targets: &[Vec<(usize, u32)>],
        weights: &[f32],
        frames: Option<&FrameTokens>,
        pad: u32,
        frame_actions: Option<&[Vec<(usize, u32)>]>,
    ) -> Result<(Tensor, Option<Tensor>)> {
        self.loss_copy(seqs, targets, weights, frames, pad, frame_actions, None)
    }

    /// [`Vla::loss_with_frame_actions`] where the targets of sequence `b` are scored by the
    /// copy mixture over `copy[b]` when the network has a copy head (an empty span, or no
    /// `copy`, scores by the vocabulary softmax).
    #[allow(clippy::too_many_arguments)]
    pub fn loss_copy(
        &self,
        seqs: &[Sequence],
        targets: &[Vec<(usize, u32)>],
        weights: &[f32],
        frames: Option<&FrameTokens>,
        pad: u32,
        frame_actions: Option<&[Vec<(usize, u32)>]>,
        copy: Option<&[CopySpan<'_>]>,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let x = self.embed(seqs, frames, pad, 0)?;
        let (b, t, d) = x.dims3()?;
        let h = self.hidden(&x, None, true)?.reshape((b * t, d))?;
        self.head_losses(&h, t, targets, weights, frame_actions, copy)
    }

    /// [`Vla::loss_copy`] with the decoder run on the host ([`super::train_decoder`]) over
    /// each sequence's real positions: the same losses (within float rounding), several
    /// times faster to train. The embeddings and the losses stay in candle; after the
    /// losses' `backward`, [`Vla::host_backward`] adds the decoder's and the embeddings'
    /// gradients.
    #[allow(clippy::too_many_arguments)]
    pub fn loss_copy_host(
        &self,
        host: &HostDecoder,
        seqs: &[Sequence],
        targets: &[Vec<(usize, u32)>],
        weights: &[f32],
        frames: Option<&FrameTokens>,
        pad: u32,
        frame_actions: Option<&[Vec<(usize, u32)>]>,
        copy: Option<&[CopySpan<'_>]>,
    ) -> Result<HostPass> {
        let x = self.embed(seqs, frames, pad, 0)?;
        let (b, t, d) = x.dims3()?;
        let lens: Vec<usize> = seqs.iter().map(|s| self.seq_len(s)).collect();
        let mut rows = Vec::with_capacity(b);
        let mut at = 0;
        for &len in &lens {
            rows.push(SeqRows { start: at, len });
            at += len;
        }
        let packed = to_packed(&x.flatten_all()?.to_vec1::<f32>()?, &rows, t, d);
        let (hp, tape) = host.forward(&packed, &rows)?;
        // Back to the padded layout the losses index (`b * t + position`).
        let h = Var::from_vec(to_padded(&hp, &rows, t, d), (b * t, d), &self.device)?;
        let (loss, aux) =
            self.head_losses(h.as_tensor(), t, targets, weights, frame_actions, copy)?;
        Ok(HostPass {
            loss,
            aux,
            x,
            h,
            tape,
            rows,
            t,
        })
    }

    /// Completes the gradients of the host passes after `grads = loss.backward()`: each
    /// pass's hidden-state gradient runs back through the host decoder, whose parameter
    /// gradients are added to `grads` (summed over the passes), and its input gradient
    /// back through the embeddings and the frame encoder in candle.
    pub fn host_backward(
        &self,
        host: &HostDecoder,
        passes: Vec<HostPass>,
        grads: &mut GradStore,
    ) -> Result<()> {
        let params = self.decoder.params();
        let mut dec: Option<Vec<Vec<f32>>> = None;
        let mut emb = Vec::with_capacity(passes.len());
        let d = host.width();
        for p in passes {
            let gh = match grads.remove(p.h.as_tensor()) {
                Some(g) => to_packed(&g.flatten_all()?.to_vec1::<f32>()?, &p.rows, p.t, d),
                None => vec![0f32; p.rows.iter().map(|r| r.len).sum::<usize>() * d],
            };
            let (gx, g) = host.backward(&p.tape, &gh)?;
            match &mut dec {
                Some(acc) => {
                    for (a, v) in acc.iter_mut().zip(g) {
                        for (x, y) in a.iter_mut().zip(v) {
                            *x += y;
                        }
                    }
                }
                None => dec = Some(g),
            }
            let gxt = Tensor::from_vec(to_padded(&gx, &p.rows, p.t, d), p.x.shape(), &self.device)?;
            emb.push((p.x * gxt)?.sum_all()?);
        }
        if !emb.is_empty() {
            let upstream = Tensor::stack(&emb, 0)?.sum_all()?.backward()?;
            grads.extend(upstream)?;
        }
        if let Some(dec) = dec {
            for (param, g) in params.into_iter().zip(dec) {
                let g = Tensor::from_vec(g, param.shape(), &self.device)?;
                let g = match grads.remove(param) {
                    Some(prev) => (prev + g)?,
                    None => g,
                };
                grads.insert(param, g);
            }
        }
        Ok(())
    }

    /// The decoder (for its host training pass).
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    /// The losses of [`Vla::loss_copy`] from the hidden states `h` `[B * t, d]`.
    fn head_losses(
        &self,
        h: &Tensor,
        t: usize,
        targets: &[Vec<(usize, u32)>],
        weights: &[f32],
        frame_actions: Option<&[Vec<(usize, u32)>]>,
        copy: Option<&[CopySpan<'_>]>,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let b = h.dim(0)? / t.max(1);
        let aux = match frame_actions {
            Some(fa) => {
                let mut rows = Vec::new();
                let mut ids = Vec::new();
                for (bi, tg) in fa.iter().enumerate().take(b) {
                    for &(p, id) in tg {
                        if p < t && (id as usize) < AUX_ACTIONS {
                            rows.push((bi * t + p) as u32);
                            ids.push(id);
                        }
                    }
                }
                if rows.is_empty() {
                    None
                } else {
                    let hr = h.index_select(&Tensor::new(rows.as_slice(), &self.device)?, 0)?;
                    let logp =
                        candle_nn::ops::log_softmax(&self.aux_action.forward(&hr)?, D::Minus1)?;
                    let tgt = Tensor::new(ids.as_slice(), &self.device)?.unsqueeze(1)?;
                    let picked = logp.gather(&tgt, 1)?;
                    Some((picked.sum_all()? * (-1.0 / rows.len() as f64))?)
                }
            }
            None => None,
        };
        let mut rows = Vec::new();
        let mut ids = Vec::new();
        let mut w = Vec::new();
        for (bi, tg) in targets.iter().enumerate() {
            let wi = weights.get(bi).copied().unwrap_or(1.0);
            for &(p, id) in tg {
                rows.push((bi * t + p) as u32);
                ids.push(id);
                w.push(wi);
            }
        }
        if rows.is_empty() {
            return Err(ModelError::Tensor(
                "loss over a batch without targets".into(),
            ));
        }
        let total: f32 = w.iter().sum();
        let hr = h.index_select(&Tensor::new(rows.as_slice(), &self.device)?, 0)?;
        let logp = candle_nn::ops::log_softmax(&self.logits(&hr)?, D::Minus1)?;
        let tgt = Tensor::new(ids.as_slice(), &self.device)?.unsqueeze(1)?;
        let mut picked = logp.gather(&tgt, 1)?.squeeze(1)?;
        if let (Some(head), Some(spans)) = (&self.copy, copy) {
            picked = self.copy_log_probs(head, h, t, &hr, &picked, targets, spans)?;
        }
        let wt = Tensor::new(w.as_slice(), &self.device)?;
        Ok((
            ((picked * wt)?.sum_all()? * (-1.0 / total.max(1e-9) as f64))?,
            aux,
        ))
    }

    /// The log of the copy mixture at every target row: `h` `[B * t, d]` (all hidden
    /// states), `hr` `[N, d]` the target rows (sequence by sequence, as `targets` lists
    /// them), `picked` `[N]` their vocabulary log-probabilities.
    #[allow(clippy::too_many_arguments)]
    fn copy_log_probs(
        &self,
        head: &CopyHead,
        h: &Tensor,
        t: usize,
        hr: &Tensor,
        picked: &Tensor,
        targets: &[Vec<(usize, u32)>],
        spans: &[CopySpan<'_>],
    ) -> Result<Tensor> {
        let mut parts = Vec::with_capacity(targets.len());
        let mut off = 0;
        for (b, tg) in targets.iter().enumerate() {
            let n = tg.len();
            if n == 0 {
                continue;
            }
            let vocab_lp = picked.narrow(0, off, n)?;
            match spans.get(b) {
                Some(sp) if !sp.ids.is_empty() && sp.start + sp.ids.len() <= t => {
                    let l = sp.ids.len();
                    let keys = h.narrow(0, b * t + sp.start, l)?;
                    let (attn, gate) =
                        self.copy_attention(head, &hr.narrow(0, off, n)?, &keys, true)?;
                    let mask: Vec<f32> = tg
                        .iter()
                        .flat_map(|&(_, id)| sp.ids.iter().map(move |&x| f32::from(x == id)))
                        .collect();
                    let mask = Tensor::from_vec(mask, (n, l), &self.device)?;
                    let p_copy = (attn * mask)?.sum(1)?;
                    let g = gate.squeeze(1)?;
                    let p = ((&g * vocab_lp.exp()?)? + ((1.0 - &g)? * p_copy)?)?;
                    parts.push((p + 1e-12)?.log()?);
                }
                _ => parts.push(vocab_lp),
            }
            off += n;
        }
        Ok(Tensor::cat(&parts, 0)?)
    }

    /// Per-row log-softmax of logits (for tests and diagnostics).
    pub fn log_softmax(logits: &Tensor) -> Result<Tensor> {
        Ok(candle_nn::ops::log_softmax(logits, D::Minus1)?)
    }
}

/// The rows of `seqs` gathered from a padded `[B, t, d]` buffer (sequence `b` at rows
/// `b * t ..`) into the packed layout the rows describe.
fn to_packed(padded: &[f32], seqs: &[SeqRows], t: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0f32; seqs.iter().map(|r| r.len).sum::<usize>() * d];
    for (b, r) in seqs.iter().enumerate() {
        out[r.start * d..(r.start + r.len) * d]
            .copy_from_slice(&padded[b * t * d..(b * t + r.len) * d]);
    }
    out
}

/// The inverse of [`to_packed`]: packed rows back to the padded `[B, t, d]` layout, with
/// zero padding rows (which no loss reads).
fn to_padded(packed: &[f32], seqs: &[SeqRows], t: usize, d: usize) -> Vec<f32> {
    let mut out = vec![0f32; seqs.len() * t * d];
    for (b, r) in seqs.iter().enumerate() {
        out[b * t * d..(b * t + r.len) * d]
            .copy_from_slice(&packed[r.start * d..(r.start + r.len) * d]);
    }
    out
}
