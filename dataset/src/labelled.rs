//! One labelled drone read from disk, and where it came from.

use std::path::PathBuf;

use dronedar_core::geometry::{BoxPx, FrameSize};
use serde::Serialize;

use crate::split::Split;

/// Where a sample came from, enough to find the frame and label again.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
pub struct Provenance {
    pub date: String,
    pub flight: String,
    pub img_name: String,
    /// Index of the drone among the label file's drone lines.
    pub box_index: u32,
}

/// One labelled drone in one frame, as read from disk.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledBox {
    pub split: Split,
    pub image: PathBuf,
    pub frame: FrameSize,
    pub bbox: BoxPx,
    pub range_ft: f32,
    pub provenance: Provenance,
    /// Generator truths, present in synthetic metadata only.
    pub span_m: Option<f64>,
    /// The target's class name (metadata `airframe_class`), where known.
    pub class: Option<String>,
    pub focal_px: Option<f64>,
}
