//! The embedded model's inference engine: the same network as [`super::vla::Vla`] (token,
//! position, time and slot embeddings, the pre-LayerNorm decoder of
//! [`super::transformer`], the tied output head and the copy head), computed in plain Rust
//! over host buffers instead of candle tensors, for many slots at once.
//!
//! Why a second implementation of one function: the network is tiny (d = 96, 3 layers),
//! so candle's per-op cost (an allocation and a dispatch per op, a fresh cache tensor per
//! decoded token) outweighed the arithmetic. Here
//!
//! - every slot of a call is one *segment* of rows, and all segments' rows go through each
//!   dense layer as one matrix product (the ragged layout: no padding, no mask), while
//!   attention runs per segment over that slot's own key/value cache;
//! - a slot's cache keeps the prompt prefix that does not change between calls
//!   (`<bos> instruction <mem> memory`): a call computes only the rows after it
//!   ([`SeqCache::sync_prefix`]);
//! - buffers are reused across layers and calls.
//!
//! Numerics: the dense kernel accumulates every output element as one fused multiply-add
//! chain in input order, so a row's result does not depend on which other rows share the
//! product (batching changes no bits), nor on the SIMD width. It differs from candle's
//! `gemm` in the last bits (its blocking orders the sums differently), so logits agree with
//! [`super::vla::Vla::generate_copy`] to a stated tolerance, checked by tests on the
//! committed checkpoints. Layer norm, softmax and the embedding sums follow the candle
//! path's order.

use candle_core::cpu::kernels::VecOps;

use super::gemm::fmadd;
pub use super::gemm::matmul;
use candle_core::Tensor;

use super::checkpoint::LoadedVla;
use super::vla::{time_bucket, Piece};
use adanav_model::error::{ModelError, Result};

/// A fully connected layer, its weight transposed to `[in, out]` row-major.
#[derive(Debug, Clone)]
struct Linear {
    wt: Vec<f32>,
    b: Vec<f32>,
    k: usize,
    n: usize,
}

impl Linear {
    /// `out[m, n] = x[m, k] W^T + b`.
    fn forward(&self, x: &[f32], m: usize, out: &mut Vec<f32>) {
        out.resize(m * self.n, 0.0);
        matmul(x, m, self.k, &self.wt, self.n, out);
        for row in out.chunks_exact_mut(self.n) {
            for (o, &b) in row.iter_mut().zip(&self.b) {
                *o += b;
            }
        }
    }

    fn flops(&self, m: usize) -> u64 {
        2 * (m * self.k * self.n) as u64
    }
}

#[derive(Debug, Clone)]
struct Norm {
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Norm {
    /// Layer norm of every row (eps 1e-5), the arithmetic of [`super::ops::layer_norm`].
    fn forward(&self, x: &[f32], out: &mut Vec<f32>) {
        let n = self.w.len();
        out.resize(x.len(), 0.0);
        for (row, dst) in x.chunks_exact(n).zip(out.chunks_exact_mut(n)) {
            let nf = n as f32;
            let mean = row.iter().sum::<f32>() / nf;
            let var = row.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / nf;
            let rstd = 1.0 / (var + 1e-5).sqrt();
            for k in 0..n {
                dst[k] = (row[k] - mean) * rstd * self.w[k] + self.b[k];
            }
        }
    }
}

#[derive(Debug, Clone)]
struct Layer {
    ln1: Norm,
    qkv: Linear,
    out: Linear,
    ln2: Norm,
    fc: Linear,
    proj: Linear,
}

/// The frame encoder of [`super::vision::FrameEncoder`] on the host.
#[derive(Debug, Clone)]
struct Vision {
    cfg: super::config::VlaConfig,
    patch1: Linear,
    patch2: Linear,
    cur_proj: Linear,
    hist_proj: Linear,
    cur_pos: Vec<f32>,
    hist_pos: Vec<f32>,
}

/// One frame's visual tokens and the UAR block's observation features.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodedFrame {
    /// Current-frame tokens, `[current_tokens, d]`.
    pub current: Vec<f32>,
    /// History-frame tokens, `[history_tokens, d]`.
    pub history: Vec<f32>,
    /// The mean of the current-frame tokens, `[d]`.
    pub features: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Copy {
    query: Linear,
    gate_w: Vec<f32>,
    gate_b: f32,
}

/// One slot's key/value cache: per layer, the keys of every position decoded so far,
/// transposed (`[d, cap]`: a query's scores over all positions are then sums of contiguous
/// rows, with no per-position horizontal sum) and the values (`[len, d]`, heads side by
/// side); the token ids of the cached prefix and the final hidden states of its positions
/// (the copy head's source).
#[derive(Debug, Clone, Default)]
pub struct SeqCache {
    kt: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    cap: usize,
    len: usize,
    prefix: Vec<u32>,
    prefix_hidden: Vec<f32>,
}

impl SeqCache {
    /// Positions cached.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Keeps the first `len` positions.
    fn truncate(&mut self, len: usize, d: usize) {
        for t in self.v.iter_mut() {
            t.truncate(len * d);
        }
        self.len = self.len.min(len);
    }

