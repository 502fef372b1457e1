//! The building blocks every network here is made of: a dense layer, an activation, an MLP and
//! a strided 1-D convolution.
//!
//! Weights keep PyTorch's layouts (`Linear.weight` is `[out, in]`, `Conv1d.weight` is
//! `[out, in, kernel]`) so that a checkpoint opens in PyTorch as it is, and MLP layers are
//! numbered as `nn.Sequential` would number them (`0`, `2`, `4`, … with the activations in
//! between), so `load_state_dict` on the matching `nn.Sequential` works without renaming.
//!
//! Convolutions run **channels-last** (`[batch, length, channels]`): every window is a row of
//! consecutive values, and channels-last needs no transposes between layers. Each layer with
//! its activation is one fused op, [`crate::kernels::linear`] (one `gemm` plus one point-wise
//! pass forward, a hand-written backward), which is where the CPU time of the networks goes.

use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;

use super::params::{ParamStore, torch_default_bound};
pub use crate::kernels::Activation;
use crate::{Result, kernels};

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

    /// The weight, `[out, in]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, `[out]`.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.weight.dims()[1]
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.weight.dims()[0]
    }

    /// Multiply-accumulates of the forward pass per input row.
    pub fn macs(&self) -> usize {
        self.in_dim() * self.out_dim()
    }

    /// `[n, in] → [n, out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_act(x, Activation::Identity)
    }

    /// `act(x Wᵀ + b)`, `[n, in] → [n, out]`, as one fused op.
    pub fn forward_act(&self, x: &Tensor, act: Activation) -> Result<Tensor> {
        Ok(kernels::linear(x, &self.weight, &self.bias, act)?)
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

    /// The layers, input first (the activation follows every one but the last).
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    /// The activation between layers.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// Multiply-accumulates of the forward pass per input row.
    pub fn macs(&self) -> usize {
        self.layers.iter().map(Linear::macs).sum()
    }

    /// `[n, in] → [n, out]`, the layers as one op ([`kernels::mlp`]: the values of
    /// [`Linear::forward_act`] layer after layer, without a graph node between them).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_grad_from(x, 0)
    }

    /// [`forward`](Self::forward) over `parts` concatenated along the features: the input
    /// gradient is computed only from the first part that can take one (the leading parts that
    /// track no gradient, such as observations, get none).
    pub fn forward_cat(&self, parts: &[Tensor]) -> Result<Tensor> {
        let mut from = 0;
        for p in parts.iter().take_while(|p| !p.track_op()) {
            from += p.dims2()?.1;
        }
        self.forward_grad_from(&concat_features(parts)?, from)
    }

    fn forward_grad_from(&self, x: &Tensor, grad_from: usize) -> Result<Tensor> {
        let last = self.layers.len() - 1;
        let layers: Vec<kernels::MlpLayer> = self
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| kernels::MlpLayer {
                weight: &l.weight,
                bias: &l.bias,
                act: if i < last {
                    self.activation
                } else {
                    Activation::Identity
                },
            })
            .collect();
        Ok(kernels::mlp(x, &layers, grad_from)?)
    }
}

/// Output length of a valid (unpadded) 1-D convolution, or `None` if the kernel does not fit.
pub fn conv1d_out_len(len: usize, kernel: usize, stride: usize) -> Option<usize> {
    (kernel >= 1 && stride >= 1 && len >= kernel).then(|| (len - kernel) / stride + 1)
}

/// A valid, strided 1-D convolution layer, channels-last: `[batch, in_len, c_in] →
/// [batch, out_len, c_out]` with PyTorch's weight layout `[c_out, c_in, kernel]` (see
/// [`kernels::conv1d`]).
#[derive(Clone, Debug)]
pub struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    in_len: usize,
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
        Ok(Self {
            weight,
            bias,
            stride,
            in_len,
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

    /// The weight, `[c_out, c_in, kernel]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, `[c_out]`.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// The stride.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Output length.
    pub fn out_len(&self) -> usize {
        conv1d_out_len(self.in_len, self.weight.dims()[2], self.stride).unwrap_or(0)
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.weight.dims()[0]
    }

    /// Multiply-accumulates of the forward pass per sample.
    pub fn macs(&self) -> usize {
        self.out_len() * self.weight.elem_count()
    }

    /// `[batch, in_len, c_in] → [batch, out_len, c_out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_act(x, Activation::Identity)
    }

    /// The convolution followed by `act`, as one fused op.
    pub fn forward_act(&self, x: &Tensor, act: Activation) -> Result<Tensor> {
        Ok(kernels::conv1d(
            x,
            &self.weight,
            &self.bias,
            self.stride,
            act,
        )?)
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
    let refs: Vec<&Tensor> = parts.iter().collect();
    Ok(kernels::concat_cols(&refs)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modules::testing::{assert_grads_match_fd, random_tensor};
    use candle_core::{DType, Device};
    use rand::SeedableRng;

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
