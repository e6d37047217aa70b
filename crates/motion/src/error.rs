//! The crate's error type.

use thiserror::Error;

/// What can go wrong when loading an arm or planning with it.
#[derive(Debug, Error)]
pub enum MotionError {
    /// The robot description could not be read or parsed.
    #[error("{source_name}: {message}")]
    Description {
        /// The file (or name) of the description.
        source_name: String,
        /// What was wrong, naming the link, joint or field.
        message: String,
    },
    /// An argument is out of range or of the wrong size.
    #[error("{argument}: {message}")]
    Argument {
        /// The argument's name.
        argument: &'static str,
        /// What was expected.
        message: String,
    },
    /// The grasp energy failed to evaluate.
    #[error("grasp energy: {0}")]
    Energy(String),
    /// The linear solve of an optimizer step failed (a non-positive-definite system).
    #[error("{0}")]
    Solve(String),
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, MotionError>;

pub(crate) fn arg(argument: &'static str, message: impl Into<String>) -> MotionError {
    MotionError::Argument {
        argument,
        message: message.into(),
    }
}
