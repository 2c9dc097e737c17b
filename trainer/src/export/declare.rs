//! `declare-span`: an anchored model exported before models declared their
//! span (the 2.1.0 default among them), given the declaration its graph
//! already implies. Its answer is `exp(ln S − size + correction)` with `S`
//! the initializer `head.anchor.log_span` in ft per radian, so it assumes a
//! target of `exp(log_span)` ft and is proportional to it: that is the span
//! prior `dronedar.span = proportional`, `dronedar.span_prior_m` states.
//!
//! Only the metadata changes. The file is decoded and re-encoded with the
//! project's ONNX subset (`dronedar_core::onnx`), which is lossless for the
//! files this project writes (they were encoded by it); a file that does
//! not re-encode to its own bytes holds something the subset would drop,
//! and is refused rather than rewritten without it.

use dronedar_core::contract::{ModelContract, keys};
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::onnx::{DataType, ModelProto, StringStringEntryProto, inspect, to_bytes};
use dronedar_core::span::{SpanPrior, check_span};
use prost::Message;

use crate::train::span::span_m_of_log;

/// The initializer holding the anchored head's `ln S` (`export::graph`).
pub const LOG_SPAN: &str = "head.anchor.log_span";

/// What [`declare_span`] made.
#[derive(Debug, Clone, PartialEq)]
pub struct Declared {
    /// The rewritten model.
    pub bytes: Vec<u8>,
    /// The span it now declares.
    pub span: SpanPrior,
    /// `ln S` read from the graph (S in ft per radian).
    pub log_span: f32,
    /// The span it declared before, if any.
    pub previous: Option<SpanPrior>,
    pub contract: ModelContract,
}

/// The `ln S` the graph holds: a one-element f32 initializer named
/// [`LOG_SPAN`].
fn read_log_span(model: &ModelProto) -> Result<f32, String> {
    let graph = model.graph.as_ref().ok_or("the model has no graph")?;
    let t = graph
        .initializer
        .iter()
        .find(|t| t.name == LOG_SPAN)
        .ok_or_else(|| {
            format!(
                "no {LOG_SPAN} initializer: not an anchored model exported by this project \
                 (a paper head takes no span)"
            )
        })?;
    if t.data_type != DataType::Float as i32 || t.dims.iter().product::<i64>() != 1 {
        return Err(format!(
            "{LOG_SPAN} is not one f32 (data type {}, dims {:?})",
            t.data_type, t.dims
        ));
    }
    let value = match (&t.raw_data[..], &t.float_data[..]) {
        (raw, []) if raw.len() == 4 => f32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]),
        ([], [v]) => *v,
        _ => return Err(format!("{LOG_SPAN} holds no single f32 value")),
    };
    if !value.is_finite() {
        return Err(format!("{LOG_SPAN} is {value}"));
    }
    Ok(value)
}

