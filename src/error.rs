//! The server's one error type, and the one place it becomes a gRPC status.

use std::path::PathBuf;

/// Everything that can fail in the server, from start-up to a single request.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// A configuration value that cannot work; `key` is its dotted name.
    #[error("configuration: {key}: {reason}")]
    Config { key: String, reason: String },

    /// The model file is missing, unreadable, or violates the contract.
    #[error("model {}: {reason}", path.display())]
    Model { path: PathBuf, reason: String },

    /// onnxruntime failed (loading the library, a session, or a run).
    #[error("onnxruntime: {0}")]
    Runtime(String),

    /// The request as a whole is unusable; the message names the field.
    #[error("{0}")]
    InvalidArgument(String),

    /// A limit was exceeded or the server is at its admission limit.
    #[error("{0}")]
    ResourceExhausted(String),

    /// A message (request or answer) larger than `limits.max_message_bytes`.
    #[error("{0}")]
    OutOfRange(String),

    /// Not ready (model loading) or shutting down.
    #[error("{0}")]
    Unavailable(String),

    /// The caller may not do this (a truth report without a token).
    #[error("{0}")]
    PermissionDenied(String),

    /// The caller's deadline passed before the model ran.
    #[error("deadline exceeded before inference")]
    DeadlineExceeded,

    /// The caller went away (or cancelled) while its work ran; nobody reads
    /// this status, but the work stopped.
    #[error("the call was cancelled")]
    Cancelled,

    /// A bug or an internal channel that closed unexpectedly.
    #[error("internal error: {0}")]
    Internal(String),

    /// Binding or serving sockets.
    #[error("transport: {0}")]
    Transport(String),
}

impl ServerError {
    /// A bad configuration value: `key` is its dotted name
    /// (`batching.max_batch_size`), `reason` what it must be.
    pub fn config(key: &str, reason: impl Into<String>) -> Self {
        ServerError::Config {
            key: key.to_owned(),
            reason: reason.into(),
        }
    }

    /// The gRPC code a client sees for this error.
    pub fn code(&self) -> tonic::Code {
        use tonic::Code;
        match self {
            ServerError::InvalidArgument(_) => Code::InvalidArgument,
            ServerError::ResourceExhausted(_) => Code::ResourceExhausted,
            ServerError::OutOfRange(_) => Code::OutOfRange,
            ServerError::Unavailable(_) => Code::Unavailable,
            ServerError::PermissionDenied(_) => Code::PermissionDenied,
            ServerError::DeadlineExceeded => Code::DeadlineExceeded,
            ServerError::Cancelled => Code::Cancelled,
            ServerError::Config { .. }
            | ServerError::Model { .. }
            | ServerError::Runtime(_)
            | ServerError::Internal(_)
            | ServerError::Transport(_) => Code::Internal,
        }
    }
}

impl From<ServerError> for tonic::Status {
    fn from(e: ServerError) -> Self {
        tonic::Status::new(e.code(), e.to_string())
    }
}

impl<R> From<ort::Error<R>> for ServerError {
    fn from(e: ort::Error<R>) -> Self {
        ServerError::Runtime(e.to_string())
    }
}
