//! The generated gRPC API, `dronedar.v1` (see `proto/dronedar/v1/ranging.proto`
//! for the documented contract: units, coordinate frames, valid ranges and the
//! status each violation gets).

#![allow(clippy::all, missing_docs)]

tonic::include_proto!("dronedar.v1");

/// Encoded descriptor set of the API, for the reflection service.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("dronedar_descriptor");
