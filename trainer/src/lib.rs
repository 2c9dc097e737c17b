//! # dronedar-trainer
//!
//! Datasets, training, evaluation and ONNX export of DroneDAR range models.
//! The `dronedar-train` binary is a thin command-line layer over this
//! library.
//!
//! * [`dataset`]: the LRDDv3 layout reader (labels, metadata, drop counts,
//!   statistics).
//! * [`synth`]: a synthetic long-range drone generator writing that layout.
//! * [`prepare`] and [`cache`]: decode frames once into the memory-mapped
//!   crop cache training reads.
//! * [`pinhole`]: the geometric baseline every learned model must beat.
//! * [`metrics`]: MAE/RMSE per range regime.
//! * [`calibration`]: ±1σ/±2σ coverage and NLL of the predicted uncertainty.
//! * [`model`]: ResNet-18/34/50 DroneDAR (gated or not) and DroneRanger in burn.
//! * [`train`]: the training loop, checkpoints, resume, benchmarks.
//! * [`eval`]: evaluation tables, per-sample predictions, side-by-side
//!   comparison with an error-by-range plot.
//! * [`onnx_eval`]: exported ONNX models through onnxruntime on a dataset
//!   root, the server's preprocessing, with box-jitter sensitivity.
//! * [`ablate`]: the backbone × loss × size × gate grid in one table.
//! * [`export`]: the eval graph as ONNX through `dronedar-core`'s writer.
//!
//! All crops and box features come from `dronedar-core`, the code the
//! server runs, so there is no train/serve skew to debug.

pub mod ablate;
pub mod cache;
pub mod calibration;
pub mod contact_sheet;
pub use dronedar_dataset as dataset;
pub use dronedar_dataset::metrics;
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
