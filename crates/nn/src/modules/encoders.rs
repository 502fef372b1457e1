//! The two perception encoders of the paper's actor: scan dots → 32-d latent, and 50 frames of
//! proprioception → 32-d latent.
//!
//! **Scan encoder.** The 441 scan dots are a 21 × 21 grid flattened row by row, a row being
//! the 21 dots along the heading at one lateral offset (`index = iy · 21 + ix`, x along the
//! heading). A Conv1D over that flat vector whose kernel crosses a row boundary would mix dots
//! that are not neighbours, so the default first layer has kernel = stride = 21: it reads one
//! row per output position (a shared linear map of each along-track row to 16 channels). The
//! second layer convolves across the heading over those 21 row features (kernel 3, stride 2),
//! and a linear layer maps the flattened result to the latent. Every channel count, kernel and
//! stride is config.
//!
//! **History encoder.** The shape of the published 50-step history encoders (the
//! `StateHistoryEncoder` of legged_gym-derived parkour code, after RMA): each frame is embedded
//! by a shared `Linear(frame → 30)`, then `Conv1d(30→20, k 8, s 4)`, `Conv1d(20→10, k 5, s 1)`,
//! `Conv1d(10→10, k 5, s 1)` over time (50 → 11 → 7 → 3), flattened (30 values) and mapped by a
//! `Linear` to the 32-d latent. The history row is 50 frames oldest → newest, so the frame width
//! is the group width / 50.
//!
//! Both use ELU after every layer (including the latent, as the published encoders do). The
//! layers are [`Conv1d`] and [`Linear`] parameters, channels-last; flattening uses PyTorch's
//! channels-first order so that an identical PyTorch module loads the weights as they are. Each
//! encoder's forward runs as one op ([`kernels::conv_chain`]), block by block of samples.

use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::group_batch::GroupBatch;
use super::layers::{Activation, Conv1d, Linear};
use super::params::ParamStore;
use crate::kernels::Intermediates;
use crate::{Error, Result, kernels};

/// One convolution layer of an encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvLayerConfig {
    /// Output channels.
    pub channels: usize,
    /// Kernel width.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
}

const fn conv(channels: usize, kernel: usize, stride: usize) -> ConvLayerConfig {
    ConvLayerConfig {
        channels,
        kernel,
        stride,
    }
}

/// Shape of the scan-dot encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanEncoderConfig {
    /// Convolution layers over the flat scan vector (input: 1 channel).
    pub conv: Vec<ConvLayerConfig>,
    /// Latent width.
    pub latent_dim: usize,
    /// Activation after every layer.
    pub activation: Activation,
}

impl Default for ScanEncoderConfig {
    fn default() -> Self {
        Self {
            conv: vec![conv(16, 21, 21), conv(16, 3, 2)],
            latent_dim: 32,
            activation: Activation::Elu,
        }
    }
}

/// Shape of the proprioceptive-history encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistoryEncoderConfig {
    /// Frames in one history row (the frame width is the group width divided by this).
    pub frames: usize,
    /// Width of the shared per-frame embedding.
    pub frame_embed_dim: usize,
    /// Convolution layers over time.
    pub conv: Vec<ConvLayerConfig>,
    /// Latent width.
    pub latent_dim: usize,
    /// Activation after every layer.
    pub activation: Activation,
}

impl Default for HistoryEncoderConfig {
    fn default() -> Self {
        Self {
            frames: 50,
            frame_embed_dim: 30,
            conv: vec![conv(20, 8, 4), conv(10, 5, 1), conv(10, 5, 1)],
            latent_dim: 32,
            activation: Activation::Elu,
        }
    }
}

/// A stack of channels-last convolutions, each followed by the activation.
#[derive(Clone, Debug)]
struct ConvStack {
    layers: Vec<Conv1d>,
    out_len: usize,
    out_channels: usize,
}

