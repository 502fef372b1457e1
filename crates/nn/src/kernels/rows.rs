//! The point-wise passes of the kernels, over row-major `[rows, cols]` buffers.
//!
//! Each pass is a plain loop over one row that the compiler vectorises; `multiversion!`
//! compiles it for AVX-512, AVX2 and the baseline and picks one at run time, so the binary
//! needs no `-C target-cpu`. Rows are processed in fixed blocks of [`BLOCK_ROWS`] under rayon; the bias
//! gradient is summed per block and the block sums are added in order, so the result is the
//! same whatever the number of threads.

use rayon::prelude::*;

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
                #[target_feature(enable = "avx512f")]
                fn avx512<T: Float>($($a: $t),*) {
                    $body($($a),*)
                }
                #[target_feature(enable = "avx2")]
                fn avx2<T: Float>($($a: $t),*) {
                    $body($($a),*)
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU has AVX-512F.
                    return unsafe { avx512($($a),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2.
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

#[inline(always)]
fn each_row<T: Float>(rows: &mut [T], bias: &[T], f: impl Fn(T) -> T) {
    for row in rows.chunks_exact_mut(bias.len()) {
        for (y, &b) in row.iter_mut().zip(bias) {
            *y = f(*y + b);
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
    for (yr, gr) in y.chunks_exact(cols).zip(g.chunks_exact_mut(cols)) {
        for ((&y, g), s) in yr.iter().zip(gr.iter_mut()).zip(colsum.iter_mut()) {
            *g *= d(y);
            *s += *g;
        }
    }
}

#[inline(always)]
fn grad_colsum_from_body<T: Float>(
    act: Activation,
    y: &[T],
    g_in: &[T],
    g: &mut [T],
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
    g: &mut [T],
    colsum: &mut [T],
    d: impl Fn(T) -> T,
) {
    let cols = colsum.len();
    for ((yr, gi), gr) in y
        .chunks_exact(cols)
        .zip(g_in.chunks_exact(cols))
        .zip(g.chunks_exact_mut(cols))
    {
        for (((&y, &gi), g), s) in yr.iter().zip(gi).zip(gr.iter_mut()).zip(colsum.iter_mut()) {
            *g = gi * d(y);
            *s += *g;
        }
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
    grad_colsum_from_block = grad_colsum_from_body(act: Activation, y: &[T], g_in: &[T], g: &mut [T], colsum: &mut [T])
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
    let mut g = vec![T::ZERO; n];
    let partial: Vec<Vec<T>> = y[..n]
        .par_chunks(BLOCK_ROWS * cols)
        .zip(g_in.par_chunks(BLOCK_ROWS * cols))
        .zip(g.par_chunks_mut(BLOCK_ROWS * cols))
        .map(|((yb, gib), gb)| {
            let mut s = vec![T::ZERO; cols];
            grad_colsum_from_block(act, yb, gib, gb, &mut s);
            s
        })
        .collect();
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
}
