//! Test helpers: random tensors and a finite-difference gradient check (f64).

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::Result;

/// The bit patterns of `t`'s values (f32 or f64, widened to f64 exactly), for bitwise
/// comparisons.
pub fn bits(t: &Tensor) -> Vec<u64> {
    t.flatten_all()
        .and_then(|t| t.to_dtype(DType::F64))
        .and_then(|t| t.to_vec1::<f64>())
        .expect("a float tensor")
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

/// The gradients of `Σ y ⊙ probe`: the backward of `y` against the upstream gradient `probe`
/// (one probe for an op and its reference gives comparable gradients).
pub fn probed_grads(y: Tensor, probe: &Tensor) -> GradStore {
    (y * probe).unwrap().sum_all().unwrap().backward().unwrap()
}

/// A tensor of `shape` with entries from U(−1, 1).
pub fn random_tensor(shape: &[usize], dtype: DType, rng: &mut ChaCha8Rng) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

/// Checks candle's gradients of the scalar `f(inputs)` with respect to every input (f64)
/// against central finite differences, element by element (at most 60 elements per input,
/// spread evenly).
pub fn assert_grads_match_fd(inputs: &[Tensor], f: impl Fn(&[Tensor]) -> Result<Tensor>) {
    let vars: Vec<Var> = inputs
        .iter()
        .map(|t| Var::from_tensor(&t.to_dtype(DType::F64).unwrap()).unwrap())
        .collect();
    let tensors: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let y = f(&tensors).unwrap();
    let grads = y.backward().unwrap();
    let eval = |ts: &[Tensor]| f(ts).unwrap().to_scalar::<f64>().unwrap();
    let h = 1e-6;
    for (i, var) in vars.iter().enumerate() {
        let g = grads
            .get(var.as_tensor())
            .map(|g| g.flatten_all().unwrap().to_vec1::<f64>().unwrap())
            .unwrap_or_else(|| vec![0.0; var.elem_count()]);
        let base = var
            .as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let n = base.len();
        let step = n.div_ceil(60).max(1);
        for j in (0..n).step_by(step) {
            let mut plus = base.clone();
            plus[j] += h;
            let mut minus = base.clone();
            minus[j] -= h;
            let mk = |v: Vec<f64>| Tensor::from_vec(v, var.dims(), &Device::Cpu).unwrap();
            let mut tp: Vec<Tensor> = tensors.clone();
            tp[i] = mk(plus);
            let mut tm: Vec<Tensor> = tensors.clone();
            tm[i] = mk(minus);
            let fd = (eval(&tp) - eval(&tm)) / (2.0 * h);
            let tol = 1e-6 * (1.0 + fd.abs().max(g[j].abs()));
            assert!(
                (fd - g[j]).abs() <= tol,
                "input {i} element {j}: autograd {} vs finite difference {fd}",
                g[j]
            );
        }
    }
}

/// Asserts that `a` and `b` have the same shape and agree element by element within
/// `tol · (1 + |b|)`.
pub fn assert_close(a: &Tensor, b: &Tensor, tol: f64, what: &str) {
    assert_eq!(a.dims(), b.dims(), "{what}");
    let a = a
        .to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    let b = b
        .to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f64>()
        .unwrap();
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "{what}: element {i}: {x} vs {y}"
        );
    }
}
