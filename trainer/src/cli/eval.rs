//! `eval`: exported ONNX models through onnxruntime on a dataset root, with
//! the pinhole row and optional box-jitter levels.

use std::path::PathBuf;

use clap::Args;
use dronedar_core::span::ClassTable;
use dronedar_trainer::dataset::{ReadOptions, Split};
use dronedar_trainer::eval::find_font;
use dronedar_trainer::onnx_eval::{self, EvalOptions, OnnxModel, ReportFiles};
use dronedar_trainer::pinhole::PinholeOptions;
use dronedar_trainer::train::SpanMode;
use dronedar_trainer::train::span::load_class_table;
use dronedar_trainer::{Error, Result};
use indicatif::ProgressBar;

use super::progress;

#[derive(Args)]
pub(crate) struct EvalArgs {
    /// An exported model (ONNX with the DroneDAR contract); repeat for several.
    #[arg(long = "model", required = true)]
    models: Vec<PathBuf>,
    /// Dataset root (the directory holding train/, val/, test/, metadata/).
    root: PathBuf,
    /// train, val or test.
    #[arg(long, default_value = "test")]
    split: String,
    /// Output directory (results, plots, predictions, summary.json);
    /// without it the tables are only printed.
    #[arg(long)]
    out: Option<PathBuf>,
    /// YOLO class that is a drone.
    #[arg(long, default_value_t = 0)]
    drone_class: u32,
    /// Skip and report frames that cannot be decoded and malformed
    /// label/CSV lines instead of failing.
    #[arg(long)]
    lenient: bool,
    /// Drone span for the pinhole row in metres (default: mean `span_m` of
    /// the train split).
    #[arg(long)]
    span_m: Option<f64>,
    /// Focal length in pixels for frames without `focal_px` metadata (the
    /// pinhole row and angular_size models).
    #[arg(long, conflicts_with = "hfov_deg")]
    focal_px: Option<f64>,
    /// Horizontal field of view in degrees, for frames without `focal_px`.
    #[arg(long)]
    hfov_deg: Option<f64>,
    /// Leave out the pinhole row.
    #[arg(long)]
    no_pinhole: bool,
    /// The span each sample is answered with, as the server answers a
    /// detection whose span it knows: none (each model's own prior), class
    /// (its airframe_class's span from --class-table, with the class's
    /// spread) or sample (its true span_m). Models that declare a span are
    /// rescaled to it (range × S′/S, variance × (S′/S)² plus the spread),
    /// the pinhole row uses it too; samples without one fall back to the
    /// prior and are counted.
    #[arg(long, default_value = "none")]
    span: String,
    /// The class table for --span class (needed) or sample (optional): a
    /// TOML file whose [classes.<id>] entries have name, span_m and
    /// optionally span_spread (the server's config will do; its other
    /// sections are ignored). A sample whose airframe_class it names is
    /// answered as a detection with that class_id: a model's class ratio
    /// (dronedar.class_ratios) for it applies, with its class's span
    /// (class) or its own (sample, as a request with span_m and class_id;
    /// a sample without span_m gets its class's span, as the server does).
    #[arg(long)]
    class_table: Option<PathBuf>,
    /// Box jitter levels, comma-separated: each box edge moves by a uniform
    /// amount within ±F × the box's size (F in [0, 0.5]).
    #[arg(long, default_value = "0", value_delimiter = ',')]
    box_noise: Vec<f64>,
    /// Seed of the box jitter (the same seed gives the same boxes).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Crops per onnxruntime run.
    #[arg(long, default_value_t = onnx_eval::DEFAULT_BATCH)]
    batch_size: usize,
    /// Width of the range bins in the error-by-range plot.
    #[arg(long, default_value_t = 50.0)]
    bin_ft: f32,
    /// TrueType font for the plots (default: DejaVu Sans from the system).
    #[arg(long)]
    font: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
}

/// `--span` and `--class-table`, checked and read.
fn span_args(a: &EvalArgs) -> Result<(SpanMode, Option<(PathBuf, ClassTable)>)> {
    let mode = SpanMode::from_name(&a.span, "--span")?;
    let table = match (&a.class_table, mode) {
        (Some(path), SpanMode::Class | SpanMode::Sample) => {
            Some((path.clone(), load_class_table(path, "--class-table")?.1))
        }
        (Some(path), SpanMode::None) => {
            return Err(Error::Argument(format!(
                "--class-table {}: read only with --span class or sample (with --span none \
                 nothing is known of a sample, its class included)",
                path.display()
            )));
        }
        (None, SpanMode::Class) => {
            return Err(Error::Argument(
                "--span class: needs --class-table FILE ([classes.<id>] with name and span_m)"
                    .into(),
            ));
        }
        (None, _) => None,
    };
    Ok((mode, table))
}

/// Everything that can be refused without reading the dataset.
fn check_args(a: &EvalArgs) -> Result<Split> {
    let split = Split::from_name(&a.split).ok_or_else(|| {
        Error::Argument(format!(
            "--split {:?}: expected train, val or test",
            a.split
        ))
    })?;
    for &f in &a.box_noise {
        onnx_eval::check_level(f)?;
    }
    PinholeOptions {
        span_m: a.span_m,
        focal_px: a.focal_px,
        hfov_deg: a.hfov_deg,
    }
    .check()?;
    if a.batch_size == 0 {
        return Err(Error::Argument("--batch-size must be ≥ 1".into()));
    }
    if !(a.bin_ft.is_finite() && a.bin_ft > 0.0) {
        return Err(Error::Argument("--bin-ft must be > 0".into()));
    }
    for m in &a.models {
        if !m.is_file() {
            return Err(Error::Argument(format!(
                "--model {}: no such file",
                m.display()
            )));
        }
        onnx_eval::check(m)?;
    }
    Ok(split)
}

pub(crate) fn run(a: &EvalArgs) -> Result<()> {
    let split = check_args(a)?;
    let (span, class_table) = span_args(a)?;
    let font = a
        .out
        .as_ref()
        .map(|_| find_font(a.font.as_deref()))
        .transpose()?;
    let mut models = a
        .models
        .iter()
        .map(|m| OnnxModel::load(m))
        .collect::<Result<Vec<_>>>()?;
    let ds = super::read_root(
        &a.root,
        &ReadOptions {
            drone_class: a.drone_class,
            lenient: a.lenient,
        },
    )?;
    let opts = EvalOptions {
        split,
        lenient: a.lenient,
        pinhole: !a.no_pinhole,
        span_m: a.span_m,
        focal_px: a.focal_px,
        hfov_deg: a.hfov_deg,
        box_noise: a.box_noise.clone(),
        seed: a.seed,
        batch_size: a.batch_size,
        span,
        class_table,
    };
    let frames = ds
        .split(split)
        .map_or(0, |d| onnx_eval::frame_count(&d.samples));
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        progress(frames as u64, "eval")
    };
    let out = onnx_eval::evaluate(&mut models, &ds, &opts, Some(&bar))?;
    bar.finish_and_clear();
    let files = match (&a.out, &font) {
        (Some(dir), Some(font)) => Some(ReportFiles {
            dir,
            font,
            bin_ft: a.bin_ft,
        }),
        _ => None,
    };
    let report = onnx_eval::write_eval_report(&out, files)?;
    out!("{}", report.text);
    for f in &report.files {
        outln!("wrote {}", f.display());
    }
    Ok(())
}
