//! # dronedar-server
//!
//! The ranging service: gRPC in, one range estimate per detection out.
//! The request path is numbered as in each file's own header, one module
//! a stage (two for stages 2, 4 and 5). Data flows one way: the transport
//! (stage 0) hands a request to the pipeline, which drives stages 1–6 in
//! order; those import the stages before them (for their output types)
//! and the leaves below, never a later stage, except that the queue
//! carries the model's answer type, `backend::Inference`, back to the
//! caller. `scripts/check-imports.py` checks that no two files import each
//! other, however indirectly.
//!
//! 0. The transport. [`connection_limit`]: how many connections may be
//!    open; [`idle`]: connections with no call open for a while
//!    are closed; [`body_guard`]: request bytes as they arrive, a timeout
//!    for incomplete messages (and for unary calls that send none) and a
//!    per-connection bound on their bytes;
//!    [`deadline`]: the caller's `grpc-timeout`; [`service`]: the tonic
//!    adapter, which hands each request to the [`pipeline`] (stages 1–6
//!    for one request, apart from any transport);
//!    [`codec`]: the protobuf codec of the generated [`proto`] API.
//! 1. [`validate`]: frame layout and boxes checked against [`limits`], the
//!    focal length resolved (request, else the [`cameras`] table).
//! 2. [`decode_budget`]: admission by decoded bytes (per request and in
//!    flight), then [`decode`]: JPEG/PNG frames and crops to pixels, only
//!    the rows the boxes need, stopping when the caller leaves.
//! 3. [`preprocess`]: crops and box features through `dronedar-core`.
//! 4. [`queue`]: admission by crops (a semaphore) and a oneshot per crop;
//!    [`batcher`]: dynamic batching with Triton's semantics.
//! 5. [`backend`] and [`worker`]: the model behind one trait, on threads
//!    that each assemble their batch's tensors and run it.
//! 6. [`response`]: results back in request order, with timings.
//!    Then [`calibration`]: each OK answer kept for a while for truth
//!    reports (`ReportTruth`) to join with, and multiplied by its camera's
//!    field-calibration factor once enough reports have arrived.
//! 7. [`tracking`]: on streams, per-track Kalman filtering of the ranges.
//!
//! The leaves every stage may import: [`request`] (the request-scoped
//! types the stages hand down: identity, images as they arrived, why a
//! detection is skipped), [`limits`], [`error`] (one enum, mapped to gRPC
//! statuses in one place), [`metrics`] (Prometheus names and endpoint),
//! [`telemetry`] (OpenTelemetry traces and the request spans' parent) and
//! [`model`] (the `[model]` section, loading and contract check). On top:
//! [`engine`] (loads the model and starts stages 4–5), [`config`] (the
//! sections, each owned by the module that uses it, loaded and checked
//! together) and [`server`] (`run(config, listeners, shutdown)`, which
//! assembles everything).
//!
//! Crops, box features, units and the model contract are not implemented
//! here but in `dronedar-core`, which the trainer uses too.
//!
//! The public API is what the binaries, tests, benchmarks and fuzz targets
//! use: the generated [`proto`], [`run`] with its [`Config`], [`model`]
//! loading, [`telemetry`] set-up, and the items re-exported below.

mod backend;
mod batcher;
mod body_guard;
mod calibration;
mod cameras;
mod codec;
mod config;
mod connection_limit;
mod deadline;
mod decode;
mod decode_budget;
mod engine;
mod error;
mod idle;
mod limits;
mod metrics;
pub mod model;
mod pipeline;
mod preprocess;
pub mod proto;
mod queue;
mod request;
mod response;
mod server;
mod service;
mod span;
pub mod telemetry;
mod tracking;
mod validate;
mod worker;

pub use backend::{Backend, BatchOutput};
pub use batcher::BatchingConfig;
pub use calibration::{CalibrationConfig, Tokens};
pub use cameras::{CameraConfig, CameraTable};
pub use config::{Config, LogConfig, LogFormat, ServerConfig, Tables, TlsConfig};
pub use error::ServerError;
pub use limits::Limits;
pub use model::{ExecutionProvider, ModelConfig};
pub use pipeline::{inline_work_bytes, prepare_offline};
pub use preprocess::{ModelInput, PreparedRequest, Slot};
pub use request::SpanChoice;
pub use server::{Listeners, run};
pub use span::{ClassesConfig, Spans};
pub use telemetry::TelemetryConfig;
pub use tracking::{Tracker, TrackingConfig, track_bytes};
