//! `prepare`: decode every frame once, cut its drones' crops through
//! `dronedar-core` at each training size, and write one [`crate::cache`]
//! file per size. Frames are decoded in parallel a chunk at a time, and
//! each chunk's crops are written in sample order with positioned writes
//! before the next is cut. Memory is bounded whatever the dataset size: one
//! decoded frame per thread, plus a chunk's crops, which
//! [`CHUNK_BYTES`] caps (a chunk always holds at least one frame, so a
//! frame whose crops alone exceed it is its own chunk).

use std::collections::HashMap;
use std::fs::File;
use std::ops::Range;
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
use crate::dataset::stats::{SplitStats, dataset_stats};
use crate::dataset::{Dataset, Sample, Split};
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
    pub split: Split,
    /// The samples (drones) of the frame that the caches lack.
    pub samples: usize,
    pub reason: String,
}

/// What a run wrote and how fast.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareReport {
    pub files: Vec<PathBuf>,
    /// The reader's summary of what the caches hold (the skipped frames
    /// counted as `unreadable_image`), as recorded in each cache.
    pub summary: Vec<SplitStats>,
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

/// The read summary `prepare` writes beside the caches (by the command
/// line); removed with the caches when a run starts, since it describes
/// them.
pub const SUMMARY_FILES: [&str; 2] = ["summary.txt", "summary.json"];

/// The most bytes of crops (all sizes together) a chunk of frames holds
/// before they are written: large enough to keep every thread busy on
/// 220-pixel crops (about 1,700 samples), small enough next to a training
/// job's memory.
pub const CHUNK_BYTES: usize = 256 << 20;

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
pub(crate) fn frames_of(samples: &[&Sample]) -> Vec<Range<usize>> {
    let mut out: Vec<Range<usize>> = Vec::new();
    for (i, s) in samples.iter().enumerate() {
        match out.last_mut() {
            Some(r) if samples[r.start].image == s.image => r.end = i + 1,
            _ => out.push(i..i + 1),
        }
    }
    out
}

