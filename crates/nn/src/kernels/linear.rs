//! A dense layer with its activation, `act(x Wᵀ + b)`, as one op.
//!
//! Forward: blocks of rows, each one `gemm` followed, while its product is still in cache, by
//! one pass adding the bias and applying the activation. Backward: one pass turning the incoming gradient into the pre-activation
//! gradient (the activation's derivative is read off its output) while summing the bias
//! gradient, then `dx = g W` and `dW = gᵀ x` as two `gemm`s, each only when that argument
//! needs a gradient (the first layer of an encoder reads observations, which do not).
//!
//! Measured at batch 6144, forward / backward of `Linear 512→256 + ELU`: stock candle ops
//! 43.6 / 138 ms, this op 27 / 80 ms (2 threads on a machine shared with another job); what is
//! left is the `gemm`s (the forward matmul alone: 31 ms on one thread).

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Tensor};

use super::Activation;
use super::rows::grad_colsum_from;
use super::{
    Float, MatRef, cpu_slice, float_dtype, matmul_bias_act_new, matmul_new, tensor_from, with_grad,
    with_tensor,
};

/// `act(x Wᵀ + b)` for `x` `[n, in]`, `weight` `[out, in]` (PyTorch's layout), `bias` `[out]`;
/// returns `[n, out]`. Any strides are accepted; f32 or f64.
pub fn linear(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    act: Activation,
) -> candle_core::Result<Tensor> {
    float_dtype(&[x, weight, bias])?;
    let (_, i) = x.dims2()?;
    let (o, wi) = weight.dims2()?;
    if wi != i || bias.dims() != [o] {
        candle_core::bail!(
            "linear: input {:?}, weight {:?}, bias {:?} do not fit",
            x.dims(),
            weight.dims(),
            bias.dims()
        );
    }
    x.apply_op3(weight, bias, LinearAct(act))
}

struct LinearAct(Activation);

/// Strides `(row, column)` of a 2-D layout.
fn strides2(l: &Layout) -> (usize, usize) {
    let s = l.stride();
    (s[0], s[1])
}

/// The bias as a contiguous vector (it is tiny; candle may hand over a strided view).
fn bias_vec<T: Float>(b: &[T], l: &Layout) -> Vec<T> {
    let s = l.stride()[0];
    (0..l.dims()[0]).map(|j| b[j * s]).collect()
}

fn forward<T: Float>(
    act: Activation,
    (x, xl): (&[T], &Layout),
    (w, wl): (&[T], &Layout),
    (b, bl): (&[T], &Layout),
) -> Vec<T> {
    let (n, i) = (xl.dims()[0], xl.dims()[1]);
    let o = wl.dims()[0];
    let (xr, xc) = strides2(xl);
    let (wr, wc) = strides2(wl);
    let lhs = MatRef {
        data: &x[xl.start_offset()..],
        rs: xr,
        cs: xc,
    };
    // rhs[k, j] = W[j, k]
    let rhs = MatRef {
        data: &w[wl.start_offset()..],
        rs: wc,
        cs: wr,
    };
    matmul_bias_act_new(
        (n, o, i),
        lhs,
        rhs,
        act,
        &bias_vec(&b[bl.start_offset()..], bl),
    )
}

type Grads = (Option<Tensor>, Option<Tensor>, Option<Tensor>);

fn backward<T: Float>(
    act: Activation,
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    y: &Tensor,
    grad: &Tensor,
) -> candle_core::Result<Grads> {
    let (n, o) = y.dims2()?;
    let i = w.dims()[1];
    let y = y.contiguous()?;
    let (g, db) = with_grad::<T, _>(grad, |gs| {
        with_tensor::<T, _>(&y, |ys, _| Ok(grad_colsum_from(act, &ys[..n * o], gs, o)))
    })?;
    let dx = if x.track_op() {
        let dx = with_tensor::<T, _>(w, |ws, wl| {
            let (wr, wc) = strides2(wl);
            let rhs = MatRef {
                data: ws,
                rs: wr,
                cs: wc,
            };
            Ok(matmul_new((n, i, o), MatRef::rows(&g, o), rhs))
        })?;
        Some(tensor_from(dx, &[n, i])?)
    } else {
        None
    };
    let dw = if w.track_op() {
        let dw = with_tensor::<T, _>(x, |xs, xl| {
            let (xr, xc) = strides2(xl);
            let rhs = MatRef {
                data: xs,
                rs: xr,
                cs: xc,
            };
            Ok(matmul_new((o, i, n), MatRef::transposed(&g, o), rhs))
        })?;
        Some(tensor_from(dw, &[o, i])?)
    } else {
        None
    };
    let db = if b.track_op() {
        Some(tensor_from(db, &[o])?)
    } else {
        None
    };
    Ok((dx, dw, db))
}

