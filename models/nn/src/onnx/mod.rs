//! A small ONNX graph writer: initializers, nodes and the model envelope, on the hand-declared
//! protobuf messages of [`proto`]. The networks of [`crate::nets`] describe themselves with it.

pub mod height_one;
pub mod proto;

use proto::{
    AttributeProto, Dimension, DimensionValue, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, StringStringEntryProto, TensorProto, TensorShapeProto,
    TypeProto, TypeProtoTensor, ValueInfoProto, attribute_type,
};

/// ONNX IR version written (8 = ONNX 1.10+, read by every ONNX Runtime since 1.10).
pub const IR_VERSION: i64 = 8;
/// Operator set written: 17 has every operator we use with attribute-style axes, and is read by
/// ONNX Runtime 1.13 and later (older Jetson builds included).
pub const OPSET: i64 = 17;
/// Name of the graph input, `[batch, n, channels]`.
pub const INPUT: &str = "window";
/// Name of the graph output, `[batch, 2]`.
pub const OUTPUT: &str = "logits";

/// Integer attribute.
pub fn attr_i(name: &str, i: i64) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: attribute_type::INT, i, ..Default::default() }
}

/// Float attribute.
pub fn attr_f(name: &str, f: f32) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: attribute_type::FLOAT, f, ..Default::default() }
}

/// Integer-list attribute.
pub fn attr_ints(name: &str, ints: &[i64]) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: attribute_type::INTS, ints: ints.to_vec(), ..Default::default() }
}

/// String attribute.
pub fn attr_s(name: &str, s: &str) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: attribute_type::STRING, s: s.as_bytes().to_vec(), ..Default::default() }
}

/// Float-list attribute.
pub fn attr_floats(name: &str, floats: &[f32]) -> AttributeProto {
    AttributeProto { name: name.into(), r#type: attribute_type::FLOATS, floats: floats.to_vec(), ..Default::default() }
}

/// Collects the nodes and initializers of one graph; every value gets a unique generated name.
#[derive(Debug, Default)]
pub struct GraphBuilder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    counter: usize,
}

impl GraphBuilder {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    fn fresh(&mut self, stem: &str) -> String {
        self.counter += 1;
        format!("{stem}_{}", self.counter)
    }

