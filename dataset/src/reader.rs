//! Reading a dataset root into samples and drop counts.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};

use dronedar_core::geometry::FrameSize;
use rayon::prelude::*;

use crate::dataset::{Dataset, FlightSummary, SplitData};
use crate::drops::{
    DropCounts, DropReason, DuplicateRows, LabelDirChoice, MissingMetadata, SkippedLine,
    UnreadableImage,
};
use crate::error::{Error, Result};
use crate::labelled::{LabelledBox, Provenance};
use crate::labels::{LabelFile, read_labels};
use crate::layout::{self, is_image, stem};
use crate::metadata::{Distance, MetadataFile, read_metadata};
use crate::split::Split;

/// How to read a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadOptions {
    /// The YOLO class that is a drone; other classes are ignored.
    pub drone_class: u32,
    /// Skip and count malformed label/CSV lines instead of failing.
    pub lenient: bool,
}

/// Image headers sit near the start of the file; reading a prefix keeps a
/// scan of 100k 4K frames from reading hundreds of gigabytes. Files whose
/// header lies further in (large EXIF blocks) are read whole.
const HEADER_PREFIX: u64 = 256 * 1024;

/// One flight directory found under a split.
struct FlightRef {
    split: Split,
    date: String,
    flight: String,
    dir: PathBuf,
}

/// Reads every split under `root`. A split directory that does not exist is
/// an empty split; a root with none of them is an error.
pub fn read_dataset(root: &Path, opts: &ReadOptions) -> Result<Dataset> {
    if !root.is_dir() {
        return Err(Error::Layout {
            path: root.to_owned(),
            reason: if root.exists() {
                "not a directory (a dataset root holds train/, val/, test/ and metadata/)".into()
            } else {
                "no such directory".into()
            },
        });
    }
    let mut flights = Vec::new();
    let mut found_split = false;
    for split in Split::ALL {
        let dir = root.join(split.name());
        if !dir.is_dir() {
            continue;
        }
        found_split = true;
        for date in sorted_subdirs(&dir)? {
            for flight in sorted_subdirs(&dir.join(&date))? {
                let fdir = layout::flight_dir(root, split, &date, &flight);
                if fdir.join("images").is_dir() {
                    flights.push(FlightRef {
                        split,
                        date: date.clone(),
                        flight,
                        dir: fdir,
                    });
                }
            }
        }
    }
    if !found_split {
        return Err(Error::Layout {
            path: root.to_owned(),
            reason: "no train/, val/ or test/ directory".into(),
        });
    }
    let per_flight: Vec<FlightData> = flights
        .par_iter()
        .map(|f| read_flight(root, f, opts))
        .collect::<Result<_>>()?;
    let splits = Split::ALL
        .into_iter()
        .filter(|s| root.join(s.name()).is_dir())
        .map(|split| {
            let mut data = SplitData {
                split,
                flights: 0,
                samples: Vec::new(),
                drops: DropCounts::default(),
                skipped_lines: Vec::new(),
                unreadable_images: Vec::new(),
                per_flight: Vec::new(),
                duplicate_rows: Vec::new(),
                missing_metadata: Vec::new(),
                label_dir_choices: Vec::new(),
            };
            for (f, read) in flights.iter().zip(&per_flight) {
                if f.split == split {
                    data.flights += 1;
                    data.samples.extend_from_slice(&read.samples);
                    data.drops.merge(&read.drops);
                    data.skipped_lines.extend_from_slice(&read.skipped_lines);
                    data.unreadable_images
                        .extend_from_slice(&read.unreadable_images);
                    data.per_flight.push(FlightSummary {
                        date: f.date.clone(),
                        flight: f.flight.clone(),
                        samples: read.samples.len(),
                        drops: read.drops.clone(),
                    });
                    data.duplicate_rows.extend_from_slice(&read.duplicate_rows);
                    data.missing_metadata
                        .extend(read.missing_metadata.iter().cloned());
                    data.label_dir_choices
                        .extend(read.label_dir_choice.iter().cloned());
                }
            }
            data
        })
        .collect();
    Ok(Dataset {
        root: root.to_owned(),
        splits,
    })
}

fn sorted_subdirs(dir: &Path) -> Result<Vec<String>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        if entry.path().is_dir()
            && let Some(name) = entry.file_name().to_str()
        {
            out.push(name.to_owned());
        }
    }
    out.sort();
    Ok(out)
}

/// What one flight contributes to its split.
#[derive(Default)]
struct FlightData {
    samples: Vec<LabelledBox>,
    drops: DropCounts,
    skipped_lines: Vec<SkippedLine>,
    unreadable_images: Vec<UnreadableImage>,
    duplicate_rows: Vec<DuplicateRows>,
    missing_metadata: Option<MissingMetadata>,
    label_dir_choice: Option<LabelDirChoice>,
}

