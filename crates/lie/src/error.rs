//! Errors at the API boundary of `edf-lie`.

use thiserror::Error;

/// How far a quaternion's norm may be from 1 before it is rejected rather than renormalized.
///
/// The reference implementation (`edf_interface/data/se3.py`) renormalizes and warns above 0.03;
/// we accept the same band silently and reject anything beyond it.
pub const QUATERNION_NORM_TOLERANCE: f64 = 0.03;

/// How far `RᵀR` may be from the identity (max abs entry) and `det R` from 1 for a matrix to be
/// accepted as a rotation; accepted matrices are projected onto SO(3).
pub const ROTATION_MATRIX_TOLERANCE: f64 = 1e-6;

/// An invalid input to a constructor or a distribution of this crate.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LieError {
    /// A value that must be finite was NaN or infinite.
    #[error("{what} contains a non-finite value")]
    NonFinite {
        /// Which argument.
        what: &'static str,
    },
    /// A quaternion whose norm is outside `1 ± QUATERNION_NORM_TOLERANCE`.
    #[error(
        "quaternion norm {norm} is too far from 1 (accepted: 1 ± {QUATERNION_NORM_TOLERANCE}); \
         expected (qw, qx, qy, qz) of a unit quaternion"
    )]
    NotUnitQuaternion {
        /// The norm that was found.
        norm: f64,
    },
    /// A matrix that is not (close to) a rotation or a rigid transform.
    #[error("{what} is not a valid {expected}: {reason}")]
    NotRotation {
        /// Which argument.
        what: &'static str,
        /// What it should have been.
        expected: &'static str,
        /// Why it was rejected.
        reason: String,
    },
    /// A scalar parameter outside its domain (for example a non-positive time or scale).
    #[error("{name} = {value} is invalid: expected {expected}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// The accepted domain.
        expected: &'static str,
    },
}

/// Checks that `value` is finite and strictly positive.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64, LieError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(LieError::InvalidParameter {
            name,
            value,
            expected: "a finite number > 0",
        })
    }
}

/// Checks that every entry of `values` is finite.
pub(crate) fn finite(what: &'static str, values: &[f64]) -> Result<(), LieError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(LieError::NonFinite { what })
    }
}
