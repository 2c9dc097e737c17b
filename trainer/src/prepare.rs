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

/// How `prepare` treats a frame it cannot read or decode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PrepareOptions {
    /// Leave such frames out (reported in [`PrepareReport::skipped`])
    /// instead of failing on the first one.
    pub lenient: bool,
}

/// A frame left out under [`PrepareOptions::lenient`]: the header the
/// reader checked was fine, the pixels behind it are not (a truncated or
/// corrupt JPEG), or the file could no longer be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedFrame {
    pub image: PathBuf,
    /// The samples (drones) of the frame that the caches lack.
    pub samples: usize,
    pub reason: String,
}

/// What a run wrote and how fast.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareReport {
    pub files: Vec<PathBuf>,
    /// Frames and samples in the caches (skipped ones excluded).
    pub frames: usize,
    pub samples: usize,
    pub skipped: Vec<SkippedFrame>,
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

/// Writes `out_dir/crops_<size>.ddc` for each of `sizes`; a frame that
/// cannot be decoded is an error naming it.
pub fn prepare(
    ds: &Dataset,
    out_dir: &Path,
    sizes: &[u32],
    feature_set: BoxFeatureSet,
    progress: Option<&ProgressBar>,
) -> Result<PrepareReport> {
    prepare_with(
        ds,
        out_dir,
        sizes,
        feature_set,
        PrepareOptions::default(),
        progress,
    )
}

/// [`prepare`], leaving undecodable frames out under `opts.lenient`.
pub fn prepare_with(
    ds: &Dataset,
    out_dir: &Path,
    sizes: &[u32],
    feature_set: BoxFeatureSet,
    opts: PrepareOptions,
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

    // Features are computed before any frame is decoded, so that a box the
    // feature set refuses fails the run at once.
    let mut features = vec![0f32; samples.len() * dim];
    for (s, slot) in samples.iter().zip(features.chunks_exact_mut(dim.max(1))) {
        let ctx = context(s, None);
        feature_set
            .compute_into(&s.bbox, &ctx, slot)
            .map_err(|e| Error::core(&s.image, e))?;
    }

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
        &features,
        feature_set,
        &ds.root,
        opts,
        progress,
        &mut outputs,
    );
    let written = match result {
        Ok(w) => w,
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
        frames: written.frames,
        samples: written.samples,
        skipped: written.skipped,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// What [`write_caches`] put into the caches.
struct Written {
    frames: usize,
    samples: usize,
    skipped: Vec<SkippedFrame>,
}

/// One frame's crops, every size's back to back per sample, or why the
/// frame could not be read or decoded (`Err` of the inner result).
type FrameCrops = std::result::Result<Vec<Vec<u8>>, Error>;

/// Writes every size's `.partial` file completely (header last); `outputs`
/// collects (partial, final) paths as they are created, so the caller can
/// remove them on error.
///
/// Frames are decoded and cropped in parallel a chunk at a time and their
/// crops written in sample order, packed: a frame left out under
/// `lenient` leaves no gap, and which samples the caches hold (hence
/// their count and the sections after the crops) is known only at the end.
#[allow(clippy::too_many_arguments)]
fn write_caches(
    out_dir: &Path,
    sizes: &[u32],
    dim: usize,
    samples: &[&Sample],
    features: &[f32],
    feature_set: BoxFeatureSet,
    root: &Path,
    opts: PrepareOptions,
    progress: Option<&ProgressBar>,
    outputs: &mut Vec<(PathBuf, PathBuf)>,
) -> Result<Written> {
    let mut files = Vec::new();
    for &size in sizes {
        let path = out_dir.join(cache_file_name(size));
        let partial = out_dir.join(format!("{}.partial", cache_file_name(size)));
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(Error::io(&path, e)),
        }
        // Readable too: the checksum is computed from a map of the file.
        let file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&partial)
            .map_err(|e| Error::io(&partial, e))?;
        outputs.push((partial.clone(), path));
        // The header stays zero (no magic) until the file is complete.
        file.write_all_at(&[0u8; crate::cache::HEADER_LEN as usize], 0)
            .map_err(|e| Error::io(&partial, e))?;
        files.push((partial, size, file));
    }

    let frames = frames_of(samples);
    // Enough frames per chunk to keep every thread busy; a chunk holds only
    // crops (a frame's pixels are dropped once it is cut), not frames.
    let chunk = rayon::current_num_threads().max(1) * 4;
    let mut kept: Vec<usize> = Vec::with_capacity(samples.len());
    let mut skipped = Vec::new();
    let mut kept_frames = 0;
    for part in frames.chunks(chunk) {
        let cut: Vec<Result<FrameCrops>> = part
            .par_iter()
            .map_init(Preprocessor::new, |pre, range| {
                crop_frame(pre, sizes, &samples[range.clone()])
            })
            .collect();
        for (range, crops) in part.iter().zip(cut) {
            let first = samples[range.start];
            match crops? {
                Ok(crops) => {
                    for (i, crop) in range.clone().zip(crops) {
                        let slot = kept.len() as u64;
                        let mut at = 0;
                        for (path, size, file) in &files {
                            let layout = Layout::new(*size, dim as u32, 0);
                            let len = layout.crop_len();
                            file.write_all_at(
                                &crop[at..at + len],
                                layout.crops + slot * len as u64,
                            )
                            .map_err(|e| Error::io(path, e))?;
                            at += len;
                        }
                        kept.push(i);
                    }
                    kept_frames += 1;
                }
                Err(e) if opts.lenient => skipped.push(SkippedFrame {
                    image: first.image.clone(),
                    samples: range.len(),
                    reason: root_cause(&e),
                }),
                Err(e) => {
                    return Err(Error::Data(format!(
                        "{}: {}; prepare --lenient leaves such frames out \
                         (counted as unreadable_image)",
                        first.image.display(),
                        root_cause(&e)
                    )));
                }
            }
            if let Some(p) = progress {
                p.inc(1);
            }
        }
    }
    if kept.is_empty() && !skipped.is_empty() {
        return Err(Error::Data(format!(
            "none of the {} frame(s) could be decoded (the first: {}: {})",
            skipped.len(),
            skipped[0].image.display(),
            skipped[0].reason
        )));
    }

    // The small per-sample sections, of the kept samples only.
    let count = kept.len() as u64;
    let kept_features: Vec<f32> = kept
        .iter()
        .flat_map(|&i| &features[i * dim..(i + 1) * dim])
        .copied()
        .collect();
    let ranges: Vec<f32> = kept.iter().map(|&i| samples[i].range_ft).collect();
    let boxes: Vec<f32> = kept
        .iter()
        .flat_map(|&i| {
            let s = samples[i];
            let b = s.bbox;
            [
                b.x_min,
                b.y_min,
                b.width,
                b.height,
                s.frame.width as f32,
                s.frame.height as f32,
            ]
        })
        .collect();
    debug_assert_eq!(boxes.len(), kept.len() * BOX_VALUES);
    let splits: Vec<u8> = kept.iter().map(|&i| samples[i].split.code()).collect();
    let trailer = Trailer {
        feature_set: feature_set.name().to_owned(),
        preprocessing: PREPROCESSING.to_owned(),
        source_root: root.to_owned(),
        provenance: kept
            .iter()
            .map(|&i| samples[i].provenance.clone())
            .collect(),
    };
    let trailer = serde_json::to_vec(&trailer).map_err(|e| Error::Argument(e.to_string()))?;
    for (path, size, file) in &files {
        let layout = Layout::new(*size, dim as u32, count);
        let write =
            |bytes: &[u8], at: u64| file.write_all_at(bytes, at).map_err(|e| Error::io(path, e));
        write(bytemuck::cast_slice(&kept_features), layout.features)?;
        write(bytemuck::cast_slice(&ranges), layout.ranges)?;
        write(bytemuck::cast_slice(&boxes), layout.boxes)?;
        write(&splits, layout.splits)?;
        write(&trailer, layout.trailer)?;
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
    Ok(Written {
        frames: kept_frames,
        samples: kept.len(),
        skipped,
    })
}