impl ConvStack {
    fn new(
        store: &mut ParamStore,
        prefix: &str,
        in_channels: usize,
        in_len: usize,
        cfg: &[ConvLayerConfig],
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let (mut c, mut l) = (in_channels, in_len);
        let mut layers = Vec::with_capacity(cfg.len());
        for (i, lc) in cfg.iter().enumerate() {
            let layer = Conv1d::new(
                store,
                &format!("{prefix}.{}", 2 * i),
                c,
                lc.channels,
                lc.kernel,
                lc.stride,
                l,
                rng,
            )?;
            l = layer.out_len();
            c = layer.out_channels();
            layers.push(layer);
        }
        Ok(Self {
            layers,
            out_len: l,
            out_channels: c,
        })
    }

    fn macs(&self) -> usize {
        self.layers.iter().map(Conv1d::macs).sum()
    }

    /// The stages of [`kernels::conv_chain`]: `first` (a `[c_out, c_in, 1]` embedding) if
    /// any, the convolutions, then the final map to the latent as a convolution whose kernel
    /// spans the stack's output (`out_weight` `[latent, out_channels, out_len]`).
    fn stages<'a>(
        &'a self,
        out_weight: &'a Tensor,
        out_bias: &'a Tensor,
        first: Option<(&'a Tensor, &'a Tensor)>,
    ) -> Vec<kernels::ChainStage<'a>> {
        let embed = first.map(|(weight, bias)| kernels::ChainStage {
            weight,
            bias,
            stride: 1,
        });
        let convs = self.layers.iter().map(|l| kernels::ChainStage {
            weight: l.weight(),
            bias: l.bias(),
            stride: l.stride(),
        });
        let out = kernels::ChainStage {
            weight: out_weight,
            bias: out_bias,
            stride: self.out_len,
        };
        embed.into_iter().chain(convs).chain([out]).collect()
    }
}

/// Scan dots `[n, dots]` → latent `[n, latent_dim]`.
#[derive(Clone, Debug)]
pub struct ScanEncoder {
    dots: usize,
    conv: ConvStack,
    out: Linear,
    activation: Activation,
}

impl ScanEncoder {
    /// Creates `{prefix}.conv.{0,2,…}` and `{prefix}.out` for scans of `dots` values.
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        dots: usize,
        cfg: &ScanEncoderConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let conv = ConvStack::new(store, &format!("{prefix}.conv"), 1, dots, &cfg.conv, rng)
            .map_err(|e| shape_error(prefix, dots, e))?;
        let flat = conv.out_len * conv.out_channels;
        let out = Linear::new(store, &format!("{prefix}.out"), flat, cfg.latent_dim, rng)?;
        Ok(Self {
            dots,
            conv,
            out,
            activation: cfg.activation,
        })
    }

    /// Latent width.
    pub fn latent_dim(&self) -> usize {
        self.out.out_dim()
    }

    /// The convolutions (each followed by the activation), input first.
    pub fn conv_layers(&self) -> &[Conv1d] {
        &self.conv.layers
    }

    /// The final linear map to the latent (followed by the activation).
    pub fn out_layer(&self) -> &Linear {
        &self.out
    }

    /// The activation after every layer.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// Multiply-accumulates of the forward pass per sample.
    pub fn macs(&self) -> usize {
        self.conv.macs() + self.out.macs()
    }

    /// `[n, dots] → [n, latent_dim]`.
    pub fn forward(&self, scan: &Tensor) -> Result<Tensor> {
        self.forward_batch(&GroupBatch::Tensor(scan.clone()))
    }

    /// [`forward`](Self::forward) over a group batch: indexed rows are read from their table
    /// block by block ([`kernels::conv_chain_rows`]), never gathered.
    pub fn forward_batch(&self, scan: &GroupBatch) -> Result<Tensor> {
        let n = scan.rows()?;
        let out = self.out.weight().reshape((
            self.out.out_dim(),
            self.conv.out_channels,
            self.conv.out_len,
        ))?;
        let stages = self.conv.stages(&out, self.out.bias(), None);
        let (act, keep) = (self.activation, Intermediates::Keep);
        let z = match scan {
            GroupBatch::Tensor(t) => {
                kernels::conv_chain(&t.reshape((n, self.dots, 1))?, &stages, act, keep)?
            }
            GroupBatch::Indexed(rows) => {
                kernels::conv_chain_rows(rows, (self.dots, 1), &stages, act, keep)?
            }
        };
        Ok(z.reshape((n, self.out.out_dim()))?)
    }
}

