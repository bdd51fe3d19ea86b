//! Fused CPU kernels with analytic backward passes for the training hot spots. candle's
//! composed versions reduce broadcast gradients with its generic strided `sum` (single
//! threaded, over a quarter of a pretraining batch in a profile) and its fused kernels
//! have no backward:
//!
//! - softmax over the last dimension: for y = softmax(x), dL/dx = y * (g - sum(g * y));
//! - layer normalisation (Ba et al. 2016) over the last dimension, with its standard
//!   gradient dL/dx = rstd * (g w - mean(g w) - x_hat mean(g w x_hat));
//! - a bias added to every row, whose gradient is the column sum of the output gradient.
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor, D};

struct SoftmaxLastDim;

impl CustomOp1 for SoftmaxLastDim {
    fn name(&self) -> &'static str {
        "adanav-softmax-last-dim"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let src = f32_slice(storage, layout, "adanav softmax")?;
        let n = layout.shape().dims().last().copied().unwrap_or(1).max(1);
        let mut out = vec![0f32; src.len()];
        for (row, dst) in src.chunks(n).zip(out.chunks_mut(n)) {
            let m = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let mut s = 0f32;
            for (d, &x) in dst.iter_mut().zip(row) {
                *d = (x - m).exp();
                s += *d;
            }
            let inv = 1.0 / s;
            for d in dst.iter_mut() {
                *d *= inv;
            }
        }
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let dot = (grad_res * res)?.sum_keepdim(D::Minus1)?;
        Ok(Some((res * grad_res.broadcast_sub(&dot)?)?))
    }
}

/// Softmax over the last dimension (differentiable; f32, CPU).
pub fn softmax_last_dim(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(SoftmaxLastDim)
}

/// Inference softmax over the last dimension: candle-nn's `softmax_last_dim` arithmetic
/// (candle's vectorised row max and row sum, then a division), bit for bit, but on the
/// calling thread. candle-nn's kernel hands its rows to the global rayon pool, which at
/// inference has one thread ([`super::configure_inference_threads`]): every attention
/// softmax of every slot thread then crossed to that one worker and back, serialising the
/// slot threads on it (17 % of the process's CPU in a profile of `adanav eval`).
struct SoftmaxLastDimInference;

impl CustomOp1 for SoftmaxLastDimInference {
    fn name(&self) -> &'static str {
        "adanav-softmax-last-dim-inference"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        use candle_core::cpu::kernels::VecOps;
        let src = f32_slice(storage, layout, "adanav inference softmax")?;
        let n = layout.shape().dims().last().copied().unwrap_or(1);
        let mut out = vec![0f32; src.len()];
        if n > 0 {
            for (row, dst) in src.chunks_exact(n).zip(out.chunks_exact_mut(n)) {
                let mut max = f32::NEG_INFINITY;
                // SAFETY: `row` holds exactly `n` > 0 elements and `max` is a valid f32.
                unsafe { <f32 as VecOps>::vec_reduce_max(row.as_ptr(), &mut max, n) };
                for (d, &x) in dst.iter_mut().zip(row) {
                    *d = (x - max).exp();
                }
                let mut sum = 0f32;
                // SAFETY: `dst` holds exactly `n` > 0 elements and `sum` is a valid f32.
                unsafe { <f32 as VecOps>::vec_reduce_sum(dst.as_ptr(), &mut sum, n) };
                for d in dst.iter_mut() {
                    *d /= sum;
                }
            }
        }
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }
}

/// Softmax over the last dimension for inference (no backward; f32, CPU): equal bit for bit
/// to `candle_nn::ops::softmax_last_dim`, without its thread-pool round trip.
pub fn softmax_last_dim_inference(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1_no_bwd(&SoftmaxLastDimInference)
}

fn f32_slice<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &str,
) -> candle_core::Result<&'a [f32]> {
    let v = match storage {
        CpuStorage::F32(v) => v,
        _ => candle_core::bail!("{op}: f32 only"),
    };
    let (o1, o2) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: input must be contiguous")))?;
    Ok(&v[o1..o2])
}

