//! A valid, strided 1-D convolution, channels-last, with bias and activation, as one op.
//!
//! With `x` `[batch, len, c_in]`, output position `j` of a sample reads input positions
//! `j·stride … j·stride + kernel − 1`, which are `kernel · c_in` consecutive values of the
//! sample's row. Forward: every window is copied into one row of an unfold buffer
//! `[batch · l_out, kernel · c_in]` (no copy at all when the windows tile the input, as in the
//! scan encoder's first layer), one `gemm` multiplies it by the weight rearranged to
//! `[kernel · c_in, c_out]`, and one pass adds the bias and applies the activation (block by
//! block of rows, while each block's product is in cache). Backward:
//! the activation / bias-gradient pass, `dW = gᵀ · unfold(x)` as one `gemm` (the unfold is
//! rebuilt rather than kept alive in the graph), and `dx` as `g · W` into window rows that are
//! added back onto their input positions, sample by sample in parallel.
//!
//! Measured at batch 6144, forward / backward, `index_select` + matmul + `elu` against this op
//! (2 threads on a machine shared with another job): scan `conv 16→16 k3 s2` 12.5 / 36 ms →
//! 6.3 / 28 ms, history `conv 30→20 k8 s4` 61 / 278 ms → 46 / 177 ms.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::Activation;
use super::rows::{BLOCK_ROWS, grad_colsum_from};
use super::{
    Float, MatRef, cpu_slice, float_dtype, matmul_bias_act_new, matmul_new, tensor_from, with_grad,
    with_tensor,
};

/// `act(conv(x, weight) + bias)`: `x` `[batch, len, c_in]` (channels-last), `weight`
/// PyTorch's `[c_out, c_in, kernel]`, `bias` `[c_out]`; returns `[batch, l_out, c_out]` with
/// `l_out = (len − kernel) / stride + 1`. f32 or f64.
pub fn conv1d(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    act: Activation,
) -> candle_core::Result<Tensor> {
    float_dtype(&[x, weight, bias])?;
    let (_, len, c_in) = x.dims3()?;
    let (c_out, w_c_in, kernel) = weight.dims3()?;
    if w_c_in != c_in || bias.dims() != [c_out] || stride == 0 || kernel == 0 || kernel > len {
        candle_core::bail!(
            "conv1d: input {:?}, weight {:?}, bias {:?}, stride {stride} do not fit",
            x.dims(),
            weight.dims(),
            bias.dims()
        );
    }
    let op = Conv {
        stride,
        kernel,
        len,
        c_in,
        c_out,
        act,
    };
    x.contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)
}

/// The shape of one convolution (and its activation).
#[derive(Clone, Copy, Debug)]
pub(super) struct Conv {
    pub stride: usize,
    pub kernel: usize,
    pub len: usize,
    pub c_in: usize,
    pub c_out: usize,
    pub act: Activation,
}

impl Conv {
    pub fn l_out(&self) -> usize {
        (self.len - self.kernel) / self.stride + 1
    }

    /// Width of one window row, `kernel · c_in`.
    pub fn kc(&self) -> usize {
        self.kernel * self.c_in
    }

    /// True when the windows tile each sample exactly, so `x` already is the unfold buffer.
    pub fn tiles(&self) -> bool {
        self.kernel == self.stride && self.l_out() * self.kernel == self.len
    }

    /// `w2[o, k·c_in + c] = weight[o, c, k]` (contiguous weight).
    pub fn rearrange<T: Float>(&self, w: &[T]) -> Vec<T> {
        let (ci, k) = (self.c_in, self.kernel);
        let mut w2 = vec![T::ZERO; self.c_out * k * ci];
        for o in 0..self.c_out {
            for c in 0..ci {
                for kk in 0..k {
                    w2[o * k * ci + kk * ci + c] = w[o * ci * k + c * k + kk];
                }
            }
        }
        w2
    }

