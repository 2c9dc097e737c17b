//! # dronedar-server
//!
//! The ranging service: gRPC in, one range estimate per detection out.
//! Every stage of the request path is one module, and data flows one way:
//!
//! 0. [`idle`]: connections with no call open for a while are closed;
//!    [`body_guard`]: request bytes as they arrive: a timeout for
//!    incomplete messages and a per-connection bound on their bytes.
//! 1. [`service`]: the gRPC handler, which runs the stages below in order.
//! 2. [`validate`]: limits, frame layout and boxes checked, the focal
//!    length resolved (request, else the [`cameras`] table); typed errors.
//! 3. [`decode_budget`]: admission by decoded bytes (per request and in
//!    flight), then [`decode`]: JPEG/PNG frames and crops to pixels
//!    (blocking pool; a request of a few raw pixels stays on the runtime),
//!    stopping when the caller leaves.
//! 4. [`preprocess`]: crops and box features through `dronedar-core`.
//! 5. [`queue`]: admission (semaphore) and a oneshot per crop.
//! 6. [`batcher`]: dynamic batching with Triton's semantics.
//! 7. [`worker`] and [`backend`]: model threads behind one trait; each
//!    assembles its batch's tensors and runs it.
//! 8. [`response`]: results back in request order, with timings.
//! 9. [`tracking`]: on streams, per-track Kalman filtering of the ranges.
//!
//! Around them: [`config`] (typed, validated), [`cameras`] (the per-camera
//! focal lengths, checked once at start-up), [`model`] (loading and
//! contract check), [`server`] (`run(config, listeners, shutdown)`),
//! [`metrics`] (Prometheus), [`telemetry`] (OpenTelemetry traces), [`error`] (one enum, mapped to gRPC statuses in
//! one place), [`proto`] (the generated `dronedar.v1` API) and [`codec`]
//! (its protobuf codec).
//!
//! Crops, box features, units and the model contract are not implemented
//! here but in `dronedar-core`, which the trainer uses too.

pub mod backend;
pub mod batcher;
pub mod body_guard;
pub mod cameras;
pub mod codec;
pub mod config;
pub mod decode;
pub mod decode_budget;
pub mod error;
pub mod idle;
pub mod metrics;
pub mod model;
pub mod preprocess;
pub mod proto;
pub mod queue;
pub mod response;
pub mod server;
pub mod service;
pub mod telemetry;
pub mod tracking;
pub mod validate;
pub mod worker;

pub use config::Config;
pub use error::ServerError;
pub use server::{Listeners, run};
