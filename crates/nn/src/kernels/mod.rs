//! Fused CPU kernels for the layers of the networks, as candle custom ops with hand-written
//! backward passes.
//!
//! candle's CPU backend runs each elementary op as its own pass over memory, some of them
//! scalar: `elu` runs at about 0.15 G elements/s (its `exp` is scalar), bias gradients
//! (`sum_keepdim(0)`) at 0.3 G elements/s, and the backward of the unfold convolutions
//! (`index_select` → `index_add`) took 4–5× their forward. Its `gemm`, on the other hand, is
//! close to the machine's peak. So every layer here is one op
//! whose forward is one `gemm` plus one fused pass (bias + activation) and whose backward is
//! one fused pass (activation derivative × incoming gradient, with the bias gradient summed on
//! the way) plus the two `gemm`s of the input and weight gradients:
//!
//! * [`activation`]: a point-wise activation (ELU with a branch-free polynomial `exp`),
//! * [`linear`]: `act(x Wᵀ + b)`,
//! * [`conv1d`]: a strided, channels-last 1-D convolution + bias + activation, unfolded into
//!   one buffer and multiplied by `gemm`,
//! * [`conv_chain`]: a chain of such convolutions (an encoder's linear layers as convolutions
//!   too) as one op, block by block of samples so that the intermediates stay in cache,
//! * [`mlp`]: a stack of `linear` layers as one op, one backward for the whole stack,
//! * [`concat_cols`]: matrices side by side (the MLPs' inputs), rows in parallel.
//!
//! Inside [`no_backward`] (inference: rollouts, evaluation, deployment) the ops keep nothing
//! for a backward.
//!
//! Every op works in f32 (training) and f64 (the gradient tests); the point-wise passes are
//! plain Rust over rows, compiled three times (baseline x86-64, AVX2, AVX-512) and chosen at
//! run time, so the binary runs on any x86-64 CPU. Work is split into fixed-size row blocks
//! (reductions sum the blocks' partial sums in block order), so results do not depend on the
//! number of threads or on scheduling.

mod activation;
mod concat;
mod conv1d;
mod conv_chain;
mod linear;
mod mlp;
mod no_backward;
mod rows;

pub use activation::{Activation, activation};
pub use concat::concat_cols;
pub use conv_chain::{ChainStage, Intermediates, conv_chain, conv_chain_rows};
pub use conv1d::conv1d;
pub use linear::linear;
pub use mlp::{MlpLayer, mlp};
pub use no_backward::no_backward;

use candle_core::{CpuStorage, DType, Layout, Storage, Tensor, WithDType};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// The element types the kernels run on (f32 for training, f64 for gradient checks).
pub(crate) trait Float:
    WithDType + num_like::Arith + Copy + Send + Sync + PartialOrd + 'static
{
    /// `0`.
    const ZERO: Self;
    /// `1`.
    const ONE: Self;
    /// `exp(x) − 1` for `x ≤ 0` (any value, NaN included, for other `x` as long as the result
    /// is not used).
    fn expm1_nonpos(x: Self) -> Self;
    /// `tanh`.
    fn tanh(x: Self) -> Self;
}

/// The arithmetic the kernels need, without a numeric-traits dependency.
mod num_like {
    use std::ops::{Add, AddAssign, Mul, MulAssign, Sub};
    pub trait Arith:
        Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + AddAssign + MulAssign + Sized
    {
    }
    impl Arith for f32 {}
    impl Arith for f64 {}
}

