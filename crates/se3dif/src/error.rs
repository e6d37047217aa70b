//! Typed errors of the crate.

use std::path::PathBuf;

/// Everything that can go wrong in `edf-se3dif`.
#[derive(Debug, thiserror::Error)]
pub enum Se3DifError {
    /// A tensor operation failed (shape mismatch, dtype, ...).
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// A configuration is inconsistent.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Input data is unusable (empty cloud, mismatched lengths, non-finite values, ...).
    #[error("invalid input: {0}")]
    Input(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON configuration could not be parsed or written.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A checkpoint does not match the model its configuration describes.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint directory.
        path: PathBuf,
        /// What did not match.
        reason: String,
    },
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Se3DifError>;
