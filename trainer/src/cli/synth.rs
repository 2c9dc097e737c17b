//! `synth`: a synthetic dataset in the LRDDv3 layout.

use std::path::PathBuf;

use clap::Args;
use dronedar_trainer::synth::style::{Axis, StylePlan};
use dronedar_trainer::synth::{self, SynthConfig};
use dronedar_trainer::{Error, Result};

use super::{parse_size, progress};

#[derive(Args)]
pub(crate) struct SynthArgs {
    /// Output dataset root.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 40)]
    flights: u32,
    #[arg(long, default_value_t = 50)]
    frames_per_flight: u32,
    #[arg(long, default_value_t = 1920)]
    width: u32,
    #[arg(long, default_value_t = 1080)]
    height: u32,
    /// Horizontal field of view in degrees: one value for a fixed camera, or
    /// MIN,MAX to draw one per flight.
    #[arg(long, default_value = "50", value_delimiter = ',', num_args = 1..=2)]
    hfov_deg: Vec<f64>,
    /// Frame sizes to draw one per flight from, e.g. 1920x1080,3840x2160
    /// (overrides --width/--height).
    #[arg(long, value_delimiter = ',', value_parser = parse_size)]
    sizes: Vec<(u32, u32)>,
    /// Label-edge jitter (standard deviation as a fraction of box size).
    #[arg(long, default_value_t = 0.0)]
    box_noise: f64,
    /// Fraction of metadata rows written with a NaN distance.
    #[arg(long, default_value_t = 0.01)]
    nan_rate: f64,
    /// Draw every flight from style families (airframe, background,
    /// lighting, sensor, camera; see docs/datasets.md) instead of the
    /// original generator's one look.
    #[arg(long)]
    families: bool,
    /// Families reserved for the shifted split, AXIS=FAMILY[,FAMILY…]; on
    /// the airframe axis airframe models, airframe=MODEL[,MODEL…], each
    /// class keeping a training model (repeatable; AXIS=none holds nothing
    /// out). Default: the documented hold-out on every axis.
    #[arg(long, requires = "families")]
    hold_out: Vec<String>,
    /// Flights of held-out families and airframe models written to
    /// OUT/shifted/ (val and test).
    #[arg(long, default_value_t = 0)]
    shifted_flights: u32,
    /// Flights of the unseen airframe class (tricopters, never drawn by
    /// training or shifted flights) with held-out families, written to
    /// OUT/unseen-class/ (val and test).
    #[arg(long, default_value_t = 0)]
    unseen_class_flights: u32,
    /// Scale the camera families' frame sizes (field of view kept).
    #[arg(long, default_value_t = 1.0)]
    camera_scale: f64,
    /// With --families: every flight uses the camera of --width/--height
    /// (or --sizes) and --hfov-deg instead of a camera family.
    #[arg(long, requires = "families")]
    fixed_camera: bool,
}

pub(crate) fn run(a: &SynthArgs) -> Result<()> {
    let hfov = match a.hfov_deg[..] {
        [x] => (x, x),
        [lo, hi] => (lo, hi),
        _ => return Err(Error::Argument("--hfov-deg takes one or two values".into())),
    };
    let cfg = SynthConfig {
        seed: a.seed,
        flights: a.flights,
        frames_per_flight: a.frames_per_flight,
        width: a.width,
        height: a.height,
        hfov_deg: hfov,
        frame_sizes: a.sizes.clone(),
        box_noise: a.box_noise,
        nan_rate: a.nan_rate,
        styles: if a.families {
            Some(StylePlan::from_specs(&a.hold_out)?)
        } else {
            None
        },
        shifted_flights: a.shifted_flights,
        unseen_class_flights: a.unseen_class_flights,
        camera_scale: a.camera_scale,
        fixed_camera: a.fixed_camera,
        ..SynthConfig::default()
    };
    let bar = progress(
        (u64::from(a.flights) + u64::from(a.shifted_flights) + u64::from(a.unseen_class_flights))
            * u64::from(a.frames_per_flight),
        "synth",
    );
    let report = synth::generate(&a.out, &cfg, Some(&bar))?;
    bar.finish_and_clear();
    let sizes: Vec<String> = if let Some(plan) = &cfg.styles {
        let held: Vec<String> = Axis::ALL
            .iter()
            .filter(|x| !plan.held_out(**x).is_empty())
            .map(|x| format!("{x}={}", plan.held_out(*x).join(",")))
            .collect();
        vec![format!(
            "style families; held out: {}; unseen airframe class: {}",
            held.join(" "),
            synth::drone::UNSEEN_CLASS
        )]
    } else if a.sizes.is_empty() {
        vec![format!("{}×{}", a.width, a.height)]
    } else {
        a.sizes.iter().map(|(w, h)| format!("{w}×{h}")).collect()
    };
    outln!(
        "synth: {} frames ({}, {} flights, {} NaN-distance rows) in {:.1} s = {:.2} frames/s → {}",
        report.frames,
        sizes.join(" or "),
        a.flights,
        report.nan_rows,
        report.seconds,
        report.frames_per_second(),
        a.out.display()
    );
    if a.shifted_flights > 0 {
        outln!(
            "synth: the shifted split ({} flights of held-out families and airframe models, val and test) → {}",
            a.shifted_flights,
            synth::shifted_root(&a.out).display()
        );
    }
    if a.unseen_class_flights > 0 {
        outln!(
            "synth: the unseen-class split ({} flights of {} airframes and held-out families, val and test) → {}",
            a.unseen_class_flights,
            synth::drone::UNSEEN_CLASS,
            synth::unseen_class_root(&a.out).display()
        );
    }
    Ok(())
}
