//! Reading and writing ONNX files with the project's own protobuf subset
//! (`proto/onnx/onnx.proto`).
//!
//! Hand-written because no maintained Rust crate provides ONNX types on a
//! current prost without extra toolchains; the subset covers what the
//! exporter writes and what the contract check reads. [`GraphBuilder`] is the
//! one writer: the trainer emits its layers through it and tests build small
//! models with it.

use std::collections::BTreeMap;

use prost::Message;

use crate::contract::{ElemType, ModelContract, Signature, TensorInfo};
use crate::error::{Error, Result};

/// Generated protobuf types.
#[allow(clippy::all, missing_docs)]
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

pub use proto::{
    AttributeProto, DataType, GraphProto, ModelProto, NodeProto, OperatorSetIdProto,
    StringStringEntryProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto,
};

/// IR version written (IR 8 = ONNX 1.10+, what opset 17 requires at least).
pub const IR_VERSION: i64 = 8;
/// Default-domain opset written.
pub const OPSET: i64 = 17;

/// What a model file says about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSummary {
    pub ir_version: i64,
    pub opset: Option<i64>,
    pub metadata: BTreeMap<String, String>,
    pub inputs: Vec<TensorInfo>,
    pub outputs: Vec<TensorInfo>,
}

impl ModelSummary {
    /// Validates metadata and signature against the contract.
    pub fn contract(&self) -> Result<(ModelContract, Signature)> {
        let contract = ModelContract::from_metadata(&self.metadata)?;
        let sig = contract.validate_signature(&self.inputs, &self.outputs)?;
        Ok((contract, sig))
    }
}

/// Decodes an ONNX file's header parts: metadata and graph signature.
/// Graph inputs that are also initializers (old exporters list weights as
/// inputs) are not counted as inputs.
pub fn inspect(bytes: &[u8]) -> Result<ModelSummary> {
    let model = ModelProto::decode(bytes).map_err(|e| Error::Onnx(e.to_string()))?;
    let graph = model
        .graph
        .as_ref()
        .ok_or_else(|| Error::Onnx("the model has no graph".into()))?;
    if graph.node.is_empty() {
        return Err(Error::Onnx("the graph has no nodes".into()));
    }
    let weights: std::collections::HashSet<&str> =
        graph.initializer.iter().map(|t| t.name.as_str()).collect();
    let inputs = graph
        .input
        .iter()
        .filter(|v| !weights.contains(v.name.as_str()))
        .map(tensor_info)
        .collect();
    let outputs = graph.output.iter().map(tensor_info).collect();
    let metadata = model
        .metadata_props
        .iter()
        .map(|e| (e.key.clone(), e.value.clone()))
        .collect();
    let opset = model
        .opset_import
        .iter()
        .find(|o| o.domain.is_empty() || o.domain == "ai.onnx")
        .map(|o| o.version);
    Ok(ModelSummary {
        ir_version: model.ir_version,
        opset,
        metadata,
        inputs,
        outputs,
    })
}

fn tensor_info(v: &ValueInfoProto) -> TensorInfo {
    use proto::tensor_shape_proto::dimension::Value as Dim;
    use proto::type_proto::Value as Ty;
    let (elem, dims) = match v.r#type.as_ref().and_then(|t| t.value.as_ref()) {
        Some(Ty::TensorType(t)) => {
            let elem = if t.elem_type == DataType::Float as i32 {
                ElemType::F32
            } else {
                ElemType::Other(DataType::try_from(t.elem_type).map_or_else(
                    |_| format!("type {}", t.elem_type),
                    |d| d.as_str_name().to_owned(),
                ))
            };
            let dims = t
                .shape
                .as_ref()
                .map(|s| {
                    s.dim
                        .iter()
                        .map(|d| match d.value {
                            Some(Dim::DimValue(n)) => Some(n),
                            _ => None,
                        })
                        .collect()
                })
                .unwrap_or_default();
            (elem, dims)
        }
        None => (ElemType::Other("not a tensor".into()), Vec::new()),
    };
    TensorInfo {
        name: v.name.clone(),
        elem,
        dims,
    }
}

