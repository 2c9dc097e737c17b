//! The LRDDv3 dataset layout, read into samples (one per labelled drone).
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
//! lenient, in which case they too are counted. [`metrics`] scores range
//! predictions per the paper's distance regimes, for every evaluator
//! (trainer tables, the server's tracking evaluation).

mod error;
pub mod labels;
pub mod layout;
pub mod metadata;
pub mod metrics;
mod reader;
pub mod stats;

use std::path::PathBuf;

use dronedar_core::geometry::{BoxPx, FrameSize};
use serde::Serialize;

pub use error::{Error, Result};
pub use reader::read_dataset;

/// The official benchmark splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// The directory name.
    pub const fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// The byte stored in the crop cache.
    pub const fn code(self) -> u8 {
        self as u8
    }

    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code)).copied()
    }

    /// The split named like its directory.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// Where a sample came from, enough to find the frame and label again.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
pub struct Provenance {
    pub date: String,
    pub flight: String,
    pub img_name: String,
    /// Index of the drone among the label file's drone lines.
    pub box_index: u32,
}

/// One labelled drone in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub split: Split,
    pub image: PathBuf,
    pub frame: FrameSize,
    pub bbox: BoxPx,
    pub range_ft: f32,
    pub provenance: Provenance,
    /// Generator truths, present in synthetic metadata only.
    pub span_m: Option<f64>,
    pub focal_px: Option<f64>,
}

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
    /// named in [`SplitData::missing_metadata`]).
    NoMetadataFile,
    /// A metadata row whose image (and box, where the row names one) is
    /// named by another row too: every such row is dropped, since which
    /// distance is right cannot be told (named in
    /// [`SplitData::duplicate_rows`]).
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
pub struct DropCounts(pub std::collections::BTreeMap<DropReason, u64>);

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

/// A label or metadata line skipped under [`ReadOptions::lenient`], kept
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

/// What one flight gave: its samples count and drops per reason.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FlightSummary {
    pub date: String,
    pub flight: String,
    pub samples: usize,
    pub drops: DropCounts,
}

/// Everything read from one split.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitData {
    pub split: Split,
    /// Flights found (those with an `images/` directory).
    pub flights: usize,
    pub samples: Vec<Sample>,
    pub drops: DropCounts,
    /// The lines behind the `malformed_*_line` drops, in file order.
    pub skipped_lines: Vec<SkippedLine>,
    /// The images behind the `unreadable_image` drops.
    pub unreadable_images: Vec<UnreadableImage>,
    /// Samples and drops of each flight, in read order.
    pub per_flight: Vec<FlightSummary>,
    /// The rows behind the `duplicate_row` drops.
    pub duplicate_rows: Vec<DuplicateRows>,
    /// The flights behind the `no_metadata_file` drops.
    pub missing_metadata: Vec<MissingMetadata>,
    /// Flights that have both `labels/` and `final_labels/`.
    pub label_dir_choices: Vec<LabelDirChoice>,
}

/// A whole dataset root.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub root: PathBuf,
    pub splits: Vec<SplitData>,
}

impl Dataset {
    pub fn split(&self, split: Split) -> Option<&SplitData> {
        self.splits.iter().find(|s| s.split == split)
    }

    /// All samples, train then val then test, in file order.
    pub fn samples(&self) -> impl Iterator<Item = &Sample> {
        self.splits.iter().flat_map(|s| s.samples.iter())
    }

    /// Drops every sample of the given images as `unreadable_image` (one
    /// per frame, as the reader counts it) when a later stage finds that
    /// their pixels cannot be decoded; `images` holds (path, reason) pairs,
    /// an image named twice counts once (with its first reason). Returns
    /// how many samples went.
    pub fn drop_unreadable<'a>(
        &mut self,
        images: impl IntoIterator<Item = (&'a std::path::Path, &'a str)>,
    ) -> usize {
        let mut order = Vec::new();
        let mut reasons = std::collections::HashMap::new();
        for (path, reason) in images {
            if let std::collections::hash_map::Entry::Vacant(e) = reasons.entry(path) {
                e.insert(reason);
                order.push(path);
            }
        }
        let mut removed = 0;
        for data in &mut self.splits {
            // Each image hit, with its flight (date, flight).
            let mut hit = std::collections::HashMap::new();
            let mut lost = std::collections::HashMap::<(String, String), usize>::new();
            let before = data.samples.len();
            data.samples.retain(|s| {
                let gone = reasons.contains_key(s.image.as_path());
                if gone {
                    let key = (s.provenance.date.clone(), s.provenance.flight.clone());
                    *lost.entry(key.clone()).or_default() += 1;
                    hit.insert(s.image.clone(), key);
                }
                !gone
            });
            removed += before - data.samples.len();
            for f in &mut data.per_flight {
                let key = (f.date.clone(), f.flight.clone());
                f.samples -= lost.get(&key).copied().unwrap_or(0).min(f.samples);
            }
            // In the caller's order, so that reports are reproducible.
            for &path in order.iter().filter(|p| hit.contains_key(**p)) {
                data.drops.add(DropReason::UnreadableImage, 1);
                let (date, flight) = &hit[path];
                if let Some(f) = data
                    .per_flight
                    .iter_mut()
                    .find(|f| &f.date == date && &f.flight == flight)
                {
                    f.drops.add(DropReason::UnreadableImage, 1);
                }
                data.unreadable_images.push(UnreadableImage {
                    path: path.to_owned(),
                    reason: reasons[path].to_owned(),
                });
            }
        }
        removed
    }
}

