//! Errors of `edf-sampler`, one enum per concern.

use thiserror::Error;

use crate::field::FieldError;

/// An invalid sampler configuration. `field` is the path of the offending entry, for example
/// `stages[1].pieces[0].t_min`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// A number outside its domain.
    #[error("{field} = {value} is invalid: expected {expected}")]
    InvalidValue {
        /// Path of the field.
        field: String,
        /// The rejected value.
        value: f64,
        /// The accepted domain.
        expected: &'static str,
    },
    /// A count outside its domain (for example zero steps).
    #[error("{field} = {value} is invalid: expected {expected}")]
    InvalidCount {
        /// Path of the field.
        field: String,
        /// The rejected value.
        value: usize,
        /// The accepted domain.
        expected: &'static str,
    },
    /// A list that must not be empty.
    #[error("{field} is empty: expected at least one {what}")]
    Empty {
        /// Path of the field.
        field: String,
        /// What the list holds.
        what: &'static str,
    },
    /// Within one stage a piece starts above the end of the piece before it.
    #[error(
        "{field} = {t_max} is above the previous piece's t_min = {previous_t_min}: \
         pieces within a stage must not go back up in diffusion time"
    )]
    TimeGoesUp {
        /// Path of the offending `t_max`.
        field: String,
        /// Its value.
        t_max: f64,
        /// The previous piece's `t_min`.
        previous_t_min: f64,
    },
    /// An initial pose that is not a valid `(qw, qx, qy, qz, x, y, z)`.
    #[error("{field} is not a valid pose (qw, qx, qy, qz, x, y, z): {source}")]
    InvalidPose {
        /// Path of the field.
        field: String,
        /// Why `edf-lie` rejected it.
        source: edf_lie::LieError,
    },
}

/// A failure while sampling.
#[derive(Debug, Error)]
pub enum SampleError {
    /// The configuration did not validate.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The number of score fields differs from the number of configured stages.
    #[error(
        "got {fields} score fields for {stages} configured stages: expected one field per stage"
    )]
    StageCount {
        /// Stages in the configuration.
        stages: usize,
        /// Fields passed.
        fields: usize,
    },
    /// Sampling zero poses was requested.
    #[error("the number of samples must be at least 1")]
    NoSamples,
    /// A caller-supplied initial pose contains a non-finite value.
    #[error("initial pose {index} contains a non-finite value")]
    NonFiniteInitialPose {
        /// Index of the pose.
        index: usize,
    },
    /// The score field reported an error.
    #[error(
        "score field of stage {stage} (\"{stage_name}\") failed at step {step} (t = {t}): {source}"
    )]
    Field {
        /// Stage index.
        stage: usize,
        /// Stage name from the configuration.
        stage_name: String,
        /// Global step index (0-based, counted over all stages).
        step: usize,
        /// The diffusion time of the call.
        t: f64,
        /// The field's error.
        source: FieldError,
    },
    /// The score field returned a NaN or infinite score.
    #[error(
        "score field of stage {stage} (\"{stage_name}\") returned a non-finite score for sample \
         {sample} at step {step} (t = {t})"
    )]
    NonFiniteScore {
        /// Stage index.
        stage: usize,
        /// Stage name from the configuration.
        stage_name: String,
        /// Global step index.
        step: usize,
        /// The diffusion time of the call.
        t: f64,
        /// Index of the sample.
        sample: usize,
    },
}

/// A failure while ranking samples with an energy critic.
#[derive(Debug, Error)]
pub enum RankError {
    /// Fewer samples than the drops require (at least one pose must remain).
    #[error(
        "cannot rank {samples} samples dropping the {drop_lowest} lowest- and {drop_highest} \
         highest-energy ones: expected at least {} samples",
        drop_lowest + drop_highest + 1
    )]
    TooFewSamples {
        /// Samples given.
        samples: usize,
        /// Lowest-energy samples to drop.
        drop_lowest: usize,
        /// Highest-energy samples to drop.
        drop_highest: usize,
    },
    /// The energy field reported an error.
    #[error("energy field failed: {source}")]
    Field {
        /// The field's error.
        source: FieldError,
    },
    /// The energy field returned a NaN or infinite energy.
    #[error("energy of sample {index} is {value}: expected a finite number")]
    NonFiniteEnergy {
        /// Index of the sample.
        index: usize,
        /// The value returned.
        value: f64,
    },
}
