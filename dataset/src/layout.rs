//! Path conventions of the LRDDv3 layout, shared by reader and generator so
//! that the two cannot disagree.

use std::path::{Path, PathBuf};

use crate::split::Split;

/// Image extensions the reader picks up (the core decodes JPEG and PNG).
pub const IMAGE_EXTENSIONS: [&str; 3] = ["jpg", "jpeg", "png"];

/// Label directory names, in order of preference.
pub const LABEL_DIRS: [&str; 2] = ["labels", "final_labels"];

/// `root/<split>/<date>/<flight>`.
pub fn flight_dir(root: &Path, split: Split, date: &str, flight: &str) -> PathBuf {
    root.join(split.name()).join(date).join(flight)
}

/// `root/metadata/<split>/<date>_<flight>_metadata.csv`.
pub fn metadata_path(root: &Path, split: Split, date: &str, flight: &str) -> PathBuf {
    root.join("metadata")
        .join(split.name())
        .join(format!("{date}_{flight}_metadata.csv"))
}

/// The label directory of a flight: the first of [`LABEL_DIRS`] that exists,
/// else `labels/` (whose absence then shows up as missing labels).
pub fn label_dir(flight_dir: &Path) -> PathBuf {
    LABEL_DIRS
        .iter()
        .map(|d| flight_dir.join(d))
        .find(|p| p.is_dir())
        .unwrap_or_else(|| flight_dir.join(LABEL_DIRS[0]))
}

/// Whether a file name has an image extension (case-insensitive).
pub fn is_image(name: &str) -> bool {
    Path::new(name)
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// A file name without its extension (labels are `<stem>.txt`).
pub fn stem(name: &str) -> &str {
    Path::new(name)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(name)
}
