//! The decoder's training pass on the host: the forward pass over packed rows (each
//! sequence's real positions only, no padding) keeping the activations, and the analytic
//! backward pass, with the engine's matrix kernel ([`super::gemm::matmul`]) and the host
//! attention ([`super::attention`]). Pretraining runs the embeddings, the frame encoder and
//! the losses in candle, and the decoder here (the "host pass" of
//! [`super::vla::Vla::loss_copy_host`]).
//!
//! Why: in candle every op of the decoder allocates its output, and its backward allocates
//! a zeroed accumulator per input and adds into it; for this small model those passes and
//! their page faults, not the arithmetic, were most of a pretraining batch. Here each
//! layer is one product per direction over all rows, split across the rayon pool by fixed
//! row chunks.
//!
//! The block is [`super::transformer`]'s pre-LayerNorm block, `x1 = x + Out(Attn(LN1 x))`,
//! `x2 = x1 + Proj(relu(Fc(LN2 x1)))`, then the final norm. Gradients: for `y = x W^T + b`,
//! `dx = dy W`, `dW = dy^T x`, `db = colsum(dy)`; layer norm's
//! `dx = rstd (g w - mean(g w) - x_hat mean(g w x_hat))`, `dw = colsum(g x_hat)`,
//! `db = colsum(g)`; relu passes `g` where its output is positive. Every reduction runs in
//! a fixed order over fixed chunks, so results do not depend on the number of threads.

use rayon::prelude::*;

use super::attention::{self, Probs, SeqRows};
use super::gemm::matmul;
use super::ops::{layer_norm_row_backward, layer_norm_stats};
use super::transformer::Decoder;
use adanav_model::error::{ModelError, Result};

/// Layer-norm epsilon of [`super::transformer`]'s `Norm`.
const EPS: f32 = 1e-5;
/// Rows per parallel task (fixed, so the reductions' order is fixed).
const CHUNK: usize = 64;

fn host(t: &candle_core::Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

/// A dense layer's weights: `w` `[out, in]` as candle stores it, `wt` its transpose.
struct Dense {
    w: Vec<f32>,
    wt: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_out: usize,
}

impl Dense {
    fn new(w: &candle_core::Tensor, b: &candle_core::Tensor) -> Result<Dense> {
        let (n_out, n_in) = w.dims2()?;
        let w = host(w)?;
        let mut wt = vec![0f32; w.len()];
        for o in 0..n_out {
            for i in 0..n_in {
                wt[i * n_out + o] = w[o * n_in + i];
            }
        }
        Ok(Dense {
            w,
            wt,
            b: host(b)?,
            n_in,
            n_out,
        })
    }

    /// `x W^T + b` over all rows of `x`.
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let (ni, no) = (self.n_in, self.n_out);
        let mut out = vec![0f32; x.len() / ni * no];
        out.par_chunks_mut(CHUNK * no)
            .zip(x.par_chunks(CHUNK * ni))
            .for_each(|(o, xi)| {
                matmul(xi, xi.len() / ni, ni, &self.wt, no, o);
                for row in o.chunks_mut(no) {
                    for (v, &bb) in row.iter_mut().zip(&self.b) {
                        *v += bb;
                    }
                }
            });
        out
    }

    /// The gradients `(dx, dW, db)` of `y = x W^T + b` for an output gradient `g`.
    fn backward(&self, g: &[f32], x: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (ni, no) = (self.n_in, self.n_out);
        let rows = x.len() / ni;
        if rows == 0 {
            return (Vec::new(), vec![0f32; no * ni], vec![0f32; no]);
        }
        let mut gx = vec![0f32; rows * ni];
        gx.par_chunks_mut(CHUNK * ni)
            .zip(g.par_chunks(CHUNK * no))
            .for_each(|(o, gi)| matmul(gi, gi.len() / no, no, &self.w, ni, o));
        // dW = g^T x: the transposed gradient's rows, a chunk of output units per task.
        let mut gt = vec![0f32; no * rows];
        for (r, row) in g.chunks(no).enumerate() {
            for (o, &v) in row.iter().enumerate() {
                gt[o * rows + r] = v;
            }
        }
        let mut gw = vec![0f32; no * ni];
        let units = 8;
        gw.par_chunks_mut(units * ni)
            .zip(gt.par_chunks(units * rows))
            .for_each(|(o, gti)| matmul(gti, gti.len() / rows.max(1), rows, x, ni, o));
        (gx, gw, column_sums(g, no))
    }
}

