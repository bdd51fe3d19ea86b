//! Causal multi-head self-attention on the host, forward and backward, for the decoder's
//! training pass ([`super::train_decoder`]). Inputs are the packed projections of the
//! `qkv` layer, rows `[3 d]` (queries, keys, values, each `[H, hd]` head-major), in a
//! row-major buffer where each sequence occupies `len` consecutive rows from `start`.
//!
//! Why not candle ops: composed from them, attention builds five `[B, H, T, T]` tensors per
//! layer (scores, scaled, masked, softmax and their gradients), and candle's backward
//! allocates a zeroed accumulator and adds into it for every one; in a pretraining profile
//! those passes, their page faults and the per-head products were most of a batch. Here
//! only the causal lower triangle of the probabilities is kept, of real positions only.
//!
//! Per sequence and head, with `L` positions, `S = Q K^T / sqrt(hd)` over `j <= i`,
//! `P = softmax(S)` by rows, `Y = P V`; backward (the standard attention gradient):
//! `dP = dY V^T`, `dS = P * (dP - rowsum(dP * P))`, `dQ = dS K / sqrt(hd)`,
//! `dK = dS^T Q / sqrt(hd)`, `dV = P^T dY`.
//!
//! Sequences run in parallel on the rayon pool, each computed alone in a fixed order, so
//! results do not depend on the number of threads.

use rayon::prelude::*;

/// A sequence's rows in a packed buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeqRows {
    /// First row.
    pub start: usize,
    /// Number of rows.
    pub len: usize,
}

/// `y[j] += a * x[j]` over the shorter of the two.
#[inline]
fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (yy, &xx) in y.iter_mut().zip(x) {
        *yy += a * xx;
    }
}

/// One sequence's head `h` of `qkv` rows (`[L, 3 d]`) gathered into `[L, hd]` blocks q,
/// k, v and the transposed `[hd, L]` kt, vt.
struct Head {
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    kt: Vec<f32>,
    vt: Vec<f32>,
}

impl Head {
    fn gather(qkv: &[f32], l: usize, d: usize, hd: usize, h: usize) -> Head {
        let mut q = vec![0f32; l * hd];
        let mut k = vec![0f32; l * hd];
        let mut v = vec![0f32; l * hd];
        let mut kt = vec![0f32; hd * l];
        let mut vt = vec![0f32; hd * l];
        for i in 0..l {
            let row = &qkv[i * 3 * d..(i + 1) * 3 * d];
            q[i * hd..(i + 1) * hd].copy_from_slice(&row[h * hd..(h + 1) * hd]);
            k[i * hd..(i + 1) * hd].copy_from_slice(&row[d + h * hd..d + (h + 1) * hd]);
            v[i * hd..(i + 1) * hd].copy_from_slice(&row[2 * d + h * hd..2 * d + (h + 1) * hd]);
            for c in 0..hd {
                kt[c * l + i] = row[d + h * hd + c];
                vt[c * l + i] = row[2 * d + h * hd + c];
            }
        }
        Head { q, k, v, kt, vt }
    }
}

/// The attention probabilities of a forward pass, per sequence `H` blocks of `L x L` (the
/// lower triangle is used), kept for the backward pass.
#[derive(Debug, Clone, Default)]
pub struct Probs(Vec<Vec<f32>>);

/// Splits `buf` (rows of `width`) into the disjoint row ranges of `seqs`, in order; the
/// ranges must be increasing and non-overlapping (checked by the callers' construction).
fn split_rows<'a>(mut buf: &'a mut [f32], width: usize, seqs: &[SeqRows]) -> Vec<&'a mut [f32]> {
    let mut out = Vec::with_capacity(seqs.len());
    let mut at = 0;
    for s in seqs {
        let rest = std::mem::take(&mut buf);
        let (_, tail) = rest.split_at_mut((s.start - at) * width);
        let (mine, tail) = tail.split_at_mut(s.len * width);
        out.push(mine);
        buf = tail;
        at = s.start + s.len;
    }
    out
}

/// Checks that `seqs` are increasing, disjoint and within `rows`.
fn check(seqs: &[SeqRows], rows: usize) -> Result<(), String> {
    let mut at = 0;
    for (i, s) in seqs.iter().enumerate() {
        if s.start < at || s.start + s.len > rows {
            return Err(format!(
                "sequence {i} (rows {}..{}) overlaps the one before or leaves the {rows} rows",
                s.start,
                s.start + s.len
            ));
        }
        at = s.start + s.len;
    }
    Ok(())
}

