//! Error types of the model crate, one enum per concern.

use thiserror::Error;

/// Errors of building or evaluating the model.
#[derive(Debug, Error)]
pub enum ModelError {
    /// A configuration value is invalid; names the field and what was expected.
    #[error("invalid model config: {field}: {expected}")]
    Config {
        /// Dotted path of the field (e.g. `encoder.pool_ratio[1]`).
        field: String,
        /// What was expected.
        expected: String,
    },
    /// An input cloud is unusable (empty after preprocessing, mismatched colours, ...).
    #[error("input {what}: {problem}")]
    Input {
        /// Which input (`scene cloud`, `grasp cloud`, `poses`).
        what: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// A point-cloud operation failed.
    #[error("point-cloud operation: {0}")]
    PointCloud(#[from] edf_equivariant::pointcloud::PointCloudError),
    /// A Lie-group argument was invalid.
    #[error("lie: {0}")]
    Lie(#[from] edf_lie::LieError),
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Errors of training and checkpointing.
#[derive(Debug, Error)]
pub enum TrainError {
    /// The model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// No grasp point touches the scene at the demonstrated pose, so the contact-based diffusion
    /// origin (docs/METHOD.md §2.4) cannot be drawn.
    #[error(
        "demonstration `{demo}`: no grasp point has a scene point within the contact radius \
         {radius} (model units) at the demonstrated pose"
    )]
    NoContact {
        /// Name of the demonstration.
        demo: String,
        /// The contact radius in model units.
        radius: f64,
    },
    /// A training example has no demonstrated pose.
    #[error("demonstration `{demo}`: no target pose (expected at least one)")]
    NoTarget {
        /// Name of the demonstration.
        demo: String,
    },
    /// The loss or a gradient became NaN or infinite.
    #[error("non-finite {what} at step {step}")]
    NonFinite {
        /// `loss` or `gradient of <parameter>`.
        what: String,
        /// The optimizer step (0-based) that produced it.
        step: u64,
    },
    /// A training-config value is invalid.
    #[error("invalid training config: {field}: {expected}")]
    Config {
        /// Dotted path of the field.
        field: String,
        /// What was expected.
        expected: String,
    },
    /// The dataset has no demonstrations.
    #[error("the training set is empty")]
    EmptyDataset,
    /// Reading or writing a checkpoint failed.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What went wrong.
        problem: String,
    },
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Candle(#[from] candle_core::Error),
    /// A Lie-group argument was invalid.
    #[error("lie: {0}")]
    Lie(#[from] edf_lie::LieError),
}
