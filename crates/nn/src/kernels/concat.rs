//! Row-wise concatenation of `[n, dᵢ]` matrices into `[n, Σ dᵢ]`, blocks of rows in parallel.
//!
//! candle's `Tensor::cat` along the last dimension copies each part on the calling thread
//! alone: the MLPs' input (the actor's 70 observations and two latents, 134 columns) at batch
//! 4096 is a 2.2 MB copy while the other core waits, about 1 % of an actor forward on one
//! thread and so twice that share of its time on two (`perf`). Here blocks of rows are written
//! in parallel, straight into the output (no zero-fill first). The backward hands each part its
//! columns of the incoming gradient, as candle's does.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Shape, Tensor};
use rayon::prelude::*;
use std::mem::MaybeUninit;

use super::{Float, cpu_slice};

/// Rows per parallel block (a block of the actor's 134 columns is 137 KB).
const BLOCK_ROWS: usize = 256;

/// `parts` (each `[n, dᵢ]`, one float dtype) side by side as `[n, Σ dᵢ]`; the gradient flows
/// back to every part that takes one. Two or three contiguous parts run as one parallel op;
/// other counts, or strided parts, take candle's `Tensor::cat`.
pub fn concat_cols(parts: &[&Tensor]) -> candle_core::Result<Tensor> {
    let mut widths = Vec::with_capacity(parts.len());
    let mut rows = None;
    for p in parts {
        let (n, d) = p.dims2()?;
        if rows.is_some_and(|r| r != n) {
            candle_core::bail!("concat: parts of {} and {n} rows", rows.unwrap_or(0));
        }
        rows = Some(n);
        widths.push(d);
    }
    let fast = parts.iter().all(|p| p.is_contiguous())
        && parts.iter().all(|p| p.dtype() == parts[0].dtype())
        && matches!(
            parts.first().map(|p| p.dtype()),
            Some(DType::F32 | DType::F64)
        );
    match parts {
        [a, b] if fast => a.apply_op2(b, Concat { widths }),
        [a, b, c] if fast => a.apply_op3(b, c, Concat { widths }),
        _ => Tensor::cat(parts, 1),
    }
}

/// The op: the parts' widths, in order.
struct Concat {
    widths: Vec<usize>,
}

impl Concat {
    fn forward(&self, args: &[(&CpuStorage, &Layout)]) -> candle_core::Result<(CpuStorage, Shape)> {
        let n = args[0].1.dims()[0];
        let width: usize = self.widths.iter().sum();
        let out = match args[0].0 {
            CpuStorage::F32(_) => CpuStorage::F32(self.rows::<f32>(args, n)?),
            CpuStorage::F64(_) => CpuStorage::F64(self.rows::<f64>(args, n)?),
            _ => candle_core::bail!("concat: f32 or f64 only"),
        };
        Ok((out, Shape::from((n, width))))
    }

    fn rows<T: Float>(
        &self,
        args: &[(&CpuStorage, &Layout)],
        n: usize,
    ) -> candle_core::Result<Vec<T>> {
        let parts: Vec<&[T]> = args
            .iter()
            .zip(&self.widths)
            .map(|((s, l), &d)| {
                let at = l.start_offset();
                Ok(&cpu_slice::<T>(s)?[at..at + n * d])
            })
            .collect::<candle_core::Result<_>>()?;
        let width: usize = self.widths.iter().sum();
        let len = n * width;
        let mut y: Vec<T> = Vec::with_capacity(len);
        if width > 0 {
            y.spare_capacity_mut()[..len]
                .par_chunks_mut(BLOCK_ROWS * width)
                .enumerate()
                .for_each(|(b, block)| {
                    let r0 = b * BLOCK_ROWS;
                    for (r, row) in block.chunks_exact_mut(width).enumerate() {
                        let mut at = 0;
                        for (part, &d) in parts.iter().zip(&self.widths) {
                            let src = &part[(r0 + r) * d..(r0 + r + 1) * d];
                            copy_into(&mut row[at..at + d], src);
                            at += d;
                        }
                    }
                });
        }
        // SAFETY: every row of every block had all of its `width` slots written (the parts'
        // widths sum to it), and the blocks cover the first `len` slots.
        unsafe { y.set_len(len) };
        Ok(y)
    }