fn host_f32(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// Column sums of a row-major `[rows, n]` buffer.
fn column_sums(g: &[f32], n: usize) -> Vec<f32> {
    let mut acc = vec![0f32; n];
    for row in g.chunks(n) {
        for (a, &x) in acc.iter_mut().zip(row) {
            *a += x;
        }
    }
    acc
}

struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "adanav-add-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, "adanav add-bias")?;
        let b = f32_slice(s2, l2, "adanav add-bias")?;
        let n = b.len().max(1);
        let mut out = x.to_vec();
        for row in out.chunks_mut(n) {
            for (o, &bb) in row.iter_mut().zip(b) {
                *o += bb;
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let n = b.elem_count();
        let gb = column_sums(&host_f32(grad_res)?, n);
        Ok((
            Some(grad_res.clone()),
            Some(Tensor::from_vec(gb, b.shape(), b.device())?),
        ))
    }
}

/// `x + b` with `b: [n]` added to every row of `x: [.., n]` (differentiable; f32, CPU).
pub fn add_bias(x: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    let n = b.elem_count();
    if x.dims().last() != Some(&n) {
        candle_core::bail!("add_bias: bias of {n} for rows of {:?}", x.dims());
    }
    x.contiguous()?.apply_op2(&b.contiguous()?, AddBias)
}

struct LayerNorm {
    eps: f32,
}

impl LayerNorm {
    /// Per row: mean and reciprocal standard deviation.
    fn stats(row: &[f32], eps: f32) -> (f32, f32) {
        layer_norm_stats(row, eps)
    }
}

/// A row's mean and reciprocal standard deviation, as layer normalisation uses them.
pub(crate) fn layer_norm_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = row.iter().sum::<f32>() / n;
    let var = row.iter().map(|&x| (x - mean) * (x - mean)).sum::<f32>() / n;
    (mean, 1.0 / (var + eps).sqrt())
}

/// One row's layer-norm gradient for the output gradient `g`: writes `dx` into `dst` and
/// adds the row's terms of the scale and shift gradients into `gw` and `gb` (`xhat` is
/// scratch of the row's length).
#[allow(clippy::too_many_arguments)]
pub(crate) fn layer_norm_row_backward(
    row: &[f32],
    g: &[f32],
    w: &[f32],
    (mean, rstd): (f32, f32),
    xhat: &mut [f32],
    dst: &mut [f32],
    gw: &mut [f32],
    gb: &mut [f32],
) {
    let n = w.len();
    let (mut m1, mut m2) = (0f32, 0f32);
    for k in 0..n {
        xhat[k] = (row[k] - mean) * rstd;
        let gwk = g[k] * w[k];
        m1 += gwk;
        m2 += gwk * xhat[k];
        gw[k] += g[k] * xhat[k];
        gb[k] += g[k];
    }
    let (m1, m2) = (m1 / n as f32, m2 / n as f32);
    for k in 0..n {
        dst[k] = rstd * (g[k] * w[k] - m1 - xhat[k] * m2);
    }
}

