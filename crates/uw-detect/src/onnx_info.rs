//! What we read from an ONNX file ourselves, with `prost`: the parameter count (initializers)
//! and the metadata properties (ultralytics' `names`, `imgsz`), the same for every backend
//! (tract's `ort` API has no metadata call). Only the fields needed are declared
//! (ModelProto.graph = 7 and metadata_props = 14, GraphProto.node = 1 and initializer = 5,
//! NodeProto.input = 1 and op_type = 4, TensorProto.dims = 1, data_type = 2 and name = 8,
//! StringStringEntryProto key = 1 and value = 2); prost skips the rest.

use prost::Message;

#[derive(Clone, PartialEq, Message)]
struct ModelProto {
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "14")]
    metadata_props: Vec<StringStringEntryProto>,
}

#[derive(Clone, PartialEq, Message)]
struct StringStringEntryProto {
    #[prost(string, tag = "1")]
    key: String,
    #[prost(string, tag = "2")]
    value: String,
}

/// What an ONNX file says about itself.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OnnxInfo {
    /// Elements of the weights: floating-point initializers, and in a quantised (QDQ) model the
    /// integer weights and biases that a `DequantizeLinear` reads, without the quantisation
    /// scales and zero points. For an ultralytics export this is the fused network's weights
    /// plus the head's anchor-point and stride constants (3 x N values), the same count
    /// before and after quantisation.
    pub params: u64,
    /// The model's `metadata_props`, key and value.
    pub metadata: Vec<(String, String)>,
}

impl OnnxInfo {
    /// The metadata value of `key`.
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

#[derive(Clone, PartialEq, Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
}

#[derive(Clone, PartialEq, Message)]
struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    #[prost(string, tag = "4")]
    op_type: String,
}

#[derive(Clone, PartialEq, Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, optional, tag = "2")]
    data_type: Option<i32>,
    #[prost(string, tag = "8")]
    name: String,
}

/// ONNX `TensorProto.DataType` values of floating-point tensors (FLOAT, FLOAT16, DOUBLE,
/// BFLOAT16): weights. Integer initializers are shapes and indices, not parameters.
const FLOAT_TYPES: [i32; 4] = [1, 10, 11, 16];

/// The quantisation operators whose second and third inputs (scale, zero point) are not
/// weights; a `DequantizeLinear`'s first input, where it is an initializer, is one.
const QUANTIZE_LINEAR: &str = "QuantizeLinear";
const DEQUANTIZE_LINEAR: &str = "DequantizeLinear";

/// Reads the parameter count and metadata of an ONNX model's bytes.
pub fn read(model: &[u8]) -> Result<OnnxInfo, String> {
    let model = ModelProto::decode(model).map_err(|e| format!("not an ONNX model: {e}"))?;
    let graph = model.graph.ok_or("the ONNX model has no graph")?;
    let quantisation = graph
        .node
        .iter()
        .filter(|n| n.op_type == QUANTIZE_LINEAR || n.op_type == DEQUANTIZE_LINEAR);
    let mut scales_and_zero_points = std::collections::HashSet::new();
    let mut quantised_weights = std::collections::HashSet::new();
    for node in quantisation {
        scales_and_zero_points.extend(node.input.iter().skip(1).map(String::as_str));
        if node.op_type == DEQUANTIZE_LINEAR {
            quantised_weights.extend(node.input.first().map(String::as_str));
        }
    }
    let is_weight = |t: &TensorProto| {
        if scales_and_zero_points.contains(t.name.as_str()) {
            return false;
        }
        quantised_weights.contains(t.name.as_str())
            || t.data_type.is_some_and(|d| FLOAT_TYPES.contains(&d))
    };
    let params = graph
        .initializer
        .iter()
        .filter(|t| is_weight(t))
        // Saturating: a corrupt file may claim dimensions whose product overflows.
        .map(|t| {
            t.dims
                .iter()
                .fold(1u64, |n, &d| n.saturating_mul(d.max(0) as u64))
        })
        .fold(0u64, u64::saturating_add);
    let metadata = model
        .metadata_props
        .into_iter()
        .map(|e| (e.key, e.value))
        .collect();
    Ok(OnnxInfo { params, metadata })
}

