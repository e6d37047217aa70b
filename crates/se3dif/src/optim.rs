//! Adam with inspectable state, so that a training checkpoint holds the moments and a resumed
//! run takes the same steps as an uninterrupted one.
//!
//! The update is Adam's (Kingma & Ba), without weight decay: with gradient `g` at step `t`
//! (from 1), `m ← β₁ m + (1 − β₁) g`, `v ← β₂ v + (1 − β₂) g²`,
//! `θ ← θ − lr · (m / (1 − β₁ᵗ)) / (√(v / (1 − β₂ᵗ)) + ε)`; the same arithmetic as candle's
//! `AdamW` with zero weight decay. A variable without a gradient in a step keeps its value and
//! its moments.

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use crate::error::{Result, Se3DifError};

/// Adam's constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay (0.9).
    pub beta1: f64,
    /// Second-moment decay (0.999).
    pub beta2: f64,
    /// Denominator offset (1e-8).
    pub eps: f64,
}

impl AdamParams {
    /// Adam's usual constants at learning rate `lr`.
    pub fn new(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam over named variables.
#[derive(Debug)]
pub struct Adam {
    params: AdamParams,
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: u64,
}

impl Adam {
    /// Adam over `vars` (name, variable), moments zero, no step taken.
    pub fn new(vars: Vec<(String, Var)>, params: AdamParams) -> Result<Self> {
        let m = vars
            .iter()
            .map(|(_, v)| v.as_tensor().zeros_like())
            .collect::<candle_core::Result<Vec<_>>>()?;
        let v = m.clone();
        Ok(Self {
            params,
            vars,
            m,
            v,
            t: 0,
        })
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One update from `grads`.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let p = self.params;
        let t = i32::try_from(self.t).unwrap_or(i32::MAX);
        let bc1 = 1.0 - p.beta1.powi(t);
        let bc2 = 1.0 - p.beta2.powi(t);
        for (k, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            // Detached, as in `edf_model::train`: `g` carries the step's graph, and moments
            // computed from it would chain every step's graph to the next (the memory grew
            // ~0.3 GB a second); the update then records no ops at all.
            let g = g.detach();
            let theta = var.as_tensor().detach();
            let m = ((&self.m[k] * p.beta1)? + (&g * (1.0 - p.beta1))?)?;
            let v = ((&self.v[k] * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
            let m_hat = (&m / bc1)?;
            let v_hat = (&v / bc2)?;
            let delta = ((m_hat / (v_hat.sqrt()? + p.eps)?)? * p.lr)?;
            var.set(&theta.sub(&delta)?)?;
            self.m[k] = m;
            self.v[k] = v;
        }
        Ok(())
    }

    /// The moments by variable name: `(prefix + "m." + name, m)` and `(prefix + "v." + name, v)`.
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.vars.len());
        for (k, (name, _)) in self.vars.iter().enumerate() {
            out.push((format!("{prefix}m.{name}"), self.m[k].clone()));
            out.push((format!("{prefix}v.{name}"), self.v[k].clone()));
        }
        out
    }

    /// Restores the moments written by [`Adam::state`] with the same `prefix`, and the step
    /// count `t`.
    ///
    /// # Errors
    /// A moment missing from `tensors`, or of another shape than its variable.
    pub fn restore(
        &mut self,
        prefix: &str,
        tensors: &HashMap<String, Tensor>,
        t: u64,
    ) -> Result<()> {
        for (k, (name, var)) in self.vars.iter().enumerate() {
            for (which, slot) in [("m", &mut self.m[k]), ("v", &mut self.v[k])] {
                let key = format!("{prefix}{which}.{name}");
                let x = tensors.get(&key).ok_or_else(|| {
                    Se3DifError::Input(format!("optimizer tensor `{key}` is missing"))
                })?;
                if x.shape() != var.shape() {
                    return Err(Se3DifError::Input(format!(
                        "optimizer tensor `{key}` has shape {:?}, its parameter {:?}",
                        x.shape(),
                        var.shape()
                    )));
                }
                *slot = x.to_dtype(var.dtype())?;
            }
        }
        self.t = t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    /// The update equals candle's `AdamW` without weight decay, step after step.
    #[test]
    fn matches_candle_adamw_without_weight_decay() {
        use candle_nn::Optimizer;
        let dev = Device::Cpu;
        let init = Tensor::new(&[[0.3f64, -1.2], [2.0, 0.5]], &dev).unwrap();
        let a = Var::from_tensor(&init).unwrap();
        let b = Var::from_tensor(&init).unwrap();
        let mut ours = Adam::new(vec![("w".into(), a.clone())], AdamParams::new(0.05)).unwrap();
        let mut theirs = candle_nn::AdamW::new(
            vec![b.clone()],
            candle_nn::ParamsAdamW {
                lr: 0.05,
                weight_decay: 0.0,
                ..Default::default()
            },
        )
        .unwrap();
        for _ in 0..5 {
            let la = a.as_tensor().sqr().unwrap().sum_all().unwrap();
            ours.step(&la.backward().unwrap()).unwrap();
            let lb = b.as_tensor().sqr().unwrap().sum_all().unwrap();
            theirs.step(&lb.backward().unwrap()).unwrap();
        }
        let d = (a.as_tensor() - b.as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!(d < 1e-12, "{d}");
        assert_ne!(a.as_tensor().to_vec2::<f64>().unwrap()[0][0], 0.3);
    }

    /// The moments hold values, not graphs: a gradient of a loss of the parameters carries
    /// its graph, and moments that kept it would chain every step's graph to the next one's
    /// (memory growing without bound over a run).
    #[test]
    fn moments_keep_no_graph() {
        let w =
            Var::from_tensor(&Tensor::new(&[1.0f32, -2.0, 0.5], &Device::Cpu).unwrap()).unwrap();
        let mut opt = Adam::new(vec![("w".into(), w.clone())], AdamParams::new(0.1)).unwrap();
        for _ in 0..3 {
            let l = w.as_tensor().sqr().unwrap().sum_all().unwrap();
            let grads = l.backward().unwrap();
            assert!(grads.get(w.as_tensor()).unwrap().track_op());
            opt.step(&grads).unwrap();
        }
        for (name, t) in opt.state("adam.") {
            assert!(!t.track_op(), "{name} keeps a graph");
        }
    }

    /// Saving and restoring the state continues the same trajectory.
    #[test]
    fn restored_state_continues_identically() {
        let dev = Device::Cpu;
        let init = Tensor::new(&[1.0f32, -2.0, 0.5], &dev).unwrap();
        let run = |split: Option<usize>| -> Vec<f32> {
            let w = Var::from_tensor(&init).unwrap();
            let mut opt = Adam::new(vec![("w".into(), w.clone())], AdamParams::new(0.1)).unwrap();
            for k in 0..6 {
                if split == Some(k) {
                    let state: HashMap<String, Tensor> = opt.state("adam.").into_iter().collect();
                    let w2 = Var::from_tensor(&w.as_tensor().copy().unwrap()).unwrap();
                    opt = Adam::new(vec![("w".into(), w2.clone())], AdamParams::new(0.1)).unwrap();
                    opt.restore("adam.", &state, k as u64).unwrap();
                    for _ in k..6 {
                        let l = (w2.as_tensor().sqr().unwrap() * 3.0)
                            .unwrap()
                            .sum_all()
                            .unwrap();
                        opt.step(&l.backward().unwrap()).unwrap();
                    }
                    return w2.as_tensor().to_vec1().unwrap();
                }
                let l = (w.as_tensor().sqr().unwrap() * 3.0)
                    .unwrap()
                    .sum_all()
                    .unwrap();
                opt.step(&l.backward().unwrap()).unwrap();
            }
            w.as_tensor().to_vec1().unwrap()
        };
        assert_eq!(run(None), run(Some(3)));
        let w = Var::from_tensor(&init).unwrap();
        let mut opt = Adam::new(vec![("w".into(), w)], AdamParams::new(0.1)).unwrap();
        assert!(opt.restore("adam.", &HashMap::new(), 1).is_err());
    }
}
