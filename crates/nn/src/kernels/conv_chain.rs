//! Consecutive layers of an encoder as one op: a chain of channels-last convolutions, each
//! followed by bias and activation, run block by block of samples so that every intermediate
//! stays in cache.
//!
//! Each stage is a [`Conv`]; the encoders' linear layers are convolutions too: the shared
//! per-frame embedding of the history encoder is one of kernel 1, and the final map of the
//! flattened features to the latent is one whose kernel spans the whole input (PyTorch's
//! `Linear` weight `[out, c · len + l]` over a channels-first flatten is exactly the
//! convolution weight `[out, c, len]`).
//!
//! As separate ops, every stage was its own pass over the whole batch: its unfold buffer, its
//! output and, in the backward, their gradients were tensors of megabytes, each read back from
//! memory by the next op, and each a separate node of candle's graph (whose backward adds
//! every gradient into a fresh zero tensor). The small later stages (10 output channels, a
//! few thousand multiply-accumulates per sample) ran at a fifth of the products' rate. Here
//! the batch is cut into blocks of samples (as many as 2¹⁸ values of buffers hold; a function
//! of the shapes alone), processed in parallel, each through every stage while in cache. The
//! backward either recomputes a block's intermediates or takes them as the forward kept them
//! ([`Intermediates`]), and sums the blocks' weight gradients in block order (deterministic
//! whatever the thread count).
//!
//! The parameters travel packed in one vector (a custom op takes at most three tensors):
//! `[w₀, b₀, w₁, b₁, …]`, each flattened, in stage order.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Shape, Tensor};
use rayon::prelude::*;
use std::any::Any;
use std::mem::MaybeUninit;
use std::sync::Mutex;

use super::Activation;
use super::conv1d::Conv;
use super::no_backward::backward_possible;
use super::rows::{bias_act_block, grad_colsum_block};
use super::{
    Float, MatRef, cpu_slice, float_dtype, matmul_serial, matmul_serial_into, matmul_serial_uninit,
    tensor_from, with_tensor,
};
use crate::IndexedRows;

/// Values a block's buffers may hold together (1 MB of f32: within the L2 + L3 share a core
/// reuses them from).
const BLOCK_VALUES: usize = 1 << 18;

/// One stage of [`conv_chain`]: PyTorch's `[c_out, c_in, kernel]` weight, `[c_out]` bias and
/// the stride.
pub struct ChainStage<'a> {
    /// `[c_out, c_in, kernel]`.
    pub weight: &'a Tensor,
    /// `[c_out]`.
    pub bias: &'a Tensor,
    /// Step between windows.
    pub stride: usize,
}

/// What the backward of a [`conv_chain`] has of the stages' outputs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Intermediates {
    /// Recomputed block by block in the backward, where they never leave the cache: half the
    /// memory of [`Keep`](Self::Keep), for about one more forward of the chain's products.
    Recompute,
    /// Kept from the forward (when a gradient can flow): for small outputs of stages whose
    /// recomputation would cost about what their backward does.
    Keep,
}

/// Whether a chain made now keeps its intermediates: asked to, a gradient can flow, and not
/// inside [`no_backward`](crate::kernels::no_backward).
fn keeps(intermediates: Intermediates, tracked: bool) -> bool {
    intermediates == Intermediates::Keep && backward_possible(tracked)
}

