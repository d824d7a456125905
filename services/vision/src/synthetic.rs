//! ONNX graphs shaped like a YOLO-pose export whose output is a fixed tensor: the decoding path
//! (ONNX Runtime, output extraction, decoder, NMS) tested and timed without any weights. The
//! graph takes the image input `images` `[1, 3, size, size]` and returns `output0` = the table
//! plus 0 x mean(images), so the input is really consumed. **Synthetic** by construction.

use diverwatch_nn::onnx::proto::{
    self, Dimension, DimensionValue, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto, TensorShapeProto, TypeProto, TypeProtoTensor,
    ValueInfoProto,
};
use diverwatch_nn::onnx::{IR_VERSION, OPSET, attr_i};
use prost::Message;

fn value_info(name: &str, dims: &[usize]) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TypeProtoTensor {
                elem_type: proto::FLOAT,
                shape: Some(TensorShapeProto { dim: dims.iter().map(|&d| Dimension { value: Some(DimensionValue::DimValue(d as i64)) }).collect() }),
            }),
        }),
    }
}

fn tensor(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: proto::FLOAT,
        name: name.into(),
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

fn node(op: &str, inputs: &[&str], output: &str, attribute: Vec<proto::AttributeProto>) -> NodeProto {
    NodeProto {
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        name: output.into(),
        op_type: op.into(),
        attribute,
        ..Default::default()
    }
}

/// A serialised ONNX model: input `images` `[1, 3, size, size]`, output `output0` of shape
/// `out_dims` holding `table` (row-major).
pub fn constant_yolo_onnx(size: usize, out_dims: &[usize], table: &[f32]) -> Vec<u8> {
    assert_eq!(out_dims.iter().product::<usize>(), table.len(), "table does not fill the output shape");
    let graph = GraphProto {
        node: vec![
            node("ReduceMean", &["images"], "mean", vec![attr_i("keepdims", 0)]),
            node("Mul", &["mean", "zero"], "nothing", vec![]),
            node("Add", &["table", "nothing"], "output0", vec![]),
        ],
        name: "constant-yolo-pose".into(),
        initializer: vec![tensor("table", out_dims, table), tensor("zero", &[], &[0.0])],
        input: vec![value_info("images", &[1, 3, size, size])],
        output: vec![value_info("output0", out_dims)],
        ..Default::default()
    };
    ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
        producer_name: "diverwatch-vision (synthetic)".into(),
        graph: Some(graph),
        ..Default::default()
    }
    .encode_to_vec()
}

/// A channel-major YOLO-pose output table `[1, 5 + 3K, people.len() + background]`: each person
/// `(cx, cy, w, h, score)` in input pixels with keypoint `j` at `(cx + j, cy - h / 2 + j * h / K)`
/// and confidence `0.5 + j / 100`; `background` more anchors score 0.
pub fn yolo_table(k: usize, people: &[[f32; 5]], background: usize) -> (Vec<usize>, Vec<f32>) {
    let values = 5 + 3 * k;
    let anchors = people.len() + background;
    let mut t = vec![0f32; values * anchors];
    for (a, p) in people.iter().enumerate() {
        let mut v = p.to_vec();
        for j in 0..k {
            v.extend([p[0] + j as f32, p[1] - p[3] / 2.0 + j as f32 * p[3] / k as f32, 0.5 + j as f32 / 100.0]);
        }
        for (c, x) in v.into_iter().enumerate() {
            t[c * anchors + a] = x;
        }
    }
    (vec![1, values, anchors], t)
}