/// A dimension for graph inputs/outputs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Dim {
    Fixed(i64),
    /// A symbolic dimension such as `"N"` for the batch.
    Dynamic(String),
}

/// Builds an ONNX graph node by node. Names of intermediate values are the
/// caller's; [`GraphBuilder::fresh`] makes unique ones.
#[derive(Debug, Default)]
pub struct GraphBuilder {
    graph: GraphProto,
    counter: usize,
}

impl GraphBuilder {
    pub fn new(name: &str) -> Self {
        Self {
            graph: GraphProto {
                name: name.to_owned(),
                ..Default::default()
            },
            counter: 0,
        }
    }

    /// A unique value name with the given prefix.
    pub fn fresh(&mut self, prefix: &str) -> String {
        self.counter += 1;
        format!("{prefix}_{}", self.counter)
    }

    fn value_info(name: &str, dims: &[Dim]) -> ValueInfoProto {
        use proto::tensor_shape_proto::{Dimension, dimension::Value};
        ValueInfoProto {
            name: name.to_owned(),
            r#type: Some(TypeProto {
                value: Some(proto::type_proto::Value::TensorType(
                    proto::type_proto::Tensor {
                        elem_type: DataType::Float as i32,
                        shape: Some(TensorShapeProto {
                            dim: dims
                                .iter()
                                .map(|d| Dimension {
                                    value: Some(match d {
                                        Dim::Fixed(n) => Value::DimValue(*n),
                                        Dim::Dynamic(s) => Value::DimParam(s.clone()),
                                    }),
                                    denotation: String::new(),
                                })
                                .collect(),
                        }),
                    },
                )),
                denotation: String::new(),
            }),
            doc_string: String::new(),
        }
    }

    /// Declares an f32 graph input.
    pub fn input(&mut self, name: &str, dims: &[Dim]) {
        self.graph.input.push(Self::value_info(name, dims));
    }

    /// Declares an f32 graph output.
    pub fn output(&mut self, name: &str, dims: &[Dim]) {
        self.graph.output.push(Self::value_info(name, dims));
    }

    /// Adds an f32 weight tensor and returns its name.
    pub fn weight(&mut self, name: &str, dims: &[i64], values: &[f32]) -> String {
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.graph.initializer.push(TensorProto {
            dims: dims.to_vec(),
            data_type: DataType::Float as i32,
            name: name.to_owned(),
            raw_data: raw,
            ..Default::default()
        });
        name.to_owned()
    }

    /// Adds an i64 constant tensor (shapes, axes) and returns its name.
    pub fn weight_i64(&mut self, name: &str, dims: &[i64], values: &[i64]) -> String {
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.graph.initializer.push(TensorProto {
            dims: dims.to_vec(),
            data_type: DataType::Int64 as i32,
            name: name.to_owned(),
            raw_data: raw,
            ..Default::default()
        });
        name.to_owned()
    }

    /// Adds a node of the default domain.
    pub fn node(
        &mut self,
        op_type: &str,
        inputs: &[&str],
        outputs: &[&str],
        attributes: Vec<AttributeProto>,
    ) {
        let name = self.fresh(op_type);
        self.graph.node.push(NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: outputs.iter().map(|s| (*s).to_owned()).collect(),
            name,
            op_type: op_type.to_owned(),
            attribute: attributes,
            ..Default::default()
        });
    }

    /// Finishes the model with the given metadata.
    pub fn finish(self, producer: &str, metadata: &BTreeMap<String, String>) -> ModelProto {
        ModelProto {
            ir_version: IR_VERSION,
            producer_name: producer.to_owned(),
            producer_version: env!("CARGO_PKG_VERSION").to_owned(),
            graph: Some(self.graph),
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: OPSET,
            }],
            metadata_props: metadata
                .iter()
                .map(|(k, v)| StringStringEntryProto {
                    key: k.clone(),
                    value: v.clone(),
                })
                .collect(),
            ..Default::default()
        }
    }
}

