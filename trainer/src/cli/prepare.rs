//! `prepare`: decode every frame once into the crop cache(s).

use std::path::PathBuf;

use clap::Args;
use dronedar_core::features::BoxFeatureSet;
use dronedar_trainer::dataset::{self, stats};
use dronedar_trainer::prepare;
use dronedar_trainer::{Error, Result};

use super::{ReadArgs, progress, save};

#[derive(Args)]
pub(crate) struct PrepareArgs {
    #[command(flatten)]
    read: ReadArgs,
    /// Run directory: crops_<size>.ddc per size, plus the read summary.
    #[arg(long)]
    out: PathBuf,
    /// Crop side(s) in pixels; repeat or comma-separate for several.
    #[arg(long = "size", default_value = "220", value_delimiter = ',')]
    sizes: Vec<u32>,
    /// Box feature set to compute (as named in model metadata).
    #[arg(long, default_value = "wh_area_aspect")]
    box_features: String,
}

pub(crate) fn run(a: &PrepareArgs) -> Result<()> {
    let set =
        BoxFeatureSet::from_name(&a.box_features).map_err(|e| Error::Argument(e.to_string()))?;
    // Refused before the (slow) dataset read.
    prepare::check_sizes(&a.sizes)?;
    let ds = dataset::read_dataset(&a.read.root, &a.read.options())?;
    let st = stats::dataset_stats(&ds);
    let text = stats::render(&st);
    print!("{text}");
    save(&a.out, "summary.txt", &text)?;
    let json = serde_json::to_string_pretty(&st).map_err(|e| Error::Argument(e.to_string()))?;
    save(&a.out, "summary.json", &json)?;
    let bar = progress(prepare::frame_count(&ds) as u64, "prepare");
    let report = prepare::prepare(&ds, &a.out, &a.sizes, set, Some(&bar))?;
    bar.finish_and_clear();
    for f in &report.files {
        println!("wrote {}", f.display());
    }
    println!(
        "prepare: {} frames, {} samples, sizes {:?} in {:.1} s = {:.2} frames/s",
        report.frames,
        report.samples,
        a.sizes,
        report.seconds,
        report.frames_per_second()
    );
    Ok(())
}
