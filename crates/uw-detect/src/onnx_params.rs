//! Parameter count of an ONNX model, read from its initializers with `prost`: only the three
//! fields needed are declared (ModelProto.graph = 7, GraphProto.initializer = 5,
//! TensorProto.dims = 1 and data_type = 2); prost skips every other field.

use prost::Message;

#[derive(Clone, PartialEq, Message)]
struct ModelProto {
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
}

#[derive(Clone, PartialEq, Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, optional, tag = "2")]
    data_type: Option<i32>,
}

/// ONNX `TensorProto.DataType` values of floating-point tensors (FLOAT, FLOAT16, DOUBLE,
/// BFLOAT16): weights. Integer initializers are shapes and indices, not parameters.
const FLOAT_TYPES: [i32; 4] = [1, 10, 11, 16];

/// Elements of all floating-point initializers. For an ultralytics export this is the fused
/// network's weights plus the head's anchor-point and stride constants (3 x N values).
pub fn count(model: &[u8]) -> Result<u64, String> {
    let model = ModelProto::decode(model).map_err(|e| format!("not an ONNX model: {e}"))?;
    let graph = model.graph.ok_or("the ONNX model has no graph")?;
    Ok(graph
        .initializer
        .iter()
        .filter(|t| t.data_type.is_some_and(|d| FLOAT_TYPES.contains(&d)))
        .map(|t| t.dims.iter().map(|&d| d.max(0) as u64).product::<u64>())
        .sum())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_float_initializers_only() {
        let model = ModelProto {
            graph: Some(GraphProto {
                initializer: vec![
                    TensorProto {
                        dims: vec![16, 3, 3, 3],
                        data_type: Some(1),
                    },
                    TensorProto {
                        dims: vec![16],
                        data_type: Some(1),
                    },
                    TensorProto {
                        dims: vec![4],
                        data_type: Some(7),
                    }, // INT64 shape
                ],
            }),
        };
        assert_eq!(count(&model.encode_to_vec()), Ok(16 * 27 + 16));
        assert!(count(b"\xff\xff garbage").is_err());
    }
}