/// Forward: `qkv` `[rows, 3 d]` to the heads' outputs `[rows, d]` (rows outside every
/// sequence stay zero) and the probabilities for [`backward`].
pub fn forward(
    qkv: &[f32],
    d: usize,
    n_heads: usize,
    seqs: &[SeqRows],
) -> Result<(Vec<f32>, Probs), String> {
    if n_heads == 0 || !d.is_multiple_of(n_heads) || !qkv.len().is_multiple_of((3 * d).max(1)) {
        return Err(format!(
            "{} values are not rows of 3 x {n_heads} heads x {d}",
            qkv.len()
        ));
    }
    let rows = qkv.len() / (3 * d).max(1);
    check(seqs, rows)?;
    let hd = d / n_heads;
    let scale = 1.0 / (hd as f32).sqrt();
    let mut out = vec![0f32; rows * d];
    let mut probs: Vec<Vec<f32>> = vec![Vec::new(); seqs.len()];
    split_rows(&mut out, d, seqs)
        .into_par_iter()
        .zip(probs.par_iter_mut())
        .zip(seqs.par_iter())
        .for_each(|((y, pb), s)| {
            let l = s.len;
            let src = &qkv[s.start * 3 * d..(s.start + l) * 3 * d];
            *pb = vec![0f32; n_heads * l * l];
            let mut yi = vec![0f32; hd];
            for h in 0..n_heads {
                let hh = Head::gather(src, l, d, hd, h);
                let p = &mut pb[h * l * l..(h + 1) * l * l];
                for i in 0..l {
                    let row = &mut p[i * l..i * l + i + 1];
                    for c in 0..hd {
                        axpy(hh.q[i * hd + c] * scale, &hh.kt[c * l..c * l + i + 1], row);
                    }
                    let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let mut sum = 0f32;
                    for x in row.iter_mut() {
                        *x = (*x - m).exp();
                        sum += *x;
                    }
                    let inv = 1.0 / sum;
                    yi.fill(0.0);
                    for (j, x) in row.iter_mut().enumerate() {
                        *x *= inv;
                        axpy(*x, &hh.v[j * hd..(j + 1) * hd], &mut yi);
                    }
                    y[i * d + h * hd..i * d + (h + 1) * hd].copy_from_slice(&yi);
                }
            }
        });
    Ok((out, Probs(probs)))
}