/// `.txt` files in `dir` (0 when it cannot be listed).
fn txt_files(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |rd| {
        rd.filter_map(|e| e.ok())
            .filter(|e| e.path().extension().is_some_and(|x| x == "txt"))
            .count()
    })
}

/// Indices of the rows that name an image (by stem) another row names
/// too, and one [`DuplicateRows`] per such image. Rows that each give a
/// different `box_index` of one frame are not duplicates; a row without
/// one is a duplicate of every other row of its image.
fn duplicates(meta: &MetadataFile, path: &Path) -> (HashSet<usize>, Vec<DuplicateRows>) {
    let mut groups: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, row) in meta.rows.iter().enumerate() {
        groups.entry(stem(&row.img_name)).or_default().push(i);
    }
    let mut dup = HashSet::new();
    let mut named = Vec::new();
    for rows in groups.values().filter(|g| g.len() > 1) {
        let clash: Vec<usize> = rows
            .iter()
            .copied()
            .filter(|&i| {
                rows.iter().any(|&j| {
                    let (a, b) = (meta.rows[i].box_index, meta.rows[j].box_index);
                    j != i && (a.is_none() || b.is_none() || a == b)
                })
            })
            .collect();
        if let Some(&first) = clash.first() {
            named.push(DuplicateRows {
                path: path.to_owned(),
                img_name: meta.rows[first].img_name.clone(),
                lines: clash.iter().map(|&i| meta.rows[i].line).collect(),
            });
            dup.extend(clash);
        }
    }
    // In file order, so that reports are reproducible.
    named.sort_by_key(|d| d.lines.first().copied());
    (dup, named)
}