/// The stages applied in order to `x` `[batch, len, c_in]` (channels-last), each
/// `act(conv(h, weight) + bias)`; returns `[batch, l_out, c_out]` of the last stage. f32 or
/// f64.
pub fn conv_chain(
    x: &Tensor,
    stages: &[ChainStage<'_>],
    act: Activation,
    intermediates: Intermediates,
) -> candle_core::Result<Tensor> {
    let (_, len, c_in) = x.dims3()?;
    let (convs, params) = chain_params(len, c_in, stages, act)?;
    let mut tensors = vec![x, &params];
    tensors.extend(stages.iter().flat_map(|s| [s.weight, s.bias]));
    float_dtype(&tensors)?;
    let op = Chain {
        stages: convs,
        keep: keeps(intermediates, tensors.iter().any(|t| t.track_op())),
        saved: Mutex::new(None),
    };
    x.contiguous()?.apply_op2(&params, op)
}

/// [`conv_chain`] over the rows of `x`, each `[len, c_in]` (channels-last, `len · c_in` =
/// `x.width()`), read from its table block by block instead of from a gathered tensor (see
/// [`IndexedRows`]); returns `[x.len(), l_out, c_out]`. f32 only; no gradient flows to `x`.
pub fn conv_chain_rows(
    x: &IndexedRows,
    (len, c_in): (usize, usize),
    stages: &[ChainStage<'_>],
    act: Activation,
    intermediates: Intermediates,
) -> candle_core::Result<Tensor> {
    if len * c_in != x.width() {
        candle_core::bail!(
            "conv_chain_rows: rows of {} values are not [{len}, {c_in}]",
            x.width()
        );
    }
    let (convs, params) = chain_params(len, c_in, stages, act)?;
    if params.dtype() != DType::F32 {
        candle_core::bail!("conv_chain_rows: the parameters must be f32, as the rows are");
    }
    let tracked = stages
        .iter()
        .any(|s| s.weight.track_op() || s.bias.track_op());
    let op = ChainRows {
        chain: Chain {
            stages: convs,
            keep: keeps(intermediates, tracked),
            saved: Mutex::new(None),
        },
        rows: x.clone(),
    };
    params.apply_op1(op)
}

/// The stages checked against an input of `[len, c_in]` per sample, and their parameters packed
/// in one vector.
fn chain_params(
    mut len: usize,
    mut c_in: usize,
    stages: &[ChainStage<'_>],
    act: Activation,
) -> candle_core::Result<(Vec<Conv>, Tensor)> {
    if stages.is_empty() {
        candle_core::bail!("conv_chain: no stage");
    }
    let mut convs = Vec::with_capacity(stages.len());
    for (i, st) in stages.iter().enumerate() {
        let (c_out, w_c_in, kernel) = st.weight.dims3()?;
        if w_c_in != c_in
            || st.bias.dims() != [c_out]
            || st.stride == 0
            || kernel == 0
            || kernel > len
        {
            candle_core::bail!(
                "conv_chain: stage {i} (weight {:?}, bias {:?}, stride {}) does not fit its input [{len}, {c_in}]",
                st.weight.dims(),
                st.bias.dims(),
                st.stride
            );
        }
        let conv = Conv {
            stride: st.stride,
            kernel,
            len,
            c_in,
            c_out,
            act,
        };
        (len, c_in) = (conv.l_out(), c_out);
        convs.push(conv);
    }
    let weights: Vec<&Tensor> = stages.iter().flat_map(|s| [s.weight, s.bias]).collect();
    float_dtype(&weights)?;
    let flat = stages
        .iter()
        .flat_map(|s| [s.weight.flatten_all(), Ok(s.bias.clone())])
        .collect::<candle_core::Result<Vec<_>>>()?;
    Ok((convs, Tensor::cat(&flat, 0)?))
}

/// Where a chain's input samples come from, block by block.
trait ChainInput<T>: Sync {
    /// Samples `first..first + n`, each `row` values: a slice of the input itself, or copied
    /// into `buf`.
    fn samples<'a>(&'a self, first: usize, n: usize, row: usize, buf: &'a mut Vec<T>) -> &'a [T];
}

impl<T: Float> ChainInput<T> for [T] {
    fn samples<'a>(&'a self, first: usize, n: usize, row: usize, _: &'a mut Vec<T>) -> &'a [T] {
        &self[first * row..(first + n) * row]
    }
}

impl ChainInput<f32> for IndexedRows {
    fn samples<'a>(
        &'a self,
        first: usize,
        n: usize,
        row: usize,
        buf: &'a mut Vec<f32>,
    ) -> &'a [f32] {
        // Overwritten by the copy, so never zero-filled past the first block.
        buf.resize(n * row, 0.0);
        self.copy_rows(first, buf);
        buf
    }
}

/// The unfold of `input` for stage `c` into `cols` (left empty where the windows tile the
/// input, which then is its own unfold).
fn unfold_stage<T: Float>(c: &Conv, input: &[T], cols: &mut Vec<T>) {
    if c.tiles() {
        cols.clear();
        return;
    }
    let rows = input.len() / (c.len * c.c_in) * c.l_out();
    cols.resize(rows * c.kc(), T::ZERO);
    c.unfold_into(input, cols);
}

/// Where [`Chain::stage_forward`] writes a stage's output.
enum StageOut<'a, T> {
    /// An intermediate, resized to the output (its capacity kept from block to block).
    Kept(&'a mut Vec<T>),
    /// The block's share of the chain's output, exactly the stage's output long, not yet
    /// written.
    Slice(&'a mut [MaybeUninit<T>]),
}

struct Chain {
    stages: Vec<Conv>,
    /// Whether the forward keeps every block's intermediates in `saved` for the backward.
    keep: bool,
    /// Per block, the outputs of every stage but the last (a `Vec<Vec<Vec<T>>>`).
    saved: Mutex<Option<Box<dyn Any + Send + Sync>>>,
}

/// One stage's parameters, the weight rearranged for the `gemm` (`[c_out, kernel · c_in]`).
struct StageParams<T> {
    w2: Vec<T>,
    b: Vec<T>,
}

/// One block's buffers, reused from block to block on a thread: every stage's output but the
/// last (`h`) and every stage's unfold (`cols`, empty where the windows tile the input).
/// The backward's gradient buffers are kept too (`g`, `dcols`, `dx`): zero-filling fresh ones
/// for every block cost more than the small stages' products.
struct Scratch<T> {
    /// The block's input samples, where they are copied from a table.
    x: Vec<T>,
    h: Vec<Vec<T>>,
    cols: Vec<Vec<T>>,
    g: Vec<T>,
    dcols: Vec<T>,
    dx: Vec<T>,
}

impl<T> Scratch<T> {
    fn new(stages: usize) -> Self {
        Self {
            x: Vec::new(),
            h: (0..stages.saturating_sub(1)).map(|_| Vec::new()).collect(),
            cols: (0..stages).map(|_| Vec::new()).collect(),
            g: Vec::new(),
            dcols: Vec::new(),
            dx: Vec::new(),
        }
    }
}

impl Chain {
    /// `(weight, bias)` lengths of every stage, in packing order.
    fn sizes(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.stages.iter().map(|c| (c.c_out * c.kc(), c.c_out))
    }

    fn unpack<T: Float>(&self, p: &[T]) -> Vec<StageParams<T>> {
        let mut at = 0;
        self.stages
            .iter()
            .zip(self.sizes())
            .map(|(c, (nw, nb))| {
                let sp = StageParams {
                    w2: c.rearrange(&p[at..at + nw]),
                    b: p[at + nw..at + nw + nb].to_vec(),
                };
                at += nw + nb;
                sp
            })
            .collect()
    }

    /// Samples per block: as many as [`BLOCK_VALUES`] hold, 8 to 256. Big enough that each
    /// block's small products amortise the calls (the history front's is 33 samples, the
    /// scan encoder's 180, the history tail's 218); a function of the shapes alone, so the blocks and the order their
    /// gradients are summed in do not depend on the thread count.
    fn block(&self) -> usize {
        let per_sample: usize = self.in_row()
            + self
                .stages
                .iter()
                .map(|c| c.l_out() * (c.c_out + if c.tiles() { 0 } else { c.kc() }))
                .sum::<usize>();
        (BLOCK_VALUES / per_sample.max(1)).clamp(8, 256)
    }

    fn in_row(&self) -> usize {
        let c = &self.stages[0];
        c.len * c.c_in
    }

    fn out_row(&self) -> usize {
        let c = self.stages.last().expect("a chain has a stage");
        c.l_out() * c.c_out
    }

    /// Stage `i` of a block: `out ← act(unfold(input) · W₂ᵀ + b)` (the unfold kept in `cols`),
    /// into `out`'s kept capacity (an intermediate) or into the slice the block's result goes
    /// to (the last stage: no zero-fill and no copy of the chain's output).
    fn stage_forward<T: Float>(
        c: &Conv,
        p: &StageParams<T>,
        input: &[T],
        cols: &mut Vec<T>,
        out: StageOut<'_, T>,
    ) {
        let n = input.len() / (c.len * c.c_in);
        let shape = (n * c.l_out(), c.c_out, c.kc());
        unfold_stage(c, input, cols);
        let src: &[T] = if c.tiles() { input } else { cols };
        let (lhs, rhs) = (
            MatRef::rows(src, shape.2),
            MatRef::transposed(&p.w2, shape.2),
        );
        let out: &mut [T] = match out {
            StageOut::Kept(v) => {
                matmul_serial_into(shape, v, lhs, rhs);
                v
            }
            StageOut::Slice(y) => matmul_serial_uninit(shape, y, lhs, rhs),
        };
        bias_act_block(c.act, out, &p.b);
    }

    /// A block's forward: every stage's output but the last into `s.h`, the last into `y`.
    /// With `y` `None`, the last stage only unfolds its input (the backward has its output).
    fn block_forward<T: Float>(
        &self,
        x: &[T],
        p: &[StageParams<T>],
        s: &mut Scratch<T>,
        mut y: Option<&mut [MaybeUninit<T>]>,
    ) {
        let last = self.stages.len() - 1;
        for (i, c) in self.stages.iter().enumerate() {
            if i == last && y.is_none() {
                // Its input's unfold is all the backward needs.
                let input: &[T] = if i == 0 { x } else { &s.h[i - 1] };
                unfold_stage(c, input, &mut s.cols[i]);
                break;
            }
            let (before, from_i) = s.h.split_at_mut(i.min(last));
            let input: &[T] = if i == 0 { x } else { &before[i - 1] };
            let out = match (i == last, y.as_deref_mut()) {
                (true, Some(y)) => StageOut::Slice(y),
                _ => StageOut::Kept(&mut from_i[0]),
            };
            Self::stage_forward(c, &p[i], input, &mut s.cols[i], out);
        }
    }

    /// The chain over `batch` samples of `x`, block by block.
    fn forward<T: Float, X: ChainInput<T> + ?Sized>(
        &self,
        x: &X,
        batch: usize,
        params: &[T],
    ) -> Vec<T> {
        let p = self.unpack(params);
        let (block, in_row, out_row) = (self.block(), self.in_row(), self.out_row());
        let len = batch * out_row;
        // Not zero-filled first: each block writes all of its share (`matmul_serial_uninit`).
        let mut y: Vec<T> = Vec::with_capacity(len);
        let stages = self.stages.len();
        let run = |s: &mut Scratch<T>, (b, yb): (usize, &mut [MaybeUninit<T>])| {
            let mut buf = std::mem::take(&mut s.x);
            let xb = x.samples(b * block, yb.len() / out_row, in_row, &mut buf);
            self.block_forward(xb, &p, s, Some(yb));
            s.x = buf;
        };
        let blocks = y.spare_capacity_mut()[..len]
            .par_chunks_mut(block * out_row)
            .enumerate();
        if self.keep {
            let saved: Vec<Vec<Vec<T>>> = blocks
                .map_init(
                    || Scratch::new(stages),
                    |s, blk| {
                        run(s, blk);
                        let fresh = (1..stages).map(|_| Vec::new()).collect();
                        std::mem::replace(&mut s.h, fresh)
                    },
                )
                .collect();
            *self.saved.lock().unwrap_or_else(|e| e.into_inner()) = Some(Box::new(saved));
        } else {
            blocks.for_each_init(|| Scratch::new(stages), run);
        }
        // SAFETY: each block's last stage wrote all of its share (`matmul_serial_uninit`
        // checks the length), and the blocks cover the first `len` slots.
        unsafe { y.set_len(len) };
        y
    }

    /// The unfold of every stage's input from the kept outputs `h` (for the backward).
    fn unfold_all<T: Float>(&self, x: &[T], h: &[Vec<T>], cols: &mut [Vec<T>]) {
        for (i, c) in self.stages.iter().enumerate() {
            let input: &[T] = if i == 0 { x } else { &h[i - 1] };
            unfold_stage(c, input, &mut cols[i]);
        }
    }

    /// The gradients of one block: packed parameters, and the block's input gradient if asked.
    fn block_backward<T: Float>(
        &self,
        (x, y, g_out): (&[T], &[T], &[T]),
        p: &[StageParams<T>],
        s: &mut Scratch<T>,
        saved: Option<&[Vec<T>]>,
        need_dx: bool,
    ) -> (Vec<T>, Vec<T>) {
        match saved {
            Some(h) => self.unfold_all(x, h, &mut s.cols),
            None => self.block_forward(x, p, s, None),
        }
        let h: &[Vec<T>] = saved.unwrap_or(&s.h);
        let total: usize = self.sizes().map(|(a, b)| a + b).sum();
        let mut grads = vec![T::ZERO; total];
        let mut at = total;
        let mut g = std::mem::take(&mut s.g);
        g.clear();
        g.extend_from_slice(g_out);
        let last = self.stages.len() - 1;
        for (i, c) in self.stages.iter().enumerate().rev() {
            let (nw, nb) = (c.c_out * c.kc(), c.c_out);
            at -= nw + nb;
            let (dw2, db) = grads[at..at + nw + nb].split_at_mut(nw);
            let n = g.len() / (c.l_out() * c.c_out);
            let (rows, kc) = (n * c.l_out(), c.kc());
            let out: &[T] = if i == last { y } else { &h[i] };
            grad_colsum_block(c.act, out, &mut g, db);
            let input: &[T] = if i == 0 { x } else { &h[i - 1] };
            let cols: &[T] = if c.tiles() { input } else { &s.cols[i] };
            matmul_serial(
                (c.c_out, kc, rows),
                dw2,
                false,
                MatRef::transposed(&g, c.c_out),
                MatRef::rows(cols, kc),
            );
            let restored = c.restore(dw2);
            dw2.copy_from_slice(&restored);
            if i == 0 && !need_dx {
                break;
            }
            // Overwritten by the product (no accumulation), so never zero-filled.
            s.dcols.resize(rows * kc, T::ZERO);
            matmul_serial(
                (rows, kc, c.c_out),
                &mut s.dcols,
                false,
                MatRef::rows(&g, c.c_out),
                MatRef::rows(&p[i].w2, kc),
            );
            if c.tiles() {
                std::mem::swap(&mut g, &mut s.dcols);
            } else {
                s.dx.clear();
                s.dx.resize(n * c.len * c.c_in, T::ZERO);
                c.fold_into(&s.dcols, &mut s.dx);
                std::mem::swap(&mut g, &mut s.dx);
            }
        }
        let dx = if need_dx { g.clone() } else { Vec::new() };
        s.g = g;
        (grads, dx)
    }

    /// The gradients of the packed parameters and, if `need_dx`, of the input (`[batch, …]`
    /// as `x_dims`).
    fn backward<T: Float, X: ChainInput<T> + ?Sized>(
        &self,
        (x, x_dims, need_dx): (&X, &[usize], bool),
        params: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let g: Vec<T> = grad.contiguous()?.flatten_all()?.to_vec1()?;
        let total = g.len();
        let p = with_tensor::<T, _>(params, |ps, _| Ok(self.unpack(ps)))?;
        let (block, in_row, out_row) = (self.block(), self.in_row(), self.out_row());
        let stages = self.stages.len();
        let guard = self.saved.lock().unwrap_or_else(|e| e.into_inner());
        let saved = guard
            .as_ref()
            .and_then(|b| b.downcast_ref::<Vec<Vec<Vec<T>>>>());
        let parts: Vec<(Vec<T>, Vec<T>)> = with_tensor::<T, _>(y, |ys, _| {
            Ok(g.par_chunks(block * out_row)
                .zip(ys[..total].par_chunks(block * out_row))
                .enumerate()
                .map_init(
                    || Scratch::new(stages),
                    |s, (b, (gb, yb))| {
                        let mut buf = std::mem::take(&mut s.x);
                        let xb = x.samples(b * block, gb.len() / out_row, in_row, &mut buf);
                        let kept = saved.map(|v| v[b].as_slice());
                        let out = self.block_backward((xb, yb, gb), &p, s, kept, need_dx);
                        s.x = buf;
                        out
                    },
                )
                .collect())
        })?;
        let mut dp = vec![T::ZERO; params.elem_count()];
        for (grads, _) in &parts {
            for (t, &v) in dp.iter_mut().zip(grads) {
                *t += v;
            }
        }
        let dx = if need_dx {
            let dx: Vec<T> = parts.into_iter().flat_map(|(_, dx)| dx).collect();
            Some(tensor_from(dx, x_dims)?)
        } else {
            None
        };
        Ok((dx, Some(tensor_from(dp, params.dims())?)))
    }

    /// [`backward`](Self::backward) for the dense input tensor `x`.
    fn backward_dense<T: Float>(
        &self,
        x: &Tensor,
        params: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        with_tensor::<T, _>(x, |xs, l| {
            let xs = &xs[..l.shape().elem_count()];
            self.backward((xs, x.dims(), x.track_op()), params, y, grad)
        })
    }
}

impl CustomOp2 for Chain {
    fn name(&self) -> &'static str {
        "conv-chain-act"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        if !(xl.is_contiguous() && pl.is_contiguous()) {
            candle_core::bail!("conv_chain: arguments must be contiguous");
        }
        let last = self.stages.last().expect("a chain has a stage");
        let shape = Shape::from((xl.dims()[0], last.l_out(), last.c_out));
        let (n, np) = (xl.shape().elem_count(), pl.shape().elem_count());
        let (xo, po) = (xl.start_offset(), pl.start_offset());
        let batch = xl.dims()[0];
        let out = match xs.dtype() {
            DType::F32 => CpuStorage::F32(self.forward::<f32, _>(
                &cpu_slice(xs)?[xo..xo + n],
                batch,
                &cpu_slice(ps)?[po..po + np],
            )),
            DType::F64 => CpuStorage::F64(self.forward::<f64, _>(
                &cpu_slice(xs)?[xo..xo + n],
                batch,
                &cpu_slice(ps)?[po..po + np],
            )),
            d => candle_core::bail!("conv_chain: unsupported dtype {d:?}"),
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
            DType::F32 => self.backward_dense::<f32>(x, params, y, grad),
            _ => self.backward_dense::<f64>(x, params, y, grad),
        }
    }
}

/// [`conv_chain_rows`]'s op: the parameters are its only tensor, the rows travel with it.
struct ChainRows {
    chain: Chain,
    rows: IndexedRows,
}

impl CustomOp1 for ChainRows {
    fn name(&self) -> &'static str {
        "conv-chain-rows-act"
    }

    fn cpu_fwd(&self, ps: &CpuStorage, pl: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(p) = ps else {
            candle_core::bail!("conv_chain_rows: the parameters must be f32");
        };
        if !pl.is_contiguous() {
            candle_core::bail!("conv_chain_rows: the parameters must be contiguous");
        }
        let po = pl.start_offset();
        let p = &p[po..po + pl.shape().elem_count()];
        let batch = self.rows.len();
        let last = self.chain.stages.last().expect("a chain has a stage");
        let shape = Shape::from((batch, last.l_out(), last.c_out));
        let y = self.chain.forward::<f32, _>(&self.rows, batch, p);
        Ok((CpuStorage::F32(y), shape))
    }

    fn bwd(
        &self,
        params: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let (_, dp) = self
            .chain
            .backward::<f32, _>((&self.rows, &[], false), params, y, grad)?;
        Ok(dp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::{conv1d, no_backward};
    use crate::modules::testing::{
        assert_close, assert_grads_match_fd, probed_grads, random_tensor,
    };
    use candle_core::Var;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `(c_out, kernel, stride)` of every stage.
    type Shapes = [(usize, usize, usize)];

    fn vars(b: usize, len: usize, c_in: usize, shapes: &Shapes, rng: &mut ChaCha8Rng) -> Vec<Var> {
        let mut v =
            vec![Var::from_tensor(&random_tensor(&[b, len, c_in], DType::F64, rng)).unwrap()];
        let mut c = c_in;
        for &(c_out, k, _) in shapes {
            v.push(Var::from_tensor(&random_tensor(&[c_out, c, k], DType::F64, rng)).unwrap());
            v.push(Var::from_tensor(&random_tensor(&[c_out], DType::F64, rng)).unwrap());
            c = c_out;
        }
        v
    }

    fn chain(t: &[Tensor], shapes: &Shapes) -> candle_core::Result<Tensor> {
        chain_with(t, shapes, Intermediates::Keep)
    }

    fn chain_with(
        t: &[Tensor],
        shapes: &Shapes,
        keep: Intermediates,
    ) -> candle_core::Result<Tensor> {
        let stages: Vec<ChainStage> = shapes
            .iter()
            .enumerate()
            .map(|(i, &(_, _, stride))| ChainStage {
                weight: &t[1 + 2 * i],
                bias: &t[2 + 2 * i],
                stride,
            })
            .collect();
        conv_chain(&t[0], &stages, Activation::Elu, keep)
    }

    /// The same stages as separate [`conv1d`] ops.
    fn separate(t: &[Tensor], shapes: &Shapes) -> Tensor {
        let mut h = t[0].clone();
        for (i, &(_, _, stride)) in shapes.iter().enumerate() {
            h = conv1d(&h, &t[1 + 2 * i], &t[2 + 2 * i], stride, Activation::Elu).unwrap();
        }
        h
    }

    #[test]
    fn equals_the_stages_as_separate_ops_forward_and_backward() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        // The history encoder's pattern (a kernel-1 embedding, strided and unit-stride
        // convolutions, a kernel spanning the rest) and the scan encoder's (tiling windows);
        // 700 samples: several blocks and a partial one.
        // and the history front's (a strided convolution last, whose unfold the backward
        // rebuilds); the last with the history encoder's widths (30, 10) and one of 14, which
        // gemm covers with vector kernels of 16 and 8 outputs and a remainder.
        let cases: [(usize, usize, &Shapes); 4] = [
            (12, 5, &[(4, 1, 1), (3, 4, 2), (2, 2, 1), (3, 3, 3)]),
            (20, 1, &[(3, 5, 5), (2, 3, 1), (4, 2, 2)]),
            (12, 5, &[(4, 1, 1), (3, 4, 2)]),
            (12, 5, &[(30, 1, 1), (10, 4, 2), (14, 3, 1)]),
        ];
        // Kept, recomputed, and made inside `no_backward` (kept nothing, so the backward
        // outside recomputes).
        let modes = [
            (Intermediates::Keep, false),
            (Intermediates::Recompute, false),
            (Intermediates::Keep, true),
        ];
        for ((len, c_in, shapes), (keep, inference)) in
            cases.into_iter().flat_map(|c| modes.map(|m| (c, m)))
        {
            let v = vars(700, len, c_in, shapes, &mut rng);
            let t: Vec<Tensor> = v.iter().map(|v| v.as_tensor().clone()).collect();
            let ours = if inference {
                no_backward(|| chain_with(&t, shapes, keep)).unwrap()
            } else {
                chain_with(&t, shapes, keep).unwrap()
            };
            let keep = format!("{keep:?}{}", if inference { " in no_backward" } else { "" });
            let theirs = separate(&t, shapes);
            assert_close(&ours, &theirs, 1e-12, &format!("{keep}: forward"));
            let probe = random_tensor(ours.dims(), DType::F64, &mut rng);
            let (go, gt) = (probed_grads(ours, &probe), probed_grads(theirs, &probe));
            for (i, v) in t.iter().enumerate() {
                let (a, b) = (go.get(v).unwrap(), gt.get(v).unwrap());
                assert_close(a, b, 1e-11, &format!("{keep}: grad {i}"));
            }
        }
    }

    /// The weights of `shapes` over `c_in` input channels, f32 vars.
    fn f32_stage_vars(c_in: usize, shapes: &Shapes, rng: &mut ChaCha8Rng) -> Vec<Var> {
        let mut c = c_in;
        let mut v = Vec::new();
        for &(c_out, k, _) in shapes {
            for dims in [vec![c_out, c, k], vec![c_out]] {
                let t = random_tensor(&dims, DType::F32, rng);
                v.push(Var::from_tensor(&t).unwrap());
            }
            c = c_out;
        }
        v
    }

    #[test]
    fn rows_read_in_place_equal_their_gathered_copy_bit_for_bit() {
        use crate::IndexedRows;
        use dppo_vecenv::SignedPermutation;
        use std::sync::Arc;
        let mut rng = ChaCha8Rng::seed_from_u64(44);
        // The history front's pattern (a kernel-1 embedding, then a strided convolution) over
        // 12 steps of 5 channels; 300 picks of a 400-row table: several blocks and a partial
        // one, some rows picked twice.
        let (len, c_in, shapes): (usize, usize, &Shapes) = (12, 5, &[(30, 1, 1), (10, 4, 2)]);
        let width = len * c_in;
        let table: Vec<f32> = (0..400 * width)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let picks: Arc<[u32]> = (0..300).map(|_| rng.random_range(0..400u32)).collect();
        let mirror = SignedPermutation {
            src: (0..width).rev().collect(),
            sign: (0..width)
                .map(|j| if j % 3 == 0 { -1.0 } else { 1.0 })
                .collect(),
        };
        let w = f32_stage_vars(c_in, shapes, &mut rng);
        let wt: Vec<Tensor> = w.iter().map(|v| v.as_tensor().clone()).collect();
        let stages: Vec<ChainStage> = shapes
            .iter()
            .enumerate()
            .map(|(i, &(_, _, stride))| ChainStage {
                weight: &wt[2 * i],
                bias: &wt[2 * i + 1],
                stride,
            })
            .collect();
        let table = Arc::new(table);
        for (mirror, keep, (start, n)) in [
            (None, Intermediates::Keep, (0, 300)),
            (Some(Arc::new(mirror)), Intermediates::Keep, (250, 300)),
            (None, Intermediates::Recompute, (17, 200)),
        ] {
            let all = IndexedRows::new(table.clone(), width, picks.clone(), mirror).unwrap();
            let rows = all.narrow(start, n).unwrap();
            let dense = rows.to_tensor().unwrap().reshape((n, len, c_in)).unwrap();
            let ours = conv_chain_rows(&rows, (len, c_in), &stages, Activation::Elu, keep).unwrap();
            let theirs = conv_chain(&dense, &stages, Activation::Elu, keep).unwrap();
            let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            assert_eq!(flat(&ours), flat(&theirs), "{keep:?} from {start}: forward");
            let probe = random_tensor(ours.dims(), DType::F32, &mut rng);
            let (go, gt) = (probed_grads(ours, &probe), probed_grads(theirs, &probe));
            for (i, t) in wt.iter().enumerate() {
                let (a, b) = (go.get(t).unwrap(), gt.get(t).unwrap());
                assert_eq!(flat(a), flat(b), "{keep:?} from {start}: gradient {i}");
            }
        }
        let rows = IndexedRows::new(table, width, picks, None).unwrap();
        assert!(
            conv_chain_rows(
                &rows,
                (len + 1, c_in),
                &stages,
                Activation::Elu,
                Intermediates::Keep
            )
            .is_err()
        );
    }

    #[test]
    fn keeps_only_when_asked_and_a_backward_is_possible() {
        assert!(keeps(Intermediates::Keep, true));
        assert!(!keeps(Intermediates::Keep, false));
        assert!(!keeps(Intermediates::Recompute, true));
        assert!(!no_backward(|| keeps(Intermediates::Keep, true)));
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let shapes: &Shapes = &[(3, 1, 1), (2, 3, 2), (2, 3, 1)];
        let inputs: Vec<Tensor> = vars(3, 9, 2, shapes, &mut rng)
            .iter()
            .map(|v| v.as_tensor().clone())
            .collect();
        let probe = random_tensor(&[3, 2, 2], DType::F64, &mut rng);
        assert_grads_match_fd(&inputs, |v| Ok((chain(v, shapes)? * &probe)?.sum_all()?));
    }

    #[test]
    fn the_result_does_not_depend_on_the_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        let shapes: &Shapes = &[(4, 1, 1), (3, 4, 2), (3, 4, 4)];
        let v: Vec<Var> = {
            let mut v = vars(1000, 12, 5, shapes, &mut rng);
            for var in &mut v {
                *var = Var::from_tensor(&var.as_tensor().to_dtype(DType::F32).unwrap()).unwrap();
            }
            v
        };
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let t: Vec<Tensor> = v.iter().map(|v| v.as_tensor().clone()).collect();
                let y = chain(&t, shapes).unwrap();
                let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
                let mut out: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
                for t in &t {
                    out.extend(
                        g.get(t)
                            .unwrap()
                            .flatten_all()
                            .unwrap()
                            .to_vec1::<f32>()
                            .unwrap(),
                    );
                }
                out
            })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
    }
}
