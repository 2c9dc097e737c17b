//! `prepare`: decode every frame once, cut its drones' crops through
//! `dronedar-core` at each training size, and write one [`crate::cache`]
//! file per size. Frames are decoded in parallel; crops are written with
//! positioned writes straight into their slots, so memory stays at a few
//! frames per thread whatever the dataset size.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use dronedar_core::contract::PREPROCESSING;
use dronedar_core::features::{BoxContext, BoxFeatureSet};
use dronedar_core::geometry::Intrinsics;
use dronedar_core::sample::Preprocessor;
use indicatif::ProgressBar;
use rayon::prelude::*;

use crate::cache::{BOX_VALUES, Layout, Trailer};
use crate::contact_sheet::MAX_PIXELS;
use crate::dataset::{Dataset, Sample};
use crate::error::{Error, Result};

/// What a run wrote and how fast.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareReport {
    pub files: Vec<PathBuf>,
    pub frames: usize,
    pub samples: usize,
    pub seconds: f64,
}

impl PrepareReport {
    pub fn frames_per_second(&self) -> f64 {
        self.frames as f64 / self.seconds.max(1e-9)
    }
}

/// The cache file name for a crop size.
pub fn cache_file_name(size: u32) -> String {
    format!("crops_{size}.ddc")
}

/// Crop sides `prepare` can cut: at least one, each within 1..=2048.
pub fn check_sizes(sizes: &[u32]) -> Result<()> {
    let max = dronedar_core::contract::MAX_INPUT_SIZE;
    match sizes.iter().find(|&&s| s == 0 || s > max) {
        _ if sizes.is_empty() => Err(Error::Argument("--size: no crop size given".into())),
        Some(s) => Err(Error::Argument(format!(
            "--size {s}: crop sizes must be within 1..={max}"
        ))),
        None => Ok(()),
    }
}

/// Runs of consecutive samples from the same image (the reader emits a
/// frame's drones together), so each frame is decoded once.
pub(crate) fn frames_of(samples: &[&Sample]) -> Vec<std::ops::Range<usize>> {
    let mut out: Vec<std::ops::Range<usize>> = Vec::new();
    for (i, s) in samples.iter().enumerate() {
        match out.last_mut() {
            Some(r) if samples[r.start].image == s.image => r.end = i + 1,
            _ => out.push(i..i + 1),
        }
    }
    out
}

