//! The dataset reader's one error type. Variants carry the file (and line,
//! where a line is to blame) so that a user with a 100k-image dataset can go
//! straight to the offending entry.

use std::path::PathBuf;

/// Everything that can go wrong reading a dataset.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or directory could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A YOLO label line that is not `cls cx cy w h` with sane values.
    #[error("{}:{line}: malformed label: {reason}", path.display())]
    Label {
        path: PathBuf,
        line: u64,
        reason: String,
    },

    /// A metadata CSV that lacks a column, or a line that cannot be read.
    #[error("{}:{line}: malformed metadata: {reason}", path.display())]
    Csv {
        path: PathBuf,
        line: u64,
        reason: String,
    },

    /// A dataset root that does not have the expected layout.
    #[error("{}: {reason}", path.display())]
    Layout { path: PathBuf, reason: String },

    /// Predictions that cannot be scored against the truths (lengths differ,
    /// a prediction is not finite, a bin width is not positive).
    #[error("evaluation: {0}")]
    Evaluation(String),
}

/// Result with the dataset reader's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
