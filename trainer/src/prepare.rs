//! `prepare`: decode every frame once, cut its drones' crops through
//! `dronedar-core` at each training size, and hand them to a
//! [`crate::cache::CacheWriter`], which writes one cache file per size.
//! Frames are decoded in parallel a chunk at a time, and each chunk's crops
//! are written in sample order before the next is cut. Memory is bounded
//! whatever the dataset size: one decoded frame per thread, plus a chunk's
//! crops, which [`CHUNK_BYTES`] caps (a chunk always holds at least one frame, so a
//! frame whose crops alone exceed it is its own chunk).

use std::collections::HashMap;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use dronedar_core::features::BoxFeatureSet;
use dronedar_core::sample::Preprocessor;
use indicatif::ProgressBar;
use rayon::prelude::*;

use crate::cache::{CacheOrigin, CacheWriter, SampleRecord, SampleTarget};
use crate::dataset::stats::{SplitStats, dataset_stats};
use crate::dataset::{Dataset, LabelledBox, Split};
use crate::error::{Error, Result};
use crate::frame::{context, decode_frame, frames_of};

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
    let plan = Plan::new(ds, sizes, feature_set, opts)?;

    // Each cache is written as `<name>.partial` and renamed only once
    // complete (see `crate::cache`); a failure removes what this run
    // wrote, and an older cache of the same name (and the summary of it)
    // is removed first, so that a failed run never leaves one that `train`
    // accepts.
    remove_summaries(out_dir)?;
    let mut caches = CacheWriter::create(out_dir, sizes, plan.dim)?;
    let cut = plan.cut_frames(&mut caches, progress)?;
    plan.check_decoded(&cut)?;
    let summary = plan.read_summary(&cut.skipped);
    let origin = CacheOrigin {
        feature_set,
        source_root: ds.root.clone(),
        read_summary: serde_json::to_value(&summary).map_err(|e| Error::Argument(e.to_string()))?,
    };
    let files =
        caches.finish_with_targets(&plan.records(&cut.kept), &plan.targets(&cut.kept), &origin)?;
    Ok(PrepareReport {
        files,
        summary,
        frames: cut.frames,
        samples: cut.kept.len(),
        skipped: cut.skipped,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Removes the summary an earlier run wrote beside its caches.
fn remove_summaries(out_dir: &Path) -> Result<()> {
    for name in SUMMARY_FILES {
        let path = out_dir.join(name);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(Error::io(&path, e)),
        }
    }
    Ok(())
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

/// What one run cuts: the dataset's samples, their box features, and how.
struct Plan<'a> {
    ds: &'a Dataset,
    sizes: &'a [u32],
    opts: PrepareOptions,
    samples: Vec<&'a LabelledBox>,
    /// Feature values per sample.
    dim: usize,
    /// `dim` values per sample, in sample order.
    features: Vec<f32>,
}

/// Which samples the caches hold, packed in sample order (a frame left
/// out under `lenient` leaves no gap), and which frames were left out.
#[derive(Default)]
struct Cut {
    /// Indices into [`Plan::samples`] of the samples written.
    kept: Vec<usize>,
    /// Frames written.
    frames: usize,
    skipped: Vec<SkippedFrame>,
}

/// One frame's crops, every size's back to back per sample, or why the
/// frame could not be read or decoded (`Err` of the inner result).
type FrameCrops = std::result::Result<Vec<Vec<u8>>, Error>;

impl<'a> Plan<'a> {
    /// Features are computed before any frame is decoded, so that a box
    /// the feature set refuses fails the run at once.
    fn new(
        ds: &'a Dataset,
        sizes: &'a [u32],
        feature_set: BoxFeatureSet,
        opts: PrepareOptions,
    ) -> Result<Self> {
        let samples: Vec<&LabelledBox> = ds.samples().collect();
        let dim = feature_set.dim();
        let mut features = vec![0f32; samples.len() * dim];
        for (s, slot) in samples.iter().zip(features.chunks_exact_mut(dim.max(1))) {
            let ctx = context(s, None);
            feature_set
                .compute_into(&s.bbox, &ctx, slot)
                .map_err(|e| Error::core(&s.image, e))?;
        }
        Ok(Self {
            ds,
            sizes,
            opts,
            samples,
            dim,
            features,
        })
    }

    /// Decodes and crops the frames in parallel a chunk (of at most
    /// [`CHUNK_BYTES`] of crops) at a time, handing each chunk's crops to
    /// `caches` in sample order before the next is cut.
    fn cut_frames(&self, caches: &mut CacheWriter, progress: Option<&ProgressBar>) -> Result<Cut> {
        let frames = frames_of(&self.samples);
        let mut cut = Cut::default();
        // A frame whose samples are not all consecutive (an image named on two
        // metadata rows) comes up more than once; it is one skipped frame.
        let mut skipped_at: HashMap<&Path, usize> = HashMap::new();
        for chunk in chunks_by_bytes(&frames, caches.sample_bytes(), CHUNK_BYTES) {
            let part = &frames[chunk];
            let crops: Vec<Result<FrameCrops>> = part
                .par_iter()
                .map_init(Preprocessor::new, |pre, range| {
                    crop_frame(pre, self.sizes, &self.samples[range.clone()])
                })
                .collect();
            for (range, crops) in part.iter().zip(crops) {
                let first = self.samples[range.start];
                match crops? {
                    Ok(crops) => {
                        for (i, crop) in range.clone().zip(crops) {
                            caches.push_crops(&crop)?;
                            cut.kept.push(i);
                        }
                        cut.frames += 1;
                    }
                    Err(e) if self.opts.lenient => match skipped_at.get(first.image.as_path()) {
                        Some(&k) => cut.skipped[k].samples += range.len(),
                        None => {
                            skipped_at.insert(&first.image, cut.skipped.len());
                            cut.skipped.push(SkippedFrame {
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
        Ok(cut)
    }

    /// Refuses caches the decoding emptied: of every frame, or of the train
    /// or val split (an empty train split cannot be trained on and an
    /// empty val split silently loses model selection; an emptied test
    /// split is the caller's to warn about).
    fn check_decoded(&self, cut: &Cut) -> Result<()> {
        let (kept, skipped) = (&cut.kept, &cut.skipped);
        if kept.is_empty() && !skipped.is_empty() {
            return Err(Error::Data(format!(
                "none of the {} frame(s) could be decoded (the first: {}: {})",
                skipped.len(),
                skipped[0].image.display(),
                skipped[0].reason
            )));
        }
        for split in [Split::Train, Split::Val] {
            let had = self.samples.iter().any(|s| s.split == split);
            let lost: Vec<&SkippedFrame> = skipped.iter().filter(|f| f.split == split).collect();
            if had
                && !kept.iter().any(|&i| self.samples[i].split == split)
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
        Ok(())
    }

    /// What the caches hold, as the reader would say it: the skipped
    /// frames become `unreadable_image` drops.
    fn read_summary(&self, skipped: &[SkippedFrame]) -> Vec<SplitStats> {
        let mut read = self.ds.clone();
        read.drop_unreadable(
            skipped
                .iter()
                .map(|s| (s.image.as_path(), s.reason.as_str())),
        );
        dataset_stats(&read)
    }

    /// The caches' records of the `kept` samples.
    fn records(&self, kept: &[usize]) -> Vec<SampleRecord<'_>> {
        kept.iter()
            .map(|&i| {
                let s = self.samples[i];
                SampleRecord {
                    features: &self.features[i * self.dim..(i + 1) * self.dim],
                    range_ft: s.range_ft,
                    split: s.split,
                    bbox: s.bbox,
                    frame: s.frame,
                    provenance: &s.provenance,
                }
            })
            .collect()
    }

    /// What the caches keep of the `kept` samples' targets: the true span
    /// and the class name, where the metadata had them.
    fn targets(&self, kept: &[usize]) -> Vec<SampleTarget<'_>> {
        kept.iter()
            .map(|&i| SampleTarget {
                span_m: self.samples[i].span_m,
                class: self.samples[i].class.as_deref(),
            })
            .collect()
    }
}

/// Reads, decodes and cuts one frame's samples (`frame`, all of one image)
/// at every size. The outer error is a crop the core refuses, fatal even
/// under `lenient` (the reader has checked every box against the header);
/// the inner one a file that cannot be read or decoded.
fn crop_frame(pre: &mut Preprocessor, sizes: &[u32], frame: &[&LabelledBox]) -> Result<FrameCrops> {
    let Some(first) = frame.first() else {
        return Ok(Ok(Vec::new()));
    };
    let img = match decode_frame(&first.image) {
        Ok(img) => img,
        Err(e) => return Ok(Err(e)),
    };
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

/// Frames (distinct images) among a dataset's samples, for progress bars.
pub fn frame_count(ds: &Dataset) -> usize {
    let samples: Vec<&LabelledBox> = ds.samples().collect();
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
}