/// Column sums of `[rows, n]`: per fixed chunk, then the chunks in order.
fn column_sums(g: &[f32], n: usize) -> Vec<f32> {
    let parts: Vec<Vec<f32>> = g
        .par_chunks(CHUNK * n)
        .map(|c| {
            let mut acc = vec![0f32; n];
            for row in c.chunks(n) {
                for (a, &v) in acc.iter_mut().zip(row) {
                    *a += v;
                }
            }
            acc
        })
        .collect();
    let mut acc = vec![0f32; n];
    for p in parts {
        for (a, v) in acc.iter_mut().zip(p) {
            *a += v;
        }
    }
    acc
}

/// A layer norm's scale and shift.
struct Norm {
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Norm {
    /// Normalised rows and each row's (mean, rstd).
    fn forward(&self, x: &[f32]) -> (Vec<f32>, Vec<(f32, f32)>) {
        let n = self.w.len();
        let mut y = vec![0f32; x.len()];
        let mut st = vec![(0f32, 0f32); x.len() / n];
        y.par_chunks_mut(CHUNK * n)
            .zip(st.par_chunks_mut(CHUNK))
            .zip(x.par_chunks(CHUNK * n))
            .for_each(|((yc, sc), xc)| {
                for ((dst, s), row) in yc.chunks_mut(n).zip(sc.iter_mut()).zip(xc.chunks(n)) {
                    let (mean, rstd) = layer_norm_stats(row, EPS);
                    for k in 0..n {
                        dst[k] = (row[k] - mean) * rstd * self.w[k] + self.b[k];
                    }
                    *s = (mean, rstd);
                }
            });
        (y, st)
    }

    /// `(dx, dw, db)` for an output gradient `g`.
    fn backward(&self, x: &[f32], st: &[(f32, f32)], g: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let n = self.w.len();
        let mut gx = vec![0f32; x.len()];
        let parts: Vec<(Vec<f32>, Vec<f32>)> = gx
            .par_chunks_mut(CHUNK * n)
            .zip(x.par_chunks(CHUNK * n))
            .zip(g.par_chunks(CHUNK * n))
            .zip(st.par_chunks(CHUNK))
            .map(|(((dc, xc), gc), sc)| {
                let (mut gw, mut gb) = (vec![0f32; n], vec![0f32; n]);
                let mut xhat = vec![0f32; n];
                for (((dst, row), gr), &st) in
                    dc.chunks_mut(n).zip(xc.chunks(n)).zip(gc.chunks(n)).zip(sc)
                {
                    layer_norm_row_backward(row, gr, &self.w, st, &mut xhat, dst, &mut gw, &mut gb);
                }
                (gw, gb)
            })
            .collect();
        let (mut gw, mut gb) = (vec![0f32; n], vec![0f32; n]);
        for (pw, pb) in parts {
            for k in 0..n {
                gw[k] += pw[k];
                gb[k] += pb[k];
            }
        }
        (gx, gw, gb)
    }
}

fn add(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(x, y)| x + y).collect()
}

struct Block {
    ln1: Norm,
    qkv: Dense,
    out: Dense,
    ln2: Norm,
    fc: Dense,
    proj: Dense,
}

/// A copy of a [`Decoder`]'s weights for one training step (taken again after every
/// optimizer step).
pub struct HostDecoder {
    blocks: Vec<Block>,
    ln_f: Norm,
    d: usize,
    n_heads: usize,
}

/// What one block's forward pass keeps for its backward pass.
struct BlockTape {
    x: Vec<f32>,
    st1: Vec<(f32, f32)>,
    n1: Vec<f32>,
    qkv: Vec<f32>,
    probs: Probs,
    att: Vec<f32>,
    x1: Vec<f32>,
    st2: Vec<(f32, f32)>,
    n2: Vec<f32>,
    r: Vec<f32>,
}

/// The activations of a forward pass ([`HostDecoder::forward`]).
pub struct Tape {
    blocks: Vec<BlockTape>,
    xf: Vec<f32>,
    stf: Vec<(f32, f32)>,
    seqs: Vec<SeqRows>,
}

impl HostDecoder {
    /// Copies the decoder's current weights (width `d`).
    pub fn from_decoder(dec: &Decoder) -> Result<HostDecoder> {
        let p = dec.params();
        if p.len() != 12 * dec.n_layers() + 2 {
            return Err(ModelError::Tensor(format!(
                "decoder of {} layers lists {} parameters",
                dec.n_layers(),
                p.len()
            )));
        }
        let norm = |w: &candle_core::Tensor, b: &candle_core::Tensor| -> Result<Norm> {
            Ok(Norm {
                w: host(w)?,
                b: host(b)?,
            })
        };
        let mut blocks = Vec::with_capacity(dec.n_layers());
        for c in p[..12 * dec.n_layers()].chunks(12) {
            blocks.push(Block {
                ln1: norm(c[0], c[1])?,
                qkv: Dense::new(c[2], c[3])?,
                out: Dense::new(c[4], c[5])?,
                ln2: norm(c[6], c[7])?,
                fc: Dense::new(c[8], c[9])?,
                proj: Dense::new(c[10], c[11])?,
            });
        }
        let n = p.len();
        let ln_f = norm(p[n - 2], p[n - 1])?;
        let d = ln_f.w.len();
        Ok(HostDecoder {
            blocks,
            ln_f,
            d,
            n_heads: dec.n_heads(),
        })
    }

