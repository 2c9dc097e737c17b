//! The synthetic long-range drone generator. It writes exactly the LRDDv3
//! layout (see [`crate::dataset`]), so reader, cache and trainer run the
//! same code on it as on a real user's data.
//!
//! Each flight has one static camera and background and one airframe on a
//! smooth trajectory sampled at 5 frames/s; ranges follow an LRDDv3-like
//! distribution (most under 200 ft, a tail to about 650 ft). A flight is
//! generated from its own ChaCha stream of the seed, so output is the same
//! for a seed whatever the thread count.
//!
//! With [`SynthConfig::styles`] every flight draws its look from named
//! style families ([`style`]) and its airframe from a class and one of its
//! models ([`drone::CLASSES`]). The held-out families and models make a
//! second, *shifted* LRDDv3 root under `OUT/shifted/` (val and test splits
//! only) whose frames share no airframe model, background, lighting, sensor
//! or camera family with any training frame; the unseen airframe class
//! ([`drone::UNSEEN_CLASS`]) has a third root of its own under
//! `OUT/unseen-class/`.

pub mod airframe;
pub mod camera;
mod config;
pub mod drone;
mod flight;
mod landscape;
pub mod raster;
pub mod scene;
pub mod sensor;
pub mod style;
pub mod wing;
mod writer;

use std::path::Path;
use std::time::Instant;

use indicatif::ProgressBar;
use rayon::prelude::*;

use crate::error::{Error, Result};
use style::{Axis, Pool, StylePlan};

pub use config::{
    SynthConfig, flight_names, flight_split, shifted_flight_names, shifted_root,
    unseen_class_flight_names, unseen_class_root,
};
pub use flight::{FlightPlan, render_frame};

/// What a run produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SynthReport {
    pub frames: u64,
    pub nan_rows: u64,
    pub seconds: f64,
}

impl SynthReport {
    pub fn frames_per_second(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }
}

/// Generates the whole set under `out`, flights in parallel.
pub fn generate(
    out: &Path,
    cfg: &SynthConfig,
    progress: Option<&ProgressBar>,
) -> Result<SynthReport> {
    cfg.validate()?;
    let start = Instant::now();
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mut info = serde_json::json!({
        "generator": "dronedar-train synth",
        "version": env!("CARGO_PKG_VERSION"),
        "config": cfg,
        "airframes": airframe::AIRFRAMES.iter().map(|a| serde_json::json!({
            "name": a.name, "span_m": a.span_m(), "class": drone::classic_class(a)
        })).collect::<Vec<_>>(),
    });
    if let Some(plan) = &cfg.styles {
        info["families"] = serde_json::json!(style::FAMILIES);
        info["held_out"] =
            serde_json::json!(style::Axis::ALL.map(|a| (a.name(), plan.held_out(a))));
        info["airframe_classes"] = airframe_classes(plan);
        info["unseen_class"] = serde_json::json!(drone::UNSEEN_CLASS);
    }
    let write_info = |dir: &Path, info: &serde_json::Value| -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join("synth.json");
        let text =
            serde_json::to_string_pretty(info).map_err(|e| Error::Argument(e.to_string()))?;
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
    };
    write_info(out, &info)?;
    let (shifted, unseen) = (shifted_root(out), unseen_class_root(out));
    if cfg.shifted_flights > 0 {
        let mut info = info.clone();
        info["shifted"] = serde_json::json!(true);
        write_info(&shifted, &info)?;
    }
    if cfg.unseen_class_flights > 0 {
        let mut info = info.clone();
        info["unseen_class_root"] = serde_json::json!(true);
        write_info(&unseen, &info)?;
    }
    let jobs: Vec<(u32, Pool)> = (0..cfg.flights)
        .map(|k| (k, Pool::Training))
        .chain((0..cfg.shifted_flights).map(|k| (k, Pool::Shifted)))
        .chain((0..cfg.unseen_class_flights).map(|k| (k, Pool::UnseenClass)))
        .collect();
    let nan_rows: Vec<u64> = jobs
        .into_par_iter()
        .map(|(k, pool)| {
            let root = match pool {
                Pool::Training => out,
                Pool::Shifted => &shifted,
                Pool::UnseenClass => &unseen,
            };
            writer::write_flight(root, cfg, k, pool, progress)
        })
        .collect::<Result<_>>()?;
    let flights = u64::from(cfg.flights)
        + u64::from(cfg.shifted_flights)
        + u64::from(cfg.unseen_class_flights);
    Ok(SynthReport {
        frames: flights * u64::from(cfg.frames_per_flight),
        nan_rows: nan_rows.iter().sum(),
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The airframe classes for `synth.json`: each model's nominal span and
/// which flights draw it under `plan`.
fn airframe_classes(plan: &StylePlan) -> serde_json::Value {
    let held = plan.held_out(Axis::Airframe);
    serde_json::json!(
        drone::CLASSES
            .iter()
            .map(|c| serde_json::json!({
                "name": c.name,
                "share": c.share,
                "unseen": c.unseen(),
                "mean_span_m": c.mean_span_m(),
                "models": c.models.iter().map(|m| {
                    let held_out = held.contains(&m.name());
                    serde_json::json!({
                        "name": m.name(),
                        "span_m": m.span_m(),
                        "held_out": held_out,
                        "drawn_by": if c.unseen() {
                            "unseen-class"
                        } else if held_out {
                            "shifted"
                        } else {
                            "training"
                        },
                    })
                }).collect::<Vec<_>>(),
            }))
            .collect::<Vec<_>>()
    )
}
