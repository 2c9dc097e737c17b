//! Generates the gRPC API (`proto/dronedar/v1/ranging.proto`) with tonic and
//! writes its descriptor set for the reflection service. protoc comes
//! vendored so `cargo build` needs nothing installed.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("PROTOC").is_none() {
        // SAFETY: build scripts are single-threaded at this point.
        unsafe { std::env::set_var("PROTOC", protoc_bin_vendored::protoc_bin_path()?) };
    }
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    let proto = "proto/dronedar/v1/ranging.proto";
    // tonic-prost-build does not emit this itself.
    println!("cargo:rerun-if-changed={proto}");
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        // tonic-prost's codec with parse errors as INVALID_ARGUMENT (src/codec.rs).
        .codec_path("crate::codec::ProstCodec")
        .file_descriptor_set_path(out.join("dronedar_descriptor.bin"))
        .compile_protos(&[proto], &["proto"])?;
    Ok(())
}
