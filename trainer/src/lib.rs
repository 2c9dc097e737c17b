//! # dronedar-trainer
//!
//! Datasets, the crop cache and baselines for training DroneDAR range
//! models. The `dronedar-train` binary is a thin command-line layer over
//! this library.
//!
//! * [`dataset`]: the LRDDv3 layout reader (labels, metadata, drop counts,
//!   statistics).
//! * [`synth`]: a synthetic long-range drone generator writing that layout.
//! * [`cache`]: the prepared, memory-mapped crop cache training reads.
//! * [`pinhole`]: the geometric baseline every learned model must beat.
//! * [`metrics`]: MAE/RMSE per range regime.
//!
//! All crops and box features come from `dronedar-core`, the code the
//! server runs, so there is no train/serve skew to debug.

pub mod cache;
pub mod contact_sheet;
pub mod dataset;
mod error;
pub mod metrics;
pub mod pinhole;
pub mod prepare;
pub mod synth;

pub use error::{Error, Result};
