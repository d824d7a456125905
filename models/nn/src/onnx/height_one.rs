//! The exported graph restated for ONNX Runtime's CPU kernels, at load time; the file on disk
//! stays the 1D graph that mirrors burn's layers (and that the parity tests pin to them).
//!
//! Measured on the shipped `cnn_cw` (issue 13's per-frame budget, README "Cost per frame"):
//! ONNX Runtime has blocked-layout (NCHWc) kernels for 2D pooling and depthwise convolution but
//! not for 1D, and it runs a grouped convolution one group at a time. So:
//! 1. every 1D `Conv`, `AveragePool` and `MaxPool` becomes the same operator over `[batch,
//!    channels, 1, time]` (a height of one), with the tensors between them kept 4D: an
//!    `Unsqueeze` where a 3D tensor enters, a `Squeeze` where one leaves for any operator that
//!    is not rank-agnostic here;
//! 2. a grouped convolution with one input channel per group and `m > 1` outputs per group
//!    (the channel-wise CNN's first layer) becomes a `Gather` that repeats each input channel
//!    `m` times and a depthwise convolution: output `o` reads input `o / m` with the same
//!    weights, so the sums are the same. Only where ONNX Runtime runs that depthwise
//!    convolution blocked: on x86-64, with a channel count that is a multiple of 16 (its block
//!    of 8 or 16 floats). Elsewhere it is slower than the grouped one: per window, one thread,
//!    2D with the depthwise layer against 2D with the grouped one, `cnn_cw-trans` (330
//!    channels) 0.27 against 0.17 ms, `cnn_cw-limbs` (480) 0.186 against 0.197 ms.
//!
//! Both change which kernels run, not what they compute: outputs agree with the exported
//! graph to float rounding (tests compare them on random windows).

use super::proto::{self, AttributeProto, GraphProto, ModelProto, NodeProto, TensorProto, attribute_type};
use std::collections::{HashMap, HashSet};

/// What [`height_one`] changed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rewritten {
    /// 1D convolutions and poolings now 2D over a height of one.
    pub spatial: usize,
    /// Grouped convolutions now a channel gather and a depthwise convolution.
    pub depthwise: usize,
}

/// Operators that take `[batch, channels, ...]` of any rank and keep it, so a height axis passes
/// through them unchanged.
const RANK_AGNOSTIC: [&str; 4] = ["BatchNormalization", "Relu", "GlobalAveragePool", "GlobalMaxPool"];
/// Operators rewritten from 1D to 2D.
const SPATIAL: [&str; 3] = ["Conv", "AveragePool", "MaxPool"];
/// The height axis inserted into `[batch, channels, time]`.
const HEIGHT_AXIS: i64 = 2;
/// `Unsqueeze` / `Squeeze` take their axes as an input from operator set 13 on.
const MIN_OPSET: i64 = 13;
/// Channels per block of ONNX Runtime's blocked (NCHWc) layout: 8 with AVX2, 16 with AVX-512.
const NCHWC_BLOCK: i64 = 16;

/// The widest layer given a gather index (one int64 per channel): far above any of ours
/// (`cnn_cw` on `cues`: 690), so that a file declaring absurd dims costs no memory here.
const MAX_GATHERED_CHANNELS: i64 = 1 << 16;

/// Does a depthwise convolution over `channels` run blocked (and so beat the grouped one)?
/// ONNX Runtime has the blocked layout on x86-64 only.
fn depthwise_is_blocked(channels: i64) -> bool {
    cfg!(target_arch = "x86_64") && channels % NCHWC_BLOCK == 0 && channels <= MAX_GATHERED_CHANNELS
}

/// The graph of `model` restated as described in the module documentation, or `None` when
/// there is nothing to change (no 1D convolution or pooling, an operator set before 13, or a
/// graph whose outputs would come from a rewritten tensor).
pub fn height_one(model: &ModelProto) -> Option<(ModelProto, Rewritten)> {
    let opset = model.opset_import.iter().find(|o| o.domain.is_empty() || o.domain == "ai.onnx").map(|o| o.version)?;
    if opset < MIN_OPSET {
        return None;
    }
    let graph = model.graph.as_ref()?;
    let (graph, done) = rewrite(graph)?;
    if done == Rewritten::default() {
        return None;
    }
    Some((ModelProto { graph: Some(graph), ..model.clone() }, done))
}

/// Unique names for the tensors the rewrite adds.
struct Names {
    taken: HashSet<String>,
}

