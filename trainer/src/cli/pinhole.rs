//! `pinhole`: the geometric baseline per split and range regime, and the
//! pinhole flags `compare` shares with it.

use clap::Args;
use dronedar_trainer::Result;
use dronedar_trainer::dataset::Split;
use dronedar_trainer::pinhole::PinholeOptions;
use dronedar_trainer::scoring;

use super::ReadArgs;

// The pinhole's assumptions for data without span_m/focal_px metadata (a
// plain comment: a doc comment here would become flattened help text).
#[derive(Args)]
pub(crate) struct PinholePriorArgs {
    /// Prior drone span in metres for the pinhole (default: mean `span_m`
    /// of the train split; LRDDv3 has none).
    #[arg(long)]
    span_m: Option<f64>,
    /// Focal length in pixels for rows without `focal_px`.
    #[arg(long, conflicts_with = "hfov_deg")]
    focal_px: Option<f64>,
    /// Horizontal field of view in degrees, for rows without `focal_px`.
    #[arg(long)]
    hfov_deg: Option<f64>,
}

impl PinholePriorArgs {
    /// The options, refused here when out of range (before any data is read).
    pub(crate) fn options(&self) -> Result<PinholeOptions> {
        let o = PinholeOptions {
            span_m: self.span_m,
            focal_px: self.focal_px,
            hfov_deg: self.hfov_deg,
        };
        o.check()?;
        Ok(o)
    }
}

#[derive(Args)]
pub(crate) struct PinholeArgs {
    #[command(flatten)]
    read: ReadArgs,
    #[command(flatten)]
    prior: PinholePriorArgs,
}

pub(crate) fn run(a: &PinholeArgs) -> Result<()> {
    let opts = a.prior.options()?;
    let ds = a.read.read()?;
    let train = ds
        .split(Split::Train)
        .map(|s| &s.samples[..])
        .unwrap_or_default();
    let span = opts.span_of(&a.read.root, train)?;
    let mut rows = Vec::new();
    for split in [Split::Train, Split::Val, Split::Test] {
        let Some(data) = ds.split(split) else {
            continue;
        };
        rows.push((
            format!("pinhole ({})", split.name()),
            opts.evaluate(span, &data.samples)?,
        ));
    }
    let title = format!(
        "Pinhole baseline, mean span {span:.4} m, {}",
        a.read.root.display()
    );
    out!("{title}\n\n{}", scoring::markdown(&rows));
    Ok(())
}
