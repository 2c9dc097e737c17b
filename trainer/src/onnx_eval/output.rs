//! What an evaluation gives back: the models, the samples, what was left
//! out, and each jitter level's predictions.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use super::session::OnnxModel;
use crate::dataset::{DropCounts, LabelledBox, Split};
use crate::eval::Predictions;
use crate::train::SpanMode;

/// Something left out of the evaluation under `--lenient`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Skip {
    pub path: PathBuf,
    /// The line, for a skipped label or metadata line.
    pub line: Option<u64>,
    pub reason: String,
    /// Samples lost with it (a frame's drones; 0 for a line).
    pub samples: usize,
}

/// One jitter level's predictions, the pinhole first when it is scored.
#[derive(Debug, Clone, PartialEq)]
pub struct Level {
    pub box_noise: f64,
    pub predictions: Vec<Predictions>,
}

/// Everything `onnx_eval::evaluate` found.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOutput {
    pub root: PathBuf,
    pub split: Split,
    pub seed: u64,
    /// The ONNX models, in row order after the pinhole.
    pub models: Vec<ModelInfo>,
    /// The evaluated samples, in prediction order.
    pub samples: Vec<LabelledBox>,
    pub frames: usize,
    pub skipped: Vec<Skip>,
    /// The reader's drops on this split (NaN distances, missing labels…).
    pub drops: DropCounts,
    /// The pinhole's span, when it was scored (its span for samples
    /// without one of their own under `--span`).
    pub span_m: Option<f64>,
    /// Which span the answers used, and how many samples fell back.
    pub span: SpanReport,
    pub levels: Vec<Level>,
}

/// `eval --span`: which span the samples were answered with, over the
/// evaluated samples.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SpanReport {
    pub mode: SpanMode,
    pub class_table: Option<PathBuf>,
    /// Samples answered with their own (`sample`) or their class's span.
    pub spanned: usize,
    /// Samples answered with each model's own prior (and the pinhole's
    /// default span), for want of one: the three counts below.
    pub fell_back: usize,
    pub no_class: usize,
    /// By class name: classes the class table does not have.
    pub unknown_class: BTreeMap<String, usize>,
    pub no_span_m: usize,
    /// Labels of the models that declare no span, left unchanged.
    pub unchanged: Vec<String>,
}

/// The model facts recorded in `summary.json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ModelInfo {
    pub label: String,
    pub path: PathBuf,
    pub name: String,
    pub version: String,
    pub architecture: String,
    pub input_size: u32,
    pub box_features: &'static str,
    pub log_var: bool,
}

impl ModelInfo {
    pub(super) fn of(m: &OnnxModel, label: &str) -> Self {
        Self {
            label: label.to_owned(),
            path: m.path.clone(),
            name: m.contract.name.clone(),
            version: m.contract.version.clone(),
            architecture: m.contract.architecture.clone(),
            input_size: m.contract.input_size,
            box_features: m.contract.box_features.name(),
            log_var: m.signature.has_log_var,
        }
    }
}