    /// The inverse of [`rearrange`](Self::rearrange).
    pub fn restore<T: Float>(&self, w2: &[T]) -> Vec<T> {
        let (ci, k) = (self.c_in, self.kernel);
        let mut w = vec![T::ZERO; self.c_out * ci * k];
        for o in 0..self.c_out {
            for c in 0..ci {
                for kk in 0..k {
                    w[o * ci * k + c * k + kk] = w2[o * k * ci + kk * ci + c];
                }
            }
        }
        w
    }

    /// Copies every window of the samples of `x` into a row of `cols`, on this thread.
    pub fn unfold_into<T: Float>(&self, x: &[T], cols: &mut [T]) {
        let (l_out, kc, row_len) = (self.l_out(), self.kc(), self.len * self.c_in);
        let step = self.stride * self.c_in;
        for (dst, src) in cols
            .chunks_exact_mut(l_out * kc)
            .zip(x.chunks_exact(row_len))
        {
            for (j, d) in dst.chunks_exact_mut(kc).enumerate() {
                d.copy_from_slice(&src[j * step..j * step + kc]);
            }
        }
    }

    /// Adds every window row of `dcols` onto its input positions in `dx`, on this thread.
    pub fn fold_into<T: Float>(&self, dcols: &[T], dx: &mut [T]) {
        let (l_out, kc, row_len) = (self.l_out(), self.kc(), self.len * self.c_in);
        let step = self.stride * self.c_in;
        for (dst, src) in dx
            .chunks_exact_mut(row_len)
            .zip(dcols.chunks_exact(l_out * kc))
        {
            for (j, s) in src.chunks_exact(kc).enumerate() {
                for (d, &v) in dst[j * step..j * step + kc].iter_mut().zip(s) {
                    *d += v;
                }
            }
        }
    }

    /// [`unfold_into`](Self::unfold_into) for `batch` samples, blocks of samples in parallel.
    fn unfold<T: Float>(&self, x: &[T], batch: usize, cols: &mut Vec<T>) {
        let (l_out, kc, row_len) = (self.l_out(), self.kc(), self.len * self.c_in);
        cols.resize(batch * l_out * kc, T::ZERO);
        cols.par_chunks_mut(BLOCK_ROWS * l_out * kc)
            .zip(x.par_chunks(BLOCK_ROWS * row_len))
            .for_each(|(dst, src)| self.unfold_into(src, dst));
    }

    /// The input gradient from the window-row gradient `dcols`, blocks of samples in parallel.
    fn fold<T: Float>(&self, dcols: &[T], batch: usize) -> Vec<T> {
        let (l_out, kc, row_len) = (self.l_out(), self.kc(), self.len * self.c_in);
        let mut dx = vec![T::ZERO; batch * row_len];
        dx.par_chunks_mut(BLOCK_ROWS * row_len)
            .zip(dcols.par_chunks(BLOCK_ROWS * l_out * kc))
            .for_each(|(dst, src)| self.fold_into(src, dst));
        dx
    }

    fn forward<T: Float>(&self, x: &[T], batch: usize, w: &[T], b: &[T]) -> Vec<T> {
        let (rows, kc) = (batch * self.l_out(), self.kc());
        let w2 = self.rearrange(w);
        let mut unfolded = Vec::new();
        let cols: &[T] = if self.tiles() {
            x
        } else {
            self.unfold(x, batch, &mut unfolded);
            &unfolded
        };
        matmul_bias_act_new(
            (rows, self.c_out, kc),
            MatRef::rows(cols, kc),
            MatRef::transposed(&w2, kc),
            self.act,
            b,
        )
    }

