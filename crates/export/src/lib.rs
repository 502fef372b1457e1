//! The trained actor as an ONNX model, for the runtimes robots use (onnxruntime, tract).
//!
//! The graph computes exactly what [`ActorCritic::action_mean`] computes on normalised inputs,
//! from the *raw* observation groups: the normaliser is explicit ops (`(x − mean) · inv_std`,
//! clipped), then the scan encoder (`Conv` over the dots as one channel), the history encoder
//! (the shared frame embedding as a `MatMul` over `[batch, frames, frame]`, then `Conv` over
//! time), and the MLP over the raw groups and both latents, concatenated in the network's
//! order. Inputs are named after the observation groups (`proprio`, `scan`, `history`, …), each
//! `[batch, width]` float32 with a symbolic batch; the output is `actions` `[batch, A]`.
//! ONNX IR 8, opset 17 (onnxruntime ≥ 1.14).
//!
//! Messages are ONNX's own (`onnx.proto`, prost-generated, as `tract_onnx::pb`); nothing of
//! the wire format is written by hand.
#![warn(missing_docs)]

use candle_core::Tensor;
use dppo_nn::modules::{Activation, ActorCritic, Conv1d, Linear, Network, ObsNormalizer};
use prost::Message;
use tract_onnx::pb::{
    self, AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto,
    TensorShapeProto, TypeProto, ValueInfoProto,
};

/// ONNX IR version written.
pub const IR_VERSION: i64 = 8;
/// Operator set written.
pub const OPSET: i64 = 17;

/// What can go wrong exporting.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor could not be read.
    #[error("reading the network's weights: {0}")]
    Tensor(#[from] candle_core::Error),
    /// The network has a part the exporter does not know.
    #[error("cannot export: {0}")]
    Unsupported(String),
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// A graph under construction: nodes, initialisers and fresh value names.
#[derive(Default)]
struct Builder {
    nodes: Vec<NodeProto>,
    inits: Vec<TensorProto>,
    next: usize,
}

fn attr_int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn attr_ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

fn attr_float(name: &str, v: f32) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Float as i32,
        f: v,
        ..Default::default()
    }
}

impl Builder {
    fn fresh(&mut self, hint: &str) -> String {
        self.next += 1;
        format!("{hint}_{}", self.next)
    }

    fn constant(&mut self, name: &str, dims: &[usize], data: Vec<f32>) -> String {
        let name = self.fresh(name);
        self.inits.push(TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: pb::tensor_proto::DataType::Float as i32,
            float_data: data,
            ..Default::default()
        });
        name
    }

    fn constant_i64(&mut self, name: &str, data: &[i64]) -> String {
        let name = self.fresh(name);
        self.inits.push(TensorProto {
            name: name.clone(),
            dims: vec![data.len() as i64],
            data_type: pb::tensor_proto::DataType::Int64 as i32,
            int64_data: data.to_vec(),
            ..Default::default()
        });
        name
    }

    fn node(&mut self, op: &str, inputs: &[&str], attrs: Vec<AttributeProto>) -> String {
        let out = self.fresh(&op.to_lowercase());
        self.nodes.push(NodeProto {
            op_type: op.into(),
            name: out.clone(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            attribute: attrs,
            ..Default::default()
        });
        out
    }

    fn activation(&mut self, x: &str, act: Activation) -> String {
        match act {
            Activation::Elu => self.node("Elu", &[x], vec![attr_float("alpha", 1.0)]),
            Activation::Relu => self.node("Relu", &[x], vec![]),
            Activation::Tanh => self.node("Tanh", &[x], vec![]),
            Activation::Identity => x.to_string(),
        }
    }

    /// `x Wᵀ + b` for `x` `[batch, in]`.
    fn linear(&mut self, x: &str, l: &Linear) -> Result<String> {
        let w = self.constant("weight", l.weight().dims(), values(l.weight())?);
        let b = self.constant("bias", l.bias().dims(), values(l.bias())?);
        Ok(self.node("Gemm", &[x, &w, &b], vec![attr_int("transB", 1)]))
    }

    /// `Conv` for `x` `[batch, c_in, len]`.
    fn conv(&mut self, x: &str, c: &Conv1d) -> Result<String> {
        let dims = c.weight().dims().to_vec();
        let w = self.constant("conv_weight", &dims, values(c.weight())?);
        let b = self.constant("conv_bias", c.bias().dims(), values(c.bias())?);
        Ok(self.node(
            "Conv",
            &[x, &w, &b],
            vec![
                attr_ints("kernel_shape", &[dims[2] as i64]),
                attr_ints("strides", &[c.stride() as i64]),
            ],
        ))
    }

    /// An encoder's tail from `x` `[batch, c, len]`: each convolution and the activation,
    /// flattened channels first, then the linear map to the latent and the activation.
    fn conv_to_latent(
        &mut self,
        x: &str,
        convs: &[Conv1d],
        out: &Linear,
        act: Activation,
    ) -> Result<String> {
        let mut h = x.to_string();
        for c in convs {
            let y = self.conv(&h, c)?;
            h = self.activation(&y, act);
        }
        let flat = self.node("Flatten", &[&h], vec![attr_int("axis", 1)]);
        let y = self.linear(&flat, out)?;
        Ok(self.activation(&y, act))
    }

    fn reshape(&mut self, x: &str, shape: &[i64]) -> String {
        let s = self.constant_i64("shape", shape);
        self.node("Reshape", &[x, &s], vec![])
    }
}

