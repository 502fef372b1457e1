//! The front of the history encoder as one op: a shared per-frame `Linear` + activation, then
//! a strided convolution over time + activation.
//!
//! Done as two layers, the per-frame embedding of a 6144-row minibatch (50 frames × 30
//! channels) is a 37 MB tensor, and so are its gradient and the buffers around it: above
//! glibc's largest `mmap` threshold, so every one of them is mapped afresh and page-faulted in,
//! and none stays in cache between the embedding and the convolution. Here the batch is cut
//! into blocks of [`BLOCK`] samples, processed in parallel, each entirely in cache: embed
//! (`gemm` + bias + activation), unfold, convolve (`gemm` + bias + activation). The backward
//! recomputes a block's embedding and unfold instead of keeping them, and sums the blocks'
//! weight gradients in block order (deterministic whatever the thread count).
//!
//! The four parameters travel packed in one vector (a custom op takes at most three tensors):
//! `[embed weight, embed bias, conv weight, conv bias]`, each flattened, in that order.
//!
//! Measured at batch 6144, forward / backward (2 threads on a machine shared with another
//! job): the embedding and the convolution as two fused ops 113 / 381 ms, this op 61 / 129 ms.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::Activation;
use super::conv1d::Conv;
use super::rows::{bias_act_block, grad_colsum_block};
use super::{Float, MatRef, cpu_slice, float_dtype, matmul_serial, tensor_from, with_tensor};

/// Samples per block.
pub(crate) const BLOCK: usize = 32;

/// `conv(act(x Wₑᵀ + bₑ))` followed by `act`: `x` `[batch, frames, frame_dim]`, the embedding
/// `embed_weight` `[embed, frame_dim]` / `embed_bias` `[embed]` applied to every frame, then
/// the convolution `conv_weight` `[c_out, embed, kernel]` / `conv_bias` `[c_out]` with `stride`
/// over the frames (channels-last); returns `[batch, l_out, c_out]`. f32 or f64.
pub fn embed_conv1d(
    x: &Tensor,
    (embed_weight, embed_bias): (&Tensor, &Tensor),
    (conv_weight, conv_bias): (&Tensor, &Tensor),
    stride: usize,
    act: Activation,
) -> candle_core::Result<Tensor> {
    float_dtype(&[x, embed_weight, embed_bias, conv_weight, conv_bias])?;
    let (_, frames, frame_dim) = x.dims3()?;
    let (embed, fd) = embed_weight.dims2()?;
    let (c_out, e, kernel) = conv_weight.dims3()?;
    if fd != frame_dim
        || e != embed
        || embed_bias.dims() != [embed]
        || conv_bias.dims() != [c_out]
        || stride == 0
        || kernel == 0
        || kernel > frames
    {
        candle_core::bail!(
            "embed_conv1d: input {:?}, embedding {:?}, convolution {:?}, stride {stride} do not fit",
            x.dims(),
            embed_weight.dims(),
            conv_weight.dims()
        );
    }
    let params = Tensor::cat(
        &[
            embed_weight.flatten_all()?,
            embed_bias.clone(),
            conv_weight.flatten_all()?,
            conv_bias.clone(),
        ],
        0,
    )?;
    let op = Front {
        frame_dim,
        embed,
        conv: Conv {
            stride,
            kernel,
            len: frames,
            c_in: embed,
            c_out,
            act,
        },
    };
    x.contiguous()?.apply_op2(&params, op)
}

#[derive(Clone, Copy)]
struct Front {
    frame_dim: usize,
    embed: usize,
    conv: Conv,
}

/// The unpacked parameters, the convolution weight already rearranged for the `gemm`.
struct Params<T> {
    we: Vec<T>,
    be: Vec<T>,
    w2: Vec<T>,
    bc: Vec<T>,
}

/// One block's buffers, reused from block to block on a thread.
struct Scratch<T> {
    e: Vec<T>,
    cols: Vec<T>,
}