/// Backward: the gradient `[rows, 3 d]` with respect to `qkv` of a loss whose gradient
/// with respect to the outputs is `gy` `[rows, d]`, from the forward pass's `probs`.
pub fn backward(
    qkv: &[f32],
    gy: &[f32],
    probs: &Probs,
    d: usize,
    n_heads: usize,
    seqs: &[SeqRows],
) -> Result<Vec<f32>, String> {
    let rows = qkv.len() / (3 * d).max(1);
    if gy.len() != rows * d
        || probs.0.len() != seqs.len()
        || n_heads == 0
        || !d.is_multiple_of(n_heads)
    {
        return Err("attention backward: gradient, probabilities and sequences disagree".into());
    }
    check(seqs, rows)?;
    let hd = d / n_heads;
    let scale = 1.0 / (hd as f32).sqrt();
    let mut gx = vec![0f32; rows * 3 * d];
    split_rows(&mut gx, 3 * d, seqs)
        .into_par_iter()
        .zip(probs.0.par_iter())
        .zip(seqs.par_iter())
        .for_each(|((g, pb), s)| {
            let l = s.len;
            let src = &qkv[s.start * 3 * d..(s.start + l) * 3 * d];
            let gys = &gy[s.start * d..(s.start + l) * d];
            let mut dp = vec![0f32; l];
            let mut dq = vec![0f32; hd];
            let mut dk = vec![0f32; l * hd];
            let mut dv = vec![0f32; l * hd];
            for h in 0..n_heads {
                let hh = Head::gather(src, l, d, hd, h);
                let p = &pb[h * l * l..(h + 1) * l * l];
                dk.fill(0.0);
                dv.fill(0.0);
                for i in 0..l {
                    let pr = &p[i * l..i * l + i + 1];
                    let dy = &gys[i * d + h * hd..i * d + (h + 1) * hd];
                    let dpi = &mut dp[..i + 1];
                    dpi.fill(0.0);
                    for (c, &g) in dy.iter().enumerate() {
                        axpy(g, &hh.vt[c * l..c * l + i + 1], dpi);
                    }
                    let dot: f32 = pr.iter().zip(dpi.iter()).map(|(a, b)| a * b).sum();
                    dq.fill(0.0);
                    let qi = &hh.q[i * hd..(i + 1) * hd];
                    for j in 0..=i {
                        let ds = pr[j] * (dpi[j] - dot) * scale;
                        axpy(ds, &hh.k[j * hd..(j + 1) * hd], &mut dq);
                        axpy(ds, qi, &mut dk[j * hd..(j + 1) * hd]);
                        axpy(pr[j], dy, &mut dv[j * hd..(j + 1) * hd]);
                    }
                    g[i * 3 * d + h * hd..i * 3 * d + (h + 1) * hd].copy_from_slice(&dq);
                }
                for j in 0..l {
                    let row = &mut g[j * 3 * d..(j + 1) * 3 * d];
                    row[d + h * hd..d + (h + 1) * hd].copy_from_slice(&dk[j * hd..(j + 1) * hd]);
                    row[2 * d + h * hd..2 * d + (h + 1) * hd]
                        .copy_from_slice(&dv[j * hd..(j + 1) * hd]);
                }
            }
        });
    Ok(gx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor, Var, D};

    /// The composed reference: candle ops over the full padded length.
    fn composed(qkv: &Tensor, n_heads: usize) -> Tensor {
        let (b, t, d3) = qkv.dims3().unwrap();
        let d = d3 / 3;
        let hd = d / n_heads;
        let x = qkv
            .reshape((b, t, 3, n_heads, hd))
            .unwrap()
            .permute((2, 0, 3, 1, 4))
            .unwrap();
        let q = x.get(0).unwrap().contiguous().unwrap();
        let k = x.get(1).unwrap().contiguous().unwrap();
        let v = x.get(2).unwrap().contiguous().unwrap();
        let att = (q.matmul(&k.t().unwrap()).unwrap() * (1.0 / (hd as f64).sqrt())).unwrap();
        let mask = crate::transformer::causal_mask(t, 0, qkv.device()).unwrap();
        let att = att.broadcast_add(&mask).unwrap();
        let att = candle_nn::ops::softmax(&att, D::Minus1).unwrap();
        att.matmul(&v)
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .contiguous()
            .unwrap()
            .reshape((b, t, d))
            .unwrap()
    }

    fn max_abs(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    fn seqs_of(t: usize, lens: &[usize]) -> Vec<SeqRows> {
        lens.iter()
            .enumerate()
            .map(|(b, &len)| SeqRows { start: b * t, len })
            .collect()
    }

    #[test]
    fn equals_the_composed_attention_and_its_gradient_on_real_positions() {
        let dev = Device::Cpu;
        let (b, t, d, nh) = (3, 9, 12, 3);
        let lens = [9usize, 5, 1];
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, t, 3 * d), &dev).unwrap()).unwrap();
        // A loss weight that is zero on the padding, as the training losses are.
        let mut w = vec![0f32; b * t * d];
        for (bi, &l) in lens.iter().enumerate() {
            for i in 0..l {
                for c in 0..d {
                    w[(bi * t + i) * d + c] = ((bi * 31 + i * 7 + c) % 11) as f32 / 5.0 - 1.0;
                }
            }
        }
        let xv = x
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let seqs = seqs_of(t, &lens);
        let (fv, probs) = forward(&xv, d, nh, &seqs).unwrap();
        let reference = composed(x.as_tensor(), nh);
        let rv = reference.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (bi, &l) in lens.iter().enumerate() {
            let r = (bi * t) * d..(bi * t + l) * d;
            assert!(
                max_abs(&fv[r.clone()], &rv[r]) < 1e-5,
                "outputs of sequence {bi}"
            );
            let pad = (bi * t + l) * d..(bi + 1) * t * d;
            assert!(fv[pad].iter().all(|&v| v == 0.0), "padding of {bi} is zero");
        }
        let gf = backward(&xv, &w, &probs, d, nh, &seqs).unwrap();
        let wt = Tensor::from_vec(w, (b, t, d), &dev).unwrap();
        let gr = (reference * &wt)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gr = gr
            .get(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let scale = gr.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 1e-3, "the reference gradient is not trivial");
        assert!(
            max_abs(&gf, &gr) < 1e-5 * scale.max(1.0),
            "gradients differ"
        );
    }

    #[test]
    fn thread_count_does_not_change_the_result() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (5 * 7, 18), &dev)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let seqs = seqs_of(7, &[7, 3, 6, 7, 2]);
        let gy: Vec<f32> = (0..5 * 7 * 6)
            .map(|i| (i % 13) as f32 / 7.0 - 0.9)
            .collect();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let (y, p) = forward(&x, 6, 2, &seqs).unwrap();
                (y, backward(&x, &gy, &p, 6, 2, &seqs).unwrap())
            })
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn wrong_shapes_and_overlapping_sequences_are_refused() {
        let x = vec![0f32; 2 * 4 * 6];
        assert!(forward(&x, 2, 2, &seqs_of(4, &[4, 5])).is_err());
        assert!(forward(&x, 2, 4, &seqs_of(4, &[4, 4])).is_err());
        let overlap = [SeqRows { start: 0, len: 3 }, SeqRows { start: 2, len: 2 }];
        assert!(forward(&x, 2, 2, &overlap).is_err());
    }
}
