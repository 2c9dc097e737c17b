//! Writing crop caches, one file per crop size, as `prepare` asks: the
//! files are created as `<name>.partial` with a zeroed header, take every
//! sample's crops as they are cut, then the small sections and the trailer,
//! and get their header (completion record included) last, before they are
//! renamed to their final name. Until then a failure (an error, or a panic
//! unwinding through the writer) removes every file the writer made.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

use dronedar_core::contract::PREPROCESSING;
use dronedar_core::features::BoxFeatureSet;
use dronedar_core::geometry::{BoxPx, FrameSize};

use super::format::{
    BOX_VALUES, HEADER_LEN, Layout, Trailer, body_crc, cache_file_name, content_hash,
};
use crate::dataset::{Provenance, Split};
use crate::error::{Error, Result};

/// What a cache records of one sample besides its crop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleRecord<'a> {
    /// The box features, of the cache's feature set.
    pub features: &'a [f32],
    pub range_ft: f32,
    pub split: Split,
    pub bbox: BoxPx,
    pub frame: FrameSize,
    pub provenance: &'a Provenance,
}

/// What a cache records of one sample's target besides its label: what
/// the metadata says of its size, which `train --span-prior` and
/// `eval --span` read. Apart from [`SampleRecord`] so that a caller that
/// knows neither (or an older one) need not name them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SampleTarget<'a> {
    /// The true span in metres.
    pub span_m: Option<f64>,
    /// The class name (`airframe_class`).
    pub class: Option<&'a str>,
}

/// What every cache of a run records about all of its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct CacheOrigin {
    pub feature_set: BoxFeatureSet,
    /// The dataset root the samples were read from.
    pub source_root: PathBuf,
    /// The reader's summary of what the caches hold.
    pub read_summary: serde_json::Value,
}

/// The caches of one run, one per crop size, being written.
pub struct CacheWriter {
    /// (crop size, open `.partial` file), in the order of `outputs`.
    files: Vec<(u32, File)>,
    feature_dim: u32,
    /// Samples whose crops were written.
    count: u64,
    /// Declared after `files`, so that those are closed before it removes
    /// them.
    outputs: Outputs,
}

impl CacheWriter {
    /// Removes `dir/crops_<S>.ddc` for each of `sizes` where one exists (so
    /// that a failed run never leaves one that `train` accepts), and
    /// creates its `.partial` with a zeroed header.
    pub fn create(dir: &Path, sizes: &[u32], feature_dim: usize) -> Result<Self> {
        let mut writer = Self {
            files: Vec::new(),
            feature_dim: feature_dim as u32,
            count: 0,
            outputs: Outputs::default(),
        };
        for &size in sizes {
            let path = dir.join(cache_file_name(size));
            let partial = dir.join(format!("{}.partial", cache_file_name(size)));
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
            writer.outputs.files.push((partial.clone(), path));
            // The header stays zero (no magic) until the file is complete.
            file.write_all_at(&[0u8; HEADER_LEN as usize], 0)
                .map_err(|e| Error::io(&partial, e))?;
            writer.files.push((size, file));
        }
        Ok(writer)
    }

    /// Bytes of one sample's crops, every size's together.
    pub fn sample_bytes(&self) -> usize {
        self.files
            .iter()
            .map(|(s, _)| self.layout(*s, 0).crop_len())
            .sum()
    }

    /// Appends one sample's crops: every size's, back to back in the order
    /// of the sizes given to [`CacheWriter::create`] ([`Self::sample_bytes`]
    /// in all).
    pub fn push_crops(&mut self, crops: &[u8]) -> Result<()> {
        let mut at = 0;
        for ((size, file), (partial, _)) in self.files.iter().zip(&self.outputs.files) {
            let layout = self.layout(*size, 0);
            let len = layout.crop_len();
            file.write_all_at(&crops[at..at + len], layout.crops + self.count * len as u64)
                .map_err(|e| Error::io(partial, e))?;
            at += len;
        }
        self.count += 1;
        Ok(())
    }

    /// Writes the sections after the crops (`samples`, one per pushed
    /// crop, in the same order) and the header of every cache, then renames
    /// them to their final names, which it returns. The samples' targets
    /// are not recorded: see [`Self::finish_with_targets`].
    pub fn finish(self, samples: &[SampleRecord], origin: &CacheOrigin) -> Result<Vec<PathBuf>> {
        self.finish_with_targets(samples, &[], origin)
    }

