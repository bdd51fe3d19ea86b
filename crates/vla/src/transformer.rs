//! The embedded model's decoder: a pre-LayerNorm GPT-style causal transformer (ReLU MLP:
//! its backward pass is several times cheaper than GELU's on CPU) over a
//! sequence of input embeddings (text tokens and visual tokens), with a per-layer
//! key/value cache for incremental decoding.
//!
//! Two numerically equivalent softmax paths: `train = true` uses [`super::ops`]'s softmax
//! with a backward pass (candle's fused one has none); `train = false` candle's fused CPU
//! kernel. Layer norm and biases use the `ops` kernels in both. Incremental decoding with the cache computes the same
//! values as recomputing the whole sequence (tested).

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;

use adanav_model::error::Result;

/// A fully connected layer `y = x W^T + b` over the last dimension, computed as one 2-D
/// product plus the fused bias op (candle's `Linear` adds the bias by broadcasting, whose
/// gradient goes through its slow strided reduction). Variable names and initialisation are
/// candle_nn's `linear`, so checkpoints and seeded initialisations carry over.
#[derive(Debug, Clone)]
pub struct Dense {
    weight: Tensor,
    bias: Tensor,
}

impl Dense {
    /// A layer `in_dim -> out_dim` with variables `weight` and `bias` under `vb`.
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Dense> {
        let weight = vb.get_with_hints(
            (out_dim, in_dim),
            "weight",
            candle_nn::init::DEFAULT_KAIMING_NORMAL,
        )?;
        let bound = 1. / (in_dim as f64).sqrt();
        let bias = vb.get_with_hints(
            out_dim,
            "bias",
            candle_nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        Ok(Dense { weight, bias })
    }

    /// Applies the layer to `x: [.., in_dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let k = dims.last().copied().unwrap_or(0);
        let rows = x.elem_count() / k.max(1);
        let y = x
            .contiguous()?
            .reshape((rows, k))?
            .matmul(&self.weight.t()?)?;
        let y = super::ops::add_bias(&y, &self.bias)?;
        let mut out = dims;
        if let Some(last) = out.last_mut() {
            *last = self.bias.elem_count();
        }
        Ok(y.reshape(out)?)
    }
}

/// Layer normalisation with a learned scale and shift.
#[derive(Debug, Clone)]
pub struct Norm {
    weight: Tensor,
    bias: Tensor,
}

impl Norm {
    fn new(dim: usize, vb: VarBuilder) -> Result<Norm> {
        Ok(Norm {
            weight: vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?,
        })
    }

    /// Normalises the last dimension (the fused op, with its analytic backward, serves
    /// training and inference alike).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(super::ops::layer_norm(x, &self.weight, &self.bias, 1e-5)?)
    }
}

/// Keys and values of one layer for the positions decoded so far, `[B, H, T, hd]`.
#[derive(Debug, Clone, Default)]
pub struct LayerCache {
    kv: Option<(Tensor, Tensor)>,
}

/// The cache of every layer.
#[derive(Debug, Clone, Default)]
pub struct KvCache {
    layers: Vec<LayerCache>,
}

impl KvCache {
    /// An empty cache for `n_layers` layers.
    pub fn new(n_layers: usize) -> KvCache {
        KvCache {
            layers: vec![LayerCache::default(); n_layers],
        }
    }

    /// Positions cached so far.
    pub fn len(&self) -> usize {
        self.layers
            .first()
            .and_then(|l| l.kv.as_ref())
            .and_then(|(k, _)| k.dim(2).ok())
            .unwrap_or(0)
    }

    /// Whether nothing is cached.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[derive(Debug, Clone)]
struct Attention {
    qkv: Dense,
    out: Dense,
    n_heads: usize,
}

impl Attention {
    fn forward(
        &self,
        x: &Tensor,
        mask: Option<&Tensor>,
        cache: Option<&mut LayerCache>,
        train: bool,
    ) -> Result<Tensor> {
        let (b, t, d) = x.dims3()?;
        let hd = d / self.n_heads;
        let qkv = self
            .qkv
            .forward(x)?
            .reshape((b, t, 3, self.n_heads, hd))?
            .permute((2, 0, 3, 1, 4))?; // [3, B, H, T, hd]
        let q = qkv.get(0)?.contiguous()?;
        let mut k = qkv.get(1)?.contiguous()?;
        let mut v = qkv.get(2)?.contiguous()?;
        if let Some(c) = cache {
            if let Some((pk, pv)) = &c.kv {
                k = Tensor::cat(&[pk, &k], 2)?;
                v = Tensor::cat(&[pv, &v], 2)?;
            }
            c.kv = Some((k.clone(), v.clone()));
        }
        let scale = 1.0 / (hd as f64).sqrt();
        let mut att = (q.matmul(&k.t()?)? * scale)?; // [B, H, T, T_total]
        if let Some(m) = mask {
            att = att.broadcast_add(m)?;
        }
        let att = if train {
            super::ops::softmax_last_dim(&att)?
        } else {
            super::ops::softmax_last_dim_inference(&att)?
        };
        let y = att
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, t, d))?;
        self.out.forward(&y)
    }
}

#[derive(Debug, Clone)]
struct Block {
    ln1: Norm,
    attn: Attention,
    ln2: Norm,
    fc: Dense,
    proj: Dense,
}

impl Block {
    fn forward(
        &self,
        x: &Tensor,
        mask: Option<&Tensor>,
        cache: Option<&mut LayerCache>,
        train: bool,
    ) -> Result<Tensor> {
        let h = self
            .attn
            .forward(&self.ln1.forward(x)?, mask, cache, train)?;
        let x = (x + h)?;
        let m = self
            .proj
            .forward(&self.fc.forward(&self.ln2.forward(&x)?)?.relu()?)?;
        Ok((x + m)?)
    }
}

