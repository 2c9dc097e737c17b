//! Why rows did not become samples: the drop reasons and counts, and the
//! lines, images, rows and flights behind them that a report names.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

/// Why a metadata row (or one box of it) did not become a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// The row names an image that is not in `images/`.
    MissingImage,
    /// No label file beside the image.
    MissingLabel,
    /// A label file without any drone line.
    EmptyLabel,
    /// `distance_3d_ft` is NaN or empty.
    NanDistance,
    /// `distance_3d_ft` is not a number (or infinite).
    NonNumericDistance,
    /// `distance_3d_ft` is below zero.
    NegativeDistance,
    /// The image cannot be read: its header (any read of the dataset), or
    /// its pixels (`prepare --lenient`, which decodes every frame).
    UnreadableImage,
    /// A drone box the core refuses (outside the frame, degenerate).
    BadBox,
    /// An image with no metadata row, in a flight whose metadata file
    /// exists.
    NoMetadataRow,
    /// An image of a flight without a metadata file at all (the file is
    /// named in `SplitData::missing_metadata`).
    NoMetadataFile,
    /// A metadata row whose image (and box, where the row names one) is
    /// named by another row too: every such row is dropped, since which
    /// distance is right cannot be told (named in
    /// `SplitData::duplicate_rows`).
    DuplicateRow,
    /// A frame with several valid drone boxes whose metadata row does not
    /// say (by a `box_index` column) which one its distance belongs to.
    SeveralDrones,
    /// A label line skipped under `--lenient`.
    MalformedLabelLine,
    /// A CSV line skipped under `--lenient`.
    MalformedCsvLine,
}

impl DropReason {
    pub const ALL: [DropReason; 14] = [
        DropReason::MissingImage,
        DropReason::MissingLabel,
        DropReason::EmptyLabel,
        DropReason::NanDistance,
        DropReason::NonNumericDistance,
        DropReason::NegativeDistance,
        DropReason::UnreadableImage,
        DropReason::BadBox,
        DropReason::NoMetadataRow,
        DropReason::NoMetadataFile,
        DropReason::DuplicateRow,
        DropReason::SeveralDrones,
        DropReason::MalformedLabelLine,
        DropReason::MalformedCsvLine,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DropReason::MissingImage => "missing_image",
            DropReason::MissingLabel => "missing_label",
            DropReason::EmptyLabel => "empty_label",
            DropReason::NanDistance => "nan_distance",
            DropReason::NonNumericDistance => "non_numeric_distance",
            DropReason::NegativeDistance => "negative_distance",
            DropReason::UnreadableImage => "unreadable_image",
            DropReason::BadBox => "bad_box",
            DropReason::NoMetadataRow => "no_metadata_row",
            DropReason::NoMetadataFile => "no_metadata_file",
            DropReason::DuplicateRow => "duplicate_row",
            DropReason::SeveralDrones => "several_drones",
            DropReason::MalformedLabelLine => "malformed_label_line",
            DropReason::MalformedCsvLine => "malformed_csv_line",
        }
    }
}

/// Drop counts per reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct DropCounts(pub BTreeMap<DropReason, u64>);

impl DropCounts {
    pub fn add(&mut self, reason: DropReason, n: u64) {
        if n > 0 {
            *self.0.entry(reason).or_default() += n;
        }
    }

    pub fn get(&self, reason: DropReason) -> u64 {
        self.0.get(&reason).copied().unwrap_or(0)
    }

    pub fn total(&self) -> u64 {
        self.0.values().sum()
    }

    pub fn merge(&mut self, other: &DropCounts) {
        for (&r, &n) in &other.0 {
            self.add(r, n);
        }
    }
}

/// A label or metadata line skipped under `ReadOptions::lenient`, kept
/// (not only counted) so that a report can say which file to fix.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SkippedLine {
    pub path: PathBuf,
    /// 1-based; 0 where the CSV parser could not tell.
    pub line: u64,
    pub reason: String,
}

/// An image behind an `unreadable_image` drop, kept (not only counted) so
/// that a report can say which file to replace.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct UnreadableImage {
    pub path: PathBuf,
    pub reason: String,
}

/// Metadata rows naming one image (and box) more than once, all dropped
/// as `duplicate_row`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct DuplicateRows {
    /// The metadata file.
    pub path: PathBuf,
    pub img_name: String,
    /// 1-based lines of every row involved.
    pub lines: Vec<u64>,
}

/// A flight whose metadata file is missing: its images are counted as
/// `no_metadata_file`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct MissingMetadata {
    pub date: String,
    pub flight: String,
    /// Where the reader looked for it.
    pub expected: PathBuf,
    pub images: usize,
}

/// A flight with both label folders: the one read and the one ignored.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LabelDirChoice {
    pub flight_dir: PathBuf,
    pub used: String,
    pub used_files: usize,
    pub ignored: String,
    pub ignored_files: usize,
}
