//! The crate's one error type. Every variant names the offending value so a
//! server can pass the message straight to its client and a trainer can point
//! at the file that caused it.

/// Everything that can go wrong in preprocessing, decoding or the model contract.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A box coordinate or size is NaN or infinite.
    #[error("box {field} is not finite ({value})")]
    NonFiniteBox { field: &'static str, value: f32 },

    /// A box has zero or negative width or height.
    #[error("box {field} must be > 0, got {value}")]
    DegenerateBox { field: &'static str, value: f32 },

    /// A box does not overlap the frame at all.
    #[error(
        "box (x_min {x_min}, y_min {y_min}, {width}×{height}) does not overlap the {frame_width}×{frame_height} frame"
    )]
    BoxOutsideFrame {
        x_min: f32,
        y_min: f32,
        width: f32,
        height: f32,
        frame_width: u32,
        frame_height: u32,
    },

    /// A frame size with a zero side.
    #[error("frame size must be at least 1×1, got {width}×{height}")]
    InvalidFrameSize { width: u32, height: u32 },

    /// Raw pixels whose declared layout does not fit the buffer.
    #[error("raw image: {0}")]
    RawLayout(String),

    /// Encoded bytes that are neither JPEG nor PNG.
    #[error("image format not recognised: expected JPEG or PNG ({0} bytes)")]
    UnsupportedFormat(usize),

    /// JPEG/PNG bytes that fail to decode.
    #[error("image could not be decoded: {0}")]
    Decode(String),

    /// An image larger than the caller's pixel limit.
    #[error("image of {width}×{height} pixels exceeds the limit of {limit} pixels")]
    TooManyPixels { width: u32, height: u32, limit: u64 },

    /// A JPEG with more scans than any camera writes: each progressive scan
    /// re-reads every coefficient, so scans are a CPU cost the header
    /// cannot show.
    #[error("JPEG has {scans} scans, more than the limit of {limit}")]
    TooManyScans { scans: usize, limit: usize },

    /// Decoding was given up before it finished.
    #[error("decoding abandoned: {0}")]
    Abandoned(crate::cancel::StopReason),

    /// A caller-provided output slice of the wrong length.
    #[error("output buffer holds {got} values, {need} needed")]
    BufferSize { need: usize, got: usize },

    /// A feature set that needs camera intrinsics was given none, or bad ones.
    #[error("box feature set {set} needs camera intrinsics: {reason}")]
    Intrinsics { set: &'static str, reason: String },

    /// A box feature set name no code here implements.
    #[error("unknown box feature set {0:?}")]
    UnknownFeatureSet(String),

    /// A model metadata key that must be present is not.
    #[error("model metadata key {key:?} is missing")]
    MissingMetadata { key: &'static str },

    /// A model metadata key whose value is unusable.
    #[error("model metadata key {key:?} = {value:?} is invalid: {reason}")]
    InvalidMetadata {
        key: &'static str,
        value: String,
        reason: String,
    },

    /// Model inputs/outputs that do not match the contract.
    #[error("model signature violates the contract: {0}")]
    Signature(String),

    /// Bytes that are not an ONNX model.
    #[error("not a readable ONNX model: {0}")]
    Onnx(String),

    /// Resampling failed (only on internal inconsistencies; kept as an error
    /// rather than a panic because sizes come from clients).
    #[error("resize failed: {0}")]
    Resize(String),

    /// A class table entry that cannot be used; `key` is its config key
    /// (`classes.<id>.<field>`).
    #[error("{key}: {reason}")]
    ClassTable { key: String, reason: String },
}

/// Result with the crate's error.
pub type Result<T, E = Error> = std::result::Result<T, E>;
