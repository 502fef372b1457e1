//! A stack of dense layers as one op: `h ← act(h Wᵀ + b)` layer after layer, with one backward
//! for the whole stack.
//!
//! Each layer computes what [`linear`](super::linear) does, in the same order (so the values
//! are bitwise those of the layers as separate ops). As separate ops, every layer's output was
//! a node of candle's graph, whose backward adds each incoming gradient into a fresh zero
//! tensor before the layer sees it: a memset and an add pass over every hidden activation's
//! gradient (`[minibatch × 512]` and smaller), 4–5 % of a PPO update (`perf`, one thread).
//! Here the gradients between layers are plain buffers handed from one layer to the next.
//!
//! The parameters travel packed in one vector (a custom op takes at most three tensors):
//! `[w₀, b₀, w₁, b₁, …]`, each flattened, in layer order.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, DType, Layout, Tensor};
use std::any::Any;
use std::sync::Mutex;

use super::Activation;
use super::no_backward::backward_possible;
use super::rows::bias_act_block;
use super::rows::grad_colsum_from;
use super::{
    Float, GEMM_BLOCK_ROWS, MatRef, cpu_slice, float_dtype, matmul_bias_act_new, matmul_new,
    matmul_serial_into, tensor_from, with_tensor,
};
use rayon::prelude::*;

/// One layer of [`mlp`]: PyTorch's `[out, in]` weight, `[out]` bias, and the activation after it.
pub struct MlpLayer<'a> {
    /// `[out, in]`.
    pub weight: &'a Tensor,
    /// `[out]`.
    pub bias: &'a Tensor,
    /// Applied to the layer's output.
    pub act: Activation,
}

/// The layers applied in order to `x` `[n, in]`; returns `[n, out]` of the last. f32 or f64.
///
/// The forward keeps every hidden layer's output for the backward when a gradient can flow
/// (outside [`no_backward`](super::no_backward)); otherwise a backward recomputes them.
///
/// The backward computes `x`'s gradient in columns `grad_from..` only and gives the columns
/// before zero: for an input whose leading columns are data no gradient is asked of (the
/// observations beside the encoders' latents, `Mlp::forward_cat`). The paper's actor and
/// critic have 70 and 99 such columns of 134 and 131, whose gradient was 4 % of an update's
/// multiply-accumulates.
pub fn mlp(x: &Tensor, layers: &[MlpLayer<'_>], grad_from: usize) -> candle_core::Result<Tensor> {
    let (_, mut width) = x.dims2()?;
    if layers.is_empty() {
        candle_core::bail!("mlp: no layer");
    }
    if grad_from > width {
        candle_core::bail!("mlp: input gradient from column {grad_from} of {width}");
    }
    let mut tensors = vec![x];
    let mut shapes = Vec::with_capacity(layers.len());
    for (i, l) in layers.iter().enumerate() {
        tensors.extend([l.weight, l.bias]);
        let (out, w_in) = l.weight.dims2()?;
        if w_in != width || l.bias.dims() != [out] {
            candle_core::bail!(
                "mlp: layer {i} (weight {:?}, bias {:?}) does not fit its input width {width}",
                l.weight.dims(),
                l.bias.dims()
            );
        }
        shapes.push(Width {
            inp: width,
            out,
            act: l.act,
        });
        width = out;
    }
    float_dtype(&tensors)?;
    let flat = layers
        .iter()
        .flat_map(|l| [l.weight.flatten_all(), Ok(l.bias.clone())])
        .collect::<candle_core::Result<Vec<_>>>()?;
    let params = Tensor::cat(&flat, 0)?;
    let op = Stack {
        keep: backward_possible(tensors.iter().any(|t| t.track_op())),
        layers: shapes,
        grad_from,
        saved: Mutex::new(None),
    };
    x.contiguous()?.apply_op2(&params, op)
}

/// Widths and activation of one layer.
#[derive(Clone, Copy)]
struct Width {
    inp: usize,
    out: usize,
    act: Activation,
}

struct Stack {
    layers: Vec<Width>,
    /// First column of the input that gets a gradient.
    grad_from: usize,
    /// Whether the forward keeps the hidden outputs in `saved` for the backward.
    keep: bool,
    /// The outputs of every layer but the last (a `Vec<Vec<T>>`).
    saved: Mutex<Option<Box<dyn Any + Send + Sync>>>,
}

/// One layer's weight `[out, in]` and bias, borrowed from the packed parameters.
struct LayerParams<'a, T> {
    w: &'a [T],
    b: &'a [T],
}