#[cfg(test)]
mod tests {
    use super::*;

    const FLOAT: i32 = 1;
    const UINT8: i32 = 2;
    const INT8: i32 = 3;
    const INT32: i32 = 6;
    const INT64: i32 = 7;

    fn tensor(name: &str, dims: &[i64], data_type: i32) -> TensorProto {
        TensorProto {
            dims: dims.to_vec(),
            data_type: Some(data_type),
            name: name.into(),
        }
    }

    fn node(op_type: &str, input: &[&str]) -> NodeProto {
        NodeProto {
            input: input.iter().map(|s| s.to_string()).collect(),
            op_type: op_type.into(),
        }
    }

    #[test]
    fn a_quantised_convolution_counts_its_integer_weights_not_its_scales() {
        // Conv(DQ(x), DQ(w int8, per-channel scale), DQ(b int32)) as onnxruntime's QDQ
        // quantiser writes it, beside a float constant outside the quantised part.
        let model = ModelProto {
            metadata_props: Vec::new(),
            graph: Some(GraphProto {
                node: vec![
                    node(QUANTIZE_LINEAR, &["x", "x_scale", "x_zero"]),
                    node(DEQUANTIZE_LINEAR, &["x_q", "x_scale", "x_zero"]),
                    node(DEQUANTIZE_LINEAR, &["w", "w_scale", "w_zero"]),
                    node(DEQUANTIZE_LINEAR, &["b", "b_scale", "b_zero"]),
                    node("Conv", &["x_dq", "w_dq", "b_dq"]),
                ],
                initializer: vec![
                    tensor("x_scale", &[], FLOAT),
                    tensor("x_zero", &[], UINT8),
                    tensor("w", &[16, 3, 3, 3], INT8),
                    tensor("w_scale", &[16], FLOAT),
                    tensor("w_zero", &[16], INT8),
                    tensor("b", &[16], INT32),
                    tensor("b_scale", &[16], FLOAT),
                    tensor("b_zero", &[16], INT32),
                    tensor("anchors", &[2, 4], FLOAT),
                    tensor("shape", &[4], INT64),
                ],
            }),
        };
        assert_eq!(
            read(&model.encode_to_vec()).map(|i| i.params),
            Ok(16 * 27 + 16 + 8)
        );
    }

    #[test]
    fn dimensions_that_overflow_saturate() {
        let model = ModelProto {
            metadata_props: Vec::new(),
            graph: Some(GraphProto {
                node: Vec::new(),
                initializer: vec![tensor("w", &[i64::MAX, i64::MAX], FLOAT); 2],
            }),
        };
        assert_eq!(read(&model.encode_to_vec()).map(|i| i.params), Ok(u64::MAX));
    }

    #[test]
    fn counts_float_initializers_only_and_reads_metadata() {
        let model = ModelProto {
            metadata_props: vec![StringStringEntryProto {
                key: "names".into(),
                value: "{0: 'a'}".into(),
            }],
            graph: Some(GraphProto {
                node: Vec::new(),
                initializer: vec![
                    tensor("w", &[16, 3, 3, 3], FLOAT),
                    tensor("b", &[16], FLOAT),
                    tensor("shape", &[4], INT64),
                ],
            }),
        };
        let info = read(&model.encode_to_vec());
        assert_eq!(info.as_ref().map(|i| i.params), Ok(16 * 27 + 16));
        assert_eq!(
            info.as_ref().ok().and_then(|i| i.metadata("names")),
            Some("{0: 'a'}")
        );
        assert!(read(b"\xff\xff garbage").is_err());
    }
}