impl<T> Scratch<T> {
    fn new() -> Self {
        Self {
            e: Vec::new(),
            cols: Vec::new(),
        }
    }
}

impl Front {
    fn sizes(&self) -> [usize; 4] {
        let c = &self.conv;
        [
            self.embed * self.frame_dim,
            self.embed,
            c.c_out * c.kc(),
            c.c_out,
        ]
    }

    fn unpack<T: Float>(&self, p: &[T]) -> Params<T> {
        let [a, b, c, d] = self.sizes();
        Params {
            we: p[..a].to_vec(),
            be: p[a..a + b].to_vec(),
            w2: self.conv.rearrange(&p[a + b..a + b + c]),
            bc: p[a + b + c..a + b + c + d].to_vec(),
        }
    }

    fn in_row(&self) -> usize {
        self.conv.len * self.frame_dim
    }

    fn out_row(&self) -> usize {
        self.conv.l_out() * self.conv.c_out
    }

    /// The block's embedding (`s.e`) and its unfold (`s.cols`).
    fn block_embed<T: Float>(&self, x: &[T], p: &Params<T>, s: &mut Scratch<T>) {
        let c = &self.conv;
        let n = x.len() / self.in_row();
        let (frames, kc) = (n * c.len, c.kc());
        s.e.resize(frames * self.embed, T::ZERO);
        matmul_serial(
            (frames, self.embed, self.frame_dim),
            &mut s.e,
            false,
            MatRef::rows(x, self.frame_dim),
            MatRef::transposed(&p.we, self.frame_dim),
        );
        bias_act_block(c.act, &mut s.e, &p.be);
        s.cols.resize(n * c.l_out() * kc, T::ZERO);
        c.unfold_into(&s.e, &mut s.cols);
    }

    /// The block's output `y` (and its embedding and unfold in `s`).
    fn block_forward<T: Float>(&self, x: &[T], p: &Params<T>, s: &mut Scratch<T>, y: &mut [T]) {
        let c = &self.conv;
        let (n, kc) = (x.len() / self.in_row(), c.kc());
        self.block_embed(x, p, s);
        matmul_serial(
            (n * c.l_out(), c.c_out, kc),
            y,
            false,
            MatRef::rows(&s.cols, kc),
            MatRef::transposed(&p.w2, kc),
        );
        bias_act_block(c.act, y, &p.bc);
    }

    fn forward<T: Float>(&self, x: &[T], params: &[T]) -> Vec<T> {
        let p = self.unpack(params);
        let batch = x.len() / self.in_row();
        let mut y = vec![T::ZERO; batch * self.out_row()];
        y.par_chunks_mut(BLOCK * self.out_row())
            .zip(x.par_chunks(BLOCK * self.in_row()))
            .for_each_init(Scratch::new, |s, (yb, xb)| {
                self.block_forward(xb, &p, s, yb)
            });
        y
    }

    /// The gradients of one block: packed parameters, and the block's input gradient if asked.
    fn block_backward<T: Float>(
        &self,
        (x, y, g): (&[T], &[T], &mut [T]),
        p: &Params<T>,
        s: &mut Scratch<T>,
        need_dx: bool,
    ) -> (Vec<T>, Vec<T>) {
        let c = &self.conv;
        let n = x.len() / self.in_row();
        let (frames, kc, rows) = (n * c.len, c.kc(), n * c.l_out());
        self.block_embed(x, p, s);
        let [a, b, cw, d] = self.sizes();
        let mut grads = vec![T::ZERO; a + b + cw + d];
        let (dwe, rest) = grads.split_at_mut(a);
        let (dbe, rest) = rest.split_at_mut(b);
        let (dw2, dbc) = rest.split_at_mut(cw);
        grad_colsum_block(c.act, y, g, dbc);
        matmul_serial(
            (c.c_out, kc, rows),
            dw2,
            false,
            MatRef::transposed(g, c.c_out),
            MatRef::rows(&s.cols, kc),
        );
        let mut dcols = std::mem::take(&mut s.cols);
        matmul_serial(
            (rows, kc, c.c_out),
            &mut dcols,
            false,
            MatRef::rows(g, c.c_out),
            MatRef::rows(&p.w2, kc),
        );
        let mut de = vec![T::ZERO; frames * self.embed];
        c.fold_into(&dcols, &mut de);
        s.cols = dcols;
        grad_colsum_block(c.act, &s.e, &mut de, dbe);
        matmul_serial(
            (self.embed, self.frame_dim, frames),
            dwe,
            false,
            MatRef::transposed(&de, self.embed),
            MatRef::rows(x, self.frame_dim),
        );
        let w_restored = c.restore(dw2);
        dw2.copy_from_slice(&w_restored);
        let mut dx = Vec::new();
        if need_dx {
            dx.resize(frames * self.frame_dim, T::ZERO);
            matmul_serial(
                (frames, self.frame_dim, self.embed),
                &mut dx,
                false,
                MatRef::rows(&de, self.embed),
                MatRef::rows(&p.we, self.frame_dim),
            );
        }
        (grads, dx)
    }