impl Float for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;

    /// Branch-free `exp(x) − 1` on `[−87, 0]` (clamped below; NaN propagates): `x = n·ln 2 + r`
    /// with `|r| ≤ ln 2 / 2`, `eʳ − 1` by its Taylor series to `r⁷` (error < 2 ulp of the
    /// result), then `2ⁿ(eʳ − 1) + (2ⁿ − 1)`, which keeps full relative precision near 0.
    ///
    /// Every step is a fused multiply-add (`mul_add`): the ELU passes run this on every
    /// hidden value, and as separate multiplies and adds it was 16–18 % of the encoders'
    /// forward (`perf`, one thread). The kernels that call it are compiled with FMA enabled
    /// (`rows.rs`); elsewhere `mul_add` is exact in software, the same result.
    #[inline(always)]
    fn expm1_nonpos(x: f32) -> f32 {
        const LOG2E: f32 = std::f32::consts::LOG2_E;
        const LN2_HI: f32 = 0.693_359_4;
        const LN2_LO: f32 = -2.121_944_4e-4;
        // 1.5 · 2²³: adding it rounds to an integer kept in the low mantissa bits.
        const MAGIC: f32 = 12_582_912.0;
        let x = if x < -87.0 { -87.0 } else { x };
        let x = if x > 0.0 { 0.0 } else { x };
        let t = x.mul_add(LOG2E, MAGIC);
        let n = t - MAGIC;
        let r = n.mul_add(-LN2_LO, n.mul_add(-LN2_HI, x));
        let p = (1.0f32 / 5040.0).mul_add(r, 1.0 / 720.0);
        let p = p.mul_add(r, 1.0 / 120.0);
        let p = p.mul_add(r, 1.0 / 24.0);
        let p = p.mul_add(r, 1.0 / 6.0);
        let p = p.mul_add(r, 0.5);
        let q = (r * r).mul_add(p, r);
        // 2ⁿ from the integer in t's mantissa: n + 127 in the exponent field.
        let bits = (t.to_bits() as i32)
            .wrapping_sub(0x4B40_0000)
            .wrapping_add(127);
        let two_n = f32::from_bits((bits as u32).wrapping_shl(23));
        two_n.mul_add(q, two_n - 1.0)
    }

    #[inline(always)]
    fn tanh(x: f32) -> f32 {
        x.tanh()
    }
}

impl Float for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;

    #[inline(always)]
    fn expm1_nonpos(x: f64) -> f64 {
        x.exp_m1()
    }

    #[inline(always)]
    fn tanh(x: f64) -> f64 {
        x.tanh()
    }
}

/// The activation of a pre-activation value.
#[inline(always)]
pub(crate) fn act_value<T: Float>(act: Activation, x: T) -> T {
    match act {
        Activation::Elu => {
            let e = T::expm1_nonpos(x);
            if x > T::ZERO { x } else { e }
        }
        // `x < 0` rather than `x > 0` so that NaN stays NaN.
        Activation::Relu => {
            if x < T::ZERO {
                T::ZERO
            } else {
                x
            }
        }
        Activation::Tanh => T::tanh(x),
        Activation::Identity => x,
    }
}

/// The activation's derivative, from its output `y`.
#[inline(always)]
pub(crate) fn act_grad<T: Float>(act: Activation, y: T) -> T {
    match act {
        Activation::Elu => {
            if y > T::ZERO {
                T::ONE
            } else {
                y + T::ONE
            }
        }
        Activation::Relu => {
            if y > T::ZERO {
                T::ONE
            } else {
                T::ZERO
            }
        }
        Activation::Tanh => T::ONE - y * y,
        Activation::Identity => T::ONE,
    }
}

/// `lhs[m × k] · rhs[k × n]` of two row-major f32 matrices through the same gemm call the
/// kernels make: the ceiling that `dppo bench learn` measures the networks against.
pub fn gemm_rows_f32(shape: (usize, usize, usize), lhs: &[f32], rhs: &[f32]) -> Vec<f32> {
    let (_, n, k) = shape;
    matmul_new(shape, MatRef::rows(lhs, k), MatRef::rows(rhs, n))
}

/// A strided matrix view for [`matmul_new`] and [`matmul_serial`]: element `(r, c)` is `data[r·rs + c·cs]`.
#[derive(Clone, Copy)]
pub(crate) struct MatRef<'a, T> {
    pub data: &'a [T],
    pub rs: usize,
    pub cs: usize,
}

