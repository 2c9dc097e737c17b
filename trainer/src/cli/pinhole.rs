//! `pinhole`: the geometric baseline per split and range regime.

use clap::Args;
use dronedar_trainer::dataset::{self, Split};
use dronedar_trainer::metrics;
use dronedar_trainer::pinhole::{self, Pinhole};
use dronedar_trainer::{Error, Result};

use super::ReadArgs;

#[derive(Args)]
pub(crate) struct PinholeArgs {
    #[command(flatten)]
    read: ReadArgs,
    /// Prior drone span in metres (default: mean `span_m` of the train split).
    #[arg(long)]
    span_m: Option<f64>,
    /// Focal length in pixels for rows without `focal_px`.
    #[arg(long, conflicts_with = "hfov_deg")]
    focal_px: Option<f64>,
    /// Horizontal field of view, for rows without `focal_px`.
    #[arg(long)]
    hfov_deg: Option<f64>,
}

pub(crate) fn run(a: &PinholeArgs) -> Result<()> {
    let ds = dataset::read_dataset(&a.read.root, &a.read.options())?;
    let train = ds
        .split(Split::Train)
        .map(|s| &s.samples[..])
        .unwrap_or_default();
    let span = a
        .span_m
        .or_else(|| Pinhole::mean_span_of(train))
        .ok_or_else(|| Error::Argument("no span_m in the train metadata; pass --span-m".into()))?;
    let mut rows = Vec::new();
    for split in [Split::Train, Split::Val, Split::Test] {
        let Some(data) = ds.split(split) else {
            continue;
        };
        let focal = a.focal_px.or_else(|| {
            let w = data.samples.first()?.frame.width;
            a.hfov_deg.map(|h| pinhole::focal_from_hfov(w, h))
        });
        let model = Pinhole {
            mean_span_m: span,
            focal_px: focal,
        };
        rows.push((
            format!("pinhole ({})", split.name()),
            model.evaluate(&data.samples)?,
        ));
    }
    let title = format!(
        "Pinhole baseline, mean span {span:.4} m, {}",
        a.read.root.display()
    );
    print!("{title}\n\n{}", metrics::markdown(&rows));
    Ok(())
}