fn values(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?
        .to_dtype(candle_core::DType::F32)?
        .to_vec1::<f32>()?)
}

fn value_info(name: &str, width: usize) -> ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    let dim = |v: Value| Dimension {
        value: Some(v),
        ..Default::default()
    };
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        dim(Value::DimParam("batch".into())),
                        dim(Value::DimValue(width as i64)),
                    ],
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

/// The actor of `policy`, with `normalizer` applied to its raw inputs, as an ONNX model.
pub fn actor_model(policy: &ActorCritic, normalizer: &ObsNormalizer) -> Result<ModelProto> {
    let actor = policy.actor();
    let mut g = Builder::default();
    // Normalised inputs, by the network's group order.
    let mut normalised = Vec::new();
    for (name, width) in actor.groups() {
        let idx = policy
            .inputs()
            .iter()
            .position(|(n, _)| n == name)
            .ok_or_else(|| Error::Unsupported(format!("actor group `{name}` is not an input")))?;
        normalised.push(normalise(&mut g, name, *width, idx, normalizer));
    }
    let out = network(&mut g, actor, &normalised)?;
    g.nodes.push(NodeProto {
        op_type: "Identity".into(),
        name: "actions".into(),
        input: vec![out],
        output: vec!["actions".into()],
        ..Default::default()
    });
    let graph = GraphProto {
        name: "dppo_actor".into(),
        node: g.nodes,
        initializer: g.inits,
        input: actor
            .groups()
            .iter()
            .map(|(n, d)| value_info(n, *d))
            .collect(),
        output: vec![value_info("actions", actor.out_dim())],
        ..Default::default()
    };
    Ok(ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "dppo".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        graph: Some(graph),
        ..Default::default()
    })
}

/// The model's bytes (protobuf).
pub fn encode(model: &ModelProto) -> Vec<u8> {
    model.encode_to_vec()
}

/// `clip((x − mean) · inv_std, ±clip)` of input `name`, as the normaliser computes it; the
/// input itself when normalisation is off.
fn normalise(g: &mut Builder, name: &str, width: usize, idx: usize, n: &ObsNormalizer) -> String {
    let cfg = n.config();
    if !cfg.enabled {
        return name.to_string();
    }
    let stats = n.stats(idx);
    let mean: Vec<f32> = stats.mean.iter().map(|&m| m as f32).collect();
    let inv: Vec<f32> = stats
        .var
        .iter()
        .map(|&v| 1.0 / (v.max(0.0).sqrt() as f32 + cfg.eps))
        .collect();
    let m = g.constant("mean", &[width], mean);
    let s = g.constant("inv_std", &[width], inv);
    let centred = g.node("Sub", &[name, &m], vec![]);
    let scaled = g.node("Mul", &[&centred, &s], vec![]);
    if cfg.clip > 0.0 {
        let lo = g.constant("clip_min", &[], vec![-cfg.clip]);
        let hi = g.constant("clip_max", &[], vec![cfg.clip]);
        g.node("Clip", &[&scaled, &lo, &hi], vec![])
    } else {
        scaled
    }
}

/// The network over its (normalised) inputs, in its group order.
fn network(g: &mut Builder, net: &Network, inputs: &[String]) -> Result<String> {
    let raw = net.num_raw_groups();
    let mut parts: Vec<String> = inputs[..raw].to_vec();
    let mut k = raw;
    if let Some(e) = net.scan_encoder() {
        let dots = net.groups()[k].1 as i64;
        let x = g.reshape(&inputs[k], &[-1, 1, dots]);
        parts.push(g.conv_to_latent(&x, e.conv_layers(), e.out_layer(), e.activation())?);
        k += 1;
    }
    if let Some(e) = net.history_encoder() {
        let (frames, frame) = (e.frames() as i64, e.frame_dim() as i64);
        let x = g.reshape(&inputs[k], &[-1, frames, frame]);
        let embed = e.embed_layer();
        // The shared frame embedding: [batch, frames, frame] · Wᵀ + b.
        let wt: Vec<f32> = {
            let w = embed.weight().t()?.contiguous()?;
            values(&w)?
        };
        let w = g.constant("embed_weight_t", &[embed.in_dim(), embed.out_dim()], wt);
        let b = g.constant("embed_bias", &[embed.out_dim()], values(embed.bias())?);
        let y = g.node("MatMul", &[&x, &w], vec![]);
        let y = g.node("Add", &[&y, &b], vec![]);
        let y = g.activation(&y, e.activation());
        // Channels first for Conv: [batch, embed, frames].
        let x = g.node("Transpose", &[&y], vec![attr_ints("perm", &[0, 2, 1])]);
        parts.push(g.conv_to_latent(&x, e.conv_layers(), e.out_layer(), e.activation())?);
    }
    let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
    let mut h = if refs.len() == 1 {
        refs[0].to_string()
    } else {
        g.node("Concat", &refs, vec![attr_int("axis", 1)])
    };
    let mlp = net.mlp();
    let last = mlp.layers().len() - 1;
    for (i, l) in mlp.layers().iter().enumerate() {
        let y = g.linear(&h, l)?;
        h = if i < last {
            g.activation(&y, mlp.activation())
        } else {
            y
        };
    }
    Ok(h)
}
