//! What we read from an ONNX file ourselves, with `prost`: the parameter count (initializers)
//! and the metadata properties (ultralytics' `names`, `imgsz`), the same for every backend
//! (tract's `ort` API has no metadata call). Only the fields needed are declared
//! (ModelProto.graph = 7 and metadata_props = 14, GraphProto.initializer = 5, TensorProto.dims
//! = 1 and data_type = 2, StringStringEntryProto key = 1 and value = 2); prost skips the rest.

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
    /// Elements of all floating-point initializers. For an ultralytics export this is the fused
    /// network's weights plus the head's anchor-point and stride constants (3 x N values).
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

/// Reads the parameter count and metadata of an ONNX model's bytes.
pub fn read(model: &[u8]) -> Result<OnnxInfo, String> {
    let model = ModelProto::decode(model).map_err(|e| format!("not an ONNX model: {e}"))?;
    let graph = model.graph.ok_or("the ONNX model has no graph")?;
    let params = graph
        .initializer
        .iter()
        .filter(|t| t.data_type.is_some_and(|d| FLOAT_TYPES.contains(&d)))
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

    #[test]
    fn dimensions_that_overflow_saturate() {
        let model = ModelProto {
            metadata_props: Vec::new(),
            graph: Some(GraphProto {
                initializer: vec![
                    TensorProto {
                        dims: vec![i64::MAX, i64::MAX],
                        data_type: Some(1),
                    };
                    2
                ],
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
        let info = read(&model.encode_to_vec());
        assert_eq!(info.as_ref().map(|i| i.params), Ok(16 * 27 + 16));
        assert_eq!(
            info.as_ref().ok().and_then(|i| i.metadata("names")),
            Some("{0: 'a'}")
        );
        assert!(read(b"\xff\xff garbage").is_err());
    }
}