/// Lines of each kind named in [`Dataset::warnings`]; the rest are
/// counted (`summary.json` of `prepare` and `data inspect --out` names all).
pub const NAMED_WARNINGS: usize = 5;

impl Dataset {
    /// What a reader of the summary should know although nothing failed:
    /// flights with both label folders (and which one is read), flights
    /// without a metadata file, duplicated metadata rows. One line each,
    /// at most [`NAMED_WARNINGS`] of a kind (then a count).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let mut capped = |lines: Vec<String>, what: &str| {
            let n = lines.len();
            out.extend(lines.into_iter().take(NAMED_WARNINGS));
            if n > NAMED_WARNINGS {
                out.push(format!("… and {} more {what}", n - NAMED_WARNINGS));
            }
        };
        let all = || self.splits.iter();
        capped(
            all()
                .flat_map(|d| &d.label_dir_choices)
                .map(|c| {
                    format!(
                        "{}: both {}/ ({} files) and {}/ ({} files); reading {}/, ignoring {}/",
                        c.flight_dir.display(),
                        c.used,
                        c.used_files,
                        c.ignored,
                        c.ignored_files,
                        c.used,
                        c.ignored
                    )
                })
                .collect(),
            "flight(s) with both label folders",
        );
        capped(
            all()
                .flat_map(|d| d.missing_metadata.iter().map(move |m| (d.split, m)))
                .map(|(split, m)| {
                    format!(
                        "{}/{}/{}: no metadata file {}; its {} image(s) dropped as no_metadata_file",
                        split.name(),
                        m.date,
                        m.flight,
                        m.expected.display(),
                        m.images
                    )
                })
                .collect(),
            "flight(s) without a metadata file",
        );
        capped(
            all()
                .flat_map(|d| &d.duplicate_rows)
                .map(|d| {
                    let lines: Vec<String> = d.lines.iter().map(u64::to_string).collect();
                    format!(
                        "{}: img_name {} on lines {}; all {} rows dropped as duplicate_row",
                        d.path.display(),
                        d.img_name,
                        lines.join(", "),
                        d.lines.len()
                    )
                })
                .collect(),
            "duplicated img_name(s)",
        );
        out
    }
}

/// How to read a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadOptions {
    /// The YOLO class that is a drone; other classes are ignored.
    pub drone_class: u32,
    /// Skip and count malformed label/CSV lines instead of failing.
    pub lenient: bool,
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn sample(split: Split, image: &str, box_index: u32) -> Sample {
        Sample {
            split,
            image: image.into(),
            frame: FrameSize::new(64, 64).unwrap(),
            bbox: BoxPx {
                x_min: 1.0,
                y_min: 1.0,
                width: 4.0,
                height: 4.0,
            },
            range_ft: 100.0,
            provenance: Provenance {
                date: "d".into(),
                flight: "f".into(),
                img_name: image.into(),
                box_index,
            },
            span_m: None,
            focal_px: None,
        }
    }

    fn split(split: Split, samples: Vec<Sample>) -> SplitData {
        let samples_len = samples.len();
        SplitData {
            split,
            flights: 1,
            samples,
            drops: DropCounts::default(),
            skipped_lines: Vec::new(),
            unreadable_images: Vec::new(),
            per_flight: vec![FlightSummary {
                date: "d".into(),
                flight: "f".into(),
                samples: samples_len,
                drops: DropCounts::default(),
            }],
            duplicate_rows: Vec::new(),
            missing_metadata: Vec::new(),
            label_dir_choices: Vec::new(),
        }
    }

    #[test]
    fn drop_unreadable_counts_each_frame_once() {
        // `a` has two drones and is listed twice (and out of order), as when
        // a metadata file names an image on two rows.
        let mut ds = Dataset {
            root: "root".into(),
            splits: vec![
                split(
                    Split::Train,
                    vec![
                        sample(Split::Train, "a", 0),
                        sample(Split::Train, "b", 0),
                        sample(Split::Train, "a", 1),
                    ],
                ),
                split(Split::Val, vec![sample(Split::Val, "c", 0)]),
            ],
        };
        let gone = [
            (Path::new("a"), "truncated"),
            (Path::new("c"), "corrupt"),
            (Path::new("a"), "again"),
        ];
        assert_eq!(ds.drop_unreadable(gone), 3);
        let train = &ds.splits[0];
        assert_eq!(train.samples, vec![sample(Split::Train, "b", 0)]);
        assert_eq!(train.drops.get(DropReason::UnreadableImage), 1);
        assert_eq!(train.per_flight[0].samples, 1);
        assert_eq!(
            train.per_flight[0].drops.get(DropReason::UnreadableImage),
            1
        );
        assert_eq!(
            train.unreadable_images,
            vec![UnreadableImage {
                path: "a".into(),
                reason: "truncated".into()
            }]
        );
        let val = &ds.splits[1];
        assert!(val.samples.is_empty());
        assert_eq!(val.drops.get(DropReason::UnreadableImage), 1);
        assert_eq!(val.unreadable_images[0].reason, "corrupt");
    }
}