    fn backward<T: Float>(
        &self,
        x: &Tensor,
        params: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let need_dx = x.track_op();
        let mut g: Vec<T> = grad.contiguous()?.flatten_all()?.to_vec1()?;
        let total = g.len();
        let p = with_tensor::<T, _>(params, |ps, _| Ok(self.unpack(ps)))?;
        let (in_block, out_block) = (BLOCK * self.in_row(), BLOCK * self.out_row());
        let parts: Vec<(Vec<T>, Vec<T>)> = with_tensor::<T, _>(x, |xs, l| {
            let xs = &xs[..l.shape().elem_count()];
            with_tensor::<T, _>(y, |ys, _| {
                Ok(g.par_chunks_mut(out_block)
                    .zip(xs.par_chunks(in_block))
                    .zip(ys[..total].par_chunks(out_block))
                    .map_init(Scratch::new, |s, ((gb, xb), yb)| {
                        self.block_backward((xb, yb, gb), &p, s, need_dx)
                    })
                    .collect())
            })
        })?;
        let mut dp = vec![T::ZERO; params.elem_count()];
        for (grads, _) in &parts {
            for (t, &v) in dp.iter_mut().zip(grads) {
                *t += v;
            }
        }
        let dx = if need_dx {
            let dx: Vec<T> = parts.into_iter().flat_map(|(_, dx)| dx).collect();
            Some(tensor_from(dx, x.dims())?)
        } else {
            None
        };
        Ok((dx, Some(tensor_from(dp, params.dims())?)))
    }
}