/// History `[n, frames · frame_dim]` (oldest frame first) → latent `[n, latent_dim]`.
#[derive(Clone, Debug)]
pub struct HistoryEncoder {
    frames: usize,
    frame_dim: usize,
    embed: Linear,
    conv: ConvStack,
    out: Linear,
    activation: Activation,
}

impl HistoryEncoder {
    /// Creates `{prefix}.embed`, `{prefix}.conv.{0,2,…}` and `{prefix}.out` for history rows of
    /// `dim` values.
    pub fn new(
        store: &mut ParamStore,
        prefix: &str,
        dim: usize,
        cfg: &HistoryEncoderConfig,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        if cfg.frames == 0 || dim == 0 || !dim.is_multiple_of(cfg.frames) {
            return Err(Error::GroupShape {
                group: prefix.to_string(),
                reason: format!(
                    "width {dim} is not a positive multiple of {} frames",
                    cfg.frames
                ),
            });
        }
        let frame_dim = dim / cfg.frames;
        let embed = Linear::new(
            store,
            &format!("{prefix}.embed"),
            frame_dim,
            cfg.frame_embed_dim,
            rng,
        )?;
        let conv = ConvStack::new(
            store,
            &format!("{prefix}.conv"),
            cfg.frame_embed_dim,
            cfg.frames,
            &cfg.conv,
            rng,
        )
        .map_err(|e| shape_error(prefix, cfg.frames, e))?;
        let flat = conv.out_len * conv.out_channels;
        let out = Linear::new(store, &format!("{prefix}.out"), flat, cfg.latent_dim, rng)?;
        Ok(Self {
            frames: cfg.frames,
            frame_dim,
            embed,
            conv,
            out,
            activation: cfg.activation,
        })
    }

    /// Latent width.
    pub fn latent_dim(&self) -> usize {
        self.out.out_dim()
    }

    /// The convolutions (each followed by the activation), input first.
    pub fn conv_layers(&self) -> &[Conv1d] {
        &self.conv.layers
    }

    /// The final linear map to the latent (followed by the activation).
    pub fn out_layer(&self) -> &Linear {
        &self.out
    }

    /// The activation after every layer.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// The shared per-frame embedding (followed by the activation).
    pub fn embed_layer(&self) -> &Linear {
        &self.embed
    }

    /// Frames in the history.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Width of one frame.
    pub fn frame_dim(&self) -> usize {
        self.frame_dim
    }

    /// Multiply-accumulates of the forward pass per sample.
    pub fn macs(&self) -> usize {
        self.frames * self.embed.macs() + self.conv.macs() + self.out.macs()
    }

    /// `[n, frames · frame_dim] → [n, latent_dim]`.
    ///
    /// The encoder runs as two [`kernels::conv_chain`] ops, the embedding as a convolution of
    /// kernel 1: its per-frame output, the largest tensor of the networks, never leaves a
    /// block.
    pub fn forward(&self, history: &Tensor) -> Result<Tensor> {
        self.forward_batch(&GroupBatch::Tensor(history.clone()))
    }

