//! # dronedar-trainer
//!
//! Datasets, training, evaluation and ONNX export of DroneDAR range models.
//! The `dronedar-train` binary (`main.rs`, `cli/`) is a thin command-line
//! layer over this library.
//!
//! * [`dataset`]: the LRDDv3 layout reader (`dronedar-dataset`: labelled
//!   boxes, drop counts, statistics).
//! * [`scoring`]: MAE/RMSE per range regime (`dronedar-dataset`'s).
//! * [`synth`]: a synthetic long-range drone generator writing that layout.
//! * `frame`: a dataset's frames: samples grouped by frame, what box
//!   features may use of one, and decoding one under the one decode limit.
//! * [`prepare`]: decode frames once and cut their crops for the cache.
//! * [`cache`]: the memory-mapped crop cache training reads: its file
//!   format, reader and writer.
//! * [`contact_sheet`]: a PNG of frames and crops across the range spectrum.
//! * [`pinhole`]: the geometric baseline every learned model must beat.
//! * [`calibration`]: ±1σ/±2σ coverage and NLL of the predicted uncertainty.
//! * [`correction_scale`]: how much of an anchored model's image correction
//!   validation off the training distribution says to keep.
//! * [`class_ratio`]: one geometry per airframe class, fitted on the
//!   training split, for the server to apply when the class is known.
//! * [`model`]: ResNet-18/34/50 DroneDAR (gated or not), EfficientNet-Lite0
//!   and DroneRanger in burn; pretrained weights in [`model::init`].
//! * [`train`]: the training loop, losses, run directory and resume,
//!   checkpoints, benchmarks.
//! * [`eval`]: evaluation tables, per-sample predictions, side-by-side
//!   comparison with an error-by-range plot.
//! * [`onnx_eval`]: exported ONNX models through onnxruntime on a dataset
//!   root, the server's preprocessing, with box-jitter sensitivity.
//! * [`ablate`]: the backbone × loss × size × gate grid in one table.
//! * [`export`]: the eval graph as ONNX through `dronedar-core`'s writer.
//! * `error`: the crate's [`Error`].
//!
//! All crops and box features come from `dronedar-core`, the code the
//! server runs, so there is no train/serve skew to debug.

pub mod ablate;
pub mod cache;
pub mod calibration;
pub mod class_ratio;
pub mod contact_sheet;
pub mod correction_scale;
mod frame;
pub use dronedar_dataset as dataset;
pub use dronedar_dataset::scoring;
mod error;
pub mod eval;
pub mod export;
pub mod model;
pub mod onnx_eval;
pub mod pinhole;
pub mod prepare;
pub mod synth;
pub mod train;

pub use error::{Error, Result};
