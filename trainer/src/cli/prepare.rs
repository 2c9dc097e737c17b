//! `prepare`: decode every frame once into the crop cache(s).

use std::path::PathBuf;

use clap::Args;
use dronedar_core::features::BoxFeatureSet;
use dronedar_trainer::dataset::{self, stats};
use dronedar_trainer::prepare::{self, PrepareOptions};
use dronedar_trainer::{Error, Result};

use super::{ReadArgs, progress, save};

#[derive(Args)]
#[command(mut_arg("lenient", |a| a.help(
    "Skip and count malformed label/CSV lines, and frames that cannot be decoded \
     (unreadable_image, named in summary.json), instead of failing"
)))]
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
    let mut ds = dataset::read_dataset(&a.read.root, &a.read.options())?;
    let bar = progress(prepare::frame_count(&ds) as u64, "prepare");
    let opts = PrepareOptions {
        lenient: a.read.lenient,
    };
    let report = prepare::prepare_with(&ds, &a.out, &a.sizes, set, opts, Some(&bar))?;
    bar.finish_and_clear();
    // The summary is of what the caches hold, so it is written (and
    // printed) once the frames are decoded, and not at all if that failed.
    for skip in &report.skipped {
        ds.drop_unreadable(&skip.image, &skip.reason);
    }
    let st = stats::dataset_stats(&ds);
    let text = stats::render(&st);
    print!("{text}");
    save(&a.out, "summary.txt", &text)?;
    let json = serde_json::to_string_pretty(&st).map_err(|e| Error::Argument(e.to_string()))?;
    save(&a.out, "summary.json", &json)?;
    if !report.skipped.is_empty() {
        let lost: usize = report.skipped.iter().map(|s| s.samples).sum();
        println!(
            "prepare --lenient: left out {} undecodable frame(s) ({lost} sample(s)), \
             counted as unreadable_image and listed in {}",
            report.skipped.len(),
            a.out.join("summary.json").display()
        );
    }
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
