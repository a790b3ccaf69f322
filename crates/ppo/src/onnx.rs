//! ONNX export of a [`Policy`], for inference in an ONNX runtime (tested with tract, checked
//! with onnxruntime) without this crate.
//!
//! The graph ([`Policy::to_onnx`]) computes what [`Policy::act_greedy`] does:
//! - input `obs`: `float32 [batch, obs_dim]`, the raw observations (`batch` is symbolic);
//! - the running normalisation, if the policy has one: `clip((obs − μ)·(1/σ), −5, 5)` with the
//!   policy's `f32` mean and inverse standard deviation (`Sub`, `Mul`, `Clip`);
//! - each layer as `Gemm` (weights `in × out`, as [`crate::nn::MlpData`] stores them) followed by
//!   its activation (`Relu`, `Tanh`, or Swish as `x·Sigmoid(x)`);
//! - output `logits`: `float32 [batch, Σ branch sizes]`, every branch's logits side by side;
//! - output `actions`: `int64 [batch, branches]`, the most probable choice of each branch
//!   (`Slice` then `ArgMax`, first index on ties, as [`crate::heads::ActionBranches::greedy`]).
//!
//! The model uses ONNX opset 13 (IR version 7), the default domain only. Its metadata properties
//! record `obs_dim` and `action_branches` (comma-separated sizes); `producer_version` is this
//! crate's version.
//!
//! The file is written with a few lines of protocol-buffer encoding rather than a protobuf crate:
//! the graph is fixed in shape and only ever written, never read.
//!
//! Where the numbers can differ from the crate's own forward pass: [`crate::nn::fast_tanh`] and
//! [`crate::nn::sigmoid`] are rational approximations within a few `f32` ulps, where runtimes use
//! their own `tanh` and logistic function, and a runtime's matrix product may sum in another
//! order. The tests hold the logits to `1e-4` relative (a trained 3 × 128 racing policy agreed
//! to 7e-6 in onnxruntime); the greedy action can differ only where two logits are that close.
//! [`Policy::act_greedy`] refuses a non-finite observation ([`crate::policy::ShapeError`]); the
//! graph does not check, so a deployment should.

use std::path::Path;

use crate::nn::Activation;
use crate::policy::{NORMALIZATION_CLIP, Policy};

/// The ONNX operator set the exported graph uses.
pub const OPSET: i64 = 13;

/// The ONNX IR version that goes with [`OPSET`].
const IR_VERSION: i64 = 7;

/// Name of the graph's observation input.
pub const INPUT_NAME: &str = "obs";
/// Name of the graph's logits output.
pub const LOGITS_NAME: &str = "logits";
/// Name of the graph's greedy-action output.
pub const ACTIONS_NAME: &str = "actions";

/// ONNX `TensorProto.DataType.FLOAT`.
const FLOAT: i64 = 1;
/// ONNX `TensorProto.DataType.INT64`.
const INT64: i64 = 7;

/// ONNX `AttributeProto.AttributeType.INT` (the only attribute type the graph uses).
const ATTRIBUTE_INT: i64 = 2;

/// A protocol-buffer message under construction (onnx.proto is proto2; the wire format is the
/// same for every version).
#[derive(Default)]
struct Message(Vec<u8>);

impl Message {
    fn varint(&mut self, mut value: u64) {
        while value >= 0x80 {
            self.0.push((value as u8) | 0x80);
            value >>= 7;
        }
        self.0.push(value as u8);
    }

    /// A field key: `field << 3 | wire type`.
    fn key(&mut self, field: u32, wire: u8) {
        self.varint(u64::from(field) << 3 | u64::from(wire));
    }

    /// An `int64`, `int32` or enum field (negative values as ten-byte two's complement).
    fn int(&mut self, field: u32, value: i64) -> &mut Self {
        self.key(field, 0);
        self.varint(value as u64);
        self
    }

    /// A `bytes` or `string` field.
    fn bytes(&mut self, field: u32, value: &[u8]) -> &mut Self {
        self.key(field, 2);
        self.varint(value.len() as u64);
        self.0.extend_from_slice(value);
        self
    }

    fn string(&mut self, field: u32, value: &str) -> &mut Self {
        self.bytes(field, value.as_bytes())
    }

    /// An embedded message field.
    fn message(&mut self, field: u32, value: &Message) -> &mut Self {
        self.bytes(field, &value.0)
    }

