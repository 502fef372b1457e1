//! Adam, written out over candle `Var`s so that its state is ours to save and restore.
//!
//! candle-nn's `AdamW` keeps its moments private, so a resumed run could not continue exactly
//! where it stopped. Here the first and second moments (plain `Vec<f32>` per parameter) and the
//! per-parameter step counts are public state, and the update is PyTorch's `torch.optim.Adam`
//! (no weight decay, no amsgrad):
//!
//! ```text
//! m ← β₁ m + (1 − β₁) g          v ← β₂ v + (1 − β₂) g²
//! p ← p − (lr / (1 − β₁ᵗ)) · m / (√v / √(1 − β₂ᵗ) + ε)
//! ```
//!
//! The update runs in place on the parameter's storage (a candle `InplaceOp1`), so a step
//! allocates nothing. [`global_grad_norm`] and [`clip_coefficient`] give PyTorch's
//! `clip_grad_norm_`, which candle lacks; the coefficient is applied to the gradient inside
//! [`Adam::step`] rather than by rewriting the `GradStore`.

use rayon::prelude::*;
use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, InplaceOp1, Layout, Var};
use serde::{Deserialize, Serialize};

use crate::util::with_f32_slice;
use crate::{Error, Result};

/// Adam's hyper-parameters (the learning rate is passed to every step: PPO adapts it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Decay of the first moment.
    pub beta1: f64,
    /// Decay of the second moment.
    pub beta2: f64,
    /// Added to the denominator.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam over a fixed, ordered list of f32 parameters.
#[derive(Debug)]
pub struct Adam {
    cfg: AdamConfig,
    vars: Vec<Var>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    steps: Vec<u64>,
}

/// Parameters per parallel block of the step.
const ADAM_BLOCK: usize = 1 << 14;

struct AdamKernel<'a> {
    grad: &'a [f32],
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
    scale: f32,
    beta1: f32,
    beta2: f32,
    one_minus_beta1: f32,
    one_minus_beta2: f32,
    step_size: f32,
    bc2_sqrt: f32,
    eps: f32,
}

impl InplaceOp1 for AdamKernel<'_> {
    fn name(&self) -> &'static str {
        "adam-step"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> candle_core::Result<()> {
        let CpuStorage::F32(data) = storage else {
            candle_core::bail!("adam: parameters must be f32");
        };
        if !layout.is_contiguous() {
            candle_core::bail!("adam: parameter is not contiguous");
        }
        let n = layout.shape().elem_count();
        let p = &mut data[layout.start_offset()..layout.start_offset() + n];
        let mut m = self.m.borrow_mut();
        let mut v = self.v.borrow_mut();
        let (b1, b2) = (self.beta1, self.beta2);
        let (c1, c2) = (self.one_minus_beta1, self.one_minus_beta2);
        // Element-wise, so the blocks may run on any thread in any order: the same bits.
        // Serial, the step was 0.55 % of a PPO update's samples on the calling thread while
        // the other thread waited (`perf`, two threads).
        let (scale, bc2_sqrt, eps, step) = (self.scale, self.bc2_sqrt, self.eps, self.step_size);
        p.par_chunks_mut(ADAM_BLOCK)
            .zip(m[..n].par_chunks_mut(ADAM_BLOCK))
            .zip(v[..n].par_chunks_mut(ADAM_BLOCK))
            .zip(self.grad[..n].par_chunks(ADAM_BLOCK))
            .for_each(|(((p, m), v), grad)| {
                for (((p, m), v), &g) in p.iter_mut().zip(m).zip(v).zip(grad) {
                    let g = g * scale;
                    *m = b1 * *m + c1 * g;
                    *v = b2 * *v + c2 * g * g;
                    let denom = v.sqrt() / bc2_sqrt + eps;
                    *p -= step * *m / denom;
                }
            });
        Ok(())
    }
}

impl Adam {
    /// An optimiser for `vars` (all f32) with zeroed moments.
    pub fn new(vars: Vec<Var>, cfg: AdamConfig) -> Result<Self> {
        if let Some(v) = vars.iter().find(|v| v.dtype() != DType::F32) {
            return Err(Error::Config(format!(
                "adam: parameters must be f32, found {:?}",
                v.dtype()
            )));
        }
        let m = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let v2 = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let steps = vec![0; vars.len()];
        Ok(Self {
            cfg,
            vars,
            m,
            v: v2,
            steps,
        })
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.cfg
    }