    /// Adds a float constant (row-major `data` of shape `dims`) and returns its name.
    pub fn constant(&mut self, stem: &str, dims: &[usize], data: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len(), "{stem}");
        let name = self.fresh(stem);
        // raw_data, little-endian: a third of the size of the varint-free float_data framing and
        // what every exporter writes.
        let raw_data = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: proto::FLOAT,
            name: name.clone(),
            raw_data,
            ..Default::default()
        });
        name
    }

    /// Adds an int64 constant (shapes for Reshape) and returns its name.
    pub fn constant_i64(&mut self, stem: &str, data: &[i64]) -> String {
        let name = self.fresh(stem);
        self.initializers.push(TensorProto {
            dims: vec![data.len() as i64],
            data_type: proto::INT64,
            name: name.clone(),
            int64_data: data.to_vec(),
            ..Default::default()
        });
        name
    }

    /// Adds a node with one output and returns the output's name. An empty input name stands
    /// for an omitted optional input.
    pub fn node(&mut self, op: &str, inputs: &[&str], attributes: Vec<AttributeProto>) -> String {
        self.node_outputs(op, inputs, 1, attributes).remove(0)
    }

    /// Adds a node with `outputs` outputs and returns their names.
    pub fn node_outputs(&mut self, op: &str, inputs: &[&str], outputs: usize, attributes: Vec<AttributeProto>) -> Vec<String> {
        let name = self.fresh(&op.to_lowercase());
        let output: Vec<String> = (0..outputs.max(1)).map(|k| format!("{name}:{k}")).collect();
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: output.clone(),
            name,
            op_type: op.into(),
            attribute: attributes,
            ..Default::default()
        });
        output
    }

    /// Renames the value `last` (the final node's output) to the graph output and wraps the graph
    /// into a model with input `[batch, n, channels]`, output `[batch, outputs]` and `metadata`.
    pub fn finish(mut self, last: &str, n: usize, channels: usize, outputs: usize, metadata: &[(&str, String)]) -> ModelProto {
        // The final node writes the graph output directly: an Identity would cost a copy per run.
        for node in self.nodes.iter_mut().rev() {
            if let Some(o) = node.output.iter_mut().find(|o| o.as_str() == last) {
                *o = OUTPUT.into();
                break;
            }
        }
        let dim = |d: Option<usize>| Dimension {
            value: Some(match d {
                Some(v) => DimensionValue::DimValue(v as i64),
                None => DimensionValue::DimParam("batch".into()),
            }),
        };
        let value_info = |name: &str, dims: Vec<Dimension>| ValueInfoProto {
            name: name.into(),
            r#type: Some(TypeProto { tensor_type: Some(TypeProtoTensor { elem_type: proto::FLOAT, shape: Some(TensorShapeProto { dim: dims }) }) }),
        };
        let graph = GraphProto {
            node: self.nodes,
            name: "diverwatch".into(),
            initializer: self.initializers,
            input: vec![value_info(INPUT, vec![dim(None), dim(Some(n)), dim(Some(channels))])],
            output: vec![value_info(OUTPUT, vec![dim(None), dim(Some(outputs))])],
            ..Default::default()
        };
        ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
            producer_name: "diverwatch-nn".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(graph),
            metadata_props: metadata.iter().map(|(k, v)| StringStringEntryProto { key: (*k).into(), value: v.clone() }).collect(),
            ..Default::default()
        }
    }

    /// As [`GraphBuilder::finish`] for graphs of other shapes (the lifter's): one float input
    /// `input.0` of dims `input.1` and one float output `output.0` of dims `output.1`, which the
    /// value `last` is renamed to. A `None` dim is the symbolic `batch`.
    pub fn finish_io(self, input: (&str, &[Option<usize>]), last: &str, output: (&str, &[Option<usize>]), metadata: &[(&str, String)]) -> ModelProto {
        self.finish_inputs(&[input], last, output, metadata)
    }

    /// As [`GraphBuilder::finish_io`] with several float inputs, in order.
    pub fn finish_inputs(
        mut self,
        inputs: &[(&str, &[Option<usize>])],
        last: &str,
        output: (&str, &[Option<usize>]),
        metadata: &[(&str, String)],
    ) -> ModelProto {
        for node in self.nodes.iter_mut().rev() {
            if let Some(o) = node.output.iter_mut().find(|o| o.as_str() == last) {
                *o = output.0.into();
                break;
            }
        }
        let value_info = |name: &str, dims: &[Option<usize>]| ValueInfoProto {
            name: name.into(),
            r#type: Some(TypeProto {
                tensor_type: Some(TypeProtoTensor {
                    elem_type: proto::FLOAT,
                    shape: Some(TensorShapeProto {
                        dim: dims
                            .iter()
                            .map(|d| Dimension {
                                value: Some(match d {
                                    Some(v) => DimensionValue::DimValue(*v as i64),
                                    None => DimensionValue::DimParam("batch".into()),
                                }),
                            })
                            .collect(),
                    }),
                }),
            }),
        };
        let graph = GraphProto {
            node: self.nodes,
            name: "diverwatch".into(),
            initializer: self.initializers,
            input: inputs.iter().map(|(name, dims)| value_info(name, dims)).collect(),
            output: vec![value_info(output.0, output.1)],
            ..Default::default()
        };
        ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
            producer_name: "diverwatch-nn".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(graph),
            metadata_props: metadata.iter().map(|(k, v)| StringStringEntryProto { key: (*k).into(), value: v.clone() }).collect(),
            ..Default::default()
        }
    }
}
