//! Writes the pinhole-camera range model as a servable ONNX file:
//! `range_ft = span_ft / (2·tan(hfov/2)) / w`, w = box width ÷ frame width.
//!
//!     cargo run --example pinhole_model -- --hfov-deg 50 --span-m 0.3984 \
//!         --out models/pinhole-hfov50.onnx
//!
//! It is the geometric baseline, not a learned model: it knows the camera's
//! field of view and a typical drone span and nothing else.

use std::path::PathBuf;

use clap::Parser;
use dronedar_core::contract::ModelContract;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::span::SpanPrior;
use dronedar_core::units::{METRES_PER_FOOT, RangeUnit};

#[derive(Parser)]
struct Args {
    /// Camera horizontal field of view, degrees.
    #[arg(long, default_value_t = 50.0)]
    hfov_deg: f64,
    /// Assumed drone span, metres.
    #[arg(long, default_value_t = 0.3984)]
    span_m: f64,
    /// Crop input size declared (the crop is not used).
    #[arg(long, default_value_t = 220)]
    input_size: u32,
    #[arg(long)]
    out: PathBuf,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = Args::parse();
    if !(a.hfov_deg > 0.0 && a.hfov_deg < 180.0) {
        return Err("--hfov-deg must be in (0, 180)".into());
    }
    dronedar_core::span::check_span(a.span_m).map_err(|e| format!("--span-m: {e}"))?;
    let k_ft = a.span_m / METRES_PER_FOOT / (2.0 * (a.hfov_deg.to_radians() / 2.0).tan());
    let training = serde_json::json!({
        "kind": "geometric baseline, not trained",
        "hfov_deg": a.hfov_deg,
        "span_m": a.span_m,
        "k_ft": k_ft,
    });
    let contract = ModelContract {
        name: "dronedar-pinhole".into(),
        version: format!("hfov{}-span{}", a.hfov_deg, a.span_m),
        architecture: "pinhole".into(),
        input_size: a.input_size,
        box_features: BoxFeatureSet::WhAreaAspect,
        output_unit: RangeUnit::Feet,
        training: Some(training.to_string()),
        // range ∝ span exactly: a known span rescales the answer.
        span: Some(SpanPrior::new(a.span_m)),
        class_ratios: Default::default(),
    };
    let bytes = dronedar_core::onnx::pinhole_range_model(&contract, k_ft as f32)?;
    std::fs::write(&a.out, &bytes)?;
    println!(
        "wrote {} ({} bytes), k = {k_ft:.4} ft",
        a.out.display(),
        bytes.len()
    );
    Ok(())
}
