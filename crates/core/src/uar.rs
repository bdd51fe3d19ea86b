//! The UAR block (AdaNav Eq. 6-7): `p_mode = W1 H_<=t + W2 o_t + W3 I + b` over |M| + 1
//! outputs (no reasoning, then the enabled modes), `pi_sel = softmax(p_mode)`.
//!
//! `H_<=t` is the entropy-history feature vector ([`crate::history`]), `o_t` and `I` the
//! base model's pooled observation and instruction features. They enter as plain input
//! tensors built from `Vec<f32>`, so they are detached: no gradient reaches the base model
//! through the UAR block. Parameters are candle `Var`s (f32, CPU) saved as safetensors with
//! the keys `w1` `[outputs, history]`, `w2` `[outputs, obs]`, `w3` `[outputs, instr]`,
//! `b` `[outputs]`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::{CoreError, Result};

/// Input and output sizes of a UAR block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct UarDims {
    /// Length of the entropy-history features.
    pub history: usize,
    /// Length of the pooled observation features o_t (may be 0).
    pub obs: usize,
    /// Length of the instruction features I (may be 0).
    pub instr: usize,
    /// Outputs |M| + 1.
    pub outputs: usize,
}

/// One decision's inputs.
#[derive(Debug, Clone, Copy)]
pub struct UarInput<'a> {
    /// Entropy-history features.
    pub history: &'a [f32],
    /// Observation features o_t.
    pub obs: &'a [f32],
    /// Instruction features I.
    pub instr: &'a [f32],
}

/// The batched inputs of many decisions as `[B, d]` tensors.
#[derive(Debug, Clone)]
pub struct UarBatch {
    /// `[B, history]`.
    pub history: Tensor,
    /// `[B, obs]`.
    pub obs: Tensor,
    /// `[B, instr]`.
    pub instr: Tensor,
}

/// The UAR block's parameters.
#[derive(Debug, Clone)]
pub struct UarBlock {
    dims: UarDims,
    w1: Var,
    w2: Var,
    w3: Var,
    b: Var,
}

const KEYS: [&str; 4] = ["w1", "w2", "w3", "b"];