    /// Width of the rows.
    pub fn width(&self) -> usize {
        self.d
    }

    /// The decoder over packed rows `x` `[rows, d]` (embeddings with positions added) whose
    /// sequences are `seqs`: the hidden states `[rows, d]` after the final norm, and the
    /// activations for [`HostDecoder::backward`].
    pub fn forward(&self, x: &[f32], seqs: &[SeqRows]) -> Result<(Vec<f32>, Tape)> {
        let d = self.d;
        if !x.len().is_multiple_of(d) {
            return Err(ModelError::Tensor(format!(
                "{} values are not rows of {d}",
                x.len()
            )));
        }
        let mut tapes = Vec::with_capacity(self.blocks.len());
        let mut h = x.to_vec();
        for b in &self.blocks {
            let (n1, st1) = b.ln1.forward(&h);
            let qkv = b.qkv.forward(&n1);
            let (att, probs) =
                attention::forward(&qkv, d, self.n_heads, seqs).map_err(ModelError::Tensor)?;
            let x1 = add(&h, &b.out.forward(&att));
            let (n2, st2) = b.ln2.forward(&x1);
            let mut r = b.fc.forward(&n2);
            for v in r.iter_mut() {
                *v = v.max(0.0);
            }
            let x2 = add(&x1, &b.proj.forward(&r));
            tapes.push(BlockTape {
                x: std::mem::replace(&mut h, x2),
                st1,
                n1,
                qkv,
                probs,
                att,
                x1,
                st2,
                n2,
                r,
            });
        }
        let (y, stf) = self.ln_f.forward(&h);
        Ok((
            y,
            Tape {
                blocks: tapes,
                xf: h,
                stf,
                seqs: seqs.to_vec(),
            },
        ))
    }

    /// The backward pass for a gradient `gh` `[rows, d]` with respect to the hidden
    /// states: the gradient with respect to `x`, and the parameters' gradients in the
    /// order of [`Decoder::params`].
    pub fn backward(&self, tape: &Tape, gh: &[f32]) -> Result<(Vec<f32>, Vec<Vec<f32>>)> {
        let d = self.d;
        if gh.len() != tape.xf.len() {
            return Err(ModelError::Tensor(format!(
                "a gradient of {} values for {} hidden values",
                gh.len(),
                tape.xf.len()
            )));
        }
        let (mut g, gwf, gbf) = self.ln_f.backward(&tape.xf, &tape.stf, gh);
        let mut per_block: Vec<Vec<Vec<f32>>> = Vec::with_capacity(self.blocks.len());
        for (b, t) in self.blocks.iter().zip(&tape.blocks).rev() {
            let (mut gr, gwp, gbp) = b.proj.backward(&g, &t.r);
            for (v, &r) in gr.iter_mut().zip(&t.r) {
                if r <= 0.0 {
                    *v = 0.0;
                }
            }
            let (gn2, gwfc, gbfc) = b.fc.backward(&gr, &t.n2);
            let (gx1, gw2, gb2) = b.ln2.backward(&t.x1, &t.st2, &gn2);
            let g1 = add(&g, &gx1);
            let (gatt, gwo, gbo) = b.out.backward(&g1, &t.att);
            let gqkv = attention::backward(&t.qkv, &gatt, &t.probs, d, self.n_heads, &tape.seqs)
                .map_err(ModelError::Tensor)?;
            let (gn1, gwq, gbq) = b.qkv.backward(&gqkv, &t.n1);
            let (gx0, gw1, gb1) = b.ln1.backward(&t.x, &t.st1, &gn1);
            g = add(&g1, &gx0);
            per_block.push(vec![
                gw1, gb1, gwq, gbq, gwo, gbo, gw2, gb2, gwfc, gbfc, gwp, gbp,
            ]);
        }
        per_block.reverse();
        let mut grads: Vec<Vec<f32>> = per_block.into_iter().flatten().collect();
        grads.push(gwf);
        grads.push(gbf);
        Ok((g, grads))
    }
}