    /// Each argument's columns of `grad`, for those that take a gradient.
    fn split(&self, args: &[&Tensor], grad: &Tensor) -> candle_core::Result<Vec<Option<Tensor>>> {
        let mut at = 0;
        args.iter()
            .zip(&self.widths)
            .map(|(a, &d)| {
                let g = a.track_op().then(|| grad.narrow(1, at, d)).transpose();
                at += d;
                g
            })
            .collect()
    }
}

fn copy_into<T: Copy>(dst: &mut [MaybeUninit<T>], src: &[T]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        d.write(s);
    }
}

impl CustomOp2 for Concat {
    fn name(&self) -> &'static str {
        "concat-cols"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        self.forward(&[(s1, l1), (s2, l2)])
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let mut g = self.split(&[a, b], grad)?.into_iter();
        Ok((g.next().flatten(), g.next().flatten()))
    }
}

impl CustomOp3 for Concat {
    fn name(&self) -> &'static str {
        "concat-cols"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        self.forward(&[(s1, l1), (s2, l2), (s3, l3)])
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        c: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let mut g = self.split(&[a, b, c], grad)?.into_iter();
        Ok((g.next().flatten(), g.next().flatten(), g.next().flatten()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modules::testing::{bits, probed_grads, random_tensor};
    use candle_core::Var;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The op against candle's `cat`: values, and the gradients that reach each part (the
    /// first part an observation that takes none, as the MLPs' inputs have).
    #[test]
    fn equals_candles_cat_forward_and_backward() {
        let mut rng = ChaCha8Rng::seed_from_u64(61);
        // 600 rows: two full blocks and a partial one.
        for (dtype, widths) in [
            (DType::F32, vec![70, 32, 32]),
            (DType::F64, vec![3, 5]),
            (DType::F32, vec![0, 4, 1]),
        ] {
            let parts: Vec<Tensor> = widths
                .iter()
                .enumerate()
                .map(|(i, &d)| {
                    let t = random_tensor(&[600, d], dtype, &mut rng);
                    if i == 0 {
                        t
                    } else {
                        Var::from_tensor(&t).unwrap().as_tensor().clone()
                    }
                })
                .collect();
            let refs: Vec<&Tensor> = parts.iter().collect();
            let ours = concat_cols(&refs).unwrap();
            let theirs = Tensor::cat(&refs, 1).unwrap();
            assert_eq!(ours.dims(), theirs.dims());
            assert_eq!(bits(&ours), bits(&theirs), "{widths:?}: forward");
            let probe = random_tensor(ours.dims(), dtype, &mut rng);
            let (go, gt) = (probed_grads(ours, &probe), probed_grads(theirs, &probe));
            assert!(
                go.get(&parts[0]).is_none(),
                "an observation takes no gradient"
            );
            for p in &parts[1..] {
                let (a, b) = (go.get(p).unwrap(), gt.get(p).unwrap());
                assert_eq!(bits(a), bits(b), "{widths:?}: gradient");
            }
        }
    }

    #[test]
    fn strided_parts_and_other_counts_fall_back_and_mismatched_rows_are_an_error() {
        let mut rng = ChaCha8Rng::seed_from_u64(62);
        let a = random_tensor(&[5, 6], DType::F32, &mut rng);
        let b = random_tensor(&[5, 2], DType::F32, &mut rng);
        let strided = a.narrow(1, 1, 3).unwrap();
        let want = Tensor::cat(&[&strided, &b], 1).unwrap();
        assert_eq!(bits(&concat_cols(&[&strided, &b]).unwrap()), bits(&want));
        let four = concat_cols(&[&a, &b, &a, &b]).unwrap();
        assert_eq!(four.dims(), [5, 16]);
        let short = random_tensor(&[4, 2], DType::F32, &mut rng);
        let e = concat_cols(&[&a, &short]).unwrap_err().to_string();
        assert!(e.contains("concat: parts of 5 and 4 rows"), "{e}");
    }
}
