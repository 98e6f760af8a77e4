//! The crate's typed errors. Library code returns these; it never panics on user data.

use thiserror::Error;

/// Every failure the library reports. Each variant has a stable machine-readable
/// [`code`](Error::code) that the JS SDK exposes as `MaskedFusionError.code`.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Error {
    /// Camera intrinsics that cannot describe a pinhole camera (non-finite, zero or negative focal length, ...).
    #[error("invalid intrinsics: {0}")]
    InvalidIntrinsics(String),
    /// Image or depth sizes that are zero, inconsistent with their buffers, or disagree with each other.
    #[error("size mismatch: {0}")]
    SizeMismatch(String),
    /// Depth values that are NaN, infinite or negative, or a depth scale that is not positive and finite.
    #[error("invalid depth: {0}")]
    InvalidDepth(String),
    /// An image file that could not be decoded, or has an unsupported pixel format.
    #[error("invalid image: {0}")]
    InvalidImage(String),
    /// A mask that is empty, has the wrong size, or selects no pixel with valid depth.
    #[error("invalid mask: {0}")]
    InvalidMask(String),
    /// A rotation or pose that is not finite or not a rotation.
    #[error("invalid pose: {0}")]
    InvalidPose(String),
    /// Arguments out of their documented range (point counts, thresholds, options).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// Weight files or model bundles that are truncated, foreign, corrupted or do not match the architecture.
    #[error("invalid weights: {0}")]
    InvalidWeights(String),
    /// A tensor file (safetensors) that is malformed or lacks a tensor of the expected dtype.
    #[error("invalid tensor file: {0}")]
    InvalidTensorFile(String),
    /// The compute backend failed (device lost, unavailable backend, ...).
    #[error("backend error: {0}")]
    Backend(String),
    /// File-system or network I/O failed.
    #[error("i/o error: {0}")]
    Io(String),
}

impl Error {
    /// Stable code for programmatic handling (also the JS `MaskedFusionError.code`).
    pub fn code(&self) -> &'static str {
        match self {
            Error::InvalidIntrinsics(_) => "INVALID_INTRINSICS",
            Error::SizeMismatch(_) => "SIZE_MISMATCH",
            Error::InvalidDepth(_) => "INVALID_DEPTH",
            Error::InvalidImage(_) => "INVALID_IMAGE",
            Error::InvalidMask(_) => "INVALID_MASK",
            Error::InvalidPose(_) => "INVALID_POSE",
            Error::InvalidArgument(_) => "INVALID_ARGUMENT",
            Error::InvalidWeights(_) => "INVALID_WEIGHTS",
            Error::InvalidTensorFile(_) => "INVALID_TENSOR_FILE",
            Error::Backend(_) => "BACKEND",
            Error::Io(_) => "IO",
        }
    }
}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Self {
        Error::Io(e.to_string())
    }
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
