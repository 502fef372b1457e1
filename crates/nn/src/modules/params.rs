//! Named, ordered parameters and their seeded initialisation.
//!
//! candle's `VarMap` is a hash map (its iteration order is not fixed) and candle's CPU random
//! generator cannot be seeded, so neither gives reproducible runs. [`ParamStore`] keeps the
//! parameters in creation order under their checkpoint names (`actor.mlp.0.weight`, …), and
//! initialises them from a caller-supplied `ChaCha8Rng`: the same seed gives the same weights,
//! bit for bit, on every machine. The optimiser, the gradient-norm clip and the checkpoint code
//! all walk this one ordered list, so sums over parameters happen in a fixed order too.

use candle_core::{DType, Device, Tensor, Var};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::Result;

/// Parameters in creation order, each under its checkpoint name.
#[derive(Clone, Debug)]
pub struct ParamStore {
    dtype: DType,
    device: Device,
    params: Vec<(String, Var)>,
}

impl ParamStore {
    /// An empty store whose parameters will have `dtype` (f32 for training, f64 in gradient tests).
    pub fn new(dtype: DType) -> Self {
        Self {
            dtype,
            device: Device::Cpu,
            params: Vec::new(),
        }
    }

    /// Element type of the parameters.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Device of the parameters (the CPU for now).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Adds a parameter holding `values` (row-major, `shape`), returning the tensor that layers
    /// use; it shares storage with the `Var`, so optimiser steps are seen by the layer.
    pub fn add(&mut self, name: &str, shape: &[usize], values: Vec<f64>) -> Result<Tensor> {
        debug_assert!(
            self.params.iter().all(|(n, _)| n != name),
            "duplicate parameter {name}"
        );
        let t = Tensor::from_vec(values, shape, &self.device)?.to_dtype(self.dtype)?;
        let var = Var::from_tensor(&t)?;
        let tensor = var.as_tensor().clone();
        self.params.push((name.to_string(), var));
        Ok(tensor)
    }

    /// Adds a parameter drawn from U(−bound, bound).
    pub fn add_uniform(
        &mut self,
        name: &str,
        shape: &[usize],
        bound: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let values = (0..n).map(|_| rng.random_range(-bound..bound)).collect();
        self.add(name, shape, values)
    }

    /// Adds a parameter filled with `value`.
    pub fn add_const(&mut self, name: &str, shape: &[usize], value: f64) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        self.add(name, shape, vec![value; n])
    }

    /// Parameters in creation order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Var)> {
        self.params.iter().map(|(n, v)| (n.as_str(), v))
    }

    /// Number of parameter tensors.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// True when there are no parameters.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Total number of scalar parameters.
    pub fn num_scalars(&self) -> usize {
        self.params.iter().map(|(_, v)| v.elem_count()).sum()
    }

    /// The parameter called `name`.
    pub fn get(&self, name: &str) -> Option<&Var> {
        self.params.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }

    /// The `Var`s alone, in order (what the optimiser steps).
    pub fn vars(&self) -> Vec<Var> {
        self.params.iter().map(|(_, v)| v.clone()).collect()
    }

    /// Names alone, in order.
    pub fn names(&self) -> Vec<String> {
        self.params.iter().map(|(n, _)| n.clone()).collect()
    }

    /// Copies every parameter's value from `other` (same names and shapes required), e.g. to
    /// start a student from its teacher's weights.
    pub fn copy_from(&self, other: &ParamStore) -> Result<()> {
        for (name, var) in &self.params {
            let src = other.get(name).ok_or_else(|| {
                crate::Error::Config(format!("copy_from: source has no parameter `{name}`"))
            })?;
            if src.dims() != var.dims() {
                return Err(crate::Error::Config(format!(
                    "copy_from: `{name}` has shape {:?} in the source, {:?} here",
                    src.dims(),
                    var.dims()
                )));
            }
            var.set(&src.as_tensor().to_dtype(self.dtype)?.copy()?)?;
        }
        Ok(())
    }
}

/// PyTorch's default bound for `nn.Linear` / `nn.Conv1d` weights and biases:
/// `kaiming_uniform_(a = √5)` gives U(−1/√fan_in, 1/√fan_in), and the bias uses the same bound.
pub fn torch_default_bound(fan_in: usize) -> f64 {
    1.0 / (fan_in.max(1) as f64).sqrt()
}
