//! Speed measurement: training step time (forward + backward + Adam) and
//! eval throughput on synthetic batches, with the process's peak RSS.
//! `cargo run --release -p dronedar-trainer --example bench` prints a table.

use std::time::Instant;

use burn::module::Module;
use burn::tensor::{Distribution, Tensor};

use super::config::TrainConfig;
use super::data::Batch;
use super::step::{optimizer, train_step};
use crate::error::Result;
use crate::model::{ModelSpec, RangeModel, device, train_device};

/// One measured configuration.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchResult {
    pub architecture: String,
    pub input_size: u32,
    pub batch_size: usize,
    /// Median seconds per training step over the timed steps.
    pub step_s: f64,
    /// Fastest timed step.
    pub step_min_s: f64,
    /// Eval forward throughput, samples per second.
    pub eval_samples_per_s: f64,
    /// Process peak RSS (VmHWM) after this configuration, MiB. It is a
    /// high-water mark, so it only grows across configurations.
    pub peak_rss_mib: Option<f64>,
}

/// Peak resident set size of this process (Linux `VmHWM`), bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

fn random_batch(spec: ModelSpec, n: usize, dev: &burn::tensor::Device) -> Batch {
    let s = spec.input_size as usize;
    Batch {
        crop: Tensor::random([n, 3, s, s], Distribution::Normal(0.0, 1.0), dev),
        bbox: Tensor::random(
            [n, spec.box_features],
            Distribution::Uniform(0.01, 0.5),
            dev,
        ),
        range_ft: Tensor::random([n, 1], Distribution::Uniform(20.0, 400.0), dev),
        targets: Vec::new(),
        log_span: None,
    }
}

/// Times `steps` training steps after `warmup` untimed ones, then
/// `steps` eval forwards of the same batch size.
pub fn measure(
    spec: ModelSpec,
    batch_size: usize,
    warmup: usize,
    steps: usize,
) -> Result<BenchResult> {
    let config = TrainConfig {
        arch: spec.arch,
        input_size: spec.input_size,
        gate: spec.gate,
        batch_size,
        progress: false,
        ..TrainConfig::default()
    };
    let dev = train_device();
    dev.seed(0);
    let mut model = RangeModel::new(spec, &dev)?;
    let mut optim = optimizer();
    let mut times = Vec::with_capacity(steps);
    for i in 0..warmup + steps.max(1) {
        let batch = random_batch(spec, batch_size, &dev);
        let t = Instant::now();
        let (m, _, _) = train_step(&config, model, &mut optim, batch)?;
        model = m;
        if i >= warmup {
            times.push(t.elapsed().as_secs_f64());
        }
    }
    times.sort_by(f64::total_cmp);
    let eval = model.valid();
    let edev = device();
    let batch = random_batch(spec, batch_size, &edev);
    let _ = eval
        .forward(batch.crop.clone(), batch.bbox.clone())
        .into_data();
    let t = Instant::now();
    for _ in 0..steps.max(1) {
        let _ = eval
            .forward(batch.crop.clone(), batch.bbox.clone())
            .into_data();
    }
    let eval_s = t.elapsed().as_secs_f64();
    Ok(BenchResult {
        architecture: spec.architecture(),
        input_size: spec.input_size,
        batch_size,
        step_s: times[times.len() / 2],
        step_min_s: times[0],
        eval_samples_per_s: (steps.max(1) * batch_size) as f64 / eval_s,
        peak_rss_mib: peak_rss_bytes().map(|b| b as f64 / (1024.0 * 1024.0)),
    })
}
