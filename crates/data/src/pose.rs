//! Pose validation and the `(qw, qx, qy, qz, x, y, z)` vector layout.
//!
//! Poses are nalgebra [`Isometry3<f64>`] (a unit quaternion and a translation): a pose `T_ab`
//! maps coordinates in frame `b` to frame `a`, `p_a = R p_b + t`. This module is the one place
//! where `edf-data` checks them: finite entries, a quaternion of norm 1 within
//! [`UNIT_QUATERNION_TOLERANCE`], stored with `qw ≥ 0`.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use thiserror::Error;

/// Largest accepted `| ‖q‖ − 1 |` for a stored quaternion.
///
/// Quaternions are never renormalized by this crate (that would change their bits and break the
/// exact round trip); this tolerance only rejects data that is not a rotation at all.
pub const UNIT_QUATERNION_TOLERANCE: f64 = 1e-6;

/// An invalid pose.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PoseError {
    /// An entry is NaN or infinite.
    #[error("pose entry {field} = {value} is not finite (expected a finite number)")]
    NonFinite {
        /// `"qw"`, `"qx"`, `"qy"`, `"qz"`, `"x"`, `"y"` or `"z"`.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// The quaternion is not of unit norm.
    #[error("pose quaternion has norm {norm} (expected 1 within {tolerance})")]
    NotUnit {
        /// Its norm.
        norm: f64,
        /// The accepted deviation, [`UNIT_QUATERNION_TOLERANCE`].
        tolerance: f64,
    },
    /// The quaternion has `qw < 0` where the canonical `qw ≥ 0` form is required.
    #[error("pose quaternion has qw = {qw} (expected qw >= 0, the canonical sign)")]
    NegativeW {
        /// The offending real part.
        qw: f64,
    },
}

const FIELDS: [&str; 7] = ["qw", "qx", "qy", "qz", "x", "y", "z"];

/// The pose as `(qw, qx, qy, qz, x, y, z)`, exactly as stored (no sign flip, no renormalization).
pub fn to_vec7(pose: &Isometry3<f64>) -> [f64; 7] {
    let q = pose.rotation.quaternion();
    let t = pose.translation.vector;
    [q.w, q.i, q.j, q.k, t.x, t.y, t.z]
}

/// Builds a pose from `(qw, qx, qy, qz, x, y, z)`, keeping the bits as given.
///
/// # Errors
/// [`PoseError::NonFinite`] for a NaN or infinite entry, [`PoseError::NotUnit`] when the
/// quaternion norm is off by more than [`UNIT_QUATERNION_TOLERANCE`], and
/// [`PoseError::NegativeW`] when `qw < 0` (see [`canonicalize`]).
pub fn try_from_vec7(v: [f64; 7]) -> Result<Isometry3<f64>, PoseError> {
    for (field, &value) in FIELDS.iter().zip(&v) {
        if !value.is_finite() {
            return Err(PoseError::NonFinite { field, value });
        }
    }
    let q = Quaternion::new(v[0], v[1], v[2], v[3]);
    let pose = Isometry3::from_parts(
        Translation3::new(v[4], v[5], v[6]),
        UnitQuaternion::new_unchecked(q),
    );
    validate(&pose)?;
    Ok(pose)
}

/// Checks a pose: finite entries, unit quaternion within [`UNIT_QUATERNION_TOLERANCE`],
/// `qw ≥ 0`.
///
/// # Errors
/// As [`try_from_vec7`].
pub fn validate(pose: &Isometry3<f64>) -> Result<(), PoseError> {
    let v = to_vec7(pose);
    for (field, &value) in FIELDS.iter().zip(&v) {
        if !value.is_finite() {
            return Err(PoseError::NonFinite { field, value });
        }
    }
    let norm = pose.rotation.quaternion().norm();
    if (norm - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
        return Err(PoseError::NotUnit {
            norm,
            tolerance: UNIT_QUATERNION_TOLERANCE,
        });
    }
    if v[0] < 0.0 {
        return Err(PoseError::NegativeW { qw: v[0] });
    }
    Ok(())
}

/// The same rotation with `qw ≥ 0` (negates all four quaternion entries when `qw < 0`; negation
/// is exact, so no bits other than signs change).
pub fn canonicalize(pose: &Isometry3<f64>) -> Isometry3<f64> {
    let q = *pose.rotation.quaternion();
    if q.w < 0.0 {
        Isometry3::from_parts(pose.translation, UnitQuaternion::new_unchecked(-q))
    } else {
        *pose
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn vec7_round_trip_keeps_bits() {
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3);
        let pose = Isometry3::from_parts(Translation3::new(0.1, 0.2, 1.0 / 3.0), q);
        let v = to_vec7(&pose);
        let back = try_from_vec7(v).unwrap();
        assert_eq!(to_vec7(&back).map(f64::to_bits), v.map(f64::to_bits));
    }

    #[test]
    fn rejects_bad_poses() {
        let mut v = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        v[5] = f64::NAN;
        assert!(matches!(
            try_from_vec7(v),
            Err(PoseError::NonFinite { field: "y", .. })
        ));
        assert!(matches!(
            try_from_vec7([0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Err(PoseError::NotUnit { .. })
        ));
        assert_eq!(
            try_from_vec7([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Err(PoseError::NegativeW { qw: -1.0 })
        );
    }

    #[test]
    fn canonicalize_flips_sign_only() {
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 3.0);
        let flipped = UnitQuaternion::new_unchecked(-*q.quaternion());
        let pose = Isometry3::from_parts(Translation3::new(1.0, 2.0, 3.0), flipped);
        let c = canonicalize(&pose);
        assert!(c.rotation.quaternion().w >= 0.0);
        assert!(validate(&c).is_ok());
        let p = nalgebra::Point3::new(0.3, -0.1, 0.7);
        assert!((pose * p - c * p).norm() < 1e-12);
        let v = to_vec7(&c);
        let w = to_vec7(&pose);
        for i in 0..4 {
            assert_eq!(v[i].to_bits(), (-w[i]).to_bits());
        }
    }
}