    /// Drops everything after the cached prefix (the rows of the last call).
    pub fn rewind(&mut self, d: usize) {
        let p = self.prefix.len();
        self.truncate(p, d);
    }

    /// Makes the cache hold exactly the text prefix `ids` (positions `0..ids.len()`):
    /// keeps the longest common prefix with what it holds and returns the ids still to run
    /// (their first position is the cache's length).
    pub fn sync_prefix(&mut self, ids: &[u32], d: usize) -> Vec<u32> {
        let common = self
            .prefix
            .iter()
            .zip(ids)
            .take_while(|(a, b)| a == b)
            .count()
            .min(self.len);
        self.truncate(common, d);
        self.prefix.truncate(common);
        self.prefix_hidden.truncate(common * d);
        ids[common..].to_vec()
    }

    /// Final hidden states of cached prefix positions `start..start + n`, `[n, d]`.
    pub fn prefix_hidden(&self, start: usize, n: usize, d: usize) -> Option<&[f32]> {
        self.prefix_hidden.get(start * d..(start + n) * d)
    }
}

/// The visual tokens a prompt's pieces index, on the host: the current frame's
/// `[current_tokens, d]` and each history frame's `[history_tokens, d]`.
#[derive(Debug, Clone, Copy)]
pub struct HostFrames<'a> {
    /// Current-frame tokens.
    pub current: &'a [f32],
    /// History-frame tokens, by frame index.
    pub history: &'a [&'a [f32]],
}

/// Rows to run for one slot: embedded inputs `x` (`[t, d]`, positions added) appended
/// after what `cache` holds. `prefix_ids`: the rows are prefix text with these ids, to
/// keep in the cache with their final hidden states.
#[derive(Debug)]
pub struct Segment<'a> {
    /// The slot's cache.
    pub cache: &'a mut SeqCache,
    /// Embedded rows, `[t, d]`.
    pub x: Vec<f32>,
    /// Set when the rows extend the cached prefix.
    pub prefix_ids: Option<Vec<u32>>,
}

/// Reused buffers of [`Engine::forward`].
#[derive(Debug, Default)]
pub struct Scratch {
    h: Vec<f32>,
    qkv: Vec<f32>,
    y: Vec<f32>,
    o: Vec<f32>,
    m: Vec<f32>,
    scores: Vec<f32>,
}

/// The network's weights on the host, ready for batched inference.
#[derive(Debug)]
pub struct Engine {
    d: usize,
    heads: usize,
    vocab: usize,
    max_seq: usize,
    cur_n: usize,
    hist_n: usize,
    tok_emb: Vec<f32>,
    /// The output head, `tok_emb^T` as a `[d, vocab]` layer without bias.
    head: Linear,
    pos_emb: Vec<f32>,
    time_emb: Vec<f32>,
    slot_emb: Vec<f32>,
    slot_rows: usize,
    layers: Vec<Layer>,
    ln_f: Norm,
    copy: Option<Copy>,
    vision: Vision,
}

thread_local! {
    /// FLOPs this thread's engine work ran (every engine on the thread adds to it).
    static FLOPS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

fn host(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

/// `[rows, cols]` row-major to `[cols, rows]`.
fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0f32; w.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = w[r * cols + c];
        }
    }
    t
}

