//! ONNX export of a model's eval graph, in the core model contract's shape
//! (inputs `crop` `[N,3,S,S]` and `bbox` `[N,F]`, output `range_ft` `[N,1]`
//! and, for uncertainty models, `log_var` `[N,1]`; `dronedar.*` metadata), written with [`dronedar_core::onnx::GraphBuilder`].
//!
//! The graph is the eval-mode function: every BatchNorm is folded into the
//! convolution before it (running statistics and affine turned into the
//! conv's weight and bias — fewer ops and no separate BN pass at serving
//! time), Dropout is dropped, and the batch dimension `N` is dynamic.
//!
//! * `graph`: [`export_onnx`], a model's eval graph as ONNX bytes, and
//!   [`write_onnx`]; `emit` and `efficientnet` its layers.
//! * [`summary`]: [`export_run`], a run directory's best model with its
//!   contract (the span it declares included) and training summary.
//! * [`declare`]: [`declare_span`], an exported anchored model's metadata
//!   given the span declaration its graph implies.

pub mod declare;
mod efficientnet;
mod emit;
mod graph;
pub mod summary;

pub use declare::{Declared, declare_span};
pub use graph::{PRODUCER, export_onnx, write_onnx};
pub use summary::{ExportRequest, TestMetrics, export_run, export_run_with, training_json};