impl Stack {
    fn unpack<'a, T>(&self, p: &'a [T]) -> Vec<LayerParams<'a, T>> {
        let mut at = 0;
        self.layers
            .iter()
            .map(|l| {
                let (w, rest) = p[at..].split_at(l.out * l.inp);
                at += l.out * l.inp + l.out;
                LayerParams {
                    w,
                    b: &rest[..l.out],
                }
            })
            .collect()
    }

    /// Every layer's output, the last one's at the end.
    fn forward<T: Float>(&self, x: &[T], params: &[T]) -> Vec<Vec<T>> {
        let p = self.unpack(params);
        let n = x.len() / self.layers[0].inp;
        let mut hs: Vec<Vec<T>> = Vec::with_capacity(self.layers.len());
        for (l, lp) in self.layers.iter().zip(&p) {
            let input: &[T] = hs.last().map_or(x, |h| h);
            let y = matmul_bias_act_new(
                (n, l.out, l.inp),
                MatRef::rows(input, l.inp),
                MatRef::transposed(lp.w, l.inp),
                l.act,
                lp.b,
            );
            hs.push(y);
        }
        hs
    }

    /// The last layer's output alone, for a forward that keeps nothing: each block of
    /// [`GEMM_BLOCK_ROWS`] rows goes through every layer before the next block starts, so its
    /// hidden outputs stay in the core's cache instead of travelling through memory as whole
    /// `[n × 512]` (8 MB at batch 4096) and smaller layers. The blocks are those of
    /// [`matmul_bias_act_new`], each layer's product on one thread, so the values are bitwise
    /// those of [`forward`](Self::forward).
    fn forward_last<T: Float>(&self, x: &[T], params: &[T]) -> Vec<T> {
        let inp = self.layers[0].inp;
        let n = x.len() / inp;
        if n <= GEMM_BLOCK_ROWS {
            return self.forward(x, params).pop().expect("an mlp has a layer");
        }
        let p = self.unpack(params);
        let out = self.layers.last().expect("an mlp has a layer").out;
        let mut y = vec![T::ZERO; n * out];
        y.par_chunks_mut(GEMM_BLOCK_ROWS * out)
            .zip(x.par_chunks(GEMM_BLOCK_ROWS * inp))
            .for_each_init(
                || (Vec::new(), Vec::new()),
                |(h, next), (y_block, x_block)| {
                    let rows = x_block.len() / inp;
                    for (i, (l, lp)) in self.layers.iter().zip(&p).enumerate() {
                        let input: &[T] = if i == 0 { x_block } else { h };
                        matmul_serial_into(
                            (rows, l.out, l.inp),
                            next,
                            MatRef::rows(input, l.inp),
                            MatRef::transposed(lp.w, l.inp),
                        );
                        bias_act_block(l.act, next, lp.b);
                        std::mem::swap(h, next);
                    }
                    y_block.copy_from_slice(h);
                },
            );
        y
    }

    /// The packed parameter gradients and, if asked, the input's; `hidden` are the outputs of
    /// every layer but the last, `y` the last's.
    fn backward<T: Float>(
        &self,
        (x, params, y, g_out): (&[T], &[T], &[T], &[T]),
        hidden: &[Vec<T>],
        need_dx: bool,
    ) -> (Vec<T>, Option<Vec<T>>) {
        let p = self.unpack(params);
        let n = x.len() / self.layers[0].inp;
        let mut dp = vec![T::ZERO; params.len()];
        let mut at = dp.len();
        let mut g: Vec<T> = g_out.to_vec();
        let mut dx = None;
        for (i, (l, lp)) in self.layers.iter().zip(&p).enumerate().rev() {
            at -= l.out * l.inp + l.out;
            let out: &[T] = if i + 1 == self.layers.len() {
                y
            } else {
                &hidden[i]
            };
            let (g_pre, db) = grad_colsum_from(l.act, out, &g, l.out);
            let input: &[T] = if i == 0 { x } else { &hidden[i - 1] };
            let dw = matmul_new(
                (l.out, l.inp, n),
                MatRef::transposed(&g_pre, l.out),
                MatRef::rows(input, l.inp),
            );
            let (dw_slot, db_slot) = dp[at..at + l.out * l.inp + l.out].split_at_mut(l.out * l.inp);
            dw_slot.copy_from_slice(&dw);
            db_slot.copy_from_slice(&db);
            if i == 0 && !need_dx {
                break;
            }
            if i == 0 && self.grad_from > 0 {
                dx = Some(self.input_grad(n, l.inp, l.out, &g_pre, lp.w));
                break;
            }
            g = matmul_new(
                (n, l.inp, l.out),
                MatRef::rows(&g_pre, l.out),
                MatRef::rows(lp.w, l.inp),
            );
            if i == 0 {
                dx = Some(std::mem::take(&mut g));
            }
        }
        (dp, dx)
    }

    /// The first layer's input gradient `[n, inp]`: `g_pre · W` in columns
    /// [`grad_from`](Self::grad_from)`..`, zero before.
    fn input_grad<T: Float>(
        &self,
        n: usize,
        inp: usize,
        out: usize,
        g_pre: &[T],
        w: &[T],
    ) -> Vec<T> {
        let from = self.grad_from;
        let cols = inp - from;
        let part = matmul_new(
            (n, cols, out),
            MatRef::rows(g_pre, out),
            MatRef {
                data: &w[from..],
                rs: inp,
                cs: 1,
            },
        );
        let mut dx = vec![T::ZERO; n * inp];
        if cols > 0 {
            for (row, src) in dx.chunks_exact_mut(inp).zip(part.chunks_exact(cols)) {
                row[from..].copy_from_slice(src);
            }
        }
        dx
    }

    fn bwd_typed<T: Float>(
        &self,
        x: &Tensor,
        params: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let need_dx = x.track_op();
        let g: Vec<T> = grad.contiguous()?.flatten_all()?.to_vec1()?;
        let guard = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let kept = guard.as_ref().and_then(|b| b.downcast_ref::<Vec<Vec<T>>>());
        let (dp, dx) = with_tensor::<T, _>(x, |xs, xl| {
            let xs = &xs[..xl.shape().elem_count()];
            with_tensor::<T, _>(params, |ps, pl| {
                let ps = &ps[..pl.shape().elem_count()];
                with_tensor::<T, _>(y, |ys, _| {
                    let ys = &ys[..g.len()];
                    Ok(match kept {
                        Some(h) => self.backward((xs, ps, ys, &g), h, need_dx),
                        None => {
                            let mut hs = self.forward(xs, ps);
                            hs.pop();
                            self.backward((xs, ps, ys, &g), &hs, need_dx)
                        }
                    })
                })
            })
        })?;
        let dx = dx.map(|v| tensor_from(v, x.dims())).transpose()?;
        Ok((dx, Some(tensor_from(dp, params.dims())?)))
    }
}

