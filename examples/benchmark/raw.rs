//! The model in a raw onnxruntime session of its own, no server: ready
//! tensors through a backend for a while (crops/s and batch latencies), the
//! session with the server's settings, and the ceiling each batch size
//! reaches, which the server sections are ratios to.

use std::time::{Duration, Instant};

use dronedar_server::{Config, model};

use crate::Args;
use crate::inproc::BoxError;

/// Batches of `b` ready tensors through `backend` for `seconds` (after
/// one warm-up run for the shape): crops/s and sorted batch latencies.
pub(crate) fn raw_run(
    backend: &mut dyn dronedar_server::Backend,
    b: usize,
    size: usize,
    features: usize,
    seconds: f64,
) -> Result<(f64, Vec<Duration>), BoxError> {
    let crops: Vec<f32> = (0..b * 3 * size * size)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let feats: Vec<f32> = (0..b * features)
        .map(|i| 0.01 + (i % 7) as f32 * 0.003)
        .collect();
    backend.infer(b, &crops, &feats)?;
    let mut lat = Vec::new();
    let t = Instant::now();
    while lat.len() < 3 || t.elapsed().as_secs_f64() < seconds {
        let r = Instant::now();
        backend.infer(b, &crops, &feats)?;
        lat.push(r.elapsed());
    }
    let crops_per_s = (b * lat.len()) as f64 / t.elapsed().as_secs_f64();
    lat.sort();
    Ok((crops_per_s, lat))
}

/// The model in a session of its own with the server's settings
/// (`Config::default().model`), to run beside or between server runs.
pub(crate) fn raw_session(a: &Args) -> Result<(model::CheckedModel, model::LoadedModel), BoxError> {
    let checked = model::check(&a.model)?;
    let mut cfg = Config::default().model;
    cfg.path = a.model.clone();
    let loaded = model::load(&cfg, &checked)?;
    Ok((checked, loaded))
}

/// Per batch size: raw session crops/s.
pub(crate) struct Ceiling {
    pub(crate) batch: usize,
    pub(crate) crops_per_s: f64,
}