/// Integer attribute.
pub fn attr_int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: name.to_owned(),
        i: v,
        r#type: proto::attribute_proto::AttributeType::Int as i32,
        ..Default::default()
    }
}

/// Float attribute.
pub fn attr_float(name: &str, v: f32) -> AttributeProto {
    AttributeProto {
        name: name.to_owned(),
        f: v,
        r#type: proto::attribute_proto::AttributeType::Float as i32,
        ..Default::default()
    }
}

/// Integer-list attribute.
pub fn attr_ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.to_owned(),
        ints: v.to_vec(),
        r#type: proto::attribute_proto::AttributeType::Ints as i32,
        ..Default::default()
    }
}

/// Serialises a model.
pub fn to_bytes(model: &ModelProto) -> Vec<u8> {
    model.encode_to_vec()
}

/// A small but complete contract-conforming model, for tests and smoke
/// checks of the serving path: global-average-pool the crop to its 3 channel
/// means, concatenate the box features, and apply one linear layer
/// `range_ft = bias + Σ wᵢ·xᵢ`. Optionally also a constant `log_var`.
pub fn tiny_range_model(
    contract: &ModelContract,
    weights: &[f32],
    bias: f32,
    log_var: Option<f32>,
) -> Result<Vec<u8>> {
    let f = contract.box_features.dim();
    if weights.len() != 3 + f {
        return Err(Error::BufferSize {
            need: 3 + f,
            got: weights.len(),
        });
    }
    let s = i64::from(contract.input_size);
    let n = || Dim::Dynamic("N".into());
    let mut g = GraphBuilder::new("tiny_range_model");
    g.input(
        crate::contract::INPUT_CROP,
        &[n(), Dim::Fixed(3), Dim::Fixed(s), Dim::Fixed(s)],
    );
    g.input(crate::contract::INPUT_BBOX, &[n(), Dim::Fixed(f as i64)]);
    g.output(crate::contract::OUTPUT_RANGE, &[n(), Dim::Fixed(1)]);
    g.node("GlobalAveragePool", &["crop"], &["pooled"], vec![]);
    let shape = g.weight_i64("flat_shape", &[2], &[0, 3]);
    g.node("Reshape", &["pooled", &shape], &["means"], vec![]);
    g.node(
        "Concat",
        &["means", "bbox"],
        &["joined"],
        vec![attr_int("axis", 1)],
    );
    let w = g.weight("w", &[3 + f as i64, 1], weights);
    let b = g.weight("b", &[1], &[bias]);
    g.node(
        "Gemm",
        &["joined", &w, &b],
        &[crate::contract::OUTPUT_RANGE],
        vec![],
    );
    if let Some(lv) = log_var {
        g.output(crate::contract::OUTPUT_LOG_VAR, &[n(), Dim::Fixed(1)]);
        let zero = g.weight("zero_w", &[3 + f as i64, 1], &vec![0.0; 3 + f]);
        let lvb = g.weight("log_var_b", &[1], &[lv]);
        g.node(
            "Gemm",
            &["joined", &zero, &lvb],
            &[crate::contract::OUTPUT_LOG_VAR],
            vec![],
        );
    }
    Ok(to_bytes(
        &g.finish("dronedar-core", &contract.to_metadata()),
    ))
}