impl CustomOp2 for Stack {
    fn name(&self) -> &'static str {
        "mlp"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
    ) -> candle_core::Result<(CpuStorage, candle_core::Shape)> {
        if !(xl.is_contiguous() && pl.is_contiguous()) {
            candle_core::bail!("mlp: arguments must be contiguous");
        }
        let last = self.layers.last().expect("an mlp has a layer");
        let shape = candle_core::Shape::from((xl.dims()[0], last.out));
        let (n, np) = (xl.shape().elem_count(), pl.shape().elem_count());
        let (xo, po) = (xl.start_offset(), pl.start_offset());
        fn run<T: Float>(s: &Stack, x: &[T], p: &[T]) -> Vec<T> {
            if !s.keep {
                return s.forward_last(x, p);
            }
            let mut hs = s.forward(x, p);
            let y = hs.pop().expect("an mlp has a layer");
            if s.keep {
                *s.saved.lock().unwrap_or_else(|e| e.into_inner()) = Some(Box::new(hs));
            }
            y
        }
        let out = match xs.dtype() {
            DType::F32 => CpuStorage::F32(run::<f32>(
                self,
                &cpu_slice(xs)?[xo..xo + n],
                &cpu_slice(ps)?[po..po + np],
            )),
            DType::F64 => CpuStorage::F64(run::<f64>(
                self,
                &cpu_slice(xs)?[xo..xo + n],
                &cpu_slice(ps)?[po..po + np],
            )),
            d => candle_core::bail!("mlp: unsupported dtype {d:?}"),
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
            DType::F32 => self.bwd_typed::<f32>(x, params, y, grad),
            _ => self.bwd_typed::<f64>(x, params, y, grad),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::{linear, no_backward};
    use crate::modules::testing::{assert_grads_match_fd, bits, probed_grads, random_tensor};
    use candle_core::Var;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// `x`, then each layer's weight and bias, as variables.
    fn vars(n: usize, widths: &[usize], dtype: DType, rng: &mut ChaCha8Rng) -> Vec<Tensor> {
        let mut t = vec![(random_tensor(&[n, widths[0]], dtype, rng) * 3.0).unwrap()];
        for w in widths.windows(2) {
            t.push(random_tensor(&[w[1], w[0]], dtype, rng));
            t.push(random_tensor(&[w[1]], dtype, rng));
        }
        t.iter()
            .map(|t| Var::from_tensor(t).unwrap().as_tensor().clone())
            .collect()
    }

    fn layers<'a>(t: &'a [Tensor], acts: &[Activation]) -> Vec<MlpLayer<'a>> {
        acts.iter()
            .enumerate()
            .map(|(i, &act)| MlpLayer {
                weight: &t[1 + 2 * i],
                bias: &t[2 + 2 * i],
                act,
            })
            .collect()
    }

    fn separate(t: &[Tensor], acts: &[Activation]) -> Tensor {
        let mut h = t[0].clone();
        for (i, &act) in acts.iter().enumerate() {
            h = linear(&h, &t[1 + 2 * i], &t[2 + 2 * i], act).unwrap();
        }
        h
    }

    #[test]
    fn equals_the_layers_as_separate_ops_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(51);
        // 600 rows: several row blocks of the products and a partial one; small widths and
        // the paper's actor's (where gemm takes other kernels).
        let small: (&[usize], &[Activation]) = (
            &[13, 40, 24, 7],
            &[Activation::Elu, Activation::Elu, Activation::Identity],
        );
        let actor: (&[usize], &[Activation]) = (
            &[134, 512, 256, 128, 19],
            &[
                Activation::Elu,
                Activation::Elu,
                Activation::Elu,
                Activation::Identity,
            ],
        );
        for ((widths, acts), inference) in [small, actor]
            .into_iter()
            .flat_map(|w| [(w, false), (w, true)])
        {
            let t = vars(600, widths, DType::F32, &mut rng);
            let ours = if inference {
                no_backward(|| mlp(&t[0], &layers(&t, acts), 0)).unwrap()
            } else {
                mlp(&t[0], &layers(&t, acts), 0).unwrap()
            };
            let theirs = separate(&t, acts);
            let label = if inference {
                "made in no_backward"
            } else {
                "kept"
            };
            assert_eq!(bits(&ours), bits(&theirs), "{label}: forward");
            let probe = random_tensor(ours.dims(), DType::F32, &mut rng);
            let (go, gt) = (probed_grads(ours, &probe), probed_grads(theirs, &probe));
            for (i, v) in t.iter().enumerate() {
                let (a, b) = (go.get(v).unwrap(), gt.get(v).unwrap());
                assert_eq!(bits(a), bits(b), "{label}: gradient {i}");
            }
        }
    }

    #[test]
    fn the_input_gradient_from_a_column_is_the_full_one_there_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(54);
        let acts = [Activation::Elu, Activation::Identity];
        // The actor's first layer's widths: 70 data columns, then 64 of latents.
        let t = vars(600, &[134, 40, 7], DType::F32, &mut rng);
        let probe = random_tensor(&[600, 7], DType::F32, &mut rng);
        let grads = |from: usize| {
            let y = mlp(&t[0], &layers(&t, &acts), from).unwrap();
            probed_grads(y, &probe)
        };
        let (full, part) = (grads(0), grads(70));
        let dx =
            |g: &candle_core::backprop::GradStore| g.get(&t[0]).unwrap().to_vec2::<f32>().unwrap();
        for (a, b) in dx(&full).iter().zip(dx(&part)) {
            assert!(b[..70].iter().all(|&v| v == 0.0));
            assert_eq!(
                a[70..].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                b[70..].iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
        for v in &t[1..] {
            assert_eq!(bits(full.get(v).unwrap()), bits(part.get(v).unwrap()));
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(52);
        let acts = [Activation::Tanh, Activation::Elu, Activation::Identity];
        let t = vars(5, &[4, 6, 3, 2], DType::F64, &mut rng);
        let probe = random_tensor(&[5, 2], DType::F64, &mut rng);
        assert_grads_match_fd(&t, |v| {
            Ok((mlp(&v[0], &layers(v, &acts), 0)? * &probe)?.sum_all()?)
        });
    }

    #[test]
    fn a_layer_that_does_not_fit_is_an_error() {
        let mut rng = ChaCha8Rng::seed_from_u64(53);
        let t = vars(3, &[4, 5, 2], DType::F64, &mut rng);
        let wrong = [
            MlpLayer {
                weight: &t[3],
                bias: &t[4],
                act: Activation::Elu,
            },
            MlpLayer {
                weight: &t[1],
                bias: &t[2],
                act: Activation::Elu,
            },
        ];
        let e = mlp(&t[0], &wrong, 0).unwrap_err().to_string();
        assert!(e.contains("mlp: layer 0"), "{e}");
        assert!(mlp(&t[0], &[], 0).is_err());
        assert!(mlp(&t[0], &layers(&t, &[Activation::Elu; 2]), 5).is_err());
    }
}