impl Engine {
    /// Copies `net`'s weights (they are read once: later changes to the varmap are not
    /// seen).
    pub fn new(net: &LoadedVla) -> Result<Engine> {
        let data = net
            .varmap
            .data()
            .lock()
            .map_err(|_| ModelError::Tensor("the weights' lock is poisoned".into()))?;
        let get = |name: &str| -> Result<(Vec<f32>, Vec<usize>)> {
            let v = data.get(name).ok_or_else(|| {
                ModelError::Tensor(format!("the checkpoint has no variable {name}"))
            })?;
            Ok((host(v.as_tensor())?, v.as_tensor().dims().to_vec()))
        };
        let linear = |name: &str| -> Result<Linear> {
            let (w, dims) = get(&format!("{name}.weight"))?;
            let (b, _) = get(&format!("{name}.bias"))?;
            let (n, k) = (dims[0], dims[1]);
            Ok(Linear {
                wt: transpose(&w, n, k),
                b,
                k,
                n,
            })
        };
        let norm = |name: &str| -> Result<Norm> {
            Ok(Norm {
                w: get(&format!("{name}.weight"))?.0,
                b: get(&format!("{name}.bias"))?.0,
            })
        };
        let cfg = net.vla.config();
        let d = cfg.d_model;
        let layers = (0..cfg.n_layers)
            .map(|i| {
                let p = format!("decoder.block{i}");
                Ok(Layer {
                    ln1: norm(&format!("{p}.ln1"))?,
                    qkv: linear(&format!("{p}.attn.qkv"))?,
                    out: linear(&format!("{p}.attn.out"))?,
                    ln2: norm(&format!("{p}.ln2"))?,
                    fc: linear(&format!("{p}.mlp.fc"))?,
                    proj: linear(&format!("{p}.mlp.proj"))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let (tok_emb, tdims) = get("tok_emb")?;
        let vocab = tdims[0];
        let (slot_emb, sdims) = get("slot_emb")?;
        let copy = if cfg.copy_head {
            Some(Copy {
                query: linear("copy.query")?,
                gate_w: get("copy.gate.weight")?.0,
                gate_b: get("copy.gate.bias")?.0.first().copied().unwrap_or(0.0),
            })
        } else {
            None
        };
        let vision = Vision {
            cfg: cfg.clone(),
            patch1: linear("vision.patch1")?,
            patch2: linear("vision.patch2")?,
            cur_proj: linear("vision.cur_proj")?,
            hist_proj: linear("vision.hist_proj")?,
            cur_pos: get("vision.cur_pos")?.0,
            hist_pos: get("vision.hist_pos")?.0,
        };
        Ok(Engine {
            vision,
            d,
            heads: cfg.n_heads,
            vocab,
            max_seq: cfg.max_seq,
            cur_n: cfg.current_tokens(),
            hist_n: cfg.history_tokens(),
            head: Linear {
                wt: transpose(&tok_emb, vocab, d),
                b: vec![0.0; vocab],
                k: d,
                n: vocab,
            },
            tok_emb,
            pos_emb: get("pos_emb")?.0,
            time_emb: get("time_emb")?.0,
            slot_emb,
            slot_rows: sdims[0],
            layers,
            ln_f: norm("decoder.ln_f")?,
            copy,
        })
    }

    /// Encodes `frames` in one batch: the patch MLP over all their cells, then each frame's
    /// pooled grids and projections, as [`super::vision::FrameEncoder::forward`] computes
    /// them (pooling sums each block's columns, then its rows).
    pub fn encode(&self, frames: &[&adanav_model::sim_env::RgbFrame]) -> Result<Vec<EncodedFrame>> {
        let v = &self.vision;
        let x = super::vision::patches(&v.cfg, frames)?;
        let p = v.cfg.patch;
        let (gw, gh) = (
            v.cfg.image_width as usize / p,
            v.cfg.image_height as usize / p,
        );
        let cells = gw * gh;
        let rows = frames.len() * cells;
        let (mut h1, mut fmap) = (Vec::new(), Vec::new());
        v.patch1.forward(&x, rows, &mut h1);
        for a in h1.iter_mut() {
            *a = a.max(0.0);
        }
        v.patch2.forward(&h1, rows, &mut fmap);
        for a in fmap.iter_mut() {
            *a = a.max(0.0);
        }
        let c = v.patch2.n;
        let d = self.d;
        let tokens = |frame: &[f32], grid: usize, proj: &Linear, pos: &[f32]| -> Vec<f32> {
            let (ky, kx) = (gh / grid, gw / grid);
            let scale = (1.0 / (ky * kx) as f64) as f32;
            let mut pooled = vec![0f32; grid * grid * c];
            for gy in 0..grid {
                for gx in 0..grid {
                    let dst = &mut pooled[(gy * grid + gx) * c..(gy * grid + gx + 1) * c];
                    for dy in 0..ky {
                        let mut inner = vec![0f32; c];
                        for dx in 0..kx {
                            let cell = (gy * ky + dy) * gw + gx * kx + dx;
                            for (a, &f) in inner.iter_mut().zip(&frame[cell * c..(cell + 1) * c]) {
                                *a += f;
                            }
                        }
                        for (a, b) in dst.iter_mut().zip(&inner) {
                            *a += b;
                        }
                    }
                    for a in dst.iter_mut() {
                        *a *= scale;
                    }
                }
            }
            let mut t = Vec::new();
            proj.forward(&pooled, grid * grid, &mut t);
            for (a, &q) in t.iter_mut().zip(pos) {
                *a += q;
            }
            t
        };
        let (cg, hg) = (v.cfg.current_grid, v.cfg.history_grid);
        let out: Vec<EncodedFrame> = fmap
            .chunks_exact(cells * c)
            .map(|frame| {
                let current = tokens(frame, cg, &v.cur_proj, &v.cur_pos);
                let history = tokens(frame, hg, &v.hist_proj, &v.hist_pos);
                let n = (cg * cg) as f32;
                let mut features = vec![0f32; d];
                for row in current.chunks_exact(d) {
                    for (a, b) in features.iter_mut().zip(row) {
                        *a += b;
                    }
                }
                for a in features.iter_mut() {
                    *a /= n;
                }
                EncodedFrame {
                    current,
                    history,
                    features,
                }
            })
            .collect();
        let pooled = (cg * cg + hg * hg) * c;
        self.count(
            v.patch1.flops(rows)
                + v.patch2.flops(rows)
                + (frames.len() * (2 * cells * c)) as u64
                + v.cur_proj.flops(cg * cg) * frames.len() as u64
                + v.hist_proj.flops(hg * hg) * frames.len() as u64
                + pooled as u64,
        );
        Ok(out)
    }

    /// Model width.
    pub fn d(&self) -> usize {
        self.d
    }

    /// Vocabulary size.
    pub fn vocab(&self) -> usize {
        self.vocab
    }

    /// Whether the network has a copy head.
    pub fn has_copy_head(&self) -> bool {
        self.copy.is_some()
    }

    /// Floating-point operations of the products, attention and heads this thread ran so
    /// far (a multiply-add counts two); differences between two reads on one thread are
    /// that thread's work in between.
    pub fn thread_flops() -> u64 {
        FLOPS.with(|f| f.get())
    }

    fn count(&self, f: u64) {
        FLOPS.with(|c| c.set(c.get() + f));
    }

    /// Embeds `pieces` at positions `offset..`, appending `[t, d]` rows to `out`; the sum
    /// `((token or visual row + time row) + slot row) + position row` of
    /// [`super::vla::Vla::embed`]. Returns the rows added.
    pub fn embed(
        &self,
        pieces: &[Piece],
        frames: &HostFrames<'_>,
        offset: usize,
        out: &mut Vec<f32>,
    ) -> Result<usize> {
        let d = self.d;
        let mut pos = offset;
        let mut push = |src: &[f32], time: usize, slot: usize, pos: usize| {
            let (tr, sr, pr) = (
                &self.time_emb[time * d..(time + 1) * d],
                &self.slot_emb[slot * d..(slot + 1) * d],
                &self.pos_emb[pos * d..(pos + 1) * d],
            );
            for k in 0..d {
                out.push(((src[k] + tr[k]) + sr[k]) + pr[k]);
            }
        };
        let too_long = |n: usize| {
            ModelError::Config {
            field: "max_seq",
            problem: format!(
                "a sequence of {n} positions exceeds max_seq = {}: shorten the instruction or the reasoning memory",
                self.max_seq
            ),
        }
        };
        for p in pieces {
            let n = match p {
                Piece::Text(ids) => ids.len(),
                Piece::Current { .. } => self.cur_n,
                Piece::History { .. } => self.hist_n,
            };
            if pos + n > self.max_seq {
                return Err(too_long(pos + n));
            }
            match p {
                Piece::Text(ids) => {
                    for &id in ids {
                        let id = id as usize;
                        if id >= self.vocab {
                            return Err(ModelError::Tokenizer(format!(
                                "token id {id} outside the vocabulary of {}",
                                self.vocab
                            )));
                        }
                        push(&self.tok_emb[id * d..(id + 1) * d], 0, 0, pos);
                        pos += 1;
                    }
                }
                Piece::Current { frame, step } => {
                    if *frame != 0 || frames.current.len() != self.cur_n * d {
                        return Err(ModelError::Tensor(format!(
                            "piece references current frame {frame} of a batch of one"
                        )));
                    }
                    let t = 1 + time_bucket(*step);
                    for j in 0..self.cur_n {
                        push(&frames.current[j * d..(j + 1) * d], t, 0, pos);
                        pos += 1;
                    }
                }
                Piece::History { frame, step, slot } => {
                    let src = frames.history.get(*frame).ok_or_else(|| {
                        ModelError::Tensor(format!(
                            "piece references frame {frame} of a batch of {}",
                            frames.history.len()
                        ))
                    })?;
                    let t = 1 + time_bucket(*step);
                    let s = 1 + (*slot).min(self.slot_rows - 2);
                    for j in 0..self.hist_n {
                        push(&src[j * d..(j + 1) * d], t, s, pos);
                        pos += 1;
                    }
                }
            }
        }
        Ok(pos - offset)
    }

    /// Runs every segment's rows through the decoder (all rows in one product per dense
    /// layer, attention per segment over its cache, which the rows are appended to) and
    /// returns the final hidden states of all rows, `[sum t, d]`, in segment order.
    pub fn forward(&self, segs: &mut [Segment<'_>], s: &mut Scratch) -> Result<Vec<f32>> {
        let d = self.d;
        let rows: usize = segs.iter().map(|g| g.x.len() / d).sum();
        let mut x = Vec::with_capacity(rows * d);
        for g in segs.iter_mut() {
            if g.cache.kt.len() != self.layers.len() || g.cache.cap != self.max_seq {
                *g.cache = SeqCache {
                    kt: vec![vec![0.0; d * self.max_seq]; self.layers.len()],
                    v: vec![Vec::new(); self.layers.len()],
                    cap: self.max_seq,
                    ..SeqCache::default()
                };
            }
            let t = g.x.len() / d;
            if g.cache.len + t > self.max_seq {
                return Err(ModelError::Config {
                    field: "max_seq",
                    problem: format!(
                        "a sequence of {} positions exceeds max_seq = {}",
                        g.cache.len + t,
                        self.max_seq
                    ),
                });
            }
            x.extend_from_slice(&g.x);
        }
        let mut flops = 0u64;
        for (li, layer) in self.layers.iter().enumerate() {
            layer.ln1.forward(&x, &mut s.h);
            layer.qkv.forward(&s.h, rows, &mut s.qkv);
            flops += layer.qkv.flops(rows);
            s.y.resize(rows * d, 0.0);
            let mut r0 = 0;
            for g in segs.iter_mut() {
                let t = g.x.len() / d;
                flops += self.attend(g.cache, li, &s.qkv, r0, t, &mut s.y, &mut s.scores);
                r0 += t;
            }
            layer.out.forward(&s.y, rows, &mut s.o);
            flops += layer.out.flops(rows);
            for (a, b) in x.iter_mut().zip(&s.o) {
                *a += b;
            }
            layer.ln2.forward(&x, &mut s.h);
            layer.fc.forward(&s.h, rows, &mut s.m);
            for v in s.m.iter_mut() {
                *v = v.max(0.0);
            }
            layer.proj.forward(&s.m, rows, &mut s.o);
            flops += layer.fc.flops(rows) + layer.proj.flops(rows);
            for (a, b) in x.iter_mut().zip(&s.o) {
                *a += b;
            }
        }
        let mut out = Vec::new();
        self.ln_f.forward(&x, &mut out);
        let mut r0 = 0;
        for g in segs.iter_mut() {
            let t = g.x.len() / d;
            g.cache.len += t;
            if let Some(ids) = g.prefix_ids.take() {
                g.cache.prefix.extend_from_slice(&ids);
                g.cache
                    .prefix_hidden
                    .extend_from_slice(&out[r0 * d..(r0 + t) * d]);
            }
            r0 += t;
        }
        self.count(flops);
        Ok(out)
    }

    /// Attention of the `t` new rows at `r0..` of `qkv` (`[rows, 3d]`: q, k, v) for layer
    /// `li`: appends their keys and values to `cache`, attends causally over everything
    /// cached and writes the heads' outputs to `y[r0..r0 + t]`. Returns the FLOPs.
    #[allow(clippy::too_many_arguments)]
    fn attend(
        &self,
        cache: &mut SeqCache,
        li: usize,
        qkv: &[f32],
        r0: usize,
        t: usize,
        y: &mut [f32],
        scores: &mut Vec<f32>,
    ) -> u64 {
        let d = self.d;
        let hd = d / self.heads;
        let off = cache.len;
        let cap = cache.cap;
        {
            let (kt, vc) = (&mut cache.kt[li], &mut cache.v[li]);
            for i in 0..t {
                let row = &qkv[(r0 + i) * 3 * d..(r0 + i + 1) * 3 * d];
                for (c, &k) in row[d..2 * d].iter().enumerate() {
                    kt[c * cap + off + i] = k;
                }
                vc.extend_from_slice(&row[2 * d..3 * d]);
            }
        }
        let scale = (1.0 / (hd as f64).sqrt()) as f32;
        let (kt, vc) = (&cache.kt[li], &cache.v[li]);
        let args = AttendArgs {
            qkv,
            kt,
            cap,
            vc,
            r0,
            t,
            off,
            d,
            heads: self.heads,
            scale,
        };
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F.
                unsafe { attend_avx512(&args, y, scores) };
                return args.flops();
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: the CPU has AVX2 and FMA.
                unsafe { attend_avx2(&args, y, scores) };
                return args.flops();
            }
        }
        attend_rows::<false>(&args, y, scores);
        args.flops()
    }

    /// Vocabulary logits of hidden rows `h` (`[m, d]`): `[m, vocab]`.
    pub fn logits(&self, h: &[f32]) -> Vec<f32> {
        let m = h.len() / self.d;
        let mut out = vec![0f32; m * self.vocab];
        matmul(h, m, self.d, &self.head.wt, self.vocab, &mut out);
        self.count(self.head.flops(m));
        out
    }

    /// The log of the copy mixture (see [`super::vla`]) at hidden row `h` over the source's
    /// final hidden states `keys` (`[L, d]`) with ids `ids`, from the vocabulary `logits`;
    /// `None` without a copy head.
    pub fn copy_mixture(
        &self,
        h: &[f32],
        keys: &[f32],
        ids: &[u32],
        logits: &[f32],
    ) -> Option<Vec<f32>> {
        let c = self.copy.as_ref()?;
        let d = self.d;
        let mut q = Vec::new();
        c.query.forward(h, 1, &mut q);
        let scale = (1.0 / (d as f64).sqrt()) as f32;
        let mut attn: Vec<f32> = keys.chunks_exact(d).map(|k| dot(&q, k) * scale).collect();
        softmax_in_place(&mut attn);
        let z = c.gate_w.iter().zip(h).fold(0f32, |a, (w, x)| a + w * x) + c.gate_b;
        let g = 1.0 / (1.0 + (-z).exp());
        self.count(c.query.flops(1) + 4 * keys.len() as u64 + 2 * d as u64);
        let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let zsum: f32 = logits.iter().map(|l| (l - m).exp()).sum();
        let mut p: Vec<f32> = logits.iter().map(|l| g * (l - m).exp() / zsum).collect();
        for (a, &id) in attn.iter().zip(ids) {
            if let Some(slot) = p.get_mut(id as usize) {
                *slot += (1.0 - g) * a;
            }
        }
        Some(p.into_iter().map(|x| x.max(1e-30).ln()).collect())
    }
}

/// The operands of one segment's attention in one layer.
struct AttendArgs<'a> {
    /// `[rows, 3d]`: q, k, v of every row of the forward pass.
    qkv: &'a [f32],
    /// The segment's cached keys (`[d, cap]`) and values (`[len, d]`), its new rows
    /// included.
    kt: &'a [f32],
    cap: usize,
    vc: &'a [f32],
    /// The segment's first row in `qkv`, its rows, and the positions cached before them.
    r0: usize,
    t: usize,
    off: usize,
    d: usize,
    heads: usize,
    scale: f32,
}

impl AttendArgs<'_> {
    fn flops(&self) -> u64 {
        let hd = self.d / self.heads;
        (0..self.t)
            .map(|i| 4 * ((self.off + i + 1) * hd * self.heads) as u64)
            .sum()
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn attend_avx512(a: &AttendArgs<'_>, y: &mut [f32], scores: &mut Vec<f32>) {
    attend_rows::<true>(a, y, scores);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn attend_avx2(a: &AttendArgs<'_>, y: &mut [f32], scores: &mut Vec<f32>) {
    attend_rows::<true>(a, y, scores);
}

/// Causal attention of the segment's new rows, head by head: scores over positions
/// `0..=off + i`, softmax, the weighted sum of values into `y`.
#[inline(always)]
fn attend_rows<const FMA: bool>(a: &AttendArgs<'_>, y: &mut [f32], scores: &mut Vec<f32>) {
    let d = a.d;
    let hd = d / a.heads;
    for i in 0..a.t {
        let n = a.off + i + 1;
        let q = &a.qkv[(a.r0 + i) * 3 * d..(a.r0 + i) * 3 * d + d];
        let yr = &mut y[(a.r0 + i) * d..(a.r0 + i + 1) * d];
        for h in 0..a.heads {
            let qh = &q[h * hd..(h + 1) * hd];
            scores.clear();
            scores.resize(n, 0.0);
            // scores[j] = sum_c q[c] k[c, j], one multiply-add chain per position.
            for (c, &qc) in qh.iter().enumerate() {
                let row = &a.kt[(h * hd + c) * a.cap..(h * hd + c) * a.cap + n];
                for (s, &k) in scores.iter_mut().zip(row) {
                    *s = fmadd::<FMA>(qc, k, *s);
                }
            }
            for s in scores.iter_mut() {
                *s *= a.scale;
            }
            softmax_in_place(scores);
            let yh = &mut yr[h * hd..(h + 1) * hd];
            yh.fill(0.0);
            for (j, &p) in scores.iter().enumerate() {
                let vj = &a.vc[j * d + h * hd..j * d + (h + 1) * hd];
                for (acc, &v) in yh.iter_mut().zip(vj) {
                    *acc = fmadd::<FMA>(p, v, *acc);
                }
            }
        }
    }
}

/// Dot product with sixteen lane accumulators in a fixed order (so any SIMD width gives the
/// same bits).
#[inline(always)]
fn dot_impl<const FMA: bool>(a: &[f32], b: &[f32]) -> f32 {
    const L: usize = 16;
    let mut acc = [0f32; L];
    let (ca, cb) = (a.chunks_exact(L), b.chunks_exact(L));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..L {
            acc[l] = fmadd::<FMA>(x[l], y[l], acc[l]);
        }
    }
    let mut w = L;
    while w > 1 {
        w /= 2;
        for l in 0..w {
            acc[l] += acc[l + w];
        }
    }
    let mut s = acc[0];
    for (x, y) in ra.iter().zip(rb) {
        s = fmadd::<FMA>(*x, *y, s);
    }
    s
}

/// [`dot_impl`] with the CPU's fused multiply-add where it has one.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has FMA.
            return unsafe { dot_fma(a, b) };
        }
    }
    dot_impl::<false>(a, b)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_fma(a: &[f32], b: &[f32]) -> f32 {
    dot_impl::<true>(a, b)
}

/// Softmax of a row in place, with candle's vectorised max and sum (the arithmetic of
/// [`super::ops::softmax_last_dim_inference`]).
fn softmax_in_place(row: &mut [f32]) {
    let n = row.len();
    if n == 0 {
        return;
    }
    let mut max = f32::NEG_INFINITY;
    // SAFETY: `row` holds `n` > 0 elements and `max` is a valid f32.
    unsafe { <f32 as VecOps>::vec_reduce_max(row.as_ptr(), &mut max, n) };
    for v in row.iter_mut() {
        *v = (*v - max).exp();
    }
    let mut sum = 0f32;
    // SAFETY: as above.
    unsafe { <f32 as VecOps>::vec_reduce_sum(row.as_ptr(), &mut sum, n) };
    for v in row.iter_mut() {
        *v /= sum;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softmax_sums_to_one_and_dot_is_exact_on_small_integers() {
        let mut r = vec![1.0, 2.0, 3.0];
        softmax_in_place(&mut r);
        assert!((r.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(r[2] > r[1] && r[1] > r[0]);
        let a: Vec<f32> = (0..19).map(|i| i as f32).collect();
        let b: Vec<f32> = (0..19).map(|i| (i % 3) as f32).collect();
        let want: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert_eq!(dot(&a, &b), want);
    }
}
