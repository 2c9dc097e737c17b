//! # dronedar-core
//!
//! The single implementation of everything that turns a (frame, box) into a
//! model input, shared by the trainer and the server so that what a model
//! was trained on is exactly what it is served. Train/serve skew is the
//! classic silent bug of ML services; having one crate makes it impossible
//! by construction. This crate is pure: no async runtime, no inference
//! engine, no training framework.
//!
//! The stages, in the order a detection goes through them:
//!
//! * [`decode`]: JPEG/PNG bytes → RGB8, with a pixel limit checked on the
//!   header before anything is allocated, and a scan limit.
//! * [`cancel`]: the deadline and cancel flag a decode polls, so work
//!   nobody waits for stops.
//! * [`jpeg_rows`]: libjpeg-turbo (built from source) behind a C shim:
//!   every JPEG, whole or only the rows boxes need (skipping the IDCT of
//!   the others).
//! * [`jpeg_bands`]: decoding only the rows boxes need through a JPEG's
//!   restart markers, without reading the rest (4K frames from cameras
//!   that write them).
//!   The decoders' imports run one way: `decode` and `jpeg_bands` use
//!   `jpeg_rows`, and all three take their size and scan limits from one
//!   private module.
//! * [`frame`]: validated views of raw pixel buffers (RGB8, BGR8, GRAY8,
//!   with row strides).
//! * [`geometry`]: boxes, frame sizes, intrinsics, and the float box →
//!   integer crop rectangle rule (Pillow's rounding, clamped to the frame).
//! * [`features`]: named box feature sets (`wh_area_aspect`).
//! * [`crop`]: crop + antialiased bilinear resize to u8, and ImageNet
//!   normalisation into NCHW f32 slots.
//! * [`sample`]: one detection → its crop and feature slots in a batch.
//! * [`contract`]: the model file's inputs, outputs and metadata keys, with
//!   validation that names the offending key.
//! * [`span`]: how a known target span rescales an answer (range ∝ span),
//!   with the bounds a span must keep.
//! * [`onnx`]: the project's ONNX protobuf subset, a reader for contract
//!   checks and the graph writer the exporter uses.
//! * [`units`]: feet ↔ metres.
//! * [`fixtures`]: hostile image shapes built by code (tests, fuzz seeds,
//!   the benchmark; never on the request path).
//!
//! All fallible functions return [`Error`]; none panics on client input.

pub mod cancel;
pub mod contract;
pub mod crop;
pub mod decode;
mod error;
pub mod features;
pub mod fixtures;
pub mod frame;
pub mod geometry;
mod image_limits;
pub mod jpeg_bands;
pub mod jpeg_rows;
pub mod onnx;
pub mod sample;
pub mod span;
pub mod units;

pub use error::{Error, Result};