/// The stack of decoder blocks plus the final norm.
#[derive(Debug, Clone)]
pub struct Decoder {
    blocks: Vec<Block>,
    ln_f: Norm,
    n_layers: usize,
}

/// Additive causal mask `[T, T_total]` for `t` new positions after `offset` cached ones.
pub fn causal_mask(t: usize, offset: usize, device: &Device) -> Result<Tensor> {
    let total = t + offset;
    let mut m = vec![0f32; t * total];
    for i in 0..t {
        for j in (offset + i + 1)..total {
            m[i * total + j] = f32::NEG_INFINITY;
        }
    }
    Ok(Tensor::from_vec(m, (t, total), device)?)
}

impl Decoder {
    /// A decoder of `n_layers` blocks of width `d` with `n_heads` heads.
    pub fn new(
        d: usize,
        n_layers: usize,
        n_heads: usize,
        mlp_ratio: usize,
        vb: VarBuilder,
    ) -> Result<Decoder> {
        let mut blocks = Vec::with_capacity(n_layers);
        for i in 0..n_layers {
            let vb = vb.pp(format!("block{i}"));
            blocks.push(Block {
                ln1: Norm::new(d, vb.pp("ln1"))?,
                attn: Attention {
                    qkv: Dense::new(d, 3 * d, vb.pp("attn.qkv"))?,
                    out: Dense::new(d, d, vb.pp("attn.out"))?,
                    n_heads,
                },
                ln2: Norm::new(d, vb.pp("ln2"))?,
                fc: Dense::new(d, mlp_ratio * d, vb.pp("mlp.fc"))?,
                proj: Dense::new(mlp_ratio * d, d, vb.pp("mlp.proj"))?,
            });
        }
        Ok(Decoder {
            blocks,
            ln_f: Norm::new(d, vb.pp("ln_f"))?,
            n_layers,
        })
    }

    /// Number of blocks.
    pub fn n_layers(&self) -> usize {
        self.n_layers
    }

    /// Attention heads per block.
    pub fn n_heads(&self) -> usize {
        self.blocks.first().map(|b| b.attn.n_heads).unwrap_or(1)
    }

    /// Every parameter tensor, block by block in the order ln1 weight and bias, qkv weight
    /// and bias, attention output weight and bias, ln2, MLP fc, MLP proj, then the final
    /// norm's weight and bias (dense weights `[out, in]`, as candle stores them). The
    /// host training pass ([`super::train_decoder`]) reads and returns gradients in this
    /// order.
    pub fn params(&self) -> Vec<&Tensor> {
        let mut out = Vec::with_capacity(12 * self.blocks.len() + 2);
        for b in &self.blocks {
            out.extend([
                &b.ln1.weight,
                &b.ln1.bias,
                &b.attn.qkv.weight,
                &b.attn.qkv.bias,
                &b.attn.out.weight,
                &b.attn.out.bias,
                &b.ln2.weight,
                &b.ln2.bias,
                &b.fc.weight,
                &b.fc.bias,
                &b.proj.weight,
                &b.proj.bias,
            ]);
        }
        out.extend([&self.ln_f.weight, &self.ln_f.bias]);
        out
    }

    /// Runs `x: [B, T, d]` (embeddings, positions already added) causally. With a cache,
    /// the new positions attend to the cached ones and are appended to the cache.
    pub fn forward(&self, x: &Tensor, cache: Option<&mut KvCache>, train: bool) -> Result<Tensor> {
        let t = x.dim(1)?;
        let offset = cache.as_ref().map(|c| c.len()).unwrap_or(0);
        let mask = if t > 1 {
            Some(causal_mask(t, offset, x.device())?.to_dtype(x.dtype())?)
        } else {
            None
        };
        let mut h = x.clone();
        match cache {
            Some(c) => {
                if c.layers.len() != self.blocks.len() {
                    *c = KvCache::new(self.blocks.len());
                }
                for (blk, lc) in self.blocks.iter().zip(c.layers.iter_mut()) {
                    h = blk.forward(&h, mask.as_ref(), Some(lc), train)?;
                }
            }
            None => {
                for blk in &self.blocks {
                    h = blk.forward(&h, mask.as_ref(), None, train)?;
                }
            }
        }
        self.ln_f.forward(&h)
    }
}

/// Zero-initialised f32 tensor helper for tests and padding.
pub fn zeros(shape: &[usize], device: &Device) -> Result<Tensor> {
    Ok(Tensor::zeros(shape, DType::F32, device)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_nn::VarMap;

    #[test]
    fn cached_decoding_equals_full_recomputation() {
        let dev = Device::Cpu;
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let dec = Decoder::new(16, 2, 2, 2, vb).unwrap();
        let x = Tensor::randn(0f32, 1.0, (1, 7, 16), &dev).unwrap();
        let full = dec.forward(&x, None, false).unwrap();
        let mut cache = KvCache::new(2);
        let mut parts = vec![dec
            .forward(&x.narrow(1, 0, 4).unwrap(), Some(&mut cache), false)
            .unwrap()];
        for i in 4..7 {
            parts.push(
                dec.forward(&x.narrow(1, i, 1).unwrap(), Some(&mut cache), false)
                    .unwrap(),
            );
        }
        assert_eq!(cache.len(), 7);
        let inc = Tensor::cat(&parts, 1).unwrap();
        let diff = (full - inc)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-5, "max diff {diff}");
        // The training path computes the same function.
        let tr = dec.forward(&x, None, true).unwrap();
        let full2 = dec.forward(&x, None, false).unwrap();
        let d2 = (tr - full2)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d2 < 1e-4, "train/infer diff {d2}");
    }
}
