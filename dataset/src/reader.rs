//! Reading a dataset root into samples and drop counts.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use dronedar_core::geometry::FrameSize;
use rayon::prelude::*;

use super::labels::read_labels;
use super::layout::{self, is_image, stem};
use super::metadata::{Distance, read_metadata};
use super::{
    Dataset, DropCounts, DropReason, Provenance, ReadOptions, Sample, SkippedLine, Split,
    SplitData, UnreadableImage,
};
use crate::error::{Error, Result};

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
            };
            for (f, read) in flights.iter().zip(&per_flight) {
                if f.split == split {
                    data.flights += 1;
                    data.samples.extend_from_slice(&read.samples);
                    data.drops.merge(&read.drops);
                    data.skipped_lines.extend_from_slice(&read.skipped_lines);
                    data.unreadable_images
                        .extend_from_slice(&read.unreadable_images);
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
    samples: Vec<Sample>,
    drops: DropCounts,
    skipped_lines: Vec<SkippedLine>,
    unreadable_images: Vec<UnreadableImage>,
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
    let FlightData {
        samples,
        drops,
        skipped_lines,
        unreadable_images,
    } = &mut out;
    let meta_path = layout::metadata_path(root, f.split, &f.date, &f.flight);
    if !meta_path.is_file() {
        drops.add(DropReason::NoMetadataRow, images.len() as u64);
        return Ok(out);
    }
    let meta = read_metadata(&meta_path, opts.lenient)?;
    drops.add(DropReason::MalformedCsvLine, meta.skipped.len() as u64);
    skipped_lines.extend(meta.skipped);
    let label_dir = layout::label_dir(&f.dir);
    let mut seen = std::collections::HashSet::new();
    for row in &meta.rows {
        // Metadata may name images with or without their extension.
        let Some(file) = images.get(stem(&row.img_name)) else {
            drops.add(DropReason::MissingImage, 1);
            continue;
        };
        seen.insert(stem(file).to_owned());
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
        let label_path = label_dir.join(format!("{}.txt", stem(file)));
        if !label_path.is_file() {
            drops.add(DropReason::MissingLabel, 1);
            continue;
        }
        let label = read_labels(&label_path, opts.lenient)?;
        drops.add(DropReason::MalformedLabelLine, label.skipped.len() as u64);
        skipped_lines.extend(label.skipped);
        let drones: Vec<_> = label
            .boxes
            .iter()
            .filter(|b| b.class == opts.drone_class)
            .collect();
        if drones.is_empty() {
            drops.add(DropReason::EmptyLabel, 1);
            continue;
        }
        let image = images_dir.join(file);
        let frame = match frame_size(&image) {
            Ok(frame) => frame,
            Err(reason) => {
                drops.add(DropReason::UnreadableImage, 1);
                unreadable_images.push(UnreadableImage {
                    path: image,
                    reason,
                });
                continue;
            }
        };
        for (i, yolo) in drones.into_iter().enumerate() {
            let bbox = yolo.to_px(frame);
            if bbox.crop_rect(frame).is_err() {
                drops.add(DropReason::BadBox, 1);
                continue;
            }
            samples.push(Sample {
                split: f.split,
                image: image.clone(),
                frame,
                bbox,
                range_ft,
                provenance: Provenance {
                    date: f.date.clone(),
                    flight: f.flight.clone(),
                    img_name: file.clone(),
                    box_index: i as u32,
                },
                span_m: row.span_m,
                focal_px: row.focal_px,
            });
        }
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