    /// [`Self::finish`], recording each sample's span and class too:
    /// `targets` is empty (none known) or one per sample, in their order.
    pub fn finish_with_targets(
        self,
        samples: &[SampleRecord],
        targets: &[SampleTarget],
        origin: &CacheOrigin,
    ) -> Result<Vec<PathBuf>> {
        let count = self.count;
        if samples.len() as u64 != count {
            return Err(Error::Data(format!(
                "{} sample records for {count} written crops",
                samples.len()
            )));
        }
        if !targets.is_empty() && targets.len() != samples.len() {
            return Err(Error::Data(format!(
                "{} sample targets for {} sample records",
                targets.len(),
                samples.len()
            )));
        }
        // Left out when no sample has one, so that such a cache's trailer
        // is byte for byte what it was before targets were recorded.
        let span_m = targets
            .iter()
            .any(|t| t.span_m.is_some())
            .then(|| targets.iter().map(|t| t.span_m).collect());
        let class = targets
            .iter()
            .any(|t| t.class.is_some())
            .then(|| targets.iter().map(|t| t.class.map(str::to_owned)).collect());
        let sections = Sections::of(samples);
        let trailer = Trailer {
            feature_set: origin.feature_set.name().to_owned(),
            preprocessing: PREPROCESSING.to_owned(),
            source_root: origin.source_root.clone(),
            provenance: samples.iter().map(|s| s.provenance.clone()).collect(),
            content_hash: Some(content_hash(
                samples
                    .iter()
                    .map(|s| (s.split, s.provenance, s.range_ft, s.bbox, s.frame)),
            )),
            read_summary: Some(origin.read_summary.clone()),
            span_m,
            class,
        };
        let trailer = serde_json::to_vec(&trailer).map_err(|e| Error::Argument(e.to_string()))?;
        for ((size, file), (partial, _)) in self.files.iter().zip(&self.outputs.files) {
            let layout = self.layout(*size, count);
            sections.write(file, partial, &layout, &trailer)?;
            write_header(file, partial, &layout, trailer.len() as u64)?;
        }
        let Self { files, outputs, .. } = self;
        drop(files);
        outputs.commit()
    }

    fn layout(&self, size: u32, count: u64) -> Layout {
        Layout::new(size, self.feature_dim, count)
    }
}

/// The small per-sample sections, as stored.
struct Sections {
    features: Vec<f32>,
    ranges: Vec<f32>,
    boxes: Vec<f32>,
    splits: Vec<u8>,
}

impl Sections {
    fn of(samples: &[SampleRecord]) -> Self {
        let boxes: Vec<f32> = samples
            .iter()
            .flat_map(|s| {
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
        debug_assert_eq!(boxes.len(), samples.len() * BOX_VALUES);
        Self {
            features: samples.iter().flat_map(|s| s.features).copied().collect(),
            ranges: samples.iter().map(|s| s.range_ft).collect(),
            boxes,
            splits: samples.iter().map(|s| s.split.code()).collect(),
        }
    }

    /// Writes the sections and the trailer where `layout` puts them.
    fn write(&self, file: &File, path: &Path, layout: &Layout, trailer: &[u8]) -> Result<()> {
        let write =
            |bytes: &[u8], at: u64| file.write_all_at(bytes, at).map_err(|e| Error::io(path, e));
        write(bytemuck::cast_slice(&self.features), layout.features)?;
        write(bytemuck::cast_slice(&self.ranges), layout.ranges)?;
        write(bytemuck::cast_slice(&self.boxes), layout.boxes)?;
        write(&self.splits, layout.splits)?;
        write(trailer, layout.trailer)?;
        file.sync_all().map_err(|e| Error::io(path, e))
    }
}

/// Checks the written file's length, then writes the header with the
/// completion record over the zeroed one.
fn write_header(file: &File, path: &Path, layout: &Layout, trailer_len: u64) -> Result<()> {
    let file_len = layout.file_len(trailer_len);
    // SAFETY: the partial file is ours, written above and not resized
    // while mapped.
    let map = unsafe { memmap2::Mmap::map(file) }.map_err(|e| Error::io(path, e))?;
    if map.len() as u64 != file_len {
        return Err(Error::Cache {
            path: path.to_owned(),
            reason: format!("wrote {} bytes, expected {file_len}", map.len()),
        });
    }
    let crc = body_crc(&map);
    drop(map);
    file.write_all_at(&layout.header(file_len, crc), 0)
        .map_err(|e| Error::io(path, e))?;
    file.sync_all().map_err(|e| Error::io(path, e))
}

/// The files a run writes: each cache's `.partial` until it is renamed,
/// then the cache. Dropped armed (an error, or a panic in a worker
/// unwinding through `prepare`), it removes them all, so that a failed run
/// leaves neither a partial file nor part of its caches.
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

#[cfg(test)]
mod tests {
    use super::*;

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
