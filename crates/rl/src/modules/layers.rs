//! The building blocks every network here is made of: a dense layer, an activation, an MLP and
//! a strided 1-D convolution.
//!
//! Weights keep PyTorch's layouts (`Linear.weight` is `[out, in]`, `Conv1d.weight` is
//! `[out, in, kernel]`) so that a checkpoint opens in PyTorch as it is, and MLP layers are
//! numbered as `nn.Sequential` would number them (`0`, `2`, `4`, … with the activations in
//! between), so `load_state_dict` on the matching `nn.Sequential` works without renaming.
//!
//! Convolutions run **channels-last** (`[batch, length, channels]`) and are computed by
//! [`conv1d_unfold`]: gather every window into a row, then one matmul. candle's own `conv1d`
//! goes through a slow CPU im2col, and channels-last needs no transposes between layers. The
//! whole convolution sits behind that one function so that a faster kernel (a `CustomOp` with a
//! hand-written backward) can replace it without touching the encoders.

use candle_core::{D, Device, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::params::{ParamStore, torch_default_bound};
use crate::Result;

/// A point-wise non-linearity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `x` for `x > 0`, `exp(x) − 1` otherwise (legged_gym's choice).
    #[default]
    Elu,
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
    /// No non-linearity.
    Identity,
}

impl Activation {
    /// Applies the activation.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        Ok(match self {
            Activation::Elu => x.elu(1.0)?,
            Activation::Relu => x.relu()?,
            Activation::Tanh => x.tanh()?,
            Activation::Identity => x.clone(),
        })
    }
}

/// A dense layer `y = x Wᵀ + b` with PyTorch's weight layout `[out, in]`.
#[derive(Clone, Debug)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    /// Creates `{prefix}.weight` and `{prefix}.bias` with PyTorch's default initialisation.
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        in_dim: usize,
        out_dim: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let bound = torch_default_bound(in_dim);
        let weight =
            store.add_uniform(&format!("{prefix}.weight"), &[out_dim, in_dim], bound, rng)?;
        let bias = store.add_uniform(&format!("{prefix}.bias"), &[out_dim], bound, rng)?;
        Ok(Self { weight, bias })
    }

    /// A layer over existing tensors (`weight` `[out, in]`, `bias` `[out]`).
    pub fn from_tensors(weight: Tensor, bias: Tensor) -> Self {
        Self { weight, bias }
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.weight.dims()[1]
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.weight.dims()[0]
    }

    /// `[n, in] → [n, out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(x.matmul(&self.weight.t()?)?.broadcast_add(&self.bias)?)
    }
}

/// Linear layers with an activation between them (none after the last).
#[derive(Clone, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    activation: Activation,
}

impl Mlp {
    /// `in_dim → hidden[0] → … → out_dim`; layer `i` is named `{prefix}.{2i}` as in `nn.Sequential`.
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        in_dim: usize,
        hidden: &[usize],
        out_dim: usize,
        activation: Activation,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let mut layers = Vec::with_capacity(hidden.len() + 1);
        let mut d = in_dim;
        for (i, &h) in hidden.iter().chain(std::iter::once(&out_dim)).enumerate() {
            layers.push(Linear::new(
                store,
                &format!("{prefix}.{}", 2 * i),
                d,
                h,
                rng,
            )?);
            d = h;
        }
        Ok(Self { layers, activation })
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.layers.last().map_or(0, Linear::out_dim)
    }

    /// `[n, in] → [n, out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h)?;
            if i < last {
                h = self.activation.apply(&h)?;
            }
        }
        Ok(h)
    }
}

/// Output length of a valid (unpadded) 1-D convolution, or `None` if the kernel does not fit.
pub fn conv1d_out_len(len: usize, kernel: usize, stride: usize) -> Option<usize> {
    (kernel >= 1 && stride >= 1 && len >= kernel).then(|| (len - kernel) / stride + 1)
}

/// Window positions of an unfolded convolution: row `j` of the result gathers input positions
/// `j·stride … j·stride + kernel − 1`.
pub fn unfold_indices(len: usize, kernel: usize, stride: usize, device: &Device) -> Result<Tensor> {
    let l_out = conv1d_out_len(len, kernel, stride).unwrap_or(0);
    let idx: Vec<u32> = (0..l_out)
        .flat_map(|j| (0..kernel).map(move |k| (j * stride + k) as u32))
        .collect();
    Ok(Tensor::from_vec(idx, l_out * kernel, device)?)
}

