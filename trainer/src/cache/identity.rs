//! What ties a training run to the cache it was trained on.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// What ties a run to the cache it was trained on (`cache.json` in the
/// run): the samples' content hash, where they came from, and how they
/// were cut. Two caches are the same data where [`CacheIdentity::same_data`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CacheIdentity {
    /// The samples' content hash (not of the crops' pixels): see `content_hash`.
    pub content_hash: String,
    /// The cache file when the identity was taken (caches may move; not
    /// compared).
    pub path: PathBuf,
    pub source_root: PathBuf,
    pub input_size: u32,
    pub feature_set: String,
    /// Samples per split: train, val, test.
    pub samples: [usize; 3],
}

impl CacheIdentity {
    /// Same samples (split, provenance, range, box, frame), crop size and
    /// box features.
    pub fn same_data(&self, other: &CacheIdentity) -> bool {
        self.content_hash == other.content_hash
            && self.input_size == other.input_size
            && self.feature_set == other.feature_set
    }

    /// One line for messages: path, size, sample counts, root and hash.
    pub fn describe(&self) -> String {
        let [tr, va, te] = self.samples;
        format!(
            "{} ({}², {}; {tr} train, {va} val, {te} test samples from {}; content {})",
            self.path.display(),
            self.input_size,
            self.feature_set,
            self.source_root.display(),
            self.content_hash
        )
    }
}