    /// [`forward`](Self::forward) over a group batch: indexed rows are read from their table
    /// block by block by the first op ([`kernels::conv_chain_rows`]), never gathered.
    pub fn forward_batch(&self, history: &GroupBatch) -> Result<Tensor> {
        let n = history.rows()?;
        let embed = self
            .embed
            .weight()
            .reshape((self.embed.out_dim(), self.frame_dim, 1))?;
        let out = self.out.weight().reshape((
            self.out.out_dim(),
            self.conv.out_channels,
            self.conv.out_len,
        ))?;
        let stages = self
            .conv
            .stages(&out, self.out.bias(), Some((&embed, self.embed.bias())));
        // Two ops, split after the first convolution, whose small output (11 × 20 values) candle
        // keeps as the tail's input. Each keeps its intermediates for the backward, the front's
        // per-frame embedding too (1500 values a sample, 74 MB for a mirrored minibatch of
        // 6144): recomputing it there made the front's backward 9–27 % slower (one thread,
        // batch 3072, `examples/bench_networks.rs`), though the recomputation never leaves the
        // cache.
        let (front, tail) = stages.split_at(stages.len().min(2));
        let keep = Intermediates::Keep;
        let mut z = match history {
            GroupBatch::Tensor(t) => {
                let frames = t.reshape((n, self.frames, self.frame_dim))?;
                kernels::conv_chain(&frames, front, self.activation, keep)?
            }
            GroupBatch::Indexed(rows) => {
                let shape = (self.frames, self.frame_dim);
                kernels::conv_chain_rows(rows, shape, front, self.activation, keep)?
            }
        };
        if !tail.is_empty() {
            z = kernels::conv_chain(&z, tail, self.activation, keep)?;
        }
        Ok(z.reshape((n, self.out.out_dim()))?)
    }
}

