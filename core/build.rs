//! Generates the ONNX protobuf subset (`proto/onnx/onnx.proto`) with prost
//! and compiles the libjpeg shim (`csrc/jpeg_rows.c`) against the headers of
//! the libjpeg-turbo that `mozjpeg-sys` builds from source. protoc comes
//! vendored and libjpeg from source, so `cargo build` needs nothing
//! installed beyond a C compiler.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if std::env::var_os("PROTOC").is_none() {
        // SAFETY: build scripts are single-threaded at this point.
        unsafe { std::env::set_var("PROTOC", protoc_bin_vendored::protoc_bin_path()?) };
    }
    let proto = "../proto/onnx/onnx.proto";
    println!("cargo:rerun-if-changed={proto}");
    prost_build::Config::new().compile_protos(&[proto], &["../proto/onnx"])?;

    let shim = "csrc/jpeg_rows.c";
    println!("cargo:rerun-if-changed={shim}");
    // mozjpeg-sys (`links = "jpeg"`) exports its generated jconfig.h and
    // the library headers; the shim must see the same struct layout.
    let include = std::env::var_os("DEP_JPEG_INCLUDE")
        .ok_or("DEP_JPEG_INCLUDE not set: mozjpeg-sys did not export its headers")?;
    let mut cc = cc::Build::new();
    for dir in std::env::split_paths(&include) {
        cc.include(dir);
    }
    cc.file(shim).warnings(true).compile("dronedar_jpeg_rows");
    // Whether mozjpeg-sys built libjpeg with SIMD (it does only when nasm
    // was found), read from the jconfig.h it generated, so benchmarks and
    // logs can say which decoder they measured.
    let simd = std::env::split_paths(&include).any(|dir| {
        std::fs::read_to_string(dir.join("jconfig.h"))
            .is_ok_and(|h| h.lines().any(|l| l.trim() == "#define WITH_SIMD 1"))
    });
    println!("cargo:rustc-env=LIBJPEG_WITH_SIMD={}", u8::from(simd));
    Ok(())
}
