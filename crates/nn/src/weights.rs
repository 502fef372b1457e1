//! The weight format: safetensors files that PyTorch's `safetensors` opens as they are, written
//! atomically (temporary name, sync, rename) and checked on load against the parameters they
//! should fill, name by name and shape by shape. Non-finite values are refused both ways.
//!
//! Checkpoints for resuming training (`dppo-rl`) and exported policies build on these functions.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use crate::modules::ParamStore;
use crate::util::all_finite;
use crate::{Error, Result};

/// Writes `bytes` to `path` through a temporary file in the same folder, synced, then renamed:
/// a crash leaves either the old file or the new one, never half of one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let mut f = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    f.write_all(bytes).map_err(|e| Error::io(&tmp, e))?;
    f.sync_all().map_err(|e| Error::io(&tmp, e))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// Writes `tensors` as a safetensors file, atomically; refuses non-finite values.
pub fn write_safetensors(path: &Path, tensors: &[(String, Tensor)]) -> Result<()> {
    for (name, t) in tensors {
        if !all_finite(t)? {
            return Err(Error::NonFinite {
                path: path.to_path_buf(),
                name: name.clone(),
            });
        }
    }
    let meta = HashMap::from([("format".to_string(), "pt".to_string())]);
    let bytes = safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(meta))
        .map_err(|source| Error::SafeTensors {
            path: path.to_path_buf(),
            source,
        })?;
    write_atomic(path, &bytes)
}

/// Reads every tensor of a safetensors file.
pub fn read_safetensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    safetensors::SafeTensors::deserialize(&bytes).map_err(|source| Error::SafeTensors {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?)
}

/// Checks that `tensors` holds exactly the parameters `expected` (names, shapes, f32, finite).
pub fn validate_tensors(
    path: &Path,
    expected: &[(String, Vec<usize>)],
    tensors: &HashMap<String, Tensor>,
) -> Result<()> {
    let mismatch = |reason: String| Error::CheckpointMismatch {
        path: path.to_path_buf(),
        reason,
    };
    for (name, shape) in expected {
        let t = tensors
            .get(name)
            .ok_or_else(|| mismatch(format!("tensor `{name}` is missing")))?;
        if t.dims() != shape.as_slice() {
            return Err(mismatch(format!(
                "tensor `{name}` has shape {:?}, expected {shape:?}",
                t.dims()
            )));
        }
        if t.dtype() != DType::F32 {
            return Err(mismatch(format!(
                "tensor `{name}` is {:?}, expected F32",
                t.dtype()
            )));
        }
        if !all_finite(t)? {
            return Err(Error::NonFinite {
                path: path.to_path_buf(),
                name: name.clone(),
            });
        }
    }
    let mut extra: Vec<&String> = tensors
        .keys()
        .filter(|k| !expected.iter().any(|(n, _)| n == *k))
        .collect();
    extra.sort();
    if let Some(name) = extra.first() {
        return Err(mismatch(format!(
            "unexpected tensor `{name}` (the network has no such parameter)"
        )));
    }
    Ok(())
}

/// Saves the parameters of `store` alone (e.g. a teacher for distillation, an export).
pub fn save_params(store: &ParamStore, path: &Path) -> Result<()> {
    let tensors: Vec<(String, Tensor)> = store
        .iter()
        .map(|(n, v)| (n.to_string(), v.as_tensor().clone()))
        .collect();
    write_safetensors(path, &tensors)
}

/// Loads weights saved by [`save_params`] (or a checkpoint's weights file) into `store`,
/// checking names and shapes first.
pub fn load_params(store: &ParamStore, path: &Path) -> Result<()> {
    let tensors = read_safetensors(path)?;
    let expected: Vec<(String, Vec<usize>)> = store
        .iter()
        .map(|(n, v)| (n.to_string(), v.dims().to_vec()))
        .collect();
    validate_tensors(path, &expected, &tensors)?;
    for (name, var) in store.iter() {
        var.set(&tensors[name])?;
    }
    Ok(())
}
