//! The subcommands, one module each (arguments and handler), and what
//! they share: the dataset arguments, the progress bar, saving a text file
//! and `WxH` parsing.

use std::path::{Path, PathBuf};

use clap::Args;
use dronedar_trainer::dataset::{self, Dataset, ReadOptions};
use dronedar_trainer::{Error, Result};
use indicatif::{ProgressBar, ProgressStyle};

pub(crate) mod ablate;
pub(crate) mod compare;
pub(crate) mod data;
pub(crate) mod eval;
pub(crate) mod export;
pub(crate) mod pinhole;
pub(crate) mod prepare;
pub(crate) mod synth;
pub(crate) mod train;

// The dataset arguments of every command that reads a root directly (a
// plain comment: a doc comment here would become flattened help text).
#[derive(Args)]
pub(crate) struct ReadArgs {
    /// Dataset root (the directory holding train/, val/, test/, metadata/).
    root: PathBuf,
    /// YOLO class that is a drone.
    #[arg(long, default_value_t = 0)]
    drone_class: u32,
    /// Skip and count malformed label/CSV lines instead of failing.
    #[arg(long)]
    lenient: bool,
}

impl ReadArgs {
    fn options(&self) -> ReadOptions {
        ReadOptions {
            drone_class: self.drone_class,
            lenient: self.lenient,
        }
    }

    /// Reads the root, its warnings on stderr ([`read_root`]).
    fn read(&self) -> Result<Dataset> {
        read_root(&self.root, &self.options())
    }
}

/// Reads a dataset root and prints what the reader warns of (both label
/// folders, a missing metadata file, duplicated rows) on stderr, before
/// any long work on it starts.
pub(crate) fn read_root(root: &Path, opts: &ReadOptions) -> Result<Dataset> {
    let ds = dataset::read_dataset(root, opts)?;
    for w in ds.warnings() {
        eprintln!("warning: {w}");
    }
    Ok(ds)
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| format!("{s:?} is not WIDTHxHEIGHT"))?;
    let side = |v: &str| {
        v.parse::<u32>()
            .map_err(|_| format!("{v:?} in {s:?} is not a pixel count"))
    };
    Ok((side(w)?, side(h)?))
}

fn progress(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    if let Ok(style) = ProgressStyle::with_template(
        "{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, eta {eta})",
    ) {
        bar.set_style(style);
    }
    bar.set_message(what.to_owned());
    bar
}

fn save(dir: &Path, name: &str, text: &str) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
}
