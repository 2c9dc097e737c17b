//! The model contract: what an ONNX file must look like for the server to
//! serve it, written once here so the trainer's exporter and the server's
//! loader cannot disagree.
//!
//! Inputs: `crop` f32 `[N, 3, S, S]` (normalised crops, see [`crate::crop`])
//! and `bbox` f32 `[N, F]` (box features, see [`crate::features`]).
//! Outputs: `range_ft` f32 `[N, 1]` and optionally `log_var` f32 `[N, 1]`
//! (log of the range variance in ft²). `N` may be dynamic.
//! Metadata: the `dronedar.*` keys in [`keys`].

use std::collections::BTreeMap;

use crate::error::{Error, Result};
use crate::features::BoxFeatureSet;
use crate::span::{ClassRatios, PROPORTIONAL, SpanPrior, check_span, check_spread};
use crate::units::RangeUnit;

/// Name of the crop input.
pub const INPUT_CROP: &str = "crop";
/// Name of the box feature input.
pub const INPUT_BBOX: &str = "bbox";
/// Name of the range output.
pub const OUTPUT_RANGE: &str = "range_ft";
/// Name of the optional log-variance output.
pub const OUTPUT_LOG_VAR: &str = "log_var";

/// `log_var` values are honoured within this range (σ from 0.007 ft to
/// 2.7·10⁵ ft) and clamped beyond it, by the trainer's loss and evaluation
/// and by the server alike, so one wild output means the same σ everywhere.
pub const LOG_VAR_MIN: f32 = -10.0;
pub const LOG_VAR_MAX: f32 = 25.0;

/// The range variance in ft² that one `log_var` output stands for; `None`
/// for NaN (a broken model output is no variance at all).
pub fn range_variance_ft2(log_var: f32) -> Option<f32> {
    (!log_var.is_nan()).then(|| log_var.clamp(LOG_VAR_MIN, LOG_VAR_MAX).exp())
}

/// Optional member of the `dronedar.training` JSON: the span of range
/// labels the model was trained on, `"range_ft": {"min": 15.0, "max": 660.0}`
/// (ft, 0 < min < max, finite). The server treats an answer far outside it
/// as no answer, so an exporter that knows its labels should write it.
pub const TRAINING_RANGE_FT: &str = "range_ft";

/// The `range_ft` span of a training summary; `Ok(None)` when absent.
fn training_range_ft(
    summary: &serde_json::Value,
) -> std::result::Result<Option<(f64, f64)>, String> {
    let Some(r) = summary.get(TRAINING_RANGE_FT) else {
        return Ok(None);
    };
    let bound = |k: &str| r.get(k).and_then(serde_json::Value::as_f64);
    match (bound("min"), bound("max")) {
        (Some(lo), Some(hi)) if lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi => {
            Ok(Some((lo, hi)))
        }
        _ => Err(format!(
            "{TRAINING_RANGE_FT} must be {{\"min\": a, \"max\": b}} with finite 0 < a < b (got {r})"
        )),
    }
}

/// Version of this contract, stored in `dronedar.contract`.
pub const CONTRACT_VERSION: u32 = 1;

/// Identifies the preprocessing of [`crate::crop`] (Pillow-style rounded
/// crop clamped to the frame, antialiased bilinear stretch, ImageNet
/// normalisation). A model trained with other preprocessing must say so
/// with another id and will be refused rather than served wrongly.
pub const PREPROCESSING: &str = "pillow-crop-clamp/bilinear-aa/imagenet";

/// Smallest crop size accepted (ResNet's five stride-2 stages need ≥ 32;
/// the trainer's smallest supported size is 64).
pub const MIN_INPUT_SIZE: u32 = 32;
/// Largest crop size accepted.
pub const MAX_INPUT_SIZE: u32 = 2048;