/// Writes `out_dir/crops_<size>.ddc` for each of `sizes`.
pub fn prepare(
    ds: &Dataset,
    out_dir: &Path,
    sizes: &[u32],
    feature_set: BoxFeatureSet,
    progress: Option<&ProgressBar>,
) -> Result<PrepareReport> {
    check_sizes(sizes)?;
    if feature_set.needs_intrinsics()
        && let Some(s) = ds.samples().find(|s| s.focal_px.is_none())
    {
        return Err(Error::Argument(format!(
            "feature set {} needs each frame's focal length (a focal_px metadata column, \
             which LRDDv3 lacks); {} has none",
            feature_set.name(),
            s.image.display()
        )));
    }
    let start = Instant::now();
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let samples: Vec<&Sample> = ds.samples().collect();
    let dim = feature_set.dim();

    // Features, ranges, boxes and splits are small: computed here, in order.
    let mut features = vec![0f32; samples.len() * dim];
    let mut boxes = Vec::with_capacity(samples.len() * BOX_VALUES);
    for (s, slot) in samples.iter().zip(features.chunks_exact_mut(dim.max(1))) {
        let ctx = context(s, None);
        feature_set
            .compute_into(&s.bbox, &ctx, slot)
            .map_err(|e| Error::core(&s.image, e))?;
        let b = s.bbox;
        boxes.extend_from_slice(&[
            b.x_min,
            b.y_min,
            b.width,
            b.height,
            s.frame.width as f32,
            s.frame.height as f32,
        ]);
    }
    let ranges: Vec<f32> = samples.iter().map(|s| s.range_ft).collect();
    let splits: Vec<u8> = samples.iter().map(|s| s.split.code()).collect();
    let trailer = Trailer {
        feature_set: feature_set.name().to_owned(),
        preprocessing: PREPROCESSING.to_owned(),
        source_root: ds.root.clone(),
        provenance: samples.iter().map(|s| s.provenance.clone()).collect(),
    };
    let trailer = serde_json::to_vec(&trailer).map_err(|e| Error::Argument(e.to_string()))?;

    // Each cache is written as `<name>.partial` with a zeroed header and
    // renamed only once complete (see `crate::cache`); a failure removes
    // the partial files, and an older cache of the same name is removed
    // first so that a failed run never leaves one that `train` accepts.
    let mut outputs = Vec::new();
    let result = write_caches(
        out_dir,
        sizes,
        dim,
        &samples,
        &[
            bytemuck::cast_slice(&features),
            bytemuck::cast_slice(&ranges),
            bytemuck::cast_slice(&boxes),
            &splits,
            &trailer,
        ],
        progress,
        &mut outputs,
    );
    let frames = match result {
        Ok(frames) => frames,
        Err(e) => {
            for (partial, _) in &outputs {
                let _ = std::fs::remove_file(partial);
            }
            return Err(e);
        }
    };
    let mut files = Vec::new();
    for (partial, path) in outputs {
        std::fs::rename(&partial, &path).map_err(|e| Error::io(&partial, e))?;
        files.push(path);
    }
    Ok(PrepareReport {
        files,
        frames,
        samples: samples.len(),
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Writes every size's `.partial` file completely (header last) and
/// returns the frame count; `outputs` collects (partial, final) paths as
/// they are created, so the caller can remove them on error.
fn write_caches(
    out_dir: &Path,
    sizes: &[u32],
    dim: usize,
    samples: &[&Sample],
    [features, ranges, boxes, splits, trailer]: &[&[u8]; 5],
    progress: Option<&ProgressBar>,
    outputs: &mut Vec<(PathBuf, PathBuf)>,
) -> Result<usize> {
    let count = samples.len() as u64;
    let mut files = Vec::new();
    for &size in sizes {
        let path = out_dir.join(cache_file_name(size));
        let partial = out_dir.join(format!("{}.partial", cache_file_name(size)));
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(Error::io(&path, e)),
        }
        let layout = Layout::new(size, dim as u32, count);
        // Readable too: the checksum is computed from a map of the file.
        let file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&partial)
            .map_err(|e| Error::io(&partial, e))?;
        outputs.push((partial.clone(), path));
        let write = |bytes: &[u8], at: u64| {
            file.write_all_at(bytes, at)
                .map_err(|e| Error::io(&partial, e))
        };
        // The header stays zero (no magic) until the file is complete.
        write(&[0u8; crate::cache::HEADER_LEN as usize], 0)?;
        write(features, layout.features)?;
        write(ranges, layout.ranges)?;
        write(boxes, layout.boxes)?;
        write(splits, layout.splits)?;
        write(trailer, layout.trailer)?;
        files.push((partial, layout, file));
    }

    let frames = frames_of(samples);
    frames.par_iter().try_for_each_init(
        || (Preprocessor::new(), Vec::new()),
        |(pre, buf), range| -> Result<()> {
            let first = samples[range.start];
            let bytes = std::fs::read(&first.image).map_err(|e| Error::io(&first.image, e))?;
            let img = dronedar_core::decode::decode_rgb8(&bytes, MAX_PIXELS)
                .map_err(|e| Error::core(&first.image, e))?;
            let view = img.view();
            for i in range.clone() {
                let s = samples[i];
                let ctx = context(s, None);
                for (path, layout, file) in &files {
                    buf.resize(layout.crop_len(), 0);
                    pre.crop_u8(layout.input_size, &view, &s.bbox, &ctx, buf)
                        .map_err(|e| Error::core(&s.image, e))?;
                    let at = layout.crops + i as u64 * layout.crop_len() as u64;
                    file.write_all_at(buf, at).map_err(|e| Error::io(path, e))?;
                }
            }
            if let Some(p) = progress {
                p.inc(1);
            }
            Ok(())
        },
    )?;
    for (path, layout, file) in &files {
        file.sync_all().map_err(|e| Error::io(path, e))?;
        let file_len = layout.file_len(trailer.len() as u64);
        // SAFETY: the partial file is ours, written above and not resized
        // while mapped.
        let map = unsafe { memmap2::Mmap::map(file) }.map_err(|e| Error::io(path, e))?;
        if map.len() as u64 != file_len {
            return Err(Error::Cache {
                path: path.clone(),
                reason: format!("wrote {} bytes, expected {file_len}", map.len()),
            });
        }
        let crc = crate::cache::body_crc(&map);
        drop(map);
        file.write_all_at(&layout.header(file_len, crc), 0)
            .map_err(|e| Error::io(path, e))?;
        file.sync_all().map_err(|e| Error::io(path, e))?;
    }
    Ok(frames.len())
}

/// What features may use of a sample's frame: its size and, where the
/// metadata (or else `fallback_focal_px`) gives a focal length, a centred
/// pinhole lens.
pub(crate) fn context(s: &Sample, fallback_focal_px: Option<f64>) -> BoxContext {
    BoxContext {
        frame: s.frame,
        intrinsics: s.focal_px.or(fallback_focal_px).map(|f| Intrinsics {
            fx: f,
            fy: f,
            cx: f64::from(s.frame.width) / 2.0,
            cy: f64::from(s.frame.height) / 2.0,
        }),
    }
}

/// Frames (distinct images) among a dataset's samples, for progress bars.
pub fn frame_count(ds: &Dataset) -> usize {
    let samples: Vec<&Sample> = ds.samples().collect();
    frames_of(&samples).len()
}