    /// One update with learning rate `lr`, the gradients in `grads` multiplied by `grad_scale`.
    /// Parameters without a gradient are left alone (their step count does not advance), as
    /// in PyTorch.
    pub fn step(&mut self, grads: &GradStore, lr: f64, grad_scale: f32) -> Result<()> {
        for (i, var) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            self.steps[i] += 1;
            let t = self.steps[i] as i32;
            let bc1 = 1.0 - self.cfg.beta1.powi(t);
            let bc2 = 1.0 - self.cfg.beta2.powi(t);
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            with_f32_slice(g, |grad| -> Result<()> {
                if grad.len() != m.len() {
                    return Err(Error::Config("adam: gradient has the wrong size".into()));
                }
                let k = AdamKernel {
                    grad,
                    m: RefCell::new(m.as_mut_slice()),
                    v: RefCell::new(v.as_mut_slice()),
                    scale: grad_scale,
                    beta1: self.cfg.beta1 as f32,
                    beta2: self.cfg.beta2 as f32,
                    // 1 − β in f64 first: in f32, 1 − 0.999 loses four digits.
                    one_minus_beta1: (1.0 - self.cfg.beta1) as f32,
                    one_minus_beta2: (1.0 - self.cfg.beta2) as f32,
                    step_size: (lr / bc1) as f32,
                    bc2_sqrt: bc2.sqrt() as f32,
                    eps: self.cfg.eps as f32,
                };
                var.as_tensor().inplace_op1(&k)?;
                Ok(())
            })??;
        }
        Ok(())
    }

    /// The parameters, in order.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// First moments, one `Vec` per parameter.
    pub fn first_moments(&self) -> &[Vec<f32>] {
        &self.m
    }

    /// Second moments, one `Vec` per parameter.
    pub fn second_moments(&self) -> &[Vec<f32>] {
        &self.v
    }

    /// Steps taken by each parameter.
    pub fn steps(&self) -> &[u64] {
        &self.steps
    }

    /// Restores moments and step counts (sizes must match the parameters).
    pub fn set_state(&mut self, m: Vec<Vec<f32>>, v: Vec<Vec<f32>>, steps: Vec<u64>) -> Result<()> {
        let n = self.vars.len();
        if m.len() != n || v.len() != n || steps.len() != n {
            return Err(Error::Config(format!(
                "adam state for {} parameters, optimiser has {n}",
                m.len()
            )));
        }
        for (i, var) in self.vars.iter().enumerate() {
            if m[i].len() != var.elem_count() || v[i].len() != var.elem_count() {
                return Err(Error::Config(format!(
                    "adam state of parameter {i} has the wrong size"
                )));
            }
        }
        self.m = m;
        self.v = v;
        self.steps = steps;
        Ok(())
    }
}

/// `‖g‖₂` over the gradients of all `vars` together (f64 accumulation, fixed order).
pub fn global_grad_norm(vars: &[Var], grads: &GradStore) -> Result<f64> {
    let mut sq = 0.0f64;
    for var in vars {
        if let Some(g) = grads.get(var.as_tensor()) {
            sq += with_f32_slice(g, |s| {
                s.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>()
            })?;
        }
    }
    Ok(sq.sqrt())
}

/// PyTorch's `clip_grad_norm_` factor: `max_norm / (norm + 1e-6)`, capped at 1.
pub fn clip_coefficient(norm: f64, max_norm: f64) -> f32 {
    (max_norm / (norm + 1e-6)).min(1.0) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    #[test]
    fn two_steps_match_hand_computed_values() {
        let p = Var::from_tensor(&Tensor::new(&[1.0f32, -2.0], &Device::Cpu).unwrap()).unwrap();
        let mut adam = Adam::new(vec![p.clone()], AdamConfig::default()).unwrap();
        // loss = 3·p₀ + p₁²  →  g = (3, 2 p₁)
        let loss = |p: &Var| {
            ((p.as_tensor().get(0).unwrap() * 3.0).unwrap()
                + p.as_tensor().get(1).unwrap().sqr().unwrap())
            .unwrap()
        };
        let lr = 0.1;
        let mut want = [1.0f64, -2.0];
        let (mut m, mut v) = ([0.0f64; 2], [0.0f64; 2]);
        for t in 1..=2 {
            let g = [3.0, 2.0 * want[1]];
            let grads = loss(&p).backward().unwrap();
            adam.step(&grads, lr, 1.0).unwrap();
            for i in 0..2 {
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let mh = m[i] / (1.0 - 0.9f64.powi(t));
                let vh = v[i] / (1.0 - 0.999f64.powi(t));
                want[i] -= lr * mh / (vh.sqrt() + 1e-8);
            }
            let got = p.as_tensor().to_vec1::<f32>().unwrap();
            for i in 0..2 {
                assert!(
                    (got[i] as f64 - want[i]).abs() < 1e-6,
                    "step {t}: {got:?} vs {want:?}"
                );
            }
        }
        // First step of Adam moves every coordinate by ≈ lr, whatever the gradient's size.
        assert_eq!(adam.steps(), &[2]);
        assert!((adam.first_moments()[0][0] as f64 - (0.9 * 0.3 + 0.3)).abs() < 1e-6);
    }

    #[test]
    fn grad_norm_and_clip_coefficient() {
        let a = Var::from_tensor(&Tensor::new(&[3.0f32], &Device::Cpu).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::new(&[1.0f32, 1.0], &Device::Cpu).unwrap()).unwrap();
        // loss = a·1 + b₀·4 + b₁·0  → grads (1), (4, 0)... use a·(1) and b·(4,0) via weights.
        let w = Tensor::new(&[4.0f32, 0.0], &Device::Cpu).unwrap();
        let loss = (a.as_tensor().sum_all().unwrap()
            + (b.as_tensor() * &w).unwrap().sum_all().unwrap())
        .unwrap();
        let grads = loss.backward().unwrap();
        let n = global_grad_norm(&[a.clone(), b.clone()], &grads).unwrap();
        assert!((n - 17f64.sqrt()).abs() < 1e-9);
        assert!((clip_coefficient(n, 1.0) as f64 - 1.0 / (17f64.sqrt() + 1e-6)).abs() < 1e-7);
        assert_eq!(clip_coefficient(0.5, 1.0), 1.0);
    }
}