    /// A packed `repeated int64` field.
    fn packed_ints(&mut self, field: u32, values: &[i64]) -> &mut Self {
        let mut packed = Message::default();
        for &v in values {
            packed.varint(v as u64);
        }
        self.bytes(field, &packed.0)
    }
}

/// `TensorProto` named `name` of shape `dims` and element type `data_type`, holding `raw`
/// (little-endian values).
fn tensor(name: &str, dims: &[i64], data_type: i64, raw: &[u8]) -> Message {
    let mut tensor = Message::default();
    tensor
        .packed_ints(1, dims)
        .int(2, data_type)
        .string(8, name)
        .bytes(9, raw);
    tensor
}

/// `f32` `TensorProto` of shape `dims`.
fn float_tensor(name: &str, dims: &[i64], values: &[f32]) -> Message {
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    tensor(name, dims, FLOAT, &raw)
}

/// One-dimensional `int64` `TensorProto`.
fn int_tensor(name: &str, values: &[i64]) -> Message {
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    tensor(name, &[values.len() as i64], INT64, &raw)
}

/// `ValueInfoProto` of a rank-2 tensor `[batch, width]` of element type `elem_type`.
fn batch_value_info(name: &str, elem_type: i64, width: usize) -> Message {
    let mut batch = Message::default();
    batch.string(2, "batch");
    let mut columns = Message::default();
    columns.int(1, width as i64);
    let mut shape = Message::default();
    shape.message(1, &batch).message(1, &columns);
    let mut tensor = Message::default();
    tensor.int(1, elem_type).message(2, &shape);
    let mut ty = Message::default();
    ty.message(1, &tensor);
    let mut info = Message::default();
    info.string(1, name).message(2, &ty);
    info
}

/// The graph being assembled: its nodes and initialisers.
#[derive(Default)]
struct Graph {
    nodes: Vec<Message>,
    initializers: Vec<Message>,
}

impl Graph {
    /// Adds a node `op(inputs) -> output` with integer attributes, and returns `output`.
    fn node(&mut self, op: &str, inputs: &[&str], output: &str, ints: &[(&str, i64)]) -> String {
        let mut node = Message::default();
        for input in inputs {
            node.string(1, input);
        }
        node.string(2, output)
            .string(3, &format!("{op}_{}", self.nodes.len()))
            .string(4, op);
        for &(name, value) in ints {
            let mut attribute = Message::default();
            attribute
                .string(1, name)
                .int(3, value)
                .int(20, ATTRIBUTE_INT);
            node.message(5, &attribute);
        }
        self.nodes.push(node);
        output.to_string()
    }
}