/// Writes `out_dir/crops_<size>.ddc` for each of `sizes`; a frame that
/// cannot be decoded is an [`Error::Undecodable`] naming it.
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
    // what this run wrote, and an older cache of the same name (and the
    // summary of it) is removed first, so that a failed run never leaves
    // one that `train` accepts.
    let mut outputs = Outputs::default();
    let written = write_caches(
        out_dir,
        sizes,
        dim,
        &samples,
        &features,
        feature_set,
        ds,
        opts,
        progress,
        &mut outputs,
    )?;
    let files = outputs.commit()?;
    Ok(PrepareReport {
        files,
        summary: written.summary,
        frames: written.frames,
        samples: written.samples,
        skipped: written.skipped,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The files a run writes: each cache's `.partial` until it is renamed,
/// then the cache. Dropped armed (an error, or a panic in a worker
/// unwinding through [`prepare_with`]), it removes them all, so that a
/// failed run leaves neither a partial file nor part of its caches.
#[derive(Default)]
struct Outputs {
    /// (partial, final) paths, in creation order.
    files: Vec<(PathBuf, PathBuf)>,
    /// How many of `files` have been renamed to their final path.
    renamed: usize,
    done: bool,
}

impl Outputs {
    /// Renames every partial file to its final path; on success nothing is
    /// removed any more.
    fn commit(mut self) -> Result<Vec<PathBuf>> {
        while let Some((partial, path)) = self.files.get(self.renamed) {
            std::fs::rename(partial, path).map_err(|e| Error::io(partial, e))?;
            self.renamed += 1;
        }
        self.done = true;
        Ok(self.files.iter().map(|(_, p)| p.clone()).collect())
    }
}

impl Drop for Outputs {
    fn drop(&mut self) {
        if self.done {
            return;
        }
        for (i, (partial, path)) in self.files.iter().enumerate() {
            let _ = std::fs::remove_file(if i < self.renamed { path } else { partial });
        }
    }
}

/// Consecutive runs of `frames` whose crops (`per_sample` bytes a sample)
/// fit in `budget` bytes, each of at least one frame.
fn chunks_by_bytes(frames: &[Range<usize>], per_sample: usize, budget: usize) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let (mut start, mut bytes) = (0, 0usize);
    for (i, f) in frames.iter().enumerate() {
        let b = f.len().saturating_mul(per_sample);
        if i > start && bytes.saturating_add(b) > budget {
            out.push(start..i);
            (start, bytes) = (i, 0);
        }
        bytes = bytes.saturating_add(b);
    }
    if start < frames.len() {
        out.push(start..frames.len());
    }
    out
}

/// What [`write_caches`] put into the caches.
struct Written {
    summary: Vec<SplitStats>,
    frames: usize,
    samples: usize,
    skipped: Vec<SkippedFrame>,
}

/// One frame's crops, every size's back to back per sample, or why the
/// frame could not be read or decoded (`Err` of the inner result).
type FrameCrops = std::result::Result<Vec<Vec<u8>>, Error>;

/// Writes every size's `.partial` file completely (header last); `outputs`
/// collects (partial, final) paths as they are created, so that they go
/// on error.
///
/// Frames are decoded and cropped in parallel a chunk (of at most
/// [`CHUNK_BYTES`] of crops) at a time and their crops written in sample
/// order, packed: a frame left out under `lenient` leaves no gap, and
/// which samples the caches hold (hence their count and the sections after
/// the crops) is known only at the end.
#[allow(clippy::too_many_arguments)]
fn write_caches(
    out_dir: &Path,
    sizes: &[u32],
    dim: usize,
    samples: &[&Sample],
    features: &[f32],
    feature_set: BoxFeatureSet,
    ds: &Dataset,
    opts: PrepareOptions,
    progress: Option<&ProgressBar>,
    outputs: &mut Outputs,
) -> Result<Written> {
    let root = ds.root.as_path();
    for name in SUMMARY_FILES {
        let path = out_dir.join(name);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(Error::io(&path, e)),
        }
    }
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
        outputs.files.push((partial.clone(), path));
        // The header stays zero (no magic) until the file is complete.
        file.write_all_at(&[0u8; crate::cache::HEADER_LEN as usize], 0)
            .map_err(|e| Error::io(&partial, e))?;
        files.push((partial, size, file));
    }

    let frames = frames_of(samples);
    let per_sample: usize = sizes.iter().map(|&s| 3 * s as usize * s as usize).sum();
    let mut kept: Vec<usize> = Vec::with_capacity(samples.len());
    let mut skipped: Vec<SkippedFrame> = Vec::new();
    // A frame whose samples are not all consecutive (an image named on two
    // metadata rows) comes up more than once; it is one skipped frame.
    let mut skipped_at: HashMap<&Path, usize> = HashMap::new();
    let mut kept_frames = 0;
    for chunk in chunks_by_bytes(&frames, per_sample, CHUNK_BYTES) {
        let part = &frames[chunk];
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
                Err(e) if opts.lenient => match skipped_at.get(first.image.as_path()) {
                    Some(&k) => skipped[k].samples += range.len(),
                    None => {
                        skipped_at.insert(&first.image, skipped.len());
                        skipped.push(SkippedFrame {
                            image: first.image.clone(),
                            split: first.split,
                            samples: range.len(),
                            reason: root_cause(&e),
                        });
                    }
                },
                Err(e) => {
                    return Err(Error::Undecodable {
                        path: first.image.clone(),
                        reason: root_cause(&e),
                    });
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
    // An empty train split cannot be trained on and an empty val split
    // silently loses model selection, so a split the decoding emptied is
    // refused; an emptied test split is the caller's to warn about.
    for split in [Split::Train, Split::Val] {
        let had = samples.iter().any(|s| s.split == split);
        let lost: Vec<&SkippedFrame> = skipped.iter().filter(|f| f.split == split).collect();
        if had
            && !kept.iter().any(|&i| samples[i].split == split)
            && let Some(first) = lost.first()
        {
            return Err(Error::Data(format!(
                "none of the {} {} frame(s) could be decoded, which would leave the caches \
                 without a {} split (the first: {}: {})",
                lost.len(),
                split.name(),
                split.name(),
                first.image.display(),
                first.reason
            )));
        }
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
    // What the caches hold, as the reader would say it: the skipped
    // frames become `unreadable_image` drops.
    let mut read = ds.clone();
    read.drop_unreadable(
        skipped
            .iter()
            .map(|s| (s.image.as_path(), s.reason.as_str())),
    );
    let summary = dataset_stats(&read);
    let trailer = Trailer {
        feature_set: feature_set.name().to_owned(),
        preprocessing: PREPROCESSING.to_owned(),
        source_root: root.to_owned(),
        provenance: kept
            .iter()
            .map(|&i| samples[i].provenance.clone())
            .collect(),
        content_hash: Some(crate::cache::content_hash(kept.iter().map(|&i| {
            let s = samples[i];
            (s.split, &s.provenance, s.range_ft, s.bbox, s.frame)
        }))),
        read_summary: Some(
            serde_json::to_value(&summary).map_err(|e| Error::Argument(e.to_string()))?,
        ),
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
        summary,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_fit_the_budget_and_hold_at_least_one_frame() {
        // Frames of 1, 3, 1, 1 and 5 samples at 10 bytes a sample.
        let frames = [0..1, 1..4, 4..5, 5..6, 6..11];
        assert_eq!(
            chunks_by_bytes(&frames, 10, 40),
            vec![0..2, 2..4, 4..5],
            "the last frame (50 bytes) exceeds the budget alone"
        );
        assert_eq!(chunks_by_bytes(&frames, 10, usize::MAX), vec![0..5]);
        assert_eq!(chunks_by_bytes(&frames, 10, 0).len(), frames.len());
        assert!(chunks_by_bytes(&[], 10, 40).is_empty());
    }

    #[test]
    fn outputs_go_unless_committed() {
        let dir = tempfile::tempdir().unwrap();
        let files = |n: &str| {
            let partial = dir.path().join(format!("{n}.partial"));
            std::fs::write(&partial, n).unwrap();
            (partial, dir.path().join(n))
        };
        // A run that fails after its first cache was renamed leaves neither.
        let mut out = Outputs {
            files: vec![files("a"), files("b")],
            renamed: 0,
            done: false,
        };
        std::fs::rename(&out.files[0].0, &out.files[0].1).unwrap();
        out.renamed = 1;
        drop(out);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);

        let out = Outputs {
            files: vec![files("a"), files("b")],
            renamed: 0,
            done: false,
        };
        let kept = out.commit().unwrap();
        assert_eq!(kept, vec![dir.path().join("a"), dir.path().join("b")]);
        assert!(kept.iter().all(|p| p.is_file()));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }
}