/// The pinhole-camera range model as a contract-conforming graph:
/// `range_ft = k / w`, where `w` is the `wh_area_aspect` box width feature
/// (box width ÷ frame width) and `k = span_ft · f_px / frame_width_px =
/// span_ft / (2·tan(hfov/2))`. It ignores the crop: it is the geometric
/// reference that learned models must beat, and a servable stand-in while
/// no trained model is shipped.
pub fn pinhole_range_model(contract: &ModelContract, k_ft: f32) -> Result<Vec<u8>> {
    if contract.box_features != crate::features::BoxFeatureSet::WhAreaAspect {
        return Err(Error::Signature(
            "the pinhole model reads the wh_area_aspect width feature".into(),
        ));
    }
    if !(k_ft.is_finite() && k_ft > 0.0) {
        return Err(Error::Signature(format!(
            "pinhole constant must be > 0, got {k_ft}"
        )));
    }
    let s = i64::from(contract.input_size);
    let n = || Dim::Dynamic("N".into());
    let mut g = GraphBuilder::new("pinhole_range_model");
    g.input(
        crate::contract::INPUT_CROP,
        &[n(), Dim::Fixed(3), Dim::Fixed(s), Dim::Fixed(s)],
    );
    g.input(crate::contract::INPUT_BBOX, &[n(), Dim::Fixed(4)]);
    g.output(crate::contract::OUTPUT_RANGE, &[n(), Dim::Fixed(1)]);
    let idx = g.weight_i64("width_index", &[1], &[0]);
    g.node("Gather", &["bbox", &idx], &["w"], vec![attr_int("axis", 1)]);
    // The epsilon only guards a zero width, which validation already rejects.
    let eps = g.weight("eps", &[1], &[1e-9]);
    g.node("Add", &["w", &eps], &["w_safe"], vec![]);
    let k = g.weight("k_ft", &[1], &[k_ft]);
    g.node(
        "Div",
        &[&k, "w_safe"],
        &[crate::contract::OUTPUT_RANGE],
        vec![],
    );
    Ok(to_bytes(
        &g.finish("dronedar-core", &contract.to_metadata()),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::BoxFeatureSet;
    use crate::units::RangeUnit;

    fn contract() -> ModelContract {
        ModelContract {
            name: "tiny".into(),
            version: "1".into(),
            architecture: "linear-probe".into(),
            input_size: 64,
            box_features: BoxFeatureSet::WhAreaAspect,
            output_unit: RangeUnit::Feet,
            training: None,
            span: None,
            class_ratios: Default::default(),
        }
    }

    #[test]
    fn tiny_model_inspects_and_satisfies_the_contract() {
        let bytes = tiny_range_model(&contract(), &[1.0; 7], 5.0, Some(0.5)).unwrap();
        let s = inspect(&bytes).unwrap();
        assert_eq!(s.ir_version, IR_VERSION);
        assert_eq!(s.opset, Some(OPSET));
        let (c, sig) = s.contract().unwrap();
        assert_eq!(c, contract());
        assert!(sig.has_log_var);
        assert_eq!(s.inputs.len(), 2);
        assert_eq!(s.inputs[0].dims, vec![None, Some(3), Some(64), Some(64)]);
    }

    #[test]
    fn pinhole_model_satisfies_the_contract() {
        let bytes = pinhole_range_model(&contract(), 1.5).unwrap();
        let (c, sig) = inspect(&bytes).unwrap().contract().unwrap();
        assert_eq!(c, contract());
        assert!(!sig.has_log_var);
        assert!(pinhole_range_model(&contract(), 0.0).is_err());
    }

    #[test]
    fn garbage_and_empty_models_are_errors() {
        assert!(matches!(
            inspect(b"definitely not onnx"),
            Err(Error::Onnx(_))
        ));
        let empty = to_bytes(&ModelProto::default());
        assert!(matches!(inspect(&empty), Err(Error::Onnx(_))));
        assert!(tiny_range_model(&contract(), &[1.0; 3], 0.0, None).is_err());
    }

    #[test]
    fn weights_listed_as_inputs_are_not_inputs() {
        let bytes = tiny_range_model(&contract(), &[1.0; 7], 5.0, None).unwrap();
        let mut m = ModelProto::decode(bytes.as_slice()).unwrap();
        let g = m.graph.as_mut().unwrap();
        let w = GraphBuilder::value_info("w", &[Dim::Fixed(7), Dim::Fixed(1)]);
        g.input.push(w);
        let s = inspect(&to_bytes(&m)).unwrap();
        assert_eq!(s.inputs.len(), 2);
        assert!(s.contract().is_ok());
    }
}