/// A valid, strided 1-D convolution, channels-last: `x` is `[batch, len, c_in]`, `weight` is
/// PyTorch's `[c_out, c_in, kernel]`, `bias` is `[c_out]`; returns `[batch, l_out, c_out]`.
///
/// Computed as one matmul over unfolded windows: `x` is gathered into `[batch·l_out,
/// kernel·c_in]` (a plain reshape when `kernel == stride` and the windows tile the input) and
/// multiplied by the weight rearranged to `[kernel·c_in, c_out]`. `indices` is what
/// [`unfold_indices`] returns for this layer (built once, at construction).
pub fn conv1d_unfold(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    indices: &Tensor,
) -> Result<Tensor> {
    let (b, len, c_in) = x.dims3()?;
    let (c_out, w_c_in, kernel) = weight.dims3()?;
    if w_c_in != c_in {
        return Err(crate::Error::Config(format!(
            "conv1d: input has {c_in} channels, weight expects {w_c_in}"
        )));
    }
    let l_out = conv1d_out_len(len, kernel, stride).ok_or_else(|| {
        crate::Error::Config(format!("conv1d: kernel {kernel} longer than input {len}"))
    })?;
    let cols = if kernel == stride && l_out * kernel == len {
        x.reshape((b * l_out, kernel * c_in))?
    } else {
        x.index_select(indices, 1)?
            .reshape((b * l_out, kernel * c_in))?
    };
    // w2[o, k·c_in + c] = weight[o, c, k]
    let w2 = weight.permute((0, 2, 1))?.reshape((c_out, kernel * c_in))?;
    let y = cols.matmul(&w2.t()?)?.broadcast_add(bias)?;
    Ok(y.reshape((b, l_out, c_out))?)
}

/// One convolution layer (see [`conv1d_unfold`]), channels-last.
#[derive(Clone, Debug)]
pub struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    in_len: usize,
    indices: Tensor,
}

impl Conv1d {
    /// Creates `{prefix}.weight` `[c_out, c_in, kernel]` and `{prefix}.bias` with PyTorch's
    /// default initialisation, for inputs of length `in_len`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        in_len: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        if conv1d_out_len(in_len, kernel, stride).is_none() {
            return Err(crate::Error::Config(format!(
                "{prefix}: kernel {kernel} / stride {stride} do not fit an input of length {in_len}"
            )));
        }
        let bound = torch_default_bound(c_in * kernel);
        let weight = store.add_uniform(
            &format!("{prefix}.weight"),
            &[c_out, c_in, kernel],
            bound,
            rng,
        )?;
        let bias = store.add_uniform(&format!("{prefix}.bias"), &[c_out], bound, rng)?;
        let indices = unfold_indices(in_len, kernel, stride, store.device())?;
        Ok(Self {
            weight,
            bias,
            stride,
            in_len,
            indices,
        })
    }

    /// The same layer over other parameter tensors of the same shapes (gradient checks).
    #[cfg(test)]
    pub(crate) fn with_params(&self, weight: &Tensor, bias: &Tensor) -> Self {
        Self {
            weight: weight.clone(),
            bias: bias.clone(),
            ..self.clone()
        }
    }

    /// Output length.
    pub fn out_len(&self) -> usize {
        conv1d_out_len(self.in_len, self.weight.dims()[2], self.stride).unwrap_or(0)
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.weight.dims()[0]
    }

    /// `[batch, in_len, c_in] → [batch, out_len, c_out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        conv1d_unfold(x, &self.weight, &self.bias, self.stride, &self.indices)
    }
}

/// Flattens a channels-last `[batch, len, channels]` tensor in PyTorch's channels-first order
/// (`c · len + l`), which is what `nn.Flatten` after an `nn.Conv1d` produces.
pub fn flatten_channels_first(x: &Tensor) -> Result<Tensor> {
    let (b, l, c) = x.dims3()?;
    Ok(x.transpose(1, 2)?.contiguous()?.reshape((b, c * l))?)
}