/// `bytes` (an exported anchored model) with metadata declaring the span
/// its graph assumes; the error is the reason, without the file's name.
pub fn declare_span(bytes: &[u8]) -> Result<Declared, String> {
    let summary = inspect(bytes).map_err(|e| e.to_string())?;
    let (contract, _) = summary
        .contract()
        .map_err(|e| format!("not a model this project serves: {e}"))?;
    if !contract.architecture.contains("-anchored") {
        return Err(format!(
            "architecture {:?} is not an anchored head, whose answer alone is proportional to \
             a span",
            contract.architecture
        ));
    }
    if contract.box_features != BoxFeatureSet::AngularSize {
        return Err(format!(
            "box features {}: its S is a span only over angles (angular_size); over frame \
             fractions it also holds the lens",
            contract.box_features.name()
        ));
    }
    let mut model = ModelProto::decode(bytes).map_err(|e| e.to_string())?;
    if to_bytes(&model) != bytes {
        return Err(
            "re-encoding it with the project's ONNX subset changes it (it holds fields the \
             subset does not know, so another tool wrote it); refusing to rewrite it without \
             them"
                .into(),
        );
    }
    let log_span = read_log_span(&model)?;
    let prior_m = check_span(span_m_of_log(log_span))
        .map_err(|e| format!("its S = exp({LOG_SPAN}) is no span: {e}"))?;
    // The spread is not in the graph: export measured it over the training
    // spans, so a declaration that has one keeps it.
    let span = SpanPrior {
        prior_m,
        spread: contract.span.map_or(0.0, |s| s.spread),
    };
    let declared = ModelContract {
        span: Some(span),
        ..contract.clone()
    };
    // Every other entry stays as it was, in the exporter's (key) order.
    let mut meta = summary.metadata.clone();
    meta.remove(keys::SPAN);
    meta.remove(keys::SPAN_PRIOR_M);
    meta.remove(keys::SPAN_PRIOR_SPREAD);
    // Class ratios do not depend on the prior: kept as declared.
    meta.remove(keys::CLASS_RATIOS);
    meta.extend(declared.to_metadata());
    model.metadata_props = meta
        .into_iter()
        .map(|(key, value)| StringStringEntryProto { key, value })
        .collect();
    let out = to_bytes(&model);
    let (check, _) = inspect(&out)
        .and_then(|s| s.contract())
        .map_err(|e| format!("the rewritten model fails its own check: {e}"))?;
    if check.class_ratios != contract.class_ratios {
        return Err("the rewritten model lost its class ratios".into());
    }
    if check.span != Some(span) {
        return Err(format!(
            "the rewritten model declares {:?}, not {span:?}",
            check.span
        ));
    }
    Ok(Declared {
        bytes: out,
        span,
        log_span,
        previous: contract.span,
        contract: check,
    })
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use dronedar_core::onnx::tiny_range_model;
    use dronedar_core::units::RangeUnit;

    use super::*;
    use crate::export::export_onnx;
    use crate::model::{Arch, ModelSpec, RangeModel, device};

    fn anchored_contract(span: Option<SpanPrior>) -> ModelContract {
        ModelContract {
            name: "t".into(),
            version: "1".into(),
            architecture: "droneranger-anchored".into(),
            input_size: 64,
            box_features: BoxFeatureSet::AngularSize,
            output_unit: RangeUnit::Feet,
            training: Some("{}".into()),
            span,
            class_ratios: Default::default(),
        }
    }

    /// An exported anchored DroneRanger with `ln S = ln 1.5` and no span
    /// declared, as files were exported before spans were.
    pub(crate) fn undeclared_model() -> Vec<u8> {
        let dev = device();
        let spec = ModelSpec {
            arch: Arch::Ranger,
            input_size: 64,
            box_features: 4,
            gate: true,
            uncertainty: true,
            box_norm: true,
            anchored: true,
            size_blind: false,
            aspect_blind: false,
        };
        let mut model = RangeModel::new(spec, &dev).unwrap();
        model.head = model.head.with_prior(0.9, 1.5f64.ln(), &dev);
        export_onnx(
            &burn::module::Module::valid(&model),
            &anchored_contract(None),
        )
        .unwrap()
    }

    fn proto(bytes: &[u8]) -> ModelProto {
        ModelProto::decode(bytes).unwrap()
    }

    #[test]
    fn the_declaration_is_the_graphs_span_and_only_the_metadata_changes() {
        let before = undeclared_model();
        let d = declare_span(&before).unwrap();
        assert!((d.log_span - 1.5f32.ln()).abs() < 1e-7);
        assert!((d.span.prior_m - 1.5 * 0.3048).abs() < 1e-6, "{:?}", d.span);
        assert_eq!(d.previous, None);
        assert_eq!(d.contract.span, Some(d.span));
        let (a, b) = (proto(&before), proto(&d.bytes));
        assert_eq!(a.graph, b.graph);
        let without_meta = |m: &ModelProto| ModelProto {
            metadata_props: Vec::new(),
            ..m.clone()
        };
        assert_eq!(without_meta(&a), without_meta(&b));
        let meta = |m: &ModelProto| -> BTreeMap<String, String> {
            m.metadata_props
                .iter()
                .map(|e| (e.key.clone(), e.value.clone()))
                .collect()
        };
        let (mut ma, mb) = (meta(&a), meta(&b));
        ma.insert(keys::SPAN.into(), "proportional".into());
        ma.insert(keys::SPAN_PRIOR_M.into(), d.span.prior_m.to_string());
        assert_eq!(ma, mb);
        // Declaring again changes nothing.
        let again = declare_span(&d.bytes).unwrap();
        assert_eq!(again.bytes, d.bytes);
        assert_eq!(again.previous, Some(d.span));
    }

    #[test]
    fn models_without_a_span_are_refused_with_the_reason() {
        let plain = ModelContract {
            architecture: "dronedar-resnet18".into(),
            ..anchored_contract(None)
        };
        let paper = tiny_range_model(&plain, &[0.0; 7], 100.0, None).unwrap();
        let e = declare_span(&paper).unwrap_err();
        assert!(e.contains("not an anchored head"), "{e}");
        // Named anchored, but with no anchor in its graph.
        let fake = tiny_range_model(&anchored_contract(None), &[0.0; 7], 100.0, None).unwrap();
        let e = declare_span(&fake).unwrap_err();
        assert!(e.contains("no head.anchor.log_span initializer"), "{e}");
        let flat = ModelContract {
            box_features: BoxFeatureSet::WhAreaAspect,
            ..anchored_contract(None)
        };
        let fake = tiny_range_model(&flat, &[0.0; 7], 100.0, None).unwrap();
        let e = declare_span(&fake).unwrap_err();
        assert!(e.contains("angular_size"), "{e}");
        let e = declare_span(b"junk").unwrap_err();
        assert!(!e.is_empty());
        // A field outside the subset (here an unknown one appended) would
        // be lost by rewriting: refused.
        let mut extra = undeclared_model();
        extra.extend_from_slice(&[0xf8, 0x06, 0x01]);
        let e = declare_span(&extra).unwrap_err();
        assert!(e.contains("re-encoding it"), "{e}");
    }
}