/// Metadata keys (ONNX `metadata_props`).
pub mod keys {
    pub const CONTRACT: &str = "dronedar.contract";
    pub const NAME: &str = "dronedar.name";
    pub const VERSION: &str = "dronedar.version";
    pub const ARCHITECTURE: &str = "dronedar.architecture";
    pub const INPUT_SIZE: &str = "dronedar.input_size";
    pub const BOX_FEATURES: &str = "dronedar.box_features";
    pub const OUTPUT_UNIT: &str = "dronedar.output_unit";
    pub const PREPROCESSING: &str = "dronedar.preprocessing";
    /// JSON training summary; optional.
    pub const TRAINING: &str = "dronedar.training";
    /// How the target's span enters the answer (`"proportional"`, see
    /// [`crate::span`]); absent for models that take no span.
    pub const SPAN: &str = "dronedar.span";
    /// The span every answer assumes, metres; required with [`SPAN`].
    pub const SPAN_PRIOR_M: &str = "dronedar.span_prior_m";
    /// σ of ln span an answer at the prior carries; optional with
    /// [`SPAN`], 0 when absent (see [`crate::span::SpanPrior::spread`]).
    pub const SPAN_PRIOR_SPREAD: &str = "dronedar.span_prior_spread";
    /// The model's ratio per airframe class, a JSON object of class name →
    /// ratio ([`crate::span::ClassRatios`]); optional, only with [`SPAN`].
    pub const CLASS_RATIOS: &str = "dronedar.class_ratios";
}

/// What a model declares about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelContract {
    pub name: String,
    pub version: String,
    pub architecture: String,
    pub input_size: u32,
    pub box_features: BoxFeatureSet,
    pub output_unit: RangeUnit,
    /// JSON text; `None` when the file has no summary.
    pub training: Option<String>,
    /// Whether a known span rescales the answer, and the span it assumes.
    pub span: Option<SpanPrior>,
    /// How a known class rescales the answer; empty when the model
    /// declares no ratios (always, for a model without `span`).
    pub class_ratios: ClassRatios,
}

/// Element type of a tensor as far as the contract cares.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ElemType {
    F32,
    /// Any other type, by name, for the error message.
    Other(String),
}

/// A graph input or output: name, element type, and dims (`None` = dynamic).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TensorInfo {
    pub name: String,
    pub elem: ElemType,
    pub dims: Vec<Option<i64>>,
}

/// What the signature check learned about the outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Signature {
    pub has_log_var: bool,
}

fn required<'a>(meta: &'a BTreeMap<String, String>, key: &'static str) -> Result<&'a str> {
    meta.get(key)
        .map(String::as_str)
        .ok_or(Error::MissingMetadata { key })
}

fn invalid(key: &'static str, value: &str, reason: impl Into<String>) -> Error {
    Error::InvalidMetadata {
        key,
        value: value.to_owned(),
        reason: reason.into(),
    }
}

/// `dronedar.span` and `dronedar.span_prior_m`: both or neither, and
/// `dronedar.span_prior_spread` only with them.
fn span_prior(meta: &BTreeMap<String, String>) -> Result<Option<SpanPrior>> {
    let Some(mode) = meta.get(keys::SPAN) else {
        for key in [
            keys::SPAN_PRIOR_M,
            keys::SPAN_PRIOR_SPREAD,
            keys::CLASS_RATIOS,
        ] {
            if let Some(v) = meta.get(key) {
                return Err(invalid(key, v, format!("given without {}", keys::SPAN)));
            }
        }
        return Ok(None);
    };
    if mode != PROPORTIONAL {
        return Err(invalid(
            keys::SPAN,
            mode,
            format!("this build knows only {PROPORTIONAL:?}"),
        ));
    }
    let text = required(meta, keys::SPAN_PRIOR_M)?;
    let prior_m = text
        .parse::<f64>()
        .map_err(|_| invalid(keys::SPAN_PRIOR_M, text, "not a number"))
        .and_then(|v| check_span(v).map_err(|e| invalid(keys::SPAN_PRIOR_M, text, e)))?;
    let spread = match meta.get(keys::SPAN_PRIOR_SPREAD) {
        None => 0.0,
        Some(text) => text
            .parse::<f64>()
            .map_err(|_| invalid(keys::SPAN_PRIOR_SPREAD, text, "not a number"))
            .and_then(|v| check_spread(v).map_err(|e| invalid(keys::SPAN_PRIOR_SPREAD, text, e)))?,
    };
    Ok(Some(SpanPrior { prior_m, spread }))
}