impl CustomOp2 for Front {
    fn name(&self) -> &'static str {
        "embed-conv1d-act"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        if !(xl.is_contiguous() && pl.is_contiguous()) {
            candle_core::bail!("embed_conv1d: arguments must be contiguous");
        }
        let batch = xl.dims()[0];
        let shape = Shape::from((batch, self.conv.l_out(), self.conv.c_out));
        let (n, np) = (xl.shape().elem_count(), pl.shape().elem_count());
        let (xo, po) = (xl.start_offset(), pl.start_offset());
        let out = match xs.dtype() {
            DType::F32 => CpuStorage::F32(
                self.forward::<f32>(&cpu_slice(xs)?[xo..xo + n], &cpu_slice(ps)?[po..po + np]),
            ),
            DType::F64 => CpuStorage::F64(
                self.forward::<f64>(&cpu_slice(xs)?[xo..xo + n], &cpu_slice(ps)?[po..po + np]),
            ),
            d => candle_core::bail!("embed_conv1d: unsupported dtype {d:?}"),
        };
        Ok((out, shape))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        match x.dtype() {
            DType::F32 => self.backward::<f32>(x, params, y, grad),
            _ => self.backward::<f64>(x, params, y, grad),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::{conv1d, linear};
    use crate::modules::testing::{assert_close, assert_grads_match_fd, random_tensor};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The same computation from stock candle ops (the convolution as `index_select` of its
    /// windows and one matmul).
    fn stock(x: &Tensor, t: &[Tensor], stride: usize) -> Tensor {
        let (b, frames, fd) = x.dims3().unwrap();
        let (c_out, e, k) = t[2].dims3().unwrap();
        let h = x
            .reshape((b * frames, fd))
            .unwrap()
            .matmul(&t[0].t().unwrap())
            .unwrap()
            .broadcast_add(&t[1])
            .unwrap()
            .elu(1.0)
            .unwrap()
            .reshape((b, frames, e))
            .unwrap();
        let l_out = (frames - k) / stride + 1;
        let idx: Vec<u32> = (0..l_out)
            .flat_map(|j| (0..k).map(move |kk| (j * stride + kk) as u32))
            .collect();
        let idx = Tensor::from_vec(idx, l_out * k, x.device()).unwrap();
        let cols = h
            .index_select(&idx, 1)
            .unwrap()
            .reshape((b * l_out, k * e))
            .unwrap();
        let w2 = t[2]
            .permute((0, 2, 1))
            .unwrap()
            .reshape((c_out, k * e))
            .unwrap();
        cols.matmul(&w2.t().unwrap())
            .unwrap()
            .broadcast_add(&t[3])
            .unwrap()
            .elu(1.0)
            .unwrap()
            .reshape((b, l_out, c_out))
            .unwrap()
    }

    #[test]
    fn equals_stock_candle_and_the_two_layer_ops() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        // 70 samples: two full blocks and a partial one.
        let (b, frames, fd, e, c_out, k, s) = (70, 12, 5, 4, 3, 4, 2);
        let x = (random_tensor(&[b, frames, fd], DType::F64, &mut rng) * 2.0).unwrap();
        let shapes: [&[usize]; 4] = [&[e, fd], &[e], &[c_out, e, k], &[c_out]];
        let vars: Vec<candle_core::Var> = std::iter::once(x.dims())
            .chain(shapes)
            .map(|sh| candle_core::Var::from_tensor(&random_tensor(sh, DType::F64, &mut rng)))
            .collect::<candle_core::Result<_>>()
            .unwrap();
        vars[0].set(&x).unwrap();
        let t: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let ours = embed_conv1d(&t[0], (&t[1], &t[2]), (&t[3], &t[4]), s, Activation::Elu).unwrap();
        let theirs = stock(&t[0], &t[1..], s);
        let two_ops = {
            let h = linear(
                &t[0].reshape((b * frames, fd)).unwrap(),
                &t[1],
                &t[2],
                Activation::Elu,
            )
            .unwrap()
            .reshape((b, frames, e))
            .unwrap();
            conv1d(&h, &t[3], &t[4], s, Activation::Elu).unwrap()
        };
        assert_close(&ours, &theirs, 1e-12, "forward vs stock");
        assert_close(&ours, &two_ops, 1e-12, "forward vs two ops");
        let probe = random_tensor(ours.dims(), DType::F64, &mut rng);
        let go = (ours * &probe)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gt = (theirs * &probe)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for (i, v) in t.iter().enumerate() {
            let (a, b) = (go.get(v).unwrap(), gt.get(v).unwrap());
            assert_close(a, b, 1e-11, &format!("grad {i}"));
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        let (b, frames, fd, e, c_out, k, s) = (3, 9, 3, 4, 2, 3, 2);
        let inputs: Vec<Tensor> = [
            &[b, frames, fd][..],
            &[e, fd],
            &[e],
            &[c_out, e, k],
            &[c_out],
        ]
        .iter()
        .map(|sh| random_tensor(sh, DType::F64, &mut rng))
        .collect();
        let probe = random_tensor(&[b, (frames - k) / s + 1, c_out], DType::F64, &mut rng);
        assert_grads_match_fd(&inputs, |v| {
            let y = embed_conv1d(&v[0], (&v[1], &v[2]), (&v[3], &v[4]), s, Activation::Elu)?;
            Ok((y * &probe)?.sum_all()?)
        });
    }
}
