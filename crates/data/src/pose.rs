//! Pose validation and the workspace's one pose 7-vector codec, `(qw, qx, qy, qz, x, y, z)`
//! in metres.
//!
//! Poses are nalgebra [`Isometry3<f64>`] (a unit quaternion and a translation): a pose `T_ab`
//! maps coordinates in frame `b` to frame `a`, `p_a = R p_b + t`. This module is the one place
//! where `edf-data` checks them: finite entries, a quaternion of norm 1 within
//! [`UNIT_QUATERNION_TOLERANCE`], stored with `qw ≥ 0`.
//!
//! Every crate boundary that writes or reads a pose as a 7-vector (dataset files, episode specs,
//! evaluation reports, diagnostics) uses [`to_vec7`] and [`try_from_vec7`] (or [`serde_vec7`]
//! for a serde field). The rules, the strictest of the codecs they replaced:
//!
//! * encoding writes the canonical sign `qw ≥ 0` (all four quaternion entries negated when
//!   `qw < 0`, which is exact) and otherwise the bits as they are;
//! * decoding rejects a NaN or infinite entry (naming it), a quaternion whose norm is off by more
//!   than [`UNIT_QUATERNION_TOLERANCE`] and `qw < 0`, and never renormalizes, so a pose read back
//!   has exactly the bits that were written.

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
    #[error("pose quaternion (qw, qx, qy, qz) has norm {norm} (expected 1 within {tolerance})")]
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

/// Encodes a pose as `(qw, qx, qy, qz, x, y, z)` with the canonical sign `qw ≥ 0` (the
/// quaternion negated, exactly, when `qw < 0`), otherwise bit for bit (no renormalization).
pub fn to_vec7(pose: &Isometry3<f64>) -> [f64; 7] {
    let v = raw_vec7(pose);
    if v[0] < 0.0 {
        [-v[0], -v[1], -v[2], -v[3], v[4], v[5], v[6]]
    } else {
        v
    }
}

/// The pose's entries in the `(qw, qx, qy, qz, x, y, z)` layout, sign as stored.
fn raw_vec7(pose: &Isometry3<f64>) -> [f64; 7] {
    let q = pose.rotation.quaternion();
    let t = pose.translation.vector;
    [q.w, q.i, q.j, q.k, t.x, t.y, t.z]
}

/// Decodes a pose from `(qw, qx, qy, qz, x, y, z)`, keeping the bits as given (the inverse of
/// [`to_vec7`] on valid poses).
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
    let v = raw_vec7(pose);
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

/// Serde helpers for a pose field stored as the 7-vector of [`to_vec7`]:
/// `#[serde(with = "edf_data::pose::serde_vec7")]`. Deserializing fails with the
/// [`PoseError`] of [`try_from_vec7`].
pub mod serde_vec7 {
    use nalgebra::Isometry3;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Serializes a pose as its 7-vector.
    ///
    /// # Errors
    /// The serializer's.
    pub fn serialize<S: Serializer>(p: &Isometry3<f64>, s: S) -> Result<S::Ok, S::Error> {
        super::to_vec7(p).serialize(s)
    }

    /// Deserializes a pose from a 7-vector.
    ///
    /// # Errors
    /// The deserializer's, or the [`PoseError`](super::PoseError) of an invalid pose.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Isometry3<f64>, D::Error> {
        let v = <[f64; 7]>::deserialize(d)?;
        super::try_from_vec7(v).map_err(serde::de::Error::custom)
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
    fn encoding_writes_the_canonical_sign() {
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2.0);
        let flipped = UnitQuaternion::new_unchecked(-*q.quaternion());
        let pose = Isometry3::from_parts(Translation3::new(0.5, -0.25, 1.0), flipped);
        let v = to_vec7(&pose);
        assert!(v[0] >= 0.0);
        assert_eq!(
            v.map(f64::to_bits),
            to_vec7(&canonicalize(&pose)).map(f64::to_bits)
        );
        let back = try_from_vec7(v).unwrap();
        assert_eq!(to_vec7(&back).map(f64::to_bits), v.map(f64::to_bits));
    }

    #[test]
    fn serde_field_round_trips_and_rejects_bad_input() {
        #[derive(serde::Serialize, serde::Deserialize)]
        struct Holder {
            #[serde(with = "serde_vec7")]
            pose: Isometry3<f64>,
        }
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.7);
        let pose = Isometry3::from_parts(Translation3::new(0.1, 0.2, 0.3), q);
        let json = serde_json::to_string(&Holder { pose }).unwrap();
        let back: Holder = serde_json::from_str(&json).unwrap();
        assert_eq!(
            to_vec7(&back.pose).map(f64::to_bits),
            to_vec7(&pose).map(f64::to_bits)
        );
        let err = serde_json::from_str::<Holder>(r#"{"pose":[0.5,0,0,0,0,0,0]}"#)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("norm 0.5"), "{err}");
        let err = serde_json::from_str::<Holder>(r#"{"pose":[1,0,0,0,0,null,0]}"#);
        assert!(err.is_err());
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
        let w = raw_vec7(&pose);
        for i in 0..4 {
            assert_eq!(v[i].to_bits(), (-w[i]).to_bits());
        }
    }
}
