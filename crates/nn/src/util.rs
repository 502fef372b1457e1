//! Small bridges between candle tensors and plain slices, so that hot loops read network
//! outputs without allocating a `Vec` per call.

use candle_core::{CpuStorage, InplaceOp1, Layout, Storage, Tensor};
use dppo_vecenv::SignedPermutation;
use rayon::prelude::*;

use crate::{Error, Result};

/// Calls `f` with the f32 values of `t` (row-major; a contiguous copy is made only when `t` is
/// strided).
pub fn with_f32_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = if t.is_contiguous() {
        t.clone()
    } else {
        t.contiguous()?
    };
    let (storage, layout) = t.storage_and_layout();
    let n = layout.shape().elem_count();
    let o = layout.start_offset();
    let r = match &*storage {
        Storage::Cpu(cpu) => {
            let s = cpu.as_slice::<f32>()?;
            f(&s[o..o + n])
        }
        _ => return Err(Error::Config("only CPU tensors are supported".into())),
    };
    Ok(r)
}

/// Copies the f32 values of `t` into `out` (whose length must equal the element count).
pub fn copy_to_slice(t: &Tensor, out: &mut [f32]) -> Result<()> {
    with_f32_slice(t, |s| {
        if s.len() != out.len() {
            return Err(Error::Config(format!(
                "copy_to_slice: {} values into {}",
                s.len(),
                out.len()
            )));
        }
        out.copy_from_slice(s);
        Ok(())
    })?
}

/// True if every value of the f32 tensor `t` is finite.
pub fn all_finite(t: &Tensor) -> Result<bool> {
    match t.dtype() {
        candle_core::DType::F32 => with_f32_slice(t, |s| s.iter().all(|x| x.is_finite())),
        _ => Ok(t
            .to_dtype(candle_core::DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?
            .iter()
            .all(|x| x.is_finite())),
    }
}

/// Rows gathered per parallel task by [`gather_rows_into`].
const GATHER_ROWS: usize = 256;

struct GatherRows<'a> {
    src: &'a [f32],
    rows: &'a [u32],
    width: usize,
    /// Also write the mirrored rows after the plain ones.
    mirror: Option<&'a SignedPermutation>,
}

impl InplaceOp1 for GatherRows<'_> {
    fn name(&self) -> &'static str {
        "gather-rows"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> candle_core::Result<()> {
        let CpuStorage::F32(data) = storage else {
            candle_core::bail!("gather_rows_into: the destination must be f32");
        };
        let d = self.width;
        let n = self.rows.len() * d;
        let copies = 1 + self.mirror.is_some() as usize;
        if !layout.is_contiguous() || layout.shape().elem_count() != copies * n {
            candle_core::bail!("gather_rows_into: destination of the wrong shape");
        }
        if self
            .rows
            .iter()
            .any(|&i| (i as usize + 1) * d > self.src.len())
        {
            candle_core::bail!("gather_rows_into: row index out of range");
        }
        let o = layout.start_offset();
        data[o..o + n]
            .par_chunks_mut(GATHER_ROWS * d.max(1))
            .zip(self.rows.par_chunks(GATHER_ROWS))
            .for_each(|(dst, idx)| {
                for (out, &i) in dst.chunks_exact_mut(d).zip(idx) {
                    let i = i as usize;
                    out.copy_from_slice(&self.src[i * d..(i + 1) * d]);
                }
            });
        if let Some(m) = self.mirror {
            data[o + n..o + 2 * n]
                .par_chunks_mut(GATHER_ROWS * d.max(1))
                .zip(self.rows.par_chunks(GATHER_ROWS))
                .for_each(|(dst, idx)| {
                    for (out, &i) in dst.chunks_exact_mut(d).zip(idx) {
                        let i = i as usize;
                        m.apply(&self.src[i * d..(i + 1) * d], out);
                    }
                });
        }
        Ok(())
    }
}

/// Rows `rows` of the row-major `[_, width]` buffer `src`, as an f32 tensor `[rows.len(), width]`
/// written into `*slot`'s storage, which is kept from call to call (allocated again only when the
/// shape changes). The tensor must not be held elsewhere while it is overwritten.
pub fn gather_rows_into<'a>(
    slot: &'a mut Option<Tensor>,
    src: &[f32],
    rows: &[u32],
    width: usize,
) -> Result<&'a Tensor> {
    gather(slot, src, rows, width, None)
}

/// As [`gather_rows_into`], followed by the same rows mapped by `mirror`: a tensor
/// `[2 · rows.len(), width]` whose row `rows.len() + r` is `mirror` applied to row `r` (a batch
/// and its mirror image, for symmetry augmentation).
pub fn gather_rows_mirrored_into<'a>(
    slot: &'a mut Option<Tensor>,
    src: &[f32],
    rows: &[u32],
    mirror: &SignedPermutation,
) -> Result<&'a Tensor> {
    gather(slot, src, rows, mirror.len(), Some(mirror))
}

fn gather<'a>(
    slot: &'a mut Option<Tensor>,
    src: &[f32],
    rows: &[u32],
    width: usize,
    mirror: Option<&SignedPermutation>,
) -> Result<&'a Tensor> {
    let shape = ((1 + mirror.is_some() as usize) * rows.len(), width);
    if slot.as_ref().is_none_or(|t| t.dims() != [shape.0, shape.1]) {
        *slot = Some(Tensor::zeros(
            shape,
            candle_core::DType::F32,
            &candle_core::Device::Cpu,
        )?);
    }
    let t = slot.as_ref().expect("allocated above");
    t.inplace_op1(&GatherRows {
        src,
        rows,
        width,
        mirror,
    })?;
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_rows_mirrored_appends_the_mirror_images() {
        let src: Vec<f32> = (0..9).map(|v| v as f32).collect(); // 3 rows of 3
        let m = SignedPermutation {
            src: vec![2, 1, 0],
            sign: vec![-1.0, 1.0, -1.0],
        };
        let mut slot = None;
        let t = gather_rows_mirrored_into(&mut slot, &src, &[2, 0], &m).unwrap();
        assert_eq!(
            t.to_vec2::<f32>().unwrap(),
            [
                [6.0, 7.0, 8.0],
                [0.0, 1.0, 2.0],
                [-8.0, 7.0, -6.0],
                [-2.0, 1.0, 0.0]
            ]
        );
    }

    #[test]
    fn gather_rows_into_reuses_the_slot_and_rejects_bad_indices() {
        let src: Vec<f32> = (0..12).map(|v| v as f32).collect(); // 4 rows of 3
        let mut slot = None;
        let t = gather_rows_into(&mut slot, &src, &[2, 0], 3)
            .unwrap()
            .clone();
        assert_eq!(
            t.to_vec2::<f32>().unwrap(),
            [[6.0, 7.0, 8.0], [0.0, 1.0, 2.0]]
        );
        // Same shape: written in place into the same storage.
        gather_rows_into(&mut slot, &src, &[3, 1], 3).unwrap();
        assert_eq!(
            t.to_vec2::<f32>().unwrap(),
            [[9.0, 10.0, 11.0], [3.0, 4.0, 5.0]]
        );
        // A new shape gets a new tensor.
        let u = gather_rows_into(&mut slot, &src, &[1, 1, 0], 3).unwrap();
        assert_eq!(u.dims(), [3, 3]);
        assert!(gather_rows_into(&mut slot, &src, &[4, 0, 0], 3).is_err());
    }
}
