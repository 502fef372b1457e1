//! Small bridges between candle tensors and plain slices, so that hot loops read network
//! outputs without allocating a `Vec` per call.

use candle_core::{Storage, Tensor};

use crate::{Error, Result};

/// Calls `f` with the f32 values of `t` (row-major; a contiguous copy is made only when `t` is
/// strided).
pub(crate) fn with_f32_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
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
pub(crate) fn copy_to_slice(t: &Tensor, out: &mut [f32]) -> Result<()> {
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
pub(crate) fn all_finite(t: &Tensor) -> Result<bool> {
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