fn read_flight(root: &Path, f: &FlightRef, opts: &ReadOptions) -> Result<FlightData> {
    let images_dir = f.dir.join("images");
    let mut images: BTreeMap<String, String> = BTreeMap::new();
    for entry in std::fs::read_dir(&images_dir).map_err(|e| Error::io(&images_dir, e))? {
        let entry = entry.map_err(|e| Error::io(&images_dir, e))?;
        if let Some(name) = entry.file_name().to_str()
            && is_image(name)
        {
            images.insert(stem(name).to_owned(), name.to_owned());
        }
    }
    let mut out = FlightData::default();
    let meta_path = layout::metadata_path(root, f.split, &f.date, &f.flight);
    if !meta_path.is_file() {
        out.drops
            .add(DropReason::NoMetadataFile, images.len() as u64);
        out.missing_metadata = Some(MissingMetadata {
            date: f.date.clone(),
            flight: f.flight.clone(),
            expected: meta_path,
            images: images.len(),
        });
        return Ok(out);
    }
    let meta = read_metadata(&meta_path, opts.lenient)?;
    let FlightData {
        samples,
        drops,
        skipped_lines,
        unreadable_images,
        duplicate_rows,
        label_dir_choice,
        ..
    } = &mut out;
    drops.add(DropReason::MalformedCsvLine, meta.skipped.len() as u64);
    skipped_lines.extend(meta.skipped.iter().cloned());
    let label_dir = layout::label_dir(&f.dir);
    let present: Vec<PathBuf> = layout::LABEL_DIRS
        .iter()
        .map(|d| f.dir.join(d))
        .filter(|p| p.is_dir())
        .collect();
    if let [used, ignored, ..] = &present[..] {
        let name = |p: &Path| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        *label_dir_choice = Some(LabelDirChoice {
            flight_dir: f.dir.clone(),
            used: name(used),
            used_files: txt_files(used),
            ignored: name(ignored),
            ignored_files: txt_files(ignored),
        });
    }
    let (dup, named) = duplicates(&meta, &meta_path);
    duplicate_rows.extend(named);
    // A frame's label file and header are read once however many rows
    // name it, so a malformed line or an unreadable image counts once.
    let mut labels: HashMap<String, Option<LabelFile>> = HashMap::new();
    let mut frames: HashMap<String, Option<FrameSize>> = HashMap::new();
    // An image whose row was a skipped (malformed) line is counted by
    // that line's `malformed_csv_line`, not again as `no_metadata_row`.
    let mut seen: HashSet<String> = meta
        .skipped_images
        .iter()
        .map(|n| stem(n).to_owned())
        .collect();
    for (row_index, row) in meta.rows.iter().enumerate() {
        // Metadata may name images with or without their extension.
        let Some(file) = images.get(stem(&row.img_name)) else {
            drops.add(DropReason::MissingImage, 1);
            continue;
        };
        let key = stem(file).to_owned();
        seen.insert(key.clone());
        if dup.contains(&row_index) {
            drops.add(DropReason::DuplicateRow, 1);
            continue;
        }
        let range_ft = match row.distance {
            Distance::Feet(d) => d as f32,
            Distance::Nan => {
                drops.add(DropReason::NanDistance, 1);
                continue;
            }
            Distance::NonNumeric => {
                drops.add(DropReason::NonNumericDistance, 1);
                continue;
            }
            Distance::Negative => {
                drops.add(DropReason::NegativeDistance, 1);
                continue;
            }
        };
        let label = match labels.get(&key) {
            Some(l) => l.clone(),
            None => {
                let label_path = label_dir.join(format!("{key}.txt"));
                let label = if label_path.is_file() {
                    let l = read_labels(&label_path, opts.lenient)?;
                    drops.add(DropReason::MalformedLabelLine, l.skipped.len() as u64);
                    skipped_lines.extend(l.skipped.iter().cloned());
                    Some(l)
                } else {
                    None
                };
                labels.insert(key.clone(), label.clone());
                label
            }
        };
        let Some(label) = label else {
            drops.add(DropReason::MissingLabel, 1);
            continue;
        };
        let drones: Vec<_> = label
            .boxes
            .iter()
            .filter(|b| b.class == opts.drone_class)
            .collect();
        if drones.is_empty() {
            // A file whose only lines were malformed lost its drone to
            // them, already counted as `malformed_label_line`.
            if label.skipped.is_empty() {
                drops.add(DropReason::EmptyLabel, 1);
            }
            continue;
        }
        let image = images_dir.join(file);
        let frame = match frames.get(&key) {
            Some(&Some(frame)) => frame,
            // Counted (and named) at the frame's first row.
            Some(None) => continue,
            None => match frame_size(&image) {
                Ok(frame) => {
                    frames.insert(key.clone(), Some(frame));
                    frame
                }
                Err(reason) => {
                    frames.insert(key.clone(), None);
                    drops.add(DropReason::UnreadableImage, 1);
                    unreadable_images.push(UnreadableImage {
                        path: image,
                        reason,
                    });
                    continue;
                }
            },
        };
        let valid = |i: usize| {
            let bbox = drones[i].to_px(frame);
            bbox.crop_rect(frame).is_ok().then_some(bbox)
        };
        // Which drone the row's distance is of: the one it names, else
        // the frame's only valid one.
        let (index, bbox) = match row.box_index {
            Some(k) => match drones.get(k as usize).and_then(|_| valid(k as usize)) {
                Some(b) => (k as usize, b),
                None => {
                    drops.add(DropReason::BadBox, 1);
                    continue;
                }
            },
            None => {
                let ok: Vec<(usize, _)> = (0..drones.len())
                    .filter_map(|i| valid(i).map(|b| (i, b)))
                    .collect();
                drops.add(DropReason::BadBox, (drones.len() - ok.len()) as u64);
                match ok[..] {
                    [one] => one,
                    [] => continue,
                    _ => {
                        drops.add(DropReason::SeveralDrones, 1);
                        continue;
                    }
                }
            }
        };
        samples.push(LabelledBox {
            split: f.split,
            image,
            frame,
            bbox,
            range_ft,
            provenance: Provenance {
                date: f.date.clone(),
                flight: f.flight.clone(),
                img_name: file.clone(),
                box_index: index as u32,
            },
            span_m: row.span_m,
            class: row.class.clone(),
            focal_px: row.focal_px,
        });
    }
    let unlisted = images.keys().filter(|s| !seen.contains(*s)).count();
    drops.add(DropReason::NoMetadataRow, unlisted as u64);
    Ok(out)
}

/// The frame size from the image header, or why it cannot be read.
fn frame_size(path: &Path) -> std::result::Result<FrameSize, String> {
    let text = |e: &dyn std::fmt::Display| e.to_string();
    let file = std::fs::File::open(path).map_err(|e| text(&e))?;
    let mut prefix = Vec::new();
    file.take(HEADER_PREFIX)
        .read_to_end(&mut prefix)
        .map_err(|e| text(&e))?;
    let (w, h) = match dronedar_core::decode::dimensions(&prefix) {
        Ok(d) => d,
        Err(_) => {
            let whole = std::fs::read(path).map_err(|e| text(&e))?;
            dronedar_core::decode::dimensions(&whole).map_err(|e| text(&e))?
        }
    };
    FrameSize::new(w, h).map_err(|e| text(&e))
}
