//! Prints training step time and eval throughput for DroneDAR ResNet-18.
//!
//! `cargo run --release -p dronedar-trainer --example bench -- [STEPS] [SIZE,..] [BATCH,..]`
//! (defaults: 5 timed steps after 1 warm-up, sizes 112,220, batches 16,32).

use dronedar_trainer::model::{Arch, ModelSpec};
use dronedar_trainer::train::bench::measure;

fn list<T: std::str::FromStr + Clone>(arg: Option<String>, default: &[T]) -> Vec<T> {
    arg.map(|a| a.split(',').filter_map(|v| v.parse().ok()).collect())
        .unwrap_or_else(|| default.to_vec())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let steps: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(5);
    let sizes = list(args.next(), &[112u32, 220]);
    let batches = list(args.next(), &[16usize, 32]);
    println!(
        "| model | size | batch | step median (s) | step min (s) | eval (samples/s) | peak RSS (MiB) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for &size in &sizes {
        for &batch in &batches {
            let spec = ModelSpec {
                arch: Arch::Resnet18,
                input_size: size,
                box_features: 4,
                gate: true,
                uncertainty: false,
                box_norm: false,
                anchored: false,
                size_blind: false,
                aspect_blind: false,
            };
            let r = measure(spec, batch, 1, steps)?;
            println!(
                "| {} | {} | {} | {:.3} | {:.3} | {:.1} | {} |",
                r.architecture,
                r.input_size,
                r.batch_size,
                r.step_s,
                r.step_min_s,
                r.eval_samples_per_s,
                r.peak_rss_mib.map_or("-".into(), |m| format!("{m:.0}"))
            );
        }
    }
    Ok(())
}
