//! The trainer's one error type. Variants carry the file (and line, where a
//! line is to blame) so that a user with a 100k-image dataset can go straight
//! to the offending entry.

use std::path::PathBuf;

/// Everything that can go wrong in the trainer.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or directory could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// A dataset that cannot be read (layout, labels, metadata).
    #[error(transparent)]
    Dataset(#[from] dronedar_dataset::Error),

    /// A CSV the trainer writes or reads (other than a dataset's) failed.
    #[error("{}:{line}: malformed metadata: {reason}", path.display())]
    Csv {
        path: PathBuf,
        line: u64,
        reason: String,
    },

    /// The shared core refused an image, box or buffer of this file.
    #[error("{}: {source}", path.display())]
    CoreAt {
        path: PathBuf,
        #[source]
        source: dronedar_core::Error,
    },

    /// A frame whose pixels cannot be read or decoded although its header
    /// could (a truncated or corrupt JPEG, a file gone since the read).
    #[error("{}: {reason}", path.display())]
    Undecodable { path: PathBuf, reason: String },

    /// The shared core refused a model contract, box or buffer that is not
    /// tied to one file.
    #[error(transparent)]
    Core(#[from] dronedar_core::Error),

    /// An image could not be encoded (synthetic frames, contact sheets).
    #[error("{}: encoding failed: {reason}", path.display())]
    Encode { path: PathBuf, reason: String },

    /// A crop cache that is not one, or was written by another version.
    #[error("{}: not a usable crop cache: {reason}", path.display())]
    Cache { path: PathBuf, reason: String },

    /// A command-line value outside what the command can do.
    #[error("invalid argument: {0}")]
    Argument(String),

    /// A training configuration that cannot run.
    #[error("invalid configuration: {0}")]
    Config(String),

    /// A checkpoint or run-state file that cannot be used.
    #[error("checkpoint {}: {reason}", path.display())]
    Checkpoint { path: PathBuf, reason: String },

    /// Training stopped by Ctrl-C (or SIGTERM) at a safe point; `resume`
    /// is what to run to continue.
    #[error(
        "interrupted: run {} stopped in epoch {epoch} of {epochs}; {}",
        run.display(),
        if *epochs_done == 0 {
            format!("no epoch had finished; its starting state is saved, so epoch 1 runs again \
                     from the same start with
  {resume}")
        } else {
            format!("epoch {epochs_done} is its last complete one (saved); continue with
  {resume}")
        }
    )]
    Interrupted {
        run: PathBuf,
        epoch: usize,
        epochs: usize,
        epochs_done: usize,
        resume: String,
    },

    /// Training or evaluation data that does not fit the model.
    #[error("data: {0}")]
    Data(String),

    /// A tensor operation failed (shape or dtype).
    #[error("tensor: {0}")]
    Tensor(String),

    /// An ONNX model that onnxruntime refuses, or whose outputs are unusable.
    #[error("{}: {reason}", path.display())]
    Model { path: PathBuf, reason: String },

    /// The onnxruntime library itself could not be loaded.
    #[error("onnxruntime: {0}")]
    Runtime(String),
}

/// Result with the trainer's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// [`Error::io`] for `map_err`: `.map_err(Error::io_at(path))`.
    pub fn io_at(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Error::Io { path, source }
    }

    /// Wraps a core error with the file it concerns.
    pub fn core(path: impl Into<PathBuf>, source: dronedar_core::Error) -> Self {
        Error::CoreAt {
            path: path.into(),
            source,
        }
    }
}