impl ModelContract {
    /// Parses and validates the `dronedar.*` metadata; errors name the key.
    pub fn from_metadata(meta: &BTreeMap<String, String>) -> Result<Self> {
        let contract = required(meta, keys::CONTRACT)?;
        if contract != CONTRACT_VERSION.to_string() {
            return Err(invalid(
                keys::CONTRACT,
                contract,
                format!("this build serves contract version {CONTRACT_VERSION}"),
            ));
        }
        let pre = required(meta, keys::PREPROCESSING)?;
        if pre != PREPROCESSING {
            return Err(invalid(
                keys::PREPROCESSING,
                pre,
                format!("this build implements {PREPROCESSING:?}"),
            ));
        }
        let non_empty = |key: &'static str| -> Result<String> {
            let v = required(meta, key)?;
            if v.trim().is_empty() {
                return Err(invalid(key, v, "must not be empty"));
            }
            Ok(v.to_owned())
        };
        let size_text = required(meta, keys::INPUT_SIZE)?;
        let input_size: u32 = size_text
            .parse()
            .map_err(|_| invalid(keys::INPUT_SIZE, size_text, "not a whole number"))?;
        if !(MIN_INPUT_SIZE..=MAX_INPUT_SIZE).contains(&input_size) {
            return Err(invalid(
                keys::INPUT_SIZE,
                size_text,
                format!("must be within {MIN_INPUT_SIZE}..={MAX_INPUT_SIZE}"),
            ));
        }
        let set_name = required(meta, keys::BOX_FEATURES)?;
        let box_features = BoxFeatureSet::from_name(set_name)
            .map_err(|e| invalid(keys::BOX_FEATURES, set_name, e.to_string()))?;
        let unit_name = required(meta, keys::OUTPUT_UNIT)?;
        let output_unit = RangeUnit::from_name(unit_name)
            .ok_or_else(|| invalid(keys::OUTPUT_UNIT, unit_name, "expected \"ft\""))?;
        let training = match meta.get(keys::TRAINING) {
            None => None,
            Some(text) => {
                let summary = serde_json::from_str::<serde_json::Value>(text)
                    .map_err(|e| invalid(keys::TRAINING, text, format!("not JSON: {e}")))?;
                training_range_ft(&summary).map_err(|e| invalid(keys::TRAINING, text, e))?;
                Some(text.clone())
            }
        };
        let span = span_prior(meta)?;
        let class_ratios = match meta.get(keys::CLASS_RATIOS) {
            None => ClassRatios::default(),
            Some(text) => {
                ClassRatios::from_json(text).map_err(|e| invalid(keys::CLASS_RATIOS, text, e))?
            }
        };
        Ok(Self {
            name: non_empty(keys::NAME)?,
            version: non_empty(keys::VERSION)?,
            architecture: non_empty(keys::ARCHITECTURE)?,
            input_size,
            box_features,
            output_unit,
            training,
            span,
            class_ratios,
        })
    }

    /// The span of range labels the model was trained on (ft), when its
    /// training summary records one (see [`TRAINING_RANGE_FT`]).
    pub fn training_range_ft(&self) -> Option<(f64, f64)> {
        let summary = serde_json::from_str(self.training.as_deref()?).ok()?;
        training_range_ft(&summary).ok().flatten()
    }

    /// The metadata entries that declare this contract (for the exporter).
    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        let mut put = |k: &str, v: String| {
            m.insert(k.to_owned(), v);
        };
        put(keys::CONTRACT, CONTRACT_VERSION.to_string());
        put(keys::PREPROCESSING, PREPROCESSING.to_owned());
        put(keys::NAME, self.name.clone());
        put(keys::VERSION, self.version.clone());
        put(keys::ARCHITECTURE, self.architecture.clone());
        put(keys::INPUT_SIZE, self.input_size.to_string());
        put(keys::BOX_FEATURES, self.box_features.name().to_owned());
        put(keys::OUTPUT_UNIT, self.output_unit.name().to_owned());
        if let Some(t) = &self.training {
            put(keys::TRAINING, t.clone());
        }
        if let Some(s) = self.span {
            put(keys::SPAN, PROPORTIONAL.to_owned());
            put(keys::SPAN_PRIOR_M, s.prior_m.to_string());
            if s.spread > 0.0 {
                put(keys::SPAN_PRIOR_SPREAD, s.spread.to_string());
            }
            if !self.class_ratios.is_empty() {
                put(keys::CLASS_RATIOS, self.class_ratios.to_json());
            }
        }
        m
    }

    /// The input signature this contract requires.
    pub fn expected_inputs(&self) -> [TensorInfo; 2] {
        let s = i64::from(self.input_size);
        [
            TensorInfo {
                name: INPUT_CROP.into(),
                elem: ElemType::F32,
                dims: vec![None, Some(3), Some(s), Some(s)],
            },
            TensorInfo {
                name: INPUT_BBOX.into(),
                elem: ElemType::F32,
                dims: vec![None, Some(self.box_features.dim() as i64)],
            },
        ]
    }

    /// Checks a model's graph inputs and outputs against the contract.
    pub fn validate_signature(
        &self,
        inputs: &[TensorInfo],
        outputs: &[TensorInfo],
    ) -> Result<Signature> {
        let expected = self.expected_inputs();
        for want in &expected {
            let got = inputs
                .iter()
                .find(|t| t.name == want.name)
                .ok_or_else(|| Error::Signature(format!("input {:?} is missing", want.name)))?;
            check_tensor("input", got, &want.dims)?;
        }
        if let Some(extra) = inputs
            .iter()
            .find(|t| t.name != INPUT_CROP && t.name != INPUT_BBOX)
        {
            return Err(Error::Signature(format!(
                "unexpected input {:?}; only {INPUT_CROP:?} and {INPUT_BBOX:?} are fed",
                extra.name
            )));
        }
        let per_sample = [None, Some(1)];
        let range = outputs
            .iter()
            .find(|t| t.name == OUTPUT_RANGE)
            .ok_or_else(|| Error::Signature(format!("output {OUTPUT_RANGE:?} is missing")))?;
        check_tensor("output", range, &per_sample)?;
        let log_var = outputs.iter().find(|t| t.name == OUTPUT_LOG_VAR);
        if let Some(lv) = log_var {
            check_tensor("output", lv, &per_sample)?;
        }
        if let Some(extra) = outputs
            .iter()
            .find(|t| t.name != OUTPUT_RANGE && t.name != OUTPUT_LOG_VAR)
        {
            return Err(Error::Signature(format!(
                "unexpected output {:?}; outputs are {OUTPUT_RANGE:?} and optionally {OUTPUT_LOG_VAR:?}",
                extra.name
            )));
        }
        Ok(Signature {
            has_log_var: log_var.is_some(),
        })
    }
}