fn shape_error(prefix: &str, len: usize, e: Error) -> Error {
    match e {
        Error::Config(reason) => Error::GroupShape {
            group: prefix.to_string(),
            reason: format!("input length {len}: {reason}"),
        },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::modules::layers::flatten_channels_first;
    use crate::modules::testing::{assert_close, assert_grads_match_fd, random_tensor};
    use candle_core::DType;
    use rand::SeedableRng;

    #[test]
    fn default_encoders_give_32_d_latents() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut store = ParamStore::new(DType::F32);
        let scan = ScanEncoder::new(
            &mut store,
            "s",
            441,
            &ScanEncoderConfig::default(),
            &mut rng,
        )
        .unwrap();
        let hist = HistoryEncoder::new(
            &mut store,
            "h",
            50 * 70,
            &HistoryEncoderConfig::default(),
            &mut rng,
        )
        .unwrap();
        let x = random_tensor(&[5, 441], DType::F32, &mut rng);
        assert_eq!(scan.forward(&x).unwrap().dims(), &[5, 32]);
        let h = random_tensor(&[5, 3500], DType::F32, &mut rng);
        assert_eq!(hist.forward(&h).unwrap().dims(), &[5, 32]);
        assert_eq!(hist.frame_dim(), 70);
        // Shapes of the published 50-step encoder: 50 → 11 → 7 → 3 time steps.
        assert_eq!(store.get("h.out.weight").unwrap().dims(), &[32, 30]);
        assert_eq!(store.get("h.conv.0.weight").unwrap().dims(), &[20, 30, 8]);
        assert_eq!(store.get("s.conv.0.weight").unwrap().dims(), &[16, 1, 21]);
        assert_eq!(store.get("s.out.weight").unwrap().dims(), &[32, 160]);
    }

    /// Every layer on its own op, flattened in PyTorch's channels-first order: what the fused
    /// forward must equal (the weights are PyTorch's).
    fn layer_by_layer(
        x: &Tensor,
        embed: Option<&Linear>,
        convs: &[Conv1d],
        out: &Linear,
        act: Activation,
    ) -> Tensor {
        let mut h = x.clone();
        if let Some(e) = embed {
            let (n, l, c) = h.dims3().unwrap();
            h = e
                .forward_act(&h.reshape((n * l, c)).unwrap(), act)
                .unwrap()
                .reshape((n, l, e.out_dim()))
                .unwrap();
        }
        for c in convs {
            h = c.forward_act(&h, act).unwrap();
        }
        out.forward_act(&flatten_channels_first(&h).unwrap(), act)
            .unwrap()
    }

    #[test]
    fn encoders_equal_their_layers_one_by_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut store = ParamStore::new(DType::F64);
        let scan = ScanEncoder::new(
            &mut store,
            "s",
            441,
            &ScanEncoderConfig::default(),
            &mut rng,
        )
        .unwrap();
        let hist = HistoryEncoder::new(
            &mut store,
            "h",
            50 * 70,
            &HistoryEncoderConfig::default(),
            &mut rng,
        )
        .unwrap();
        // 400 samples: more than one block of every chain.
        let x = random_tensor(&[400, 441], DType::F64, &mut rng);
        let want = layer_by_layer(
            &x.reshape((400, 441, 1)).unwrap(),
            None,
            scan.conv_layers(),
            scan.out_layer(),
            Activation::Elu,
        );
        assert_close(&scan.forward(&x).unwrap(), &want, 1e-12, "scan encoder");
        let x = random_tensor(&[400, 3500], DType::F64, &mut rng);
        let want = layer_by_layer(
            &x.reshape((400, 50, 70)).unwrap(),
            Some(hist.embed_layer()),
            hist.conv_layers(),
            hist.out_layer(),
            Activation::Elu,
        );
        assert_close(&hist.forward(&x).unwrap(), &want, 1e-12, "history encoder");
    }

    #[test]
    fn history_width_must_split_into_frames() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut store = ParamStore::new(DType::F32);
        let err = HistoryEncoder::new(
            &mut store,
            "h",
            101,
            &HistoryEncoderConfig::default(),
            &mut rng,
        )
        .unwrap_err();
        assert!(err.to_string().contains("multiple of 50 frames"), "{err}");
    }

    #[test]
    fn scan_encoder_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cfg = ScanEncoderConfig {
            conv: vec![conv(3, 5, 5), conv(2, 3, 2)],
            latent_dim: 4,
            activation: Activation::Elu,
        };
        let x = random_tensor(&[3, 25], DType::F64, &mut rng);
        let probe = random_tensor(&[3, 4], DType::F64, &mut rng);
        let mut store = ParamStore::new(DType::F64);
        let enc = ScanEncoder::new(&mut store, "s", 25, &cfg, &mut rng).unwrap();
        // Gradient w.r.t. the input and, through a rebuilt encoder, w.r.t. every parameter.
        let mut inputs = vec![x];
        inputs.extend(store.iter().map(|(_, v)| v.as_tensor().clone()));
        assert_grads_match_fd(&inputs, |t| {
            let mut e = enc.clone();
            e.conv.layers[0] = e.conv.layers[0].with_params(&t[1], &t[2]);
            e.conv.layers[1] = e.conv.layers[1].with_params(&t[3], &t[4]);
            e.out = Linear::from_tensors(t[5].clone(), t[6].clone());
            Ok((e.forward(&t[0])? * &probe)?.sum_all()?)
        });
    }

    #[test]
    fn history_encoder_gradients_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let cfg = HistoryEncoderConfig {
            frames: 10,
            frame_embed_dim: 4,
            conv: vec![conv(3, 4, 2), conv(2, 2, 1)],
            latent_dim: 3,
            activation: Activation::Elu,
        };
        let x = random_tensor(&[2, 30], DType::F64, &mut rng);
        let probe = random_tensor(&[2, 3], DType::F64, &mut rng);
        let mut store = ParamStore::new(DType::F64);
        let enc = HistoryEncoder::new(&mut store, "h", 30, &cfg, &mut rng).unwrap();
        let mut inputs = vec![x];
        inputs.extend(store.iter().map(|(_, v)| v.as_tensor().clone()));
        assert_grads_match_fd(&inputs, |t| {
            let mut e = enc.clone();
            e.embed = Linear::from_tensors(t[1].clone(), t[2].clone());
            e.conv.layers[0] = e.conv.layers[0].with_params(&t[3], &t[4]);
            e.conv.layers[1] = e.conv.layers[1].with_params(&t[5], &t[6]);
            e.out = Linear::from_tensors(t[7].clone(), t[8].clone());
            Ok((e.forward(&t[0])? * &probe)?.sum_all()?)
        });
    }
}