impl<'a, T> MatRef<'a, T> {
    /// A row-major `[rows, cols]` matrix.
    pub fn rows(data: &'a [T], cols: usize) -> Self {
        Self {
            data,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose of a row-major matrix with `cols` columns.
    pub fn transposed(data: &'a [T], cols: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: cols,
        }
    }

    fn fits(&self, rows: usize, cols: usize) -> bool {
        rows == 0 || cols == 0 || (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

/// `dst[m × n] (+)= lhs[m × k] · rhs[k × n]` (row-major `dst`; added to it when `accumulate`),
/// through the `gemm` crate candle uses, on the calling thread alone (for kernels that
/// parallelise over row blocks).
pub(crate) fn matmul_serial<T: Float>(
    shape: (usize, usize, usize),
    dst: &mut [T],
    accumulate: bool,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
) {
    let (m, n, _) = shape;
    assert!(dst.len() >= m * n, "matmul: out of bounds");
    // SAFETY: `dst` holds at least `m × n` initialised values and is borrowed mutably, so it
    // cannot alias the shared `lhs` / `rhs`.
    unsafe { gemm_raw(1, shape, dst.as_mut_ptr(), accumulate, lhs, rhs) }
}

/// `dst ← lhs[m × k] · rhs[k × n]` on the calling thread into uninitialised slots (exactly
/// `m × n` of them), returned initialised: an op's output is filled block by block this way
/// instead of zero-filled first, a pass the calling thread made alone before the blocks ran.
pub(crate) fn matmul_serial_uninit<'d, T: Float>(
    shape: (usize, usize, usize),
    dst: &'d mut [MaybeUninit<T>],
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
) -> &'d mut [T] {
    let len = shape.0 * shape.1;
    assert_eq!(dst.len(), len, "matmul: output size");
    let ptr = dst.as_mut_ptr().cast::<T>();
    // SAFETY: `ptr` is valid for the `len` writes (borrowed mutably, so aliasing neither `lhs`
    // nor `rhs`); without `accumulate` gemm writes all `m × n` outputs and reads none
    // (`gemm_raw` zero-fills them when `k` is 0), after which they are initialised.
    unsafe {
        gemm_raw(1, shape, ptr, false, lhs, rhs);
        std::slice::from_raw_parts_mut(ptr, len)
    }
}

/// `dst ← lhs[m × k] · rhs[k × n]` on the calling thread, `dst` holding exactly the `m × n`
/// products afterwards (see [`matmul_into`]).
pub(crate) fn matmul_serial_into<T: Float>(
    shape: (usize, usize, usize),
    dst: &mut Vec<T>,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
) {
    matmul_into(1, shape, dst, lhs, rhs);
}

/// `dst ← lhs · rhs` on `threads` threads. `dst`'s capacity is reused and any new capacity
/// is written by gemm without a zero-fill first: zero-filling buffers that gemm overwrites at
/// once cost about 7 % of a PPO update (`dppo bench learn`), and the intermediates a chain
/// keeps for its backward are fresh vectors every block.
fn matmul_into<T: Float>(
    threads: usize,
    shape: (usize, usize, usize),
    dst: &mut Vec<T>,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
) {
    let len = shape.0 * shape.1;
    dst.clear();
    dst.reserve(len);
    // SAFETY: the capacity is at least `len` and `dst` is borrowed mutably, so it aliases
    // neither `lhs` nor `rhs`; without `accumulate` gemm writes all `m × n` outputs and reads
    // none (`gemm_raw` zero-fills them when `k` is 0), so the first `len` values are
    // initialised before `set_len`.
    unsafe {
        gemm_raw(threads, shape, dst.as_mut_ptr(), false, lhs, rhs);
        dst.set_len(len);
    }
}

/// `lhs[m × k] · rhs[k × n]` as a new row-major vector, on the current rayon pool's threads
/// (candle's own count reads `RAYON_NUM_THREADS` only, so it ignored `--threads`).
pub(crate) fn matmul_new<T: Float>(
    shape: (usize, usize, usize),
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
) -> Vec<T> {
    let mut v = Vec::new();
    matmul_into(rayon::current_num_threads(), shape, &mut v, lhs, rhs);
    v
}

/// Rows per block of [`matmul_bias_act_new`]. One block's product stays in the core's L2 cache
/// for the bias / activation pass that follows it; measured on the actor MLP's layers at batch
/// 4096 on one thread (blocks of 64–512 rows against one product then one pass), 256 was
/// fastest: 8 % less time for the MLP's forward.
pub(crate) const GEMM_BLOCK_ROWS: usize = 256;

/// `act(lhs · rhs + bias)` as a new row-major `[m × n]` vector (`bias.len() == n`): blocks of
/// [`GEMM_BLOCK_ROWS`] rows in parallel, each a single-threaded product followed at once by its
/// bias / activation pass. Each output row is computed the same way whatever the thread count.
pub(crate) fn matmul_bias_act_new<T: Float>(
    shape: (usize, usize, usize),
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
    act: Activation,
    bias: &[T],
) -> Vec<T> {
    let (m, n, k) = shape;
    assert_eq!(bias.len(), n, "matmul_bias_act: bias width");
    if m <= GEMM_BLOCK_ROWS || n == 0 {
        let mut y = matmul_new(shape, lhs, rhs);
        rows::bias_act(act, &mut y, bias);
        return y;
    }
    assert!(lhs.fits(m, k), "matmul: out of bounds");
    let len = m * n;
    let mut v: Vec<T> = Vec::with_capacity(len);
    v.spare_capacity_mut()[..len]
        .par_chunks_mut(GEMM_BLOCK_ROWS * n)
        .enumerate()
        .for_each(|(b, chunk)| {
            let r0 = b * GEMM_BLOCK_ROWS;
            let rows = chunk.len() / n;
            let block = MatRef {
                data: &lhs.data[r0 * lhs.rs..],
                rs: lhs.rs,
                cs: lhs.cs,
            };
            let dst = chunk.as_mut_ptr().cast::<T>();
            // SAFETY: `dst` is this block's `rows × n` slots of the vector's capacity, which no
            // other block touches; gemm writes every one of them (see `matmul_new`), after
            // which they are initialised and may be viewed as a slice.
            let y = unsafe {
                gemm_raw(1, (rows, n, k), dst, false, block, rhs);
                std::slice::from_raw_parts_mut(dst, chunk.len())
            };
            rows::bias_act_block(act, y, bias);
        });
    // SAFETY: every block wrote all of its values, and the blocks cover the first `len`.
    unsafe { v.set_len(len) };
    v
}

/// The longest inner dimension one `gemm` call is given. `gemm` cuts a longer one into blocks
/// sized from the host's L1 cache and vector width (`gemm-common`'s `kernel_params`: at least
/// 512, spread evenly), so a long product — the update's weight gradients, whose inner
/// dimension is a minibatch shard's rows — would sum in other groups, and round differently, on
/// another CPU, and a run resumed there would drift from the one that stopped. Cut here into
/// fixed blocks of 512, each one block of `gemm`'s on every host (it splits no inner dimension
/// of 512 or less), the sum's grouping is a function of the shape alone.
pub(crate) const K_BLOCK: usize = 512;

/// `dst[m × n] (+)= lhs · rhs` through a raw destination; inner dimensions longer than
/// [`K_BLOCK`] are summed block by block in order.
///
/// # Safety
/// `dst` must be valid for writes of `m × n` values (and for reads when `accumulate`, which
/// also requires them initialised) and must not overlap `lhs` or `rhs`.
unsafe fn gemm_raw<T: Float>(
    threads: usize,
    (m, n, k): (usize, usize, usize),
    dst: *mut T,
    accumulate: bool,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
) {
    assert!(lhs.fits(m, k) && rhs.fits(k, n), "matmul: out of bounds");
    if m == 0 || n == 0 {
        return;
    }
    if lhs.cs == 1 && rhs.rs == 1 && (m <= 1 || n <= 1 || m * n <= 16 * 16) {
        // SAFETY: the caller's contract for `dst`.
        unsafe { dot_products((m, n, k), dst, accumulate, lhs, rhs) };
        return;
    }
    if k > K_BLOCK {
        for (b, k0) in (0..k).step_by(K_BLOCK).enumerate() {
            let kb = K_BLOCK.min(k - k0);
            let lhs_b = MatRef {
                data: &lhs.data[k0 * lhs.cs..],
                ..lhs
            };
            let rhs_b = MatRef {
                data: &rhs.data[k0 * rhs.rs..],
                ..rhs
            };
            // SAFETY: the caller's contract for `dst`; each block is in bounds of `lhs` and
            // `rhs` (checked above for the whole product).
            unsafe { gemm_raw(threads, (m, n, kb), dst, accumulate || b > 0, lhs_b, rhs_b) };
        }
        return;
    }
    if k == 0 {
        if !accumulate {
            // SAFETY: `dst` is valid for `m × n` writes (the caller's contract); all-zero bits
            // are 0.0 for f32 and f64.
            unsafe { std::ptr::write_bytes(dst, 0, m * n) };
        }
        return;
    }
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the bounds of `lhs` and `rhs` were checked above; `dst` is the caller's contract.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            n as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            T::ONE,
            T::ONE,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// `dst[m × n] (+)= lhs · rhs` for operands both contiguous along the inner dimension, each
/// element a [`dot`] in its fixed order. `gemm` takes such a product, when its output
/// is a vector or small (the value head's forward pass: `[rows × 512] · [512 × 1]`), to its
/// gemv and horizontal kernels, which sum across their vector lanes — 8 with AVX2, 16 with
/// AVX-512 — so its bits would depend on the host; these products are small (≤ 256 outputs or
/// one vector).
///
/// # Safety
/// As [`gemm_raw`]'s.
unsafe fn dot_products<T: Float>(
    (m, n, k): (usize, usize, usize),
    dst: *mut T,
    accumulate: bool,
    lhs: MatRef<'_, T>,
    rhs: MatRef<'_, T>,
) {
    for i in 0..m {
        let row = &lhs.data[i * lhs.rs..i * lhs.rs + k];
        for j in 0..n {
            let col = &rhs.data[j * rhs.cs..j * rhs.cs + k];
            let acc = dot(row, col);
            // SAFETY: `i · n + j < m × n`, valid for reads and writes (the caller's contract).
            unsafe {
                let d = dst.add(i * n + j);
                *d = if accumulate { *d + acc } else { acc };
            }
        }
    }
}

/// `Σ a·b` in a fixed order: eight running sums (element `i` into sum `i mod 8`), added pairwise
/// at the end. The order is the code's, not the host's — the eight sums vectorise at any
/// vector width with the same bits.
pub(crate) fn dot<T: Float>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    for l in 0..ra.len() {
        acc[l] += ra[l] * rb[l];
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
}

/// The incoming gradient of an op as a contiguous slice (copied only when it is strided).
pub(crate) fn with_grad<T: Float, R>(
    grad: &Tensor,
    f: impl FnOnce(&[T]) -> candle_core::Result<R>,
) -> candle_core::Result<R> {
    let g = grad.contiguous()?;
    with_tensor::<T, _>(&g, |gs, l| f(&gs[..l.shape().elem_count()]))
}

/// The values of a CPU storage as `T` (an error for another element type).
pub(crate) fn cpu_slice<T: Float>(s: &CpuStorage) -> candle_core::Result<&[T]> {
    s.as_slice::<T>()
}

/// Calls `f` with the values of the CPU tensor `t` (from its start offset) and its layout.
pub(crate) fn with_tensor<T: Float, R>(
    t: &Tensor,
    f: impl FnOnce(&[T], &Layout) -> candle_core::Result<R>,
) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(cpu) => f(&cpu_slice::<T>(cpu)?[layout.start_offset()..], layout),
        _ => candle_core::bail!("dppo-rl kernels run on the CPU only"),
    }
}

/// A CPU tensor of `shape` holding `v`.
pub(crate) fn tensor_from<T: Float>(v: Vec<T>, shape: &[usize]) -> candle_core::Result<Tensor> {
    Tensor::from_vec(v, shape, &candle_core::Device::Cpu)
}

/// The dtype every argument of a kernel must share (f32 or f64).
pub(crate) fn float_dtype(ts: &[&Tensor]) -> candle_core::Result<DType> {
    let d = ts[0].dtype();
    if ts.iter().any(|t| t.dtype() != d) || !matches!(d, DType::F32 | DType::F64) {
        candle_core::bail!("dppo-rl kernels take f32 or f64 arguments of one dtype");
    }
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `lhs · rhs` summed as [`gemm_raw`] sums it, written out, reading no cache size or vector
    /// width. A product of two operands contiguous along `k` with a small output: one
    /// multiply-add chain per element ([`dot_products`]). Another one with a vector output
    /// (gemm's vector kernels): one fused multiply-add chain per element. Any other: per
    /// element, each block of [`K_BLOCK`] a fused chain from 0 in `k` order (gemm's
    /// microkernels, inside one block), the blocks added in order.
    fn host_free_reference(
        (m, n, k): (usize, usize, usize),
        lhs: MatRef<'_, f32>,
        rhs: MatRef<'_, f32>,
    ) -> Vec<f32> {
        let dots = lhs.cs == 1 && rhs.rs == 1 && (m <= 1 || n <= 1 || m * n <= 256);
        let block = if dots || m <= 1 || n <= 1 { k } else { K_BLOCK };
        let mut out = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let (a, b) = (
                    |kk| lhs.data[i * lhs.rs + kk * lhs.cs],
                    |kk| rhs.data[kk * rhs.rs + j * rhs.cs],
                );
                if dots {
                    // Eight running sums, element kk into sum kk mod 8, added pairwise.
                    let mut s = [0.0f32; 8];
                    for kk in 0..k {
                        s[kk % 8] += a(kk) * b(kk);
                    }
                    out[i * n + j] =
                        ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]));
                    continue;
                }
                let mut total = 0.0f32;
                for k0 in (0..k).step_by(block.max(1)) {
                    let mut acc = 0.0f32;
                    for kk in k0..k.min(k0 + block) {
                        acc = a(kk).mul_add(b(kk), acc);
                    }
                    total = if k0 == 0 { acc } else { total + acc };
                }
                out[i * n + j] = total;
            }
        }
        out
    }

    /// Products sum the same whatever this host's caches and vector width: bit for bit the
    /// written-out reference, which reads neither — long ones (the update's weight gradients:
    /// a shard's rows transposed times its output gradients) in the fixed blocks, through
    /// gemm's blocked, small-matrix and vector paths, and those of two operands contiguous
    /// along `k` with a small output (the value head's forward pass) in the code's fixed order, on one
    /// thread and two. Handed the whole inner dimension in one call, gemm blocks it its own way
    /// (evenly spread blocks of at least 512, from the L1 cache) and the bits differ: that is
    /// the cause the fixed blocking removes.
    #[test]
    fn products_sum_the_same_whatever_the_host() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for (m, n, k, k_contiguous) in [
            (96, 80, 1500, false),
            (8, 8, 1300, false),
            (70, 1, 2100, false),
            (1, 64, 700, false),
            (300, 1, 512, true),
            (16, 16, 700, true),
            (300, 40, 900, true),
        ] {
            let x: Vec<f32> = (0..k * m).map(|_| rng.random_range(-1.0..1.0)).collect();
            let g: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let (lhs, rhs) = if k_contiguous {
                // x [m × k] · wᵀ with w [n × k] row-major, as a layer's forward pass is formed.
                (MatRef::rows(&x, k), MatRef::transposed(&g, k))
            } else {
                // xᵀ · g with x [k × m] and g [k × n] row-major, as a weight gradient is formed.
                (MatRef::transposed(&x, m), MatRef::rows(&g, n))
            };
            let reference = host_free_reference((m, n, k), lhs, rhs);
            for threads in [1, 2] {
                let mut ours = Vec::new();
                matmul_into(threads, (m, n, k), &mut ours, lhs, rhs);
                assert!(
                    ours.iter()
                        .zip(&reference)
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{m}×{n}×{k} ({}) on {threads} threads: not the host-free sum",
                    if k_contiguous {
                        "dot products"
                    } else {
                        "weight gradient"
                    }
                );
            }
            if m > 64 && n > 64 && !k_contiguous {
                let mut whole = vec![0.0f32; m * n];
                // SAFETY: `whole` holds m × n values; the operands were checked to fit.
                unsafe {
                    gemm::gemm(
                        m,
                        n,
                        k,
                        whole.as_mut_ptr(),
                        1,
                        n as isize,
                        false,
                        lhs.data.as_ptr(),
                        lhs.cs as isize,
                        lhs.rs as isize,
                        rhs.data.as_ptr(),
                        rhs.cs as isize,
                        rhs.rs as isize,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    )
                };
                assert!(
                    whole
                        .iter()
                        .zip(&reference)
                        .any(|(a, b)| a.to_bits() != b.to_bits()),
                    "gemm's own blocking of {m}×{n}×{k} happened to be the fixed one"
                );
            }
        }
    }

    #[test]
    fn polynomial_expm1_is_accurate_over_the_negative_range() {
        let mut worst = 0.0f64;
        let mut x = -90.0f32;
        while x <= 0.0 {
            let want = (x as f64).exp_m1();
            let got = f32::expm1_nonpos(x) as f64;
            worst = worst.max((got - want).abs() / (want.abs().max(1e-30)));
            x += 1.0e-3;
        }
        assert!(worst < 3e-7, "worst relative error {worst}");
        assert_eq!(f32::expm1_nonpos(0.0), 0.0);
        assert_eq!(f32::expm1_nonpos(-1.0e-20), -1.0e-20);
        assert!(f32::expm1_nonpos(f32::NAN).is_nan());
        assert_eq!(
            f32::expm1_nonpos(f32::NEG_INFINITY),
            (-87.0f64).exp_m1() as f32
        );
    }

    #[test]
    fn activations_keep_nan() {
        for act in [
            Activation::Elu,
            Activation::Relu,
            Activation::Tanh,
            Activation::Identity,
        ] {
            assert!(act_value(act, f32::NAN).is_nan(), "{act:?}");
            assert!((f32::NAN * act_grad(act, f32::NAN)).is_nan(), "{act:?}");
        }
    }

    #[test]
    fn matmul_handles_transposed_views_and_accumulation() {
        // a = [[1, 2, 3], [4, 5, 6]]; b = aᵀ; a·aᵀ = [[14, 32], [32, 77]]
        let a = [1.0f64, 2., 3., 4., 5., 6.];
        let mut c = vec![1.0f64; 4];
        matmul_serial(
            (2, 2, 3),
            &mut c,
            true,
            MatRef::rows(&a, 3),
            MatRef::transposed(&a, 3),
        );
        assert_eq!(c, [15.0, 33.0, 33.0, 78.0]);
        let c = matmul_new((2, 2, 3), MatRef::rows(&a, 3), MatRef::transposed(&a, 3));
        assert_eq!(c, [14.0, 32.0, 32.0, 77.0]);
    }

    #[test]
    fn blocked_product_with_bias_and_activation_matches_one_product_then_one_pass() {
        // 2.5 blocks of rows (the last one partial), a strided lhs (every other column of a
        // wider buffer), the activation's negative branch and positive values both present.
        let (m, n, k) = (GEMM_BLOCK_ROWS * 5 / 2, 7, 5);
        let wide: Vec<f64> = (0..m * 2 * k)
            .map(|v| ((v * 37) % 23) as f64 / 11.0 - 1.0)
            .collect();
        let lhs = MatRef {
            data: &wide,
            rs: 2 * k,
            cs: 2,
        };
        let w: Vec<f64> = (0..n * k)
            .map(|v| ((v * 13) % 17) as f64 / 8.0 - 1.0)
            .collect();
        let rhs = MatRef::transposed(&w, k);
        let bias: Vec<f64> = (0..n).map(|j| 0.1 * j as f64 - 0.3).collect();
        let mut want = matmul_new((m, n, k), lhs, rhs);
        rows::bias_act(Activation::Elu, &mut want, &bias);
        assert!(want.iter().any(|&v| v < 0.0) && want.iter().any(|&v| v > 0.5));
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| matmul_bias_act_new((m, n, k), lhs, rhs, Activation::Elu, &bias))
        };
        let one = run(1);
        for (a, b) in one.iter().zip(&want) {
            assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
        assert_eq!(run(3), one, "the result depends on the thread count");
    }
}