impl Policy {
    /// The policy as an ONNX model (the bytes of a `.onnx` file): raw observations in, logits and
    /// greedy actions out, as described in the [module docs](crate::onnx).
    pub fn to_onnx(&self) -> Vec<u8> {
        let mut graph = Graph::default();
        let obs_dim = self.obs_dim();
        let mut x = INPUT_NAME.to_string();
        if let Some(normalizer) = self.normalizer() {
            let (mean, inv_std) = normalizer.f32_parameters();
            graph
                .initializers
                .push(float_tensor("obs_mean", &[obs_dim as i64], mean));
            graph
                .initializers
                .push(float_tensor("obs_inv_std", &[obs_dim as i64], inv_std));
            graph
                .initializers
                .push(float_tensor("clip_low", &[], &[-NORMALIZATION_CLIP]));
            graph
                .initializers
                .push(float_tensor("clip_high", &[], &[NORMALIZATION_CLIP]));
            let centred = graph.node("Sub", &[&x, "obs_mean"], "obs_centred", &[]);
            let scaled = graph.node("Mul", &[&centred, "obs_inv_std"], "obs_scaled", &[]);
            x = graph.node(
                "Clip",
                &[&scaled, "clip_low", "clip_high"],
                "obs_normalized",
                &[],
            );
        }
        let actor = self.actor();
        let layers: Vec<_> = (0..).map_while(|l| actor.layer(l)).collect();
        for (l, &(weights, biases, activation)) in layers.iter().enumerate() {
            let (w_name, b_name) = (format!("layer{l}_weight"), format!("layer{l}_bias"));
            let outputs = biases.len() as i64;
            let inputs = weights.len() as i64 / outputs;
            graph
                .initializers
                .push(float_tensor(&w_name, &[inputs, outputs], weights));
            graph
                .initializers
                .push(float_tensor(&b_name, &[outputs], biases));
            let last = l + 1 == layers.len();
            let out = if last {
                LOGITS_NAME.to_string()
            } else {
                format!("layer{l}_out")
            };
            // Without an activation the product is the layer's output.
            let product = if activation == Activation::Identity {
                out.clone()
            } else {
                format!("layer{l}_pre")
            };
            let pre = graph.node("Gemm", &[&x, &w_name, &b_name], &product, &[]);
            x = match activation {
                Activation::Identity => pre,
                Activation::Relu => graph.node("Relu", &[&pre], &out, &[]),
                Activation::Tanh => graph.node("Tanh", &[&pre], &out, &[]),
                Activation::Swish => {
                    let gate = graph.node("Sigmoid", &[&pre], &format!("layer{l}_gate"), &[]);
                    graph.node("Mul", &[&pre, &gate], &out, &[])
                }
            };
        }
        let branches = self.branches();
        graph.initializers.push(int_tensor("branch_axis", &[1]));
        let mut choices = Vec::with_capacity(branches.len());
        let mut start = 0;
        for (b, &size) in branches.sizes().iter().enumerate() {
            let (starts, ends) = (format!("branch{b}_start"), format!("branch{b}_end"));
            graph
                .initializers
                .push(int_tensor(&starts, &[start as i64]));
            graph
                .initializers
                .push(int_tensor(&ends, &[(start + size) as i64]));
            start += size;
            let slice = graph.node(
                "Slice",
                &[LOGITS_NAME, &starts, &ends, "branch_axis"],
                &format!("branch{b}_logits"),
                &[],
            );
            choices.push(graph.node(
                "ArgMax",
                &[&slice],
                &format!("branch{b}_action"),
                &[("axis", 1), ("keepdims", 1)],
            ));
        }
        let choices: Vec<&str> = choices.iter().map(String::as_str).collect();
        graph.node("Concat", &choices, ACTIONS_NAME, &[("axis", 1)]);

        let mut graph_proto = Message::default();
        for node in &graph.nodes {
            graph_proto.message(1, node);
        }
        graph_proto.string(2, "av_ppo_policy");
        for tensor in &graph.initializers {
            graph_proto.message(5, tensor);
        }
        graph_proto
            .string(
                10,
                "A discrete-action policy exported by av-ppo: raw observations in; \
                 each branch's logits and its greedy choice out",
            )
            .message(11, &batch_value_info(INPUT_NAME, FLOAT, obs_dim))
            .message(12, &batch_value_info(LOGITS_NAME, FLOAT, branches.total()))
            .message(12, &batch_value_info(ACTIONS_NAME, INT64, branches.len()));

        let mut opset = Message::default();
        opset.string(1, "").int(2, OPSET);
        let sizes: Vec<String> = branches.sizes().iter().map(usize::to_string).collect();
        let mut model = Message::default();
        model
            .int(1, IR_VERSION)
            .string(2, "av-ppo")
            .string(3, env!("CARGO_PKG_VERSION"))
            .message(7, &graph_proto)
            .message(8, &opset);
        for (key, value) in [
            ("obs_dim", obs_dim.to_string()),
            ("action_branches", sizes.join(",")),
        ] {
            let mut entry = Message::default();
            entry.string(1, key).string(2, &value);
            model.message(14, &entry);
        }
        model.0
    }

    /// Writes [`to_onnx`](Self::to_onnx)'s model to `path`, atomically (a temporary file, then a
    /// rename), as the crate writes its policy files.
    ///
    /// # Errors
    /// The I/O error if the file cannot be written.
    pub fn save_onnx(&self, path: impl AsRef<Path>) -> std::io::Result<()> {
        crate::files::write_atomic(path.as_ref(), &self.to_onnx())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_follow_the_protobuf_encoding() {
        let mut m = Message::default();
        m.varint(1);
        m.varint(300);
        m.varint(u64::MAX);
        assert_eq!(
            m.0,
            [
                0x01, 0xac, 0x02, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01
            ]
        );
        let mut field = Message::default();
        field.int(1, 150).string(2, "testing");
        // The examples of the protobuf encoding guide.
        assert_eq!(
            field.0,
            [
                0x08, 0x96, 0x01, 0x12, 0x07, b't', b'e', b's', b't', b'i', b'n', b'g'
            ]
        );
    }
}
