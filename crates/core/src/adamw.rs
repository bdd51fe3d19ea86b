//! AdamW (Loshchilov & Hutter, decoupled weight decay) with PyTorch's update order, written
//! out so that its moment state can be checkpointed and restored exactly (candle_nn's
//! `AdamW` keeps its moments private). Per parameter p with gradient g, at step t >= 1:
//!
//! ```text
//! p <- p (1 - lr wd)
//! m <- b1 m + (1 - b1) g          v <- b2 v + (1 - b2) g^2
//! p <- p - lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)
//! ```

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::error::{CoreError, Result};

/// AdamW hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamWParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

/// The optimizer and its state.
#[derive(Debug)]
pub struct AdamW {
    vars: Vec<Var>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: u64,
    params: AdamWParams,
}

impl AdamW {
    /// A fresh optimizer over `vars` (moments zero, step 0).
    pub fn new(vars: Vec<Var>, params: AdamWParams) -> Result<Self> {
        let m = vars
            .iter()
            .map(|v| v.as_tensor().zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let v = m.clone();
        Ok(AdamW {
            vars,
            m,
            v,
            step: 0,
            params,
        })
    }

    /// Sets the learning rate of the next steps (for schedules).
    pub fn set_lr(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// One update from `grads` (`None`: no gradients at all); a parameter without a gradient
    /// is treated as having a zero gradient (so the step counter and moments evolve the same way every step).
    pub fn step(&mut self, grads: Option<&GradStore>) -> Result<()> {
        self.step += 1;
        let p = self.params;
        let t = self.step as i32;
        let bc1 = 1.0 - p.beta1.powi(t);
        let bc2 = 1.0 - p.beta2.powi(t);
        for ((var, m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            let theta = var.as_tensor();
            let g = match grads.and_then(|g| g.get(theta)) {
                Some(g) => g.clone(),
                None => theta.zeros_like()?,
            };
            let decayed = theta.affine(1.0 - p.lr * p.weight_decay, 0.0)?;
            *m = ((m.affine(p.beta1, 0.0)?) + g.affine(1.0 - p.beta1, 0.0)?)?;
            *v = ((v.affine(p.beta2, 0.0)?) + g.sqr()?.affine(1.0 - p.beta2, 0.0)?)?;
            let m_hat = m.affine(1.0 / bc1, 0.0)?;
            let denom = v.affine(1.0 / bc2, 0.0)?.sqrt()?.affine(1.0, p.eps)?;
            let update = (m_hat / denom)?.affine(p.lr, 0.0)?;
            var.set(&(decayed - update)?)?;
        }
        Ok(())
    }

    /// The moment tensors by key (`m.<i>`, `v.<i>`, i the parameter's position).
    pub fn state_tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for (i, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            out.insert(format!("m.{i}"), m.clone());
            out.insert(format!("v.{i}"), v.clone());
        }
        out
    }

    /// Restores moments written by [`AdamW::state_tensors`] and the step counter.
    pub fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        step: u64,
        path: &std::path::Path,
    ) -> Result<()> {
        for i in 0..self.vars.len() {
            let want = self.vars[i].as_tensor().dims().to_vec();
            for (key, slot) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let name = format!("{key}.{i}");
                let t = tensors.get(&name).ok_or_else(|| CoreError::Checkpoint {
                    path: path.to_path_buf(),
                    problem: format!("optimizer tensor `{name}` is missing"),
                })?;
                if t.dims() != want.as_slice() {
                    return Err(CoreError::Checkpoint {
                        path: path.to_path_buf(),
                        problem: format!(
                            "optimizer tensor `{name}` has shape {:?}, expected {want:?}",
                            t.dims()
                        ),
                    });
                }
                *slot = t.clone();
            }
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn first_step_matches_hand_value() {
        // One parameter p = 1 with loss = 3 p -> g = 3. Step 1: m = 0.3, v = 0.009 * ...
        // m_hat = 3, v_hat = 9 -> update = lr * 3 / (3 + eps) ~= lr; wd 0.1 first scales
        // p by (1 - 0.1 * 0.1) = 0.99 -> p = 0.99 - 0.1 = 0.89.
        let var = Var::new(&[1.0f32], &Device::Cpu).unwrap();
        let mut opt = AdamW::new(
            vec![var.clone()],
            AdamWParams {
                lr: 0.1,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                weight_decay: 0.1,
            },
        )
        .unwrap();
        let loss = var.as_tensor().affine(3.0, 0.0).unwrap().sum_all().unwrap();
        opt.step(Some(&loss.backward().unwrap())).unwrap();
        let p = var.as_tensor().to_vec1::<f32>().unwrap()[0];
        assert!((p - 0.89).abs() < 1e-6, "{p}");
        assert_eq!(opt.step_count(), 1);
        let state = opt.state_tensors();
        assert_eq!(state["m.0"].to_vec1::<f32>().unwrap(), vec![0.3f32]);
    }
}
