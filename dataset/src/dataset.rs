//! A whole dataset root as read: per split its samples, drop counts and
//! the diagnostics behind them, and what a summary warns about.

use std::path::PathBuf;

use serde::Serialize;

use crate::drops::{
    DropCounts, DropReason, DuplicateRows, LabelDirChoice, MissingMetadata, SkippedLine,
    UnreadableImage,
};
use crate::labelled::LabelledBox;
use crate::split::Split;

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
    pub samples: Vec<LabelledBox>,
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
    pub fn samples(&self) -> impl Iterator<Item = &LabelledBox> {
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

#[cfg(test)]
mod tests {
    use std::path::Path;

    use dronedar_core::geometry::{BoxPx, FrameSize};

    use super::*;
    use crate::labelled::Provenance;

    fn sample(split: Split, image: &str, box_index: u32) -> LabelledBox {
        LabelledBox {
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
            class: None,
            focal_px: None,
        }
    }

    fn split(split: Split, samples: Vec<LabelledBox>) -> SplitData {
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