/// `want` dims: `None` = any (dynamic allowed), `Some(n)` = must be `n` or dynamic.
fn check_tensor(kind: &str, got: &TensorInfo, want: &[Option<i64>]) -> Result<()> {
    if got.elem != ElemType::F32 {
        return Err(Error::Signature(format!(
            "{kind} {:?} has element type {:?}, expected f32",
            got.name, got.elem
        )));
    }
    let shape_ok = got.dims.len() == want.len()
        && got.dims.iter().zip(want).all(|(g, w)| match (g, w) {
            (Some(g), Some(w)) => g == w,
            _ => true,
        });
    if !shape_ok {
        return Err(Error::Signature(format!(
            "{kind} {:?} has shape {}, expected {}",
            got.name,
            fmt_dims(&got.dims),
            fmt_dims(want)
        )));
    }
    Ok(())
}

fn fmt_dims(dims: &[Option<i64>]) -> String {
    let parts: Vec<String> = dims
        .iter()
        .map(|d| d.map_or_else(|| "N".to_owned(), |v| v.to_string()))
        .collect();
    format!("[{}]", parts.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_var_becomes_a_clamped_variance_and_nan_none() {
        assert_eq!(range_variance_ft2(0.0), Some(1.0));
        assert_eq!(range_variance_ft2(f32::INFINITY), Some(LOG_VAR_MAX.exp()));
        assert_eq!(range_variance_ft2(-1e30), Some(LOG_VAR_MIN.exp()));
        assert_eq!(range_variance_ft2(f32::NAN), None);
    }

    fn contract() -> ModelContract {
        ModelContract {
            name: "dronedar-test".into(),
            version: "0.1.0".into(),
            architecture: "dronedar-resnet18".into(),
            input_size: 220,
            box_features: BoxFeatureSet::WhAreaAspect,
            output_unit: RangeUnit::Feet,
            training: Some(r#"{"dataset":"synthetic"}"#.into()),
            span: Some(SpanPrior {
                prior_m: 0.35,
                spread: 0.3,
            }),
            class_ratios: ClassRatios::default(),
        }
    }

    #[test]
    fn class_ratios_round_trip_and_need_a_span_and_plausible_values() {
        let with = ModelContract {
            class_ratios: ClassRatios::from_json(r#"{"quad": 1.04, "fixed-wing": 0.92}"#).unwrap(),
            ..contract()
        };
        let meta = with.to_metadata();
        assert_eq!(ModelContract::from_metadata(&meta).unwrap(), with);
        assert!(!contract().to_metadata().contains_key(keys::CLASS_RATIOS));
        let mut m = meta.clone();
        m.insert(keys::CLASS_RATIOS.into(), r#"{"quad": 3.0}"#.into());
        let e = ModelContract::from_metadata(&m).unwrap_err().to_string();
        assert!(
            e.contains(keys::CLASS_RATIOS) && e.contains("0.5..=2"),
            "{e}"
        );
        let mut m = meta;
        m.remove(keys::SPAN);
        m.remove(keys::SPAN_PRIOR_M);
        m.remove(keys::SPAN_PRIOR_SPREAD);
        let e = ModelContract::from_metadata(&m).unwrap_err().to_string();
        assert!(
            e.contains(keys::CLASS_RATIOS) && e.contains("without"),
            "{e}"
        );
    }

    #[test]
    fn a_span_prior_needs_both_keys_and_a_plausible_span() {
        let full = contract().to_metadata();
        assert_eq!(
            ModelContract::from_metadata(&full).unwrap().span,
            contract().span
        );
        let mut m = full.clone();
        m.remove(keys::SPAN_PRIOR_SPREAD);
        assert_eq!(
            ModelContract::from_metadata(&m).unwrap().span,
            Some(SpanPrior::new(0.35)),
            "no spread key: 0"
        );
        assert!(
            !ModelContract {
                span: Some(SpanPrior::new(0.35)),
                ..contract()
            }
            .to_metadata()
            .contains_key(keys::SPAN_PRIOR_SPREAD)
        );
        m.remove(keys::SPAN);
        m.remove(keys::SPAN_PRIOR_M);
        assert_eq!(ModelContract::from_metadata(&m).unwrap().span, None);
        let mut m = full.clone();
        m.remove(keys::SPAN);
        m.remove(keys::SPAN_PRIOR_M);
        let e = ModelContract::from_metadata(&m).unwrap_err().to_string();
        assert!(
            e.contains(keys::SPAN_PRIOR_SPREAD) && e.contains("without"),
            "{e}"
        );
        let mut m = full.clone();
        m.remove(keys::SPAN_PRIOR_M);
        assert_eq!(
            ModelContract::from_metadata(&m).unwrap_err(),
            Error::MissingMetadata {
                key: keys::SPAN_PRIOR_M
            }
        );
        let mut m = full.clone();
        m.remove(keys::SPAN);
        let e = ModelContract::from_metadata(&m).unwrap_err().to_string();
        assert!(
            e.contains(keys::SPAN_PRIOR_M) && e.contains("without"),
            "{e}"
        );
        for (key, value, says) in [
            (keys::SPAN, "log", "proportional"),
            (keys::SPAN_PRIOR_M, "big", "not a number"),
            (keys::SPAN_PRIOR_M, "0", "0.05..=50 m"),
            (keys::SPAN_PRIOR_M, "NaN", "finite"),
            (keys::SPAN_PRIOR_SPREAD, "wide", "not a number"),
            (keys::SPAN_PRIOR_SPREAD, "1.5", "0..=1"),
            (keys::SPAN_PRIOR_SPREAD, "-0.1", "0..=1"),
        ] {
            let mut m = full.clone();
            m.insert(key.into(), value.into());
            let e = ModelContract::from_metadata(&m).unwrap_err().to_string();
            assert!(e.contains(key) && e.contains(says), "{e}");
        }
    }

    fn t(name: &str, dims: &[Option<i64>]) -> TensorInfo {
        TensorInfo {
            name: name.into(),
            elem: ElemType::F32,
            dims: dims.to_vec(),
        }
    }

    #[test]
    fn training_range_is_read_and_checked() {
        let mut c = contract();
        assert_eq!(c.training_range_ft(), None);
        c.training = Some(r#"{"range_ft":{"min":15.0,"max":660.0}}"#.into());
        assert_eq!(c.training_range_ft(), Some((15.0, 660.0)));
        for bad in [
            r#"{"range_ft":{"min":0,"max":660}}"#,
            r#"{"range_ft":{"min":700,"max":660}}"#,
            r#"{"range_ft":[1,2]}"#,
        ] {
            let mut m = c.to_metadata();
            m.insert(keys::TRAINING.into(), bad.into());
            let err = ModelContract::from_metadata(&m).unwrap_err().to_string();
            assert!(err.contains("range_ft"), "{err}");
        }
    }

    #[test]
    fn metadata_round_trips() {
        let c = contract();
        assert_eq!(ModelContract::from_metadata(&c.to_metadata()), Ok(c));
    }

    #[test]
    fn every_required_key_is_named_when_missing() {
        let full = contract().to_metadata();
        for key in [
            keys::CONTRACT,
            keys::PREPROCESSING,
            keys::NAME,
            keys::VERSION,
            keys::ARCHITECTURE,
            keys::INPUT_SIZE,
            keys::BOX_FEATURES,
            keys::OUTPUT_UNIT,
        ] {
            let mut m = full.clone();
            m.remove(key);
            let err = ModelContract::from_metadata(&m).unwrap_err();
            assert_eq!(err, Error::MissingMetadata { key });
            assert!(err.to_string().contains(key));
        }
        let mut m = full;
        m.remove(keys::TRAINING);
        assert_eq!(ModelContract::from_metadata(&m).unwrap().training, None);
    }

    #[test]
    fn invalid_values_name_the_key() {
        for (key, value) in [
            (keys::CONTRACT, "2"),
            (keys::PREPROCESSING, "letterbox"),
            (keys::INPUT_SIZE, "big"),
            (keys::INPUT_SIZE, "8"),
            (keys::BOX_FEATURES, "xywh"),
            (keys::OUTPUT_UNIT, "m"),
            (keys::TRAINING, "{not json"),
            (keys::NAME, " "),
        ] {
            let mut m = contract().to_metadata();
            m.insert(key.into(), value.into());
            match ModelContract::from_metadata(&m) {
                Err(Error::InvalidMetadata { key: k, .. }) => assert_eq!(k, key),
                other => panic!("{key}={value}: {other:?}"),
            }
        }
    }

    #[test]
    fn signature_accepts_dynamic_and_fixed_batch() {
        let c = contract();
        let ins = [
            t(INPUT_CROP, &[None, Some(3), Some(220), Some(220)]),
            t(INPUT_BBOX, &[Some(8), Some(4)]),
        ];
        let outs = [t(OUTPUT_RANGE, &[None, Some(1)])];
        assert_eq!(
            c.validate_signature(&ins, &outs),
            Ok(Signature { has_log_var: false })
        );
        let outs = [
            t(OUTPUT_RANGE, &[None, Some(1)]),
            t(OUTPUT_LOG_VAR, &[None, Some(1)]),
        ];
        assert_eq!(
            c.validate_signature(&ins, &outs),
            Ok(Signature { has_log_var: true })
        );
    }

    #[test]
    fn signature_violations_are_described() {
        let c = contract();
        let good_in = [
            t(INPUT_CROP, &[None, Some(3), Some(220), Some(220)]),
            t(INPUT_BBOX, &[None, Some(4)]),
        ];
        let good_out = [t(OUTPUT_RANGE, &[None, Some(1)])];
        let cases: Vec<(Vec<TensorInfo>, Vec<TensorInfo>, &str)> = vec![
            (
                vec![good_in[0].clone()],
                good_out.to_vec(),
                "\"bbox\" is missing",
            ),
            (
                vec![
                    t(INPUT_CROP, &[None, Some(3), Some(112), Some(112)]),
                    good_in[1].clone(),
                ],
                good_out.to_vec(),
                "expected [N, 3, 220, 220]",
            ),
            (
                vec![good_in[0].clone(), t(INPUT_BBOX, &[None, Some(6)])],
                good_out.to_vec(),
                "expected [N, 4]",
            ),
            (
                vec![
                    good_in[0].clone(),
                    TensorInfo {
                        elem: ElemType::Other("f16".into()),
                        ..good_in[1].clone()
                    },
                ],
                good_out.to_vec(),
                "expected f32",
            ),
            (good_in.to_vec(), vec![], "\"range_ft\" is missing"),
            (
                good_in.to_vec(),
                vec![t(OUTPUT_RANGE, &[None])],
                "expected [N, 1]",
            ),
            (
                good_in.to_vec(),
                vec![good_out[0].clone(), t("extra", &[None, Some(1)])],
                "unexpected output",
            ),
            (
                vec![good_in[0].clone(), good_in[1].clone(), t("mask", &[None])],
                good_out.to_vec(),
                "unexpected input",
            ),
        ];
        for (ins, outs, needle) in cases {
            let err = c.validate_signature(&ins, &outs).unwrap_err().to_string();
            assert!(err.contains(needle), "{err:?} should contain {needle:?}");
        }
    }
}
