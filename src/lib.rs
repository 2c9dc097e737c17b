//! # dronedar-server
//!
//! The ranging service: gRPC in, one range estimate per detection out.
//!
//! * [`proto`]: the generated `dronedar.v1` API, the contract with callers.
//!
//! Crops, box features, units and the model contract are not implemented
//! here but in `dronedar-core`, which the trainer uses too.

pub mod proto;
