//! `prepare`: decode every frame once into the crop cache(s).

use std::path::PathBuf;

use clap::Args;
use dronedar_core::features::BoxFeatureSet;
use dronedar_trainer::dataset::{Split, stats};
use dronedar_trainer::model::MIN_INPUT_SIZE;
use dronedar_trainer::prepare::{self, PrepareOptions};
use dronedar_trainer::{Error, Result, cache};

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
    /// Replace caches already in --out (runs trained on them then refuse
    /// the new ones unless their samples are unchanged).
    #[arg(long)]
    force: bool,
}

pub(crate) fn run(a: &PrepareArgs) -> Result<()> {
    let set =
        BoxFeatureSet::from_name(&a.box_features).map_err(|e| Error::Argument(e.to_string()))?;
    // Refused before the (slow) dataset read.
    prepare::check_sizes(&a.sizes)?;
    // Small caches stay allowed (tests and `data` tools use them), but a
    // user preparing one for training should hear before the read, not
    // from `train` afterwards.
    for s in a.sizes.iter().filter(|&&s| s < MIN_INPUT_SIZE) {
        eprintln!(
            "warning: --size {s} is below the {MIN_INPUT_SIZE} px that `train` accepts; \
             no model can be trained on {}",
            cache::cache_file_name(*s)
        );
    }
    let existing: Vec<String> = a
        .sizes
        .iter()
        .map(|&s| a.out.join(cache::cache_file_name(s)))
        .filter(|p| p.exists())
        .map(|p| p.display().to_string())
        .collect();
    if !existing.is_empty() && !a.force {
        return Err(Error::Argument(format!(
            "{} already exist(s); give --force to replace, or choose another --out \
             (runs trained on a replaced cache refuse it unless its samples are unchanged)",
            existing.join(", ")
        )));
    }
    let ds = a.read.read()?;
    let bar = progress(prepare::frame_count(&ds) as u64, "prepare");
    let opts = PrepareOptions {
        lenient: a.read.lenient,
    };
    let report = prepare::prepare_with(&ds, &a.out, &a.sizes, set, opts, Some(&bar)).map_err(
        |e| match e {
            Error::Undecodable { path, reason } => Error::Undecodable {
                path,
                reason: format!(
                    "{reason}; prepare --lenient leaves such frames out \
                     (counted as unreadable_image)"
                ),
            },
            e => e,
        },
    )?;
    bar.finish_and_clear();
    // The summary is of what the caches hold, so it is written (and
    // printed) once the frames are decoded, and not at all if that failed;
    // written first, since a closed stdout ends the process at its print.
    let had_test = ds.split(Split::Test).is_some_and(|d| !d.samples.is_empty());
    let st = &report.summary;
    let text = stats::render(st);
    let [txt_name, json_name] = prepare::SUMMARY_FILES;
    save(&a.out, txt_name, &text)?;
    let json = serde_json::to_string_pretty(st).map_err(|e| Error::Argument(e.to_string()))?;
    save(&a.out, json_name, &json)?;
    out!("{text}");
    // The library refuses an emptied train or val split; a test split is
    // only evaluated, so losing it is worth a warning, not a failed run.
    if had_test
        && st
            .iter()
            .any(|d| d.split == Split::Test.name() && d.samples == 0)
    {
        eprintln!(
            "warning: prepare --lenient: no test frame could be decoded; the caches \
             have no test split"
        );
    }
    if !report.skipped.is_empty() {
        let lost: usize = report.skipped.iter().map(|s| s.samples).sum();
        outln!(
            "prepare --lenient: left out {} undecodable frame(s) ({lost} sample(s)), \
             counted as unreadable_image and listed in {}",
            report.skipped.len(),
            a.out.join(json_name).display()
        );
    }
    for f in &report.files {
        outln!("wrote {}", f.display());
    }
    outln!(
        "prepare: {} frames, {} samples, sizes {:?} in {:.1} s = {:.2} frames/s",
        report.frames,
        report.samples,
        a.sizes,
        report.seconds,
        report.frames_per_second()
    );
    Ok(())
}
