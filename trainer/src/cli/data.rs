//! `data inspect` and `data contact-sheet`: looking at a dataset.

use std::path::PathBuf;

use clap::Subcommand;
use dronedar_trainer::contact_sheet;
use dronedar_trainer::dataset::stats;
use dronedar_trainer::{Error, Result};

use super::{ReadArgs, save};

#[derive(Subcommand)]
pub(crate) enum DataCommand {
    /// Per split: samples, drops per reason, range histogram, box sizes.
    Inspect {
        #[command(flatten)]
        read: ReadArgs,
        /// Directory to save the summary in (summary.txt, summary.json).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// A PNG of crops across the range spectrum (context and model crop).
    ContactSheet {
        #[command(flatten)]
        read: ReadArgs,
        /// Output PNG path.
        #[arg(long)]
        out: PathBuf,
        /// Number of crops.
        #[arg(long, default_value_t = 16)]
        count: usize,
        /// Side of each panel in pixels.
        #[arg(long, default_value_t = 112)]
        tile: u32,
    },
}

pub(crate) fn run(c: DataCommand) -> Result<()> {
    match c {
        DataCommand::Inspect { read, out } => {
            let ds = read.read()?;
            let st = stats::dataset_stats(&ds);
            let text = stats::render(&st);
            // The files first: a closed stdout ends the process at its print.
            if let Some(dir) = out {
                save(&dir, "summary.txt", &text)?;
                let json = serde_json::to_string_pretty(&st)
                    .map_err(|e| Error::Argument(e.to_string()))?;
                save(&dir, "summary.json", &json)?;
            }
            out!("{text}");
        }
        DataCommand::ContactSheet {
            read,
            out,
            count,
            tile,
        } => {
            let ds = read.read()?;
            let all: Vec<_> = ds.samples().cloned().collect();
            let picked = contact_sheet::pick_across_ranges(&all, count);
            contact_sheet::render(&picked, tile, 4, &out)?;
            let ranges: Vec<String> = picked
                .iter()
                .map(|s| format!("{:.0}", s.range_ft))
                .collect();
            outln!(
                "contact sheet of {} crops (ranges ft: {}) → {}",
                picked.len(),
                ranges.join(", "),
                out.display()
            );
        }
    }
    Ok(())
}