/// Concatenates `[n, d_i]` tensors along the feature axis.
pub fn concat_features(parts: &[Tensor]) -> Result<Tensor> {
    if parts.len() == 1 {
        return Ok(parts[0].clone());
    }
    Ok(Tensor::cat(parts, D::Minus1)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modules::testing::{assert_grads_match_fd, random_tensor};
    use candle_core::DType;
    use rand::SeedableRng;

    #[test]
    fn unfold_conv_equals_candle_conv1d() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for &(b, c_in, len, c_out, k, s) in &[
            (3, 2, 17, 4, 5, 2),
            (2, 1, 441, 8, 21, 21),
            (4, 30, 50, 20, 8, 4),
            (2, 5, 9, 3, 2, 1),
            (1, 3, 10, 2, 3, 3),
        ] {
            let x = random_tensor(&[b, len, c_in], DType::F64, &mut rng);
            let w = random_tensor(&[c_out, c_in, k], DType::F64, &mut rng);
            let bias = random_tensor(&[c_out], DType::F64, &mut rng);
            let idx = unfold_indices(len, k, s, &Device::Cpu).unwrap();
            let ours = conv1d_unfold(&x, &w, &bias, s, &idx).unwrap();
            let theirs = x
                .transpose(1, 2)
                .unwrap()
                .contiguous()
                .unwrap()
                .conv1d(&w, 0, s, 1, 1)
                .unwrap()
                .broadcast_add(&bias.reshape((1, c_out, 1)).unwrap())
                .unwrap()
                .transpose(1, 2)
                .unwrap();
            assert_eq!(ours.dims(), theirs.dims());
            let diff = (ours - theirs).unwrap().abs().unwrap().max_all().unwrap();
            assert!(
                diff.to_scalar::<f64>().unwrap() < 1e-12,
                "case {b} {c_in} {len} {c_out} {k} {s}"
            );
        }
    }

    #[test]
    fn unfold_conv_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for &(b, c_in, len, c_out, k, s) in &[(2, 3, 11, 4, 3, 2), (2, 2, 12, 3, 4, 4)] {
            let x = random_tensor(&[b, len, c_in], DType::F64, &mut rng);
            let w = random_tensor(&[c_out, c_in, k], DType::F64, &mut rng);
            let bias = random_tensor(&[c_out], DType::F64, &mut rng);
            let idx = unfold_indices(len, k, s, &Device::Cpu).unwrap();
            let l_out = conv1d_out_len(len, k, s).unwrap();
            let probe = random_tensor(&[b, l_out, c_out], DType::F64, &mut rng);
            assert_grads_match_fd(&[x, w, bias], |v| {
                let y = conv1d_unfold(&v[0], &v[1], &v[2], s, &idx)?;
                Ok((y * &probe)?.sum_all()?)
            });
        }
    }

    #[test]
    fn mlp_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut store = ParamStore::new(DType::F64);
        let mlp = Mlp::new(&mut store, "mlp", 4, &[6, 5], 3, Activation::Elu, &mut rng).unwrap();
        let x = random_tensor(&[7, 4], DType::F64, &mut rng);
        let probe = random_tensor(&[7, 3], DType::F64, &mut rng);
        let params: Vec<Tensor> = store.iter().map(|(_, v)| v.as_tensor().clone()).collect();
        let names = store.names();
        assert_eq!(names[0], "mlp.0.weight");
        assert_eq!(names[4], "mlp.4.weight");
        // Rebuild the forward from the (perturbed) parameter tensors.
        assert_grads_match_fd(&params, |p| {
            let layers: Vec<Linear> = p
                .chunks(2)
                .map(|wb| Linear::from_tensors(wb[0].clone(), wb[1].clone()))
                .collect();
            let m = Mlp {
                layers,
                activation: mlp.activation,
            };
            Ok((m.forward(&x)? * &probe)?.sum_all()?)
        });
    }

    #[test]
    fn flatten_matches_pytorch_channel_first_order() {
        // [1, len 2, channels 3] with value 10·l + c; channels-first flatten gives c·2 + l order.
        let x =
            Tensor::from_vec(vec![0f32, 1., 2., 10., 11., 12.], (1, 2, 3), &Device::Cpu).unwrap();
        let f = flatten_channels_first(&x)
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        assert_eq!(f[0], vec![0., 10., 1., 11., 2., 12.]);
    }
}
