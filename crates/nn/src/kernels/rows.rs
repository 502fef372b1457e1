//! The point-wise passes of the kernels, over row-major `[rows, cols]` buffers.
//!
//! Each pass is a plain loop over one row that the compiler vectorises; `multiversion!`
//! compiles it for AVX-512, AVX2 (both with FMA, which the activations' `mul_add`s need to be
//! single instructions) and the baseline and picks one at run time, so the binary needs no
//! `-C target-cpu`. Rows are processed in fixed blocks of [`BLOCK_ROWS`] under rayon; the bias
//! gradient is summed per block and the block sums are added in order, so the result is the
//! same whatever the number of threads.

use rayon::prelude::*;
use std::mem::MaybeUninit;

use super::Activation;
use super::{Float, act_grad, act_value};

/// Rows per parallel block.
pub(crate) const BLOCK_ROWS: usize = 128;

/// Defines `fn $name` (with the given visibility) that runs `$body` (an `#[inline(always)]` function with the
/// same arguments) compiled for the best instruction set the CPU has.
macro_rules! multiversion {
    ($vis:vis $name:ident = $body:ident ($($a:ident: $t:ty),* $(,)?)) => {
        #[inline]
        $vis fn $name<T: Float>($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,fma")]
                fn avx512<T: Float>($($a: $t),*) {
                    $body($($a),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2<T: Float>($($a: $t),*) {
                    $body($($a),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU has AVX-512F and FMA.
                    return unsafe { avx512($($a),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
                {
                    // SAFETY: the CPU has AVX2 and FMA.
                    return unsafe { avx2($($a),*) };
                }
            }
            $body($($a),*)
        }
    };
}

#[inline(always)]
fn bias_act_body<T: Float>(act: Activation, rows: &mut [T], bias: &[T]) {
    // One loop per activation, so that each inner loop is branch-free.
    match act {
        Activation::Elu => each_row(rows, bias, |x| act_value(Activation::Elu, x)),
        Activation::Relu => each_row(rows, bias, |x| act_value(Activation::Relu, x)),
        Activation::Tanh => each_row(rows, bias, |x| act_value(Activation::Tanh, x)),
        Activation::Identity => each_row(rows, bias, |x| x),
    }
}

/// The f32 lanes of the widest vector register (AVX-512), to which `bias_act`'s tiles align.
const LANES: usize = 16;

/// `v` repeated to the shortest length that is a multiple of both its length and [`LANES`]
/// (`v` itself when its length already is one).
///
/// `bias_act` walks the rows a tile at a time against it: a loop over rows of a width that is
/// not a multiple of the vector width (30, 20, 10 in the history encoder) ran its last few
/// columns scalar, about two thirds of the time of `bias_act` at 30 columns. (The gradient
/// passes need no tile: their element-wise part does not depend on the column.)
fn tile<T: Copy>(v: &[T]) -> std::borrow::Cow<'_, [T]> {
    let n = v.len();
    if n == tile_len(n) {
        return std::borrow::Cow::Borrowed(v);
    }
    std::borrow::Cow::Owned(v.repeat(tile_len(n) / n))
}

/// The length of [`tile`]'s result for `n` values.
fn tile_len(n: usize) -> usize {
    n / gcd(n, LANES) * LANES
}

fn gcd(mut a: usize, mut b: usize) -> usize {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

#[inline(always)]
fn each_row<T: Float>(rows: &mut [T], bias: &[T], f: impl Fn(T) -> T) {
    if bias.is_empty() {
        return;
    }
    let tiled = tile(bias);
    let mut tiles = rows.chunks_exact_mut(tiled.len());
    for t in &mut tiles {
        for (y, &b) in t.iter_mut().zip(tiled.iter()) {
            *y = f(*y + b);
        }
    }
    for row in tiles.into_remainder().chunks_exact_mut(bias.len()) {
        for (y, &b) in row.iter_mut().zip(bias) {
            *y = f(*y + b);
        }
    }
}

/// Adds the rows of `g` (a whole number of rows `colsum.len()` wide) into `colsum`, row by
/// row in order, as a plain loop would: the bias gradient's rounding does not depend on how
/// the element-wise part was vectorised.
#[inline(always)]
fn add_rows<T: Float>(g: &[T], colsum: &mut [T]) {
    for row in g.chunks_exact(colsum.len()) {
        for (s, &v) in colsum.iter_mut().zip(row) {
            *s += v;
        }
    }
}

#[inline(always)]
fn grad_colsum_body<T: Float>(act: Activation, y: &[T], g: &mut [T], colsum: &mut [T]) {
    let cols = colsum.len();
    match act {
        Activation::Elu => grad_rows(y, g, colsum, cols, |y| act_grad(Activation::Elu, y)),
        Activation::Relu => grad_rows(y, g, colsum, cols, |y| act_grad(Activation::Relu, y)),
        Activation::Tanh => grad_rows(y, g, colsum, cols, |y| act_grad(Activation::Tanh, y)),
        Activation::Identity => grad_rows(y, g, colsum, cols, |_| T::ONE),
    }
}

#[inline(always)]
fn grad_rows<T: Float>(y: &[T], g: &mut [T], colsum: &mut [T], cols: usize, d: impl Fn(T) -> T) {
    // Whole rows only, as the bias gradient sees them; the derivative does not depend on the
    // column, so one flat loop (vectorised whatever the width), then the column sums.
    if cols == 0 {
        return;
    }
    let n = y.len().min(g.len()) / cols * cols;
    let (y, g) = (&y[..n], &mut g[..n]);
    for (&y, g) in y.iter().zip(g.iter_mut()) {
        *g *= d(y);
    }
    add_rows(g, colsum);
}

#[inline(always)]
fn grad_colsum_from_body<T: Float>(
    act: Activation,
    y: &[T],
    g_in: &[T],
    g: &mut [MaybeUninit<T>],
    colsum: &mut [T],
) {
    match act {
        Activation::Elu => grad_rows_from(y, g_in, g, colsum, |y| act_grad(Activation::Elu, y)),
        Activation::Relu => grad_rows_from(y, g_in, g, colsum, |y| act_grad(Activation::Relu, y)),
        Activation::Tanh => grad_rows_from(y, g_in, g, colsum, |y| act_grad(Activation::Tanh, y)),
        Activation::Identity => grad_rows_from(y, g_in, g, colsum, |_| T::ONE),
    }
}

#[inline(always)]
fn grad_rows_from<T: Float>(
    y: &[T],
    g_in: &[T],
    g: &mut [MaybeUninit<T>],
    colsum: &mut [T],
    d: impl Fn(T) -> T,
) {
    let n = g.len();
    assert!(
        y.len() >= n && g_in.len() >= n && n.is_multiple_of(colsum.len().max(1)),
        "grad_colsum_from: block sizes"
    );
    for ((&y, &gi), g) in y.iter().zip(g_in).zip(g.iter_mut()) {
        g.write(gi * d(y));
    }
    // SAFETY: the loop wrote all `n` slots (`y` and `g_in` are at least as long).
    let g = unsafe { &*(std::ptr::from_ref(g) as *const [T]) };
    if !colsum.is_empty() {
        add_rows(g, colsum);
    }
}

#[inline(always)]
fn act_body<T: Float>(act: Activation, y: &mut [T]) {
    match act {
        Activation::Elu => y
            .iter_mut()
            .for_each(|v| *v = act_value(Activation::Elu, *v)),
        Activation::Relu => y
            .iter_mut()
            .for_each(|v| *v = act_value(Activation::Relu, *v)),
        Activation::Tanh => y
            .iter_mut()
            .for_each(|v| *v = act_value(Activation::Tanh, *v)),
        Activation::Identity => {}
    }
}

#[inline(always)]
fn grad_body<T: Float>(act: Activation, y: &[T], g: &mut [T]) {
    match act {
        Activation::Elu => grad_each(y, g, |y| act_grad(Activation::Elu, y)),
        Activation::Relu => grad_each(y, g, |y| act_grad(Activation::Relu, y)),
        Activation::Tanh => grad_each(y, g, |y| act_grad(Activation::Tanh, y)),
        Activation::Identity => {}
    }
}

#[inline(always)]
fn grad_each<T: Float>(y: &[T], g: &mut [T], d: impl Fn(T) -> T) {
    for (&y, g) in y.iter().zip(g.iter_mut()) {
        *g *= d(y);
    }
}

multiversion!(
    grad_colsum_from_block = grad_colsum_from_body(act: Activation, y: &[T], g_in: &[T], g: &mut [MaybeUninit<T>], colsum: &mut [T])
);
multiversion!(act_block = act_body(act: Activation, y: &mut [T]));
multiversion!(grad_block = grad_body(act: Activation, y: &[T], g: &mut [T]));
multiversion!(pub(crate) bias_act_block = bias_act_body(act: Activation, rows: &mut [T], bias: &[T]));
multiversion!(
    pub(crate) grad_colsum_block = grad_colsum_body(act: Activation, y: &[T], g: &mut [T], colsum: &mut [T])
);

/// `y[r, j] ← act(y[r, j] + bias[j])` for every row `r` of `y` (`bias.len()` columns).
pub(crate) fn bias_act<T: Float>(act: Activation, y: &mut [T], bias: &[T]) {
    let cols = bias.len();
    if cols == 0 {
        return;
    }
    y.par_chunks_mut(BLOCK_ROWS * cols)
        .for_each(|block| bias_act_block(act, block, bias));
}

/// Elements per parallel block of the element-wise passes.
const BLOCK: usize = 1 << 14;

/// `y ← act(y)`, element by element.
pub(crate) fn act_inplace<T: Float>(act: Activation, y: &mut [T]) {
    y.par_chunks_mut(BLOCK).for_each(|b| act_block(act, b));
}

/// `g ← g · act′ (from the output y)`, element by element.
pub(crate) fn act_grad_inplace<T: Float>(act: Activation, y: &[T], g: &mut [T]) {
    g.par_chunks_mut(BLOCK)
        .zip(y.par_chunks(BLOCK))
        .for_each(|(gb, yb)| grad_block(act, yb, gb));
}

/// `g[r, j] = g_in[r, j] · act′ (from the output y[r, j])` into a new buffer (the incoming
/// gradient is read where it is, not copied first); returns `g` and its column sums (the bias
/// gradient), `cols` wide.
pub(crate) fn grad_colsum_from<T: Float>(
    act: Activation,
    y: &[T],
    g_in: &[T],
    cols: usize,
) -> (Vec<T>, Vec<T>) {
    let mut total = vec![T::ZERO; cols];
    if cols == 0 {
        return (Vec::new(), total);
    }
    let n = g_in.len();
    assert!(n.is_multiple_of(cols), "grad_colsum_from: not whole rows");
    // Not zero-filled first: every block writes all of its share (a zero-fill was 0.6 % of a
    // PPO update on one thread, `perf`).
    let mut g: Vec<T> = Vec::with_capacity(n);
    let partial: Vec<Vec<T>> = y[..n]
        .par_chunks(BLOCK_ROWS * cols)
        .zip(g_in.par_chunks(BLOCK_ROWS * cols))
        .zip(g.spare_capacity_mut()[..n].par_chunks_mut(BLOCK_ROWS * cols))
        .map(|((yb, gib), gb)| {
            let mut s = vec![T::ZERO; cols];
            grad_colsum_from_block(act, yb, gib, gb, &mut s);
            s
        })
        .collect();
    // SAFETY: the blocks cover the first `n` slots and each wrote all of its own.
    unsafe { g.set_len(n) };
    for s in &partial {
        for (t, &v) in total.iter_mut().zip(s) {
            *t += v;
        }
    }
    (g, total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bias_gradient_does_not_depend_on_the_thread_count() {
        let rows = 3 * BLOCK_ROWS + 5;
        let y: Vec<f32> = (0..rows * 7)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 30.0)
            .collect();
        let g0: Vec<f32> = (0..rows * 7)
            .map(|i| ((i * 53 % 97) as f32 - 48.0) / 17.0)
            .collect();
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| grad_colsum_from(Activation::Elu, &y, &g0, 7))
        };
        let (g1, s1) = run(1);
        let (g3, s3) = run(3);
        assert_eq!(g1, g3);
        assert_eq!(s1, s3);
        let want: Vec<f64> = (0..7)
            .map(|j| (0..rows).map(|r| g1[r * 7 + j] as f64).sum())
            .collect();
        for (a, b) in s1.iter().zip(&want) {
            assert!((*a as f64 - b).abs() < 1e-3, "{a} vs {b}");
        }
    }

    /// The tiled passes give every element what the plain per-row loop gives, at widths that
    /// are and are not multiples of the vector width and with rows left over after the tiles.
    #[test]
    fn tiled_passes_match_the_per_element_definition() {
        for cols in [1, 7, 16, 20, 30, 33, 512] {
            for rows in [1, 13, 3 * BLOCK_ROWS + 5] {
                let x: Vec<f64> = (0..rows * cols)
                    .map(|i| ((i * 37 % 101) as f64 - 50.0) / 30.0)
                    .collect();
                let bias: Vec<f64> = (0..cols).map(|j| (j as f64 - 3.0) / 7.0).collect();
                let mut y = x.clone();
                bias_act(Activation::Elu, &mut y, &bias);
                for (i, (&yi, &xi)) in y.iter().zip(&x).enumerate() {
                    let want = act_value(Activation::Elu, xi + bias[i % cols]);
                    assert_eq!(yi, want, "bias_act {cols} × {rows} at {i}");
                }
                let g_in: Vec<f64> = (0..rows * cols)
                    .map(|i| ((i * 53 % 97) as f64 - 48.0) / 17.0)
                    .collect();
                let (g, sums) = grad_colsum_from(Activation::Elu, &y, &g_in, cols);
                let mut want_sums = vec![0.0; cols];
                for (i, &gi) in g.iter().enumerate() {
                    assert_eq!(gi, g_in[i] * act_grad(Activation::Elu, y[i]), "grad at {i}");
                    want_sums[i % cols] += gi;
                }
                for (a, b) in sums.iter().zip(&want_sums) {
                    assert!(
                        (a - b).abs() < 1e-9,
                        "column sum {a} vs {b} ({cols} × {rows})"
                    );
                }
                let mut g2 = g_in.clone();
                let mut sums2 = vec![0.0; cols];
                grad_colsum_block(Activation::Elu, &y, &mut g2, &mut sums2);
                assert_eq!(g2, g, "grad_colsum_block {cols} × {rows}");
                for (a, b) in sums2.iter().zip(&want_sums) {
                    assert!((a - b).abs() < 1e-9, "block column sum {a} vs {b}");
                }
            }
        }
    }
}