impl Names {
    fn fresh(&mut self, stem: &str) -> String {
        let mut k = 0usize;
        loop {
            let name = format!("{stem}__h1_{k}");
            if self.taken.insert(name.clone()) {
                return name;
            }
            k += 1;
        }
    }
}

fn ints_attr<'a>(node: &'a NodeProto, name: &str) -> Option<&'a AttributeProto> {
    node.attribute.iter().find(|a| a.name == name && a.r#type == attribute_type::INTS)
}

fn int_attr(node: &NodeProto, name: &str) -> Option<i64> {
    node.attribute.iter().find(|a| a.name == name && a.r#type == attribute_type::INT).map(|a| a.i)
}

fn i64_tensor(name: String, data: Vec<i64>) -> TensorProto {
    TensorProto { dims: vec![data.len() as i64], data_type: proto::INT64, name, int64_data: data, ..Default::default() }
}

/// Is `node` a 1D convolution or pooling whose attributes we know how to restate (and, for a
/// convolution, whose weight is an initializer of rank 3)?
fn is_1d_spatial(node: &NodeProto, initializers: &HashMap<String, usize>, graph: &GraphProto) -> bool {
    // A node without a data input is a malformed file's; ONNX Runtime refuses it, not we.
    if !SPATIAL.contains(&node.op_type.as_str()) || !node.domain.is_empty() || node.input.first().is_none_or(String::is_empty) {
        return false;
    }
    if ints_attr(node, "kernel_shape").is_none_or(|k| k.ints.len() != 1) {
        return false;
    }
    if node.op_type == "Conv" {
        let weight = node.input.get(1).and_then(|w| initializers.get(w)).map(|&i| &graph.initializer[i]);
        if weight.is_none_or(|w| w.dims.len() != 3) {
            return false;
        }
    }
    true
}

/// Prefixes each 1D spatial attribute with its value for the height axis.
fn to_2d_attributes(node: &mut NodeProto) {
    for a in node.attribute.iter_mut().filter(|a| a.r#type == attribute_type::INTS) {
        match a.name.as_str() {
            "kernel_shape" | "strides" | "dilations" => a.ints.insert(0, 1),
            // [begin, end] -> [height begin, time begin, height end, time end].
            "pads" if a.ints.len() == 2 => a.ints = vec![0, a.ints[0], 0, a.ints[1]],
            _ => {}
        }
    }
}

fn rewrite(graph: &GraphProto) -> Option<(GraphProto, Rewritten)> {
    let mut g = graph.clone();
    let initializers: HashMap<String, usize> = g.initializer.iter().enumerate().map(|(i, t)| (t.name.clone(), i)).collect();
    let mut names = Names {
        taken: g
            .node
            .iter()
            .flat_map(|n| n.input.iter().chain(&n.output))
            .chain(g.initializer.iter().map(|t| &t.name))
            .chain(g.input.iter().map(|v| &v.name))
            .cloned()
            .collect(),
    };
    let axes = names.fresh("height_axis");
    g.initializer.push(i64_tensor(axes.clone(), vec![HEIGHT_AXIS]));
    // Tensors that are 4D in the rewritten graph, and the 4D / 3D twins made on demand.
    let mut four_d: HashSet<String> = HashSet::new();
    let mut unsqueezed: HashMap<String, String> = HashMap::new();
    let mut squeezed: HashMap<String, String> = HashMap::new();
    let mut nodes = Vec::with_capacity(g.node.len() + 8);
    let mut done = Rewritten::default();
    // Judged on the exported graph: a weight two convolutions share is reshaped once.
    let spatial: Vec<bool> = graph.node.iter().map(|n| is_1d_spatial(n, &initializers, graph)).collect();
    let mut reshaped: HashSet<usize> = HashSet::new();
    let old_nodes = std::mem::take(&mut g.node);
    for (mut node, spatial) in old_nodes.into_iter().zip(spatial) {
        let data_4d = node.input.first().is_some_and(|x| four_d.contains(x));
        if spatial {
            if !data_4d {
                let x = node.input[0].clone();
                let x4 = match unsqueezed.get(&x) {
                    Some(x4) => x4.clone(),
                    None => {
                        let x4 = names.fresh(&x);
                        nodes.push(NodeProto {
                            op_type: "Unsqueeze".into(),
                            input: vec![x.clone(), axes.clone()],
                            output: vec![x4.clone()],
                            ..Default::default()
                        });
                        unsqueezed.insert(x, x4.clone());
                        x4
                    }
                };
                node.input[0] = x4;
            }
            to_2d_attributes(&mut node);
            if node.op_type == "Conv" {
                let w = initializers[&node.input[1]];
                let dims = &mut g.initializer[w].dims;
                // [out, in / group, kernel] -> [out, in / group, 1, kernel]: the same data.
                if reshaped.insert(w) {
                    dims.insert(2, 1);
                }
                let (out, per_group) = (dims[0], dims[1]);
                let group = int_attr(&node, "group").unwrap_or(1);
                if per_group == 1 && group > 1 && out % group == 0 && out / group > 1 && depthwise_is_blocked(out) {
                    let m = out / group;
                    let index = names.fresh("repeat_channels");
                    g.initializer.push(i64_tensor(index.clone(), (0..out).map(|o| o / m).collect()));
                    let repeated = names.fresh(&node.input[0]);
                    nodes.push(NodeProto {
                        op_type: "Gather".into(),
                        input: vec![node.input[0].clone(), index],
                        output: vec![repeated.clone()],
                        attribute: vec![super::attr_i("axis", 1)],
                        ..Default::default()
                    });
                    node.input[0] = repeated;
                    for a in node.attribute.iter_mut().filter(|a| a.name == "group") {
                        a.i = out;
                    }
                    done.depthwise += 1;
                }
            }
            done.spatial += 1;
            four_d.extend(node.output.first().cloned());
        } else if data_4d && node.domain.is_empty() && RANK_AGNOSTIC.contains(&node.op_type.as_str()) {
            // Per-channel parameters (batch norm's) stay 1D: they index axis 1.
            four_d.extend(node.output.first().cloned());
        } else if data_4d && node.domain.is_empty() && node.op_type == "Flatten" && int_attr(&node, "axis").unwrap_or(1) == 1 {
            // [b, c, 1, t] and [b, c, t] flatten to the same [b, c t].
        } else {
            for x in node.input.iter_mut().filter(|x| four_d.contains(x.as_str())) {
                let x3 = match squeezed.get(x.as_str()) {
                    Some(x3) => x3.clone(),
                    None => {
                        let x3 = names.fresh(x);
                        nodes.push(NodeProto {
                            op_type: "Squeeze".into(),
                            input: vec![x.clone(), axes.clone()],
                            output: vec![x3.clone()],
                            ..Default::default()
                        });
                        squeezed.insert(x.clone(), x3.clone());
                        x3
                    }
                };
                *x = x3;
            }
        }
        nodes.push(node);
    }
    if g.output.iter().any(|o| four_d.contains(&o.name)) {
        return None;
    }
    // Shape hints another exporter may have written for the tensors now 4D would contradict
    // them: ONNX Runtime infers those shapes itself.
    g.value_info.retain(|v| !four_d.contains(&v.name));
    g.node = nodes;
    Some((g, done))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::{GraphBuilder, INPUT, attr_ints};

    /// `window [b, 8, 4] -> Transpose -> Conv (k 3, `groups`, `out` maps) -> Relu -> then`.
    fn conv_graph(groups: i64, out: usize, then: &str) -> ModelProto {
        let mut g = GraphBuilder::new();
        let x = g.node("Transpose", &[INPUT], vec![attr_ints("perm", &[0, 2, 1])]);
        let per_group = 4 / groups as usize;
        let w = g.constant("w", &[out, per_group, 3], &vec![0.5; out * per_group * 3]);
        let b = g.constant("b", &[out], &vec![0.0; out]);
        let y = g.node("Conv", &[&x, &w, &b], vec![attr_ints("kernel_shape", &[3]), attr_ints("pads", &[1, 1]), super::super::attr_i("group", groups)]);
        let y = g.node("Relu", &[&y], vec![]);
        let y = match then {
            "flatten" => g.node("Flatten", &[&y], vec![super::super::attr_i("axis", 1)]),
            "transpose" => g.node("Transpose", &[&y], vec![attr_ints("perm", &[0, 2, 1])]),
            _ => y,
        };
        g.finish(&y, 8, 4, 2, &[])
    }

    fn ops(m: &ModelProto) -> Vec<&str> {
        m.graph.as_ref().map(|g| g.node.iter().map(|n| n.op_type.as_str()).collect()).unwrap_or_default()
    }

    #[test]
    fn a_1d_convolution_becomes_2d_and_the_tensor_leaves_through_flatten_or_a_squeeze() {
        let (m, done) = height_one(&conv_graph(1, 6, "flatten")).expect("rewritten");
        assert_eq!(done, Rewritten { spatial: 1, depthwise: 0 });
        assert_eq!(ops(&m), ["Transpose", "Unsqueeze", "Conv", "Relu", "Flatten"]);
        let g = m.graph.as_ref().expect("graph");
        let conv = g.node.iter().find(|n| n.op_type == "Conv").expect("conv");
        assert_eq!(ints_attr(conv, "kernel_shape").map(|a| a.ints.clone()), Some(vec![1, 3]));
        assert_eq!(ints_attr(conv, "pads").map(|a| a.ints.clone()), Some(vec![0, 1, 0, 1]));
        let w = g.initializer.iter().find(|t| t.name == conv.input[1]).expect("weight");
        assert_eq!(w.dims, [6, 4, 1, 3]);

        // A shape hint for a tensor now 4D is dropped; others are kept.
        let mut hinted = conv_graph(1, 6, "flatten");
        let g = hinted.graph.as_mut().expect("graph");
        let (transposed, conv_out) = (g.node[0].output[0].clone(), g.node[1].output[0].clone());
        g.value_info = [conv_out, transposed.clone()].map(|name| proto::ValueInfoProto { name, r#type: None }).to_vec();
        let (m, _) = height_one(&hinted).expect("rewritten");
        let kept: Vec<&str> = m.graph.as_ref().map(|g| g.value_info.iter().map(|v| v.name.as_str()).collect()).unwrap_or_default();
        assert_eq!(kept, [transposed.as_str()]);

        // Any other consumer gets the 3D tensor back.
        let (m, _) = height_one(&conv_graph(1, 6, "transpose")).expect("rewritten");
        assert_eq!(ops(&m), ["Transpose", "Unsqueeze", "Conv", "Relu", "Squeeze", "Transpose"]);
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn one_input_channel_per_group_becomes_a_gather_and_a_depthwise_convolution_where_it_runs_blocked() {
        let (m, done) = height_one(&conv_graph(4, 16, "flatten")).expect("rewritten");
        assert_eq!(done, Rewritten { spatial: 1, depthwise: 1 });
        assert_eq!(ops(&m), ["Transpose", "Unsqueeze", "Gather", "Conv", "Relu", "Flatten"]);
        let g = m.graph.as_ref().expect("graph");
        let gather = g.node.iter().find(|n| n.op_type == "Gather").expect("gather");
        let index = g.initializer.iter().find(|t| t.name == gather.input[1]).expect("index");
        assert_eq!(index.int64_data, [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3]);
        let conv = g.node.iter().find(|n| n.op_type == "Conv").expect("conv");
        assert_eq!(int_attr(conv, "group"), Some(16));
        // 12 channels are no whole block: the grouped convolution stays, as it is faster then.
        let (m, done) = height_one(&conv_graph(4, 12, "flatten")).expect("rewritten");
        assert_eq!(done, Rewritten { spatial: 1, depthwise: 0 });
        assert_eq!(ops(&m), ["Transpose", "Unsqueeze", "Conv", "Relu", "Flatten"]);
        // Two input channels per group: a grouped convolution stays one.
        let (_, done) = height_one(&conv_graph(2, 16, "flatten")).expect("rewritten");
        assert_eq!(done, Rewritten { spatial: 1, depthwise: 0 });
    }

    #[test]
    fn graphs_it_cannot_restate_are_left_alone() {
        // The graph output would be 4D.
        assert!(height_one(&conv_graph(1, 6, "none")).is_none());
        // Before operator set 13, Unsqueeze takes no axes input.
        let mut old = conv_graph(1, 6, "flatten");
        old.opset_import[0].version = 12;
        assert!(height_one(&old).is_none());
        // Nothing 1D to restate.
        let mut g = GraphBuilder::new();
        let y = g.node("Relu", &[INPUT], vec![]);
        assert!(height_one(&g.finish(&y, 8, 4, 2, &[])).is_none());
        // A pooling without its data input (a malformed file) is left for ONNX Runtime to refuse.
        let mut g = GraphBuilder::new();
        let y = g.node("AveragePool", &[], vec![attr_ints("kernel_shape", &[2])]);
        let y = g.node("Flatten", &[&y], vec![]);
        assert!(height_one(&g.finish(&y, 8, 4, 2, &[])).is_none());
    }
}