impl CustomOp3 for LayerNorm {
    fn name(&self) -> &'static str {
        "adanav-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, "adanav layer-norm")?;
        let w = f32_slice(s2, l2, "adanav layer-norm")?;
        let b = f32_slice(s3, l3, "adanav layer-norm")?;
        let n = w.len().max(1);
        let mut out = vec![0f32; x.len()];
        for (row, dst) in x.chunks(n).zip(out.chunks_mut(n)) {
            let (mean, rstd) = Self::stats(row, self.eps);
            for k in 0..row.len() {
                dst[k] = (row[k] - mean) * rstd * w[k] + b[k];
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let xs = host_f32(x)?;
        let ws = host_f32(w)?;
        let gs = host_f32(grad_res)?;
        let n = ws.len().max(1);
        let mut gx = vec![0f32; xs.len()];
        let mut gw = vec![0f32; n];
        let mut gb = vec![0f32; n];
        let mut xhat = vec![0f32; n];
        for ((row, g), dst) in xs.chunks(n).zip(gs.chunks(n)).zip(gx.chunks_mut(n)) {
            let st = Self::stats(row, self.eps);
            layer_norm_row_backward(row, g, &ws, st, &mut xhat, dst, &mut gw, &mut gb);
        }
        Ok((
            Some(Tensor::from_vec(gx, x.shape(), x.device())?),
            Some(Tensor::from_vec(gw, w.shape(), w.device())?),
            Some(Tensor::from_vec(gb, b.shape(), b.device())?),
        ))
    }
}

/// Layer normalisation of the last dimension of `x` with scale `w` and shift `b`
/// (differentiable; f32, CPU).
pub fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor, eps: f32) -> candle_core::Result<Tensor> {
    let n = w.elem_count();
    if x.dims().last() != Some(&n) || b.elem_count() != n {
        candle_core::bail!("layer_norm: scale of {n} for rows of {:?}", x.dims());
    }
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, LayerNorm { eps })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn inference_softmax_equals_candle_nn_bit_for_bit() {
        let dev = Device::Cpu;
        for shape in [(1, 1, 1), (2, 3, 1), (3, 5, 7), (2, 4, 37), (1, 2, 300)] {
            let x = (Tensor::randn(0f32, 3.0, shape, &dev).unwrap() * 4.0).unwrap();
            let a = softmax_last_dim_inference(&x).unwrap();
            let b = candle_nn::ops::softmax_last_dim(&x).unwrap();
            let (a, b) = (host_f32(&a).unwrap(), host_f32(&b).unwrap());
            assert_eq!(a.len(), b.len());
            for (p, q) in a.iter().zip(&b) {
                assert_eq!(p.to_bits(), q.to_bits(), "shape {shape:?}: {p} vs {q}");
            }
        }
        // A transposed (non-contiguous) input is made contiguous first, as candle-nn requires.
        let x = Tensor::randn(0f32, 1.0, (4, 6), &dev).unwrap().t().unwrap();
        let a = softmax_last_dim_inference(&x).unwrap();
        let b = candle_nn::ops::softmax_last_dim(&x.contiguous().unwrap()).unwrap();
        assert_eq!(host_f32(&a).unwrap(), host_f32(&b).unwrap());
    }

    #[test]
    fn matches_composed_softmax_and_its_gradient() {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::randn(0f32, 2.0, (3, 5, 7), &dev).unwrap()).unwrap();
        let w = Tensor::randn(0f32, 1.0, (3, 5, 7), &dev).unwrap();
        let a = softmax_last_dim(x.as_tensor()).unwrap();
        let b = candle_nn::ops::softmax(x.as_tensor(), D::Minus1).unwrap();
        let diff = (&a - &b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-6);
        let ga = (a * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gb = (b * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let d = (ga.get(x.as_tensor()).unwrap() - gb.get(x.as_tensor()).unwrap())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-5, "gradient diff {d}");
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    #[test]
    fn fused_layer_norm_and_bias_match_composed_ops_and_gradients() {
        let dev = Device::Cpu;
        let var = |shape: &[usize], s: f32| {
            Var::from_tensor(&Tensor::randn(0f32, s, shape, &dev).unwrap()).unwrap()
        };
        let (x, w, b) = (var(&[2, 5, 8], 3.0), var(&[8], 1.0), var(&[8], 1.0));
        let probe = Tensor::randn(0f32, 1.0, (2, 5, 8), &dev).unwrap();
        let fused = add_bias(
            &layer_norm(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap(),
            b.as_tensor(),
        )
        .unwrap();
        let slow =
            candle_nn::ops::layer_norm_slow(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5)
                .unwrap()
                .broadcast_add(b.as_tensor())
                .unwrap();
        assert!(max_diff(&fused, &slow) < 1e-5);
        let gf = (fused * &probe)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gs = (slow * &probe)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in [&x, &w, &b] {
            let d = max_diff(
                gf.get(v.as_tensor()).unwrap(),
                gs.get(v.as_tensor()).unwrap(),
            );
            assert!(d < 1e-4, "gradient diff {d}");
        }
    }
}
