//! Generates the ONNX protobuf subset (`proto/onnx/onnx.proto`) with prost.
//! protoc comes vendored so `cargo build` needs nothing installed.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("PROTOC").is_none() {
        // SAFETY: build scripts are single-threaded at this point.
        unsafe { std::env::set_var("PROTOC", protoc_bin_vendored::protoc_bin_path()?) };
    }
    let proto = "../proto/onnx/onnx.proto";
    println!("cargo:rerun-if-changed={proto}");
    prost_build::Config::new().compile_protos(&[proto], &["../proto/onnx"])?;
    Ok(())
}