/// Reads, decodes and cuts one frame's samples (`frame`, all of one image)
/// at every size. The outer error is a crop the core refuses, fatal even
/// under `lenient` (the reader has checked every box against the header);
/// the inner one a file that cannot be read or decoded.
fn crop_frame(pre: &mut Preprocessor, sizes: &[u32], frame: &[&Sample]) -> Result<FrameCrops> {
    let Some(first) = frame.first() else {
        return Ok(Ok(Vec::new()));
    };
    let bytes = match std::fs::read(&first.image) {
        Ok(b) => b,
        Err(e) => return Ok(Err(Error::io(&first.image, e))),
    };
    let img = match dronedar_core::decode::decode_rgb8(&bytes, MAX_PIXELS) {
        Ok(img) => img,
        Err(e) => return Ok(Err(Error::core(&first.image, e))),
    };
    drop(bytes);
    let view = img.view();
    let total: usize = sizes.iter().map(|&s| 3 * s as usize * s as usize).sum();
    let mut out = Vec::with_capacity(frame.len());
    for s in frame {
        let ctx = context(s, None);
        let mut crop = vec![0u8; total];
        let mut at = 0;
        for &size in sizes {
            let len = 3 * size as usize * size as usize;
            pre.crop_u8(size, &view, &s.bbox, &ctx, &mut crop[at..at + len])
                .map_err(|e| Error::core(&s.image, e))?;
            at += len;
        }
        out.push(crop);
    }
    Ok(Ok(out))
}

/// The cause without the path prefix (a [`SkippedFrame`] names the file).
fn root_cause(e: &Error) -> String {
    match e {
        Error::CoreAt { source, .. } => source.to_string(),
        Error::Io { source, .. } => source.to_string(),
        other => other.to_string(),
    }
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
