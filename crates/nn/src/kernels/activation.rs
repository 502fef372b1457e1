//! A point-wise activation as one op, forward and backward.
//!
//! candle's `elu` computes a scalar `exp` per element and its backward is built from several
//! more ops. Here the forward is one pass with the branch-free polynomial `exp` of
//! [`Float::expm1_nonpos`](super::Float::expm1_nonpos) and the backward one pass reading the
//! derivative off the output. The layers fuse the same passes into [`linear`](super::linear)
//! and [`conv1d`](super::conv1d); this op serves an activation applied on its own.
//!
//! Measured on 6144 × 512 f32, one thread: candle's `elu` 22.5 ms, this op's forward 2.8 ms
//! (output allocation included).

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, DType, Layout, Shape, Tensor};
use serde::{Deserialize, Serialize};

use super::rows::{act_grad_inplace, act_inplace};
use super::{Float, cpu_slice, float_dtype, tensor_from, with_tensor};

/// A point-wise non-linearity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `x` for `x > 0`, `exp(x) − 1` otherwise (legged_gym's choice).
    #[default]
    Elu,
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
    /// No non-linearity.
    Identity,
}

impl Activation {
    /// Applies the activation.
    pub fn apply(self, x: &Tensor) -> crate::Result<Tensor> {
        Ok(activation(x, self)?)
    }
}

/// `act(x)` element by element, any shape, f32 or f64.
pub fn activation(x: &Tensor, act: Activation) -> candle_core::Result<Tensor> {
    if act == Activation::Identity {
        return Ok(x.clone());
    }
    float_dtype(&[x])?;
    x.contiguous()?.apply_op1(Act(act))
}

struct Act(Activation);

fn forward<T: Float>(act: Activation, x: &[T]) -> Vec<T> {
    let mut y = x.to_vec();
    act_inplace(act, &mut y);
    y
}

fn backward<T: Float>(act: Activation, y: &Tensor, grad: &Tensor) -> candle_core::Result<Tensor> {
    let mut g: Vec<T> = grad.contiguous()?.flatten_all()?.to_vec1()?;
    with_tensor::<T, _>(y, |ys, _| {
        act_grad_inplace(act, &ys[..g.len()], &mut g);
        Ok(())
    })?;
    tensor_from(g, y.dims())
}

impl CustomOp1 for Act {
    fn name(&self) -> &'static str {
        "activation"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        if !l.is_contiguous() {
            candle_core::bail!("activation: argument must be contiguous");
        }
        let n = l.shape().elem_count();
        let o = l.start_offset();
        let out = match s.dtype() {
            DType::F32 => CpuStorage::F32(forward(self.0, &cpu_slice::<f32>(s)?[o..o + n])),
            DType::F64 => CpuStorage::F64(forward(self.0, &cpu_slice::<f64>(s)?[o..o + n])),
            d => candle_core::bail!("activation: unsupported dtype {d:?}"),
        };
        Ok((out, l.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, y: &Tensor, grad: &Tensor) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(match y.dtype() {
            DType::F32 => backward::<f32>(self.0, y, grad)?,
            _ => backward::<f64>(self.0, y, grad)?,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modules::testing::{
        assert_close, assert_grads_match_fd, probed_grads, random_tensor,
    };
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn elu_equals_candle_elu_forward_and_backward() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for (dtype, tol) in [(DType::F64, 1e-14), (DType::F32, 3e-7)] {
            // 40 000 values over (−20, 20): every branch and the whole exp range that matters.
            let x = (random_tensor(&[200, 200], dtype, &mut rng) * 20.0).unwrap();
            let var = candle_core::Var::from_tensor(&x).unwrap();
            let ours = activation(var.as_tensor(), Activation::Elu).unwrap();
            let theirs = var.as_tensor().elu(1.0).unwrap();
            assert_close(&ours, &theirs, tol, &format!("{dtype:?} forward"));
            let probe = random_tensor(&[200, 200], dtype, &mut rng);
            let (go, gt) = (probed_grads(ours, &probe), probed_grads(theirs, &probe));
            let (a, b) = (
                go.get(var.as_tensor()).unwrap(),
                gt.get(var.as_tensor()).unwrap(),
            );
            assert_close(a, b, tol * 4.0, &format!("{dtype:?} backward"));
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        for act in [Activation::Elu, Activation::Relu, Activation::Tanh] {
            let x = (random_tensor(&[4, 6], DType::F64, &mut rng) * 2.0).unwrap();
            let probe = random_tensor(&[4, 6], DType::F64, &mut rng);
            assert_grads_match_fd(&[x], |v| Ok((activation(&v[0], act)? * &probe)?.sum_all()?));
        }
    }
}
