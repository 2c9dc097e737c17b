//! `ablate`: the backbone × loss × size × gate grid in one table.

use std::path::PathBuf;

use clap::Args;
use dronedar_trainer::ablate::{self, Grid};
use dronedar_trainer::model::Arch;
use dronedar_trainer::scoring;
use dronedar_trainer::train::TrainConfig;
use dronedar_trainer::{Error, Result};

use super::train::parse_loss;

#[derive(Args)]
pub(crate) struct AblateArgs {
    /// Directories holding the `prepare` caches for the grid's sizes.
    #[arg(long = "caches", required = true)]
    caches: Vec<PathBuf>,
    /// Output directory: one run directory per cell plus ablation.md/.csv.
    #[arg(long)]
    out: PathBuf,
    /// Backbones (resnet18, resnet34, resnet50, ranger), comma-separated.
    #[arg(long, default_value = "resnet18", value_delimiter = ',')]
    arch: Vec<String>,
    /// Losses (huber, mse), comma-separated.
    #[arg(long, default_value = "huber", value_delimiter = ',')]
    loss: Vec<String>,
    /// Input sizes, comma-separated.
    #[arg(long, default_value = "220", value_delimiter = ',')]
    size: Vec<u32>,
    /// Gate settings (gate, nogate), comma-separated.
    #[arg(long, default_value = "gate,nogate", value_delimiter = ',')]
    gate: Vec<String>,
    /// TOML training config for everything the grid does not vary.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    epochs: Option<usize>,
    #[arg(long)]
    batch_size: Option<usize>,
    #[arg(long)]
    lr: Option<f64>,
    #[arg(long)]
    seed: Option<u64>,
    /// Hide the progress bars.
    #[arg(long)]
    quiet: bool,
    /// Re-score (or resume) cells of --out that were trained on other
    /// caches than these, saying so, instead of refusing.
    #[arg(long)]
    other_cache: bool,
}

pub(crate) fn run(a: &AblateArgs) -> Result<()> {
    let mut base = match &a.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(v) = a.epochs {
        base.epochs = v;
    }
    if let Some(v) = a.batch_size {
        base.batch_size = v;
    }
    if let Some(v) = a.lr {
        base.lr = v;
    }
    if let Some(v) = a.seed {
        base.seed = v;
    }
    if a.quiet {
        base.progress = false;
    }
    let grid = Grid {
        archs: a
            .arch
            .iter()
            .map(|n| Arch::from_name(n))
            .collect::<Result<_>>()?,
        losses: a
            .loss
            .iter()
            .map(|l| parse_loss(l))
            .collect::<Result<_>>()?,
        sizes: a.size.clone(),
        gates: a
            .gate
            .iter()
            .map(|g| match g.as_str() {
                "gate" => Ok(true),
                "nogate" => Ok(false),
                other => Err(Error::Argument(format!(
                    "--gate {other:?}: expected gate or nogate"
                ))),
            })
            .collect::<Result<_>>()?,
    };
    // Ctrl-C stops the cell in training at its next batch; running ablate
    // again resumes it.
    dronedar_trainer::train::interrupt::install().map_err(|e| Error::io(&a.out, e))?;
    let rows = ablate::run(&base, &grid, &a.caches, &a.out, a.other_cache)?;
    outln!("{}", scoring::markdown(&rows));
    outln!("wrote {}", a.out.join("ablation.md").display());
    Ok(())
}
