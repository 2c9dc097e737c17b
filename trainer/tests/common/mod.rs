//! Fixtures shared by the integration tests: small synthetic datasets
//! generated on the spot (no committed images).

#![allow(dead_code)]

use std::path::Path;

use dronedar_trainer::synth::{self, SynthConfig};

/// A tiny set: 3 flights (one per split) × `frames` frames at 320×240.
pub fn tiny_config(seed: u64, frames: u32) -> SynthConfig {
    SynthConfig {
        seed,
        flights: 3,
        frames_per_flight: frames,
        width: 320,
        height: 240,
        nan_rate: 0.0,
        ..SynthConfig::default()
    }
}

pub fn generate(dir: &Path, cfg: &SynthConfig) {
    synth::generate(dir, cfg, None).unwrap();
}
