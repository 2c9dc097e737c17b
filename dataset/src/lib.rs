//! The LRDDv3 dataset layout, read into labelled boxes (one per drone).
//!
//! ```text
//! root/{train,val,test}/<date>/<flight>/images/*.{jpg,png}
//! root/{train,val,test}/<date>/<flight>/labels/*.txt        (or final_labels/)
//! root/metadata/<split>/<date>_<flight>_metadata.csv        (img_name, distance_3d_ft, …)
//! ```
//!
//! The synthetic generator writes this same layout, so everything
//! downstream runs the code path a real user's data takes. Rows that cannot
//! become a sample are dropped and counted per [`DropReason`]; lines that
//! cannot be parsed are errors that name file and line unless the reader is
//! lenient, in which case they too are counted. [`scoring`] scores range
//! predictions per the paper's distance regimes, for every evaluator
//! (trainer tables, the server's tracking evaluation).
//!
//! The files, from the leaves up:
//!
//! * `split`: [`Split`], the three benchmark splits.
//! * `labelled`: [`LabelledBox`] (one labelled drone read from disk) and its
//!   [`Provenance`].
//! * `drops`: the drop diagnostics, [`DropReason`], [`DropCounts`] and the
//!   skipped lines, unreadable images, duplicate rows and missing metadata
//!   files behind them.
//! * `dataset`: [`Dataset`] and [`SplitData`], what a read gives, with the
//!   warnings a summary prints.
//! * [`layout`]: the directory layout's paths and names.
//! * [`labels`]: YOLO label files.
//! * [`metadata`]: the per-flight metadata CSVs.
//! * `reader`: [`read_dataset`] and its [`ReadOptions`], a root into a
//!   [`Dataset`].
//! * [`stats`]: what `data inspect` reports per split.
//! * [`scoring`]: MAE/RMSE per range regime.
//! * `error`: the crate's [`Error`].

mod dataset;
mod drops;
mod error;
mod labelled;
pub mod labels;
pub mod layout;
pub mod metadata;
mod reader;
pub mod scoring;
mod split;
pub mod stats;

pub use dataset::{Dataset, FlightSummary, NAMED_WARNINGS, SplitData};
pub use drops::{
    DropCounts, DropReason, DuplicateRows, LabelDirChoice, MissingMetadata, SkippedLine,
    UnreadableImage,
};
pub use error::{Error, Result};
pub use labelled::{LabelledBox, Provenance};
pub use reader::{ReadOptions, read_dataset};
pub use split::Split;