    fn backward<T: Float>(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let batch = x.dims()[0];
        let (rows, kc, c_out) = (batch * self.l_out(), self.kc(), self.c_out);
        let (g, db) = with_grad::<T, _>(grad, |gs| {
            with_tensor::<T, _>(y, |ys, _| {
                Ok(grad_colsum_from(self.act, &ys[..rows * c_out], gs, c_out))
            })
        })?;
        let dw = if w.track_op() {
            let dw2 = with_tensor::<T, _>(x, |xs, _| {
                let mut unfolded = Vec::new();
                let cols: &[T] = if self.tiles() {
                    &xs[..rows * kc]
                } else {
                    self.unfold(xs, batch, &mut unfolded);
                    &unfolded
                };
                Ok(matmul_new(
                    (c_out, kc, rows),
                    MatRef::transposed(&g, c_out),
                    MatRef::rows(cols, kc),
                ))
            })?;
            Some(tensor_from(
                self.restore(&dw2),
                &[c_out, self.c_in, self.kernel],
            )?)
        } else {
            None
        };
        let dx = if x.track_op() {
            let w2 = with_tensor::<T, _>(w, |ws, _| Ok(self.rearrange(ws)))?;
            let dcols = matmul_new(
                (rows, kc, c_out),
                MatRef::rows(&g, c_out),
                MatRef::rows(&w2, kc),
            );
            let dx = if self.tiles() {
                dcols
            } else {
                self.fold(&dcols, batch)
            };
            Some(tensor_from(dx, &[batch, self.len, self.c_in])?)
        } else {
            None
        };
        let db = if b.track_op() {
            Some(tensor_from(db, &[c_out])?)
        } else {
            None
        };
        Ok((dx, dw, db))
    }
}