impl CustomOp3 for LinearAct {
    fn name(&self) -> &'static str {
        "linear-act"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let shape = Shape::from((xl.dims()[0], wl.dims()[0]));
        let out = match xs.dtype() {
            DType::F32 => CpuStorage::F32(forward::<f32>(
                self.0,
                (cpu_slice(xs)?, xl),
                (cpu_slice(ws)?, wl),
                (cpu_slice(bs)?, bl),
            )),
            DType::F64 => CpuStorage::F64(forward::<f64>(
                self.0,
                (cpu_slice(xs)?, xl),
                (cpu_slice(ws)?, wl),
                (cpu_slice(bs)?, bl),
            )),
            d => candle_core::bail!("linear: unsupported dtype {d:?}"),
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Grads> {
        match x.dtype() {
            DType::F32 => backward::<f32>(self.0, x, w, b, y, grad),
            _ => backward::<f64>(self.0, x, w, b, y, grad),
        }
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

    fn stock(x: &Tensor, w: &Tensor, b: &Tensor, act: Activation) -> Tensor {
        let y = x.matmul(&w.t().unwrap()).unwrap().broadcast_add(b).unwrap();
        match act {
            Activation::Elu => y.elu(1.0).unwrap(),
            Activation::Relu => y.relu().unwrap(),
            Activation::Tanh => y.tanh().unwrap(),
            Activation::Identity => y,
        }
    }

    const ACTS: [Activation; 4] = [
        Activation::Elu,
        Activation::Relu,
        Activation::Tanh,
        Activation::Identity,
    ];

    #[test]
    fn equals_stock_candle_forward_and_backward() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for act in ACTS {
            for dtype in [DType::F64, DType::F32] {
                // 300 rows: several row blocks; scaled so ELU sees its whole negative range.
                let x = (random_tensor(&[300, 13], dtype, &mut rng) * 3.0).unwrap();
                let w = random_tensor(&[9, 13], dtype, &mut rng);
                let b = random_tensor(&[9], dtype, &mut rng);
                let probe = random_tensor(&[300, 9], dtype, &mut rng);
                let vars: Vec<candle_core::Var> = [&x, &w, &b]
                    .iter()
                    .map(|t| candle_core::Var::from_tensor(t).unwrap())
                    .collect();
                let t: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
                let ours = linear(&t[0], &t[1], &t[2], act).unwrap();
                let theirs = stock(&t[0], &t[1], &t[2], act);
                let tol = if dtype == DType::F64 { 1e-12 } else { 2e-5 };
                assert_close(&ours, &theirs, tol, &format!("{act:?} {dtype:?} forward"));
                let (go, gt) = (probed_grads(ours, &probe), probed_grads(theirs, &probe));
                for (k, v) in t.iter().enumerate() {
                    let (a, b) = (go.get(v).unwrap(), gt.get(v).unwrap());
                    assert_close(a, b, tol * 10.0, &format!("{act:?} {dtype:?} grad {k}"));
                }
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for act in ACTS {
            let x = random_tensor(&[7, 5], DType::F64, &mut rng);
            let w = random_tensor(&[4, 5], DType::F64, &mut rng);
            let b = random_tensor(&[4], DType::F64, &mut rng);
            let probe = random_tensor(&[7, 4], DType::F64, &mut rng);
            assert_grads_match_fd(&[x, w, b], |v| {
                Ok((linear(&v[0], &v[1], &v[2], act)? * &probe)?.sum_all()?)
            });
        }
    }

    #[test]
    fn strided_input_and_weight_are_read_as_they_are() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let xt = random_tensor(&[5, 6], DType::F64, &mut rng);
        let wt = random_tensor(&[5, 3], DType::F64, &mut rng);
        let b = random_tensor(&[3], DType::F64, &mut rng);
        let (x, w) = (xt.t().unwrap(), wt.t().unwrap());
        let ours = linear(&x, &w, &b, Activation::Elu).unwrap();
        assert_close(&ours, &stock(&x, &w, &b, Activation::Elu), 1e-12, "strided");
    }
}