fn normal_vec(n: usize, std: f64, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f32> {
    // Box-Muller from our own RNG so the initialisation depends only on the seed.
    (0..n)
        .map(|_| {
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random::<f64>();
            (std * (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()) as f32
        })
        .collect()
}

impl UarBlock {
    /// A block with weights drawn from N(0, init_std^2) (zeros when `init_std == 0`).
    pub fn new(dims: UarDims, init_std: f64, seed: u64) -> Result<Self> {
        if dims.outputs < 2 {
            return Err(CoreError::config(
                "modes",
                "the UAR block needs at least one reasoning mode (2 outputs)",
            ));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let dev = Device::Cpu;
        let mut var = |rows: usize, cols: Option<usize>| -> Result<Var> {
            let n = rows * cols.unwrap_or(1);
            let data = if init_std > 0.0 {
                normal_vec(n, init_std, &mut rng)
            } else {
                vec![0.0; n]
            };
            let t = match cols {
                Some(c) => Tensor::from_vec(data, (rows, c), &dev)?,
                None => Tensor::from_vec(data, rows, &dev)?,
            };
            Ok(Var::from_tensor(&t)?)
        };
        Ok(UarBlock {
            dims,
            w1: var(dims.outputs, Some(dims.history))?,
            w2: var(dims.outputs, Some(dims.obs))?,
            w3: var(dims.outputs, Some(dims.instr))?,
            b: var(dims.outputs, None)?,
        })
    }

    /// Adds `bias` to the bias of every reasoning output (all but output 0, "none").
    pub fn add_reason_bias(&self, bias: f64) -> Result<()> {
        if bias == 0.0 {
            return Ok(());
        }
        let mut b = self.b.as_tensor().to_vec1::<f32>()?;
        for x in b.iter_mut().skip(1) {
            *x += bias as f32;
        }
        self.b
            .set(&Tensor::from_vec(b, self.dims.outputs, &Device::Cpu)?)?;
        Ok(())
    }

    /// Sets the weights and bias of output `k` (the row of W1, W2, W3 and b): `w` holds
    /// the history, observation and instruction weights in that order.
    pub fn set_output(&self, k: usize, w: &[f32], bias: f32) -> Result<()> {
        let d = self.dims;
        if k >= d.outputs || w.len() != d.history + d.obs + d.instr {
            return Err(CoreError::config(
                "uar",
                format!(
                    "output {k} with {} weights for a block of {} outputs and {} inputs",
                    w.len(),
                    d.outputs,
                    d.history + d.obs + d.instr
                ),
            ));
        }
        let parts = [
            (&self.w1, 0, d.history),
            (&self.w2, d.history, d.obs),
            (&self.w3, d.history + d.obs, d.instr),
        ];
        for (var, from, width) in parts {
            if width == 0 {
                continue;
            }
            let mut m = var.as_tensor().to_vec2::<f32>()?;
            m[k].copy_from_slice(&w[from..from + width]);
            let flat: Vec<f32> = m.into_iter().flatten().collect();
            var.set(&Tensor::from_vec(flat, (d.outputs, width), &Device::Cpu)?)?;
        }
        let mut b = self.b.as_tensor().to_vec1::<f32>()?;
        b[k] = bias;
        self.b.set(&Tensor::from_vec(b, d.outputs, &Device::Cpu)?)?;
        Ok(())
    }

    /// The block's sizes.
    pub fn dims(&self) -> UarDims {
        self.dims
    }

    /// The trainable parameters in a fixed order: W1, W2, W3, b.
    pub fn vars(&self) -> Vec<Var> {
        vec![
            self.w1.clone(),
            self.w2.clone(),
            self.w3.clone(),
            self.b.clone(),
        ]
    }

    /// Stacks decisions into `[B, d]` tensors, checking every length.
    pub fn batch(&self, inputs: &[UarInput<'_>]) -> Result<UarBatch> {
        let d = self.dims;
        let mut h = Vec::with_capacity(inputs.len() * d.history);
        let mut o = Vec::with_capacity(inputs.len() * d.obs);
        let mut i = Vec::with_capacity(inputs.len() * d.instr);
        for x in inputs {
            for (what, got, want) in [
                ("history features", x.history.len(), d.history),
                ("observation features o_t", x.obs.len(), d.obs),
                ("instruction features I", x.instr.len(), d.instr),
            ] {
                if got != want {
                    return Err(CoreError::Model {
                        call: "act",
                        episode_id: String::new(),
                        problem: format!("{what} have length {got}, the UAR block expects {want}"),
                        source: None,
                    });
                }
            }
            h.extend_from_slice(x.history);
            o.extend_from_slice(x.obs);
            i.extend_from_slice(x.instr);
        }
        let n = inputs.len();
        let dev = Device::Cpu;
        Ok(UarBatch {
            history: Tensor::from_vec(h, (n, d.history), &dev)?,
            obs: Tensor::from_vec(o, (n, d.obs), &dev)?,
            instr: Tensor::from_vec(i, (n, d.instr), &dev)?,
        })
    }

    /// Eq. 6: the logits p_mode `[B, outputs]` (differentiable in the parameters).
    pub fn forward(&self, x: &UarBatch) -> Result<Tensor> {
        let (n, _) = x.history.dims2()?;
        let mut logits = x.history.matmul(&self.w1.as_tensor().t()?)?;
        // Zero-width inputs are skipped: an empty matmul adds nothing.
        if self.dims.obs > 0 {
            logits = (logits + x.obs.matmul(&self.w2.as_tensor().t()?)?)?;
        }
        if self.dims.instr > 0 {
            logits = (logits + x.instr.matmul(&self.w3.as_tensor().t()?)?)?;
        }
        let b = self
            .b
            .as_tensor()
            .unsqueeze(0)?
            .broadcast_as((n, self.dims.outputs))?;
        Ok((logits + b)?)
    }

    /// Eq. 7: pi_sel = softmax(p_mode), `[B, outputs]`.
    pub fn pi_sel(&self, x: &UarBatch) -> Result<Tensor> {
        Ok(candle_nn::ops::softmax(&self.forward(x)?, 1)?)
    }

    /// pi_sel for each decision as f64 vectors (inference; no graph kept).
    pub fn probs(&self, inputs: &[UarInput<'_>]) -> Result<Vec<Vec<f64>>> {
        if inputs.is_empty() {
            return Ok(Vec::new());
        }
        let p = self
            .pi_sel(&self.batch(inputs)?)?
            .detach()
            .to_vec2::<f32>()?;
        Ok(p.into_iter()
            .map(|row| row.into_iter().map(|x| x as f64).collect())
            .collect())
    }

    /// The parameters by safetensors key.
    pub fn tensors(&self) -> HashMap<String, Tensor> {
        let vars = self.vars();
        KEYS.iter()
            .zip(vars)
            .map(|(k, v)| (k.to_string(), v.as_tensor().clone()))
            .collect()
    }

    /// Writes the parameters as safetensors, atomically (temp file, fsync, rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        save_tensors(&self.tensors(), path)
    }

    /// Reads parameters written by [`UarBlock::save`]; every key must be present with the
    /// shape `dims` implies.
    pub fn load(path: &Path, dims: UarDims) -> Result<Self> {
        let block = UarBlock::new(dims, 0.0, 0)?;
        let loaded = load_tensors(path)?;
        for (key, var) in KEYS.iter().zip(block.vars()) {
            let t = loaded.get(*key).ok_or_else(|| CoreError::Checkpoint {
                path: path.to_path_buf(),
                problem: format!("tensor `{key}` is missing; is this a UAR block file?"),
            })?;
            if t.dims() != var.as_tensor().dims() {
                return Err(CoreError::Checkpoint {
                    path: path.to_path_buf(),
                    problem: format!(
                        "tensor `{key}` has shape {:?}, expected {:?} (other mode set or \
                         feature sizes?)",
                        t.dims(),
                        var.as_tensor().dims()
                    ),
                });
            }
            var.set(&t.to_dtype(DType::F32)?)?;
        }
        Ok(block)
    }
}

/// Writes named tensors as safetensors, atomically.
pub fn save_tensors(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    crate::io::write_atomic_with(path, |tmp| {
        candle_core::safetensors::save(tensors, tmp).map_err(std::io::Error::other)
    })
}

/// Reads named tensors from a safetensors file.
pub fn load_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    let bytes = std::fs::read(path).map_err(|e| CoreError::io(path, e))?;
    candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| CoreError::Checkpoint {
        path: path.to_path_buf(),
        problem: format!("not a readable safetensors file: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dims() -> UarDims {
        UarDims {
            history: 2,
            obs: 1,
            instr: 1,
            outputs: 3,
        }
    }

    #[test]
    fn a_row_gets_the_same_probabilities_in_any_batch() {
        // Continuous batching changes which episodes decide together; a learned trigger's
        // decisions must not change with it (the agent's determinism claim).
        let dims = UarDims {
            history: 10,
            obs: 96,
            instr: 96,
            outputs: 4,
        };
        let uar = UarBlock::new(dims, 0.3, 7).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let rows: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = (0..17)
            .map(|_| {
                let mut v = |n| normal_vec(n, 1.0, &mut rng);
                (v(10), v(96), v(96))
            })
            .collect();
        fn input(r: &(Vec<f32>, Vec<f32>, Vec<f32>)) -> UarInput<'_> {
            UarInput {
                history: &r.0,
                obs: &r.1,
                instr: &r.2,
            }
        }
        let all = uar
            .probs(&rows.iter().map(input).collect::<Vec<_>>())
            .unwrap();
        for (i, r) in rows.iter().enumerate() {
            assert_eq!(uar.probs(&[input(r)]).unwrap()[0], all[i], "row {i} alone");
        }
        let odd: Vec<usize> = (1..17).step_by(2).collect();
        let some = uar
            .probs(&odd.iter().map(|&i| input(&rows[i])).collect::<Vec<_>>())
            .unwrap();
        for (k, &i) in odd.iter().enumerate() {
            assert_eq!(some[k], all[i], "row {i} among the odd rows");
        }
    }

    #[test]
    fn forward_matches_formula() {
        let uar = UarBlock::new(dims(), 0.0, 0).unwrap();
        let w1 = Tensor::new(&[[1.0f32, 0.0], [0.0, 1.0], [1.0, 1.0]], &Device::Cpu).unwrap();
        uar.vars()[0].set(&w1).unwrap();
        let w2 = Tensor::new(&[[2.0f32], [0.0], [0.0]], &Device::Cpu).unwrap();
        uar.vars()[1].set(&w2).unwrap();
        let b = Tensor::new(&[0.0f32, 0.0, -1.0], &Device::Cpu).unwrap();
        uar.vars()[3].set(&b).unwrap();
        // H = [0.5, 1.0], o = [0.25], I = [7] (W3 = 0):
        // p_mode = [0.5 + 0.5, 1.0, 1.5 - 1] = [1.0, 1.0, 0.5];
        // softmax = e^[1, 1, .5] / (2e + e^.5) = [0.38365, 0.38365, 0.23270].
        let x = UarInput {
            history: &[0.5, 1.0],
            obs: &[0.25],
            instr: &[7.0],
        };
        let p = uar.probs(&[x, x]).unwrap();
        for row in &p {
            for (a, b) in row.iter().zip([0.38365, 0.38365, 0.23270]) {
                assert!((a - b).abs() < 1e-4, "{row:?}");
            }
        }
        let bad = UarInput {
            history: &[0.5],
            ..x
        };
        assert!(uar.probs(&[bad]).is_err());
    }

    #[test]
    fn save_load_round_trip() {
        let uar = UarBlock::new(dims(), 0.5, 7).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("uar.safetensors");
        uar.save(&p).unwrap();
        let back = UarBlock::load(&p, dims()).unwrap();
        for (a, b) in uar.vars().iter().zip(back.vars()) {
            let a = a
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let b = b
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            assert_eq!(a, b);
        }
        let other = UarDims {
            outputs: 4,
            ..dims()
        };
        assert!(UarBlock::load(&p, other)
            .unwrap_err()
            .to_string()
            .contains("shape"));
    }
}