impl CustomOp3 for Conv {
    fn name(&self) -> &'static str {
        "conv1d-act"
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
        if !(xl.is_contiguous() && wl.is_contiguous() && bl.is_contiguous()) {
            candle_core::bail!("conv1d: arguments must be contiguous");
        }
        let batch = xl.dims()[0];
        let shape = Shape::from((batch, self.l_out(), self.c_out));
        let n = batch * self.len * self.c_in;
        let nw = self.c_out * self.kc();
        fn part<'a, T: Float>(
            s: &'a CpuStorage,
            l: &Layout,
            n: usize,
        ) -> candle_core::Result<&'a [T]> {
            Ok(&cpu_slice::<T>(s)?[l.start_offset()..l.start_offset() + n])
        }
        let out = match xs.dtype() {
            DType::F32 => CpuStorage::F32(self.forward::<f32>(
                part(xs, xl, n)?,
                batch,
                part(ws, wl, nw)?,
                part(bs, bl, self.c_out)?,
            )),
            DType::F64 => CpuStorage::F64(self.forward::<f64>(
                part(xs, xl, n)?,
                batch,
                part(ws, wl, nw)?,
                part(bs, bl, self.c_out)?,
            )),
            d => candle_core::bail!("conv1d: unsupported dtype {d:?}"),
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
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        match x.dtype() {
            DType::F32 => self.backward::<f32>(x, w, b, y, grad),
            _ => self.backward::<f64>(x, w, b, y, grad),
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

    /// candle's own `conv1d` (channels-first) + bias: the forward reference.
    fn candle_conv(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize) -> Tensor {
        let c_out = w.dims()[0];
        x.transpose(1, 2)
            .unwrap()
            .contiguous()
            .unwrap()
            .conv1d(w, 0, stride, 1, 1)
            .unwrap()
            .broadcast_add(&b.reshape((1, c_out, 1)).unwrap())
            .unwrap()
            .transpose(1, 2)
            .unwrap()
    }

    /// The same convolution from stock candle ops as an unfold: `index_select` of the windows
    /// and one matmul (candle's `conv1d` backward disagrees with finite differences for the
    /// input gradient at stride > 1, so this is the backward reference).
    fn unfold_conv(x: &Tensor, w: &Tensor, b: &Tensor, stride: usize, act: Activation) -> Tensor {
        let (n, len, c_in) = x.dims3().unwrap();
        let (c_out, _, k) = w.dims3().unwrap();
        let l_out = (len - k) / stride + 1;
        let idx: Vec<u32> = (0..l_out)
            .flat_map(|j| (0..k).map(move |kk| (j * stride + kk) as u32))
            .collect();
        let idx = Tensor::from_vec(idx, l_out * k, x.device()).unwrap();
        let cols = x
            .index_select(&idx, 1)
            .unwrap()
            .reshape((n * l_out, k * c_in))
            .unwrap();
        let w2 = w
            .permute((0, 2, 1))
            .unwrap()
            .reshape((c_out, k * c_in))
            .unwrap();
        let y = cols
            .matmul(&w2.t().unwrap())
            .unwrap()
            .broadcast_add(b)
            .unwrap()
            .reshape((n, l_out, c_out))
            .unwrap();
        match act {
            Activation::Elu => y.elu(1.0).unwrap(),
            Activation::Identity => y,
            _ => unreachable!(),
        }
    }

    const CASES: [(usize, usize, usize, usize, usize, usize); 6] = [
        // (batch, c_in, len, c_out, kernel, stride)
        (3, 2, 17, 4, 5, 2),
        (2, 1, 441, 8, 21, 21),
        (4, 30, 50, 20, 8, 4),
        (2, 5, 9, 3, 2, 1),
        (1, 3, 10, 2, 3, 3),
        (2, 2, 7, 3, 7, 1),
    ];

    #[test]
    fn equals_stock_candle_forward_and_backward() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &(b, c_in, len, c_out, k, s) in &CASES {
            for act in [Activation::Identity, Activation::Elu] {
                let x = random_tensor(&[b, len, c_in], DType::F64, &mut rng);
                let w = random_tensor(&[c_out, c_in, k], DType::F64, &mut rng);
                let bias = random_tensor(&[c_out], DType::F64, &mut rng);
                let vars: Vec<candle_core::Var> = [&x, &w, &bias]
                    .iter()
                    .map(|t| candle_core::Var::from_tensor(t).unwrap())
                    .collect();
                let t: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
                let ours = conv1d(&t[0], &t[1], &t[2], s, act).unwrap();
                let theirs = unfold_conv(&t[0], &t[1], &t[2], s, act);
                let what = format!("case {b} {c_in} {len} {c_out} {k} {s} {act:?}");
                assert_close(&ours, &theirs, 1e-12, &what);
                if act == Activation::Identity {
                    let reference = candle_conv(&t[0], &t[1], &t[2], s);
                    assert_close(&ours, &reference, 1e-12, &what);
                }
                let probe = random_tensor(ours.dims(), DType::F64, &mut rng);
                let (go, gt) = (probed_grads(ours, &probe), probed_grads(theirs, &probe));
                for (i, v) in t.iter().enumerate() {
                    let (a, b) = (go.get(v).unwrap(), gt.get(v).unwrap());
                    assert_close(a, b, 1e-11, &format!("{what}: grad {i}"));
                }
            }
        }
    }

    #[test]
    fn f32_equals_f64() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let x = random_tensor(&[300, 50, 6], DType::F64, &mut rng);
        let w = random_tensor(&[4, 6, 8], DType::F64, &mut rng);
        let b = random_tensor(&[4], DType::F64, &mut rng);
        let f = |t: &Tensor| t.to_dtype(DType::F32).unwrap();
        let y64 = conv1d(&x, &w, &b, 4, Activation::Elu).unwrap();
        let y32 = conv1d(&f(&x), &f(&w), &f(&b), 4, Activation::Elu).unwrap();
        assert_close(&y32, &y64, 1e-5, "f32 forward");
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for &(b, c_in, len, c_out, k, s) in &[
            (2, 3, 11, 4, 3, 2),
            (2, 2, 12, 3, 4, 4),
            (3, 2, 17, 4, 5, 2),
        ] {
            let x = random_tensor(&[b, len, c_in], DType::F64, &mut rng);
            let w = random_tensor(&[c_out, c_in, k], DType::F64, &mut rng);
            let bias = random_tensor(&[c_out], DType::F64, &mut rng);
            let l_out = (len - k) / s + 1;
            let probe = random_tensor(&[b, l_out, c_out], DType::F64, &mut rng);
            assert_grads_match_fd(&[x, w, bias], |v| {
                Ok((conv1d(&v[0], &v[1], &v[2], s, Activation::Elu)? * &probe)?.sum_all()?)
            });
        }
    }
}
