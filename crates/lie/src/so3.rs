//! The rotation group SO(3): unit quaternions `(qw, qx, qy, qz)` with `qw ≥ 0`.
//!
//! Rotations act actively on column vectors, `x' = R x`, and `R = exp(hat(φ))` for a rotation
//! vector `φ` (axis times angle). Tangent vectors are body-frame (right) unless a function says
//! otherwise: `R · exp(hat(ω))`.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::error::{LieError, QUATERNION_NORM_TOLERANCE, ROTATION_MATRIX_TOLERANCE, finite};

/// Below this angle (radians) exp, log and the Jacobians switch to Taylor series.
const SMALL_ANGLE: f64 = 1e-4;

/// The skew-symmetric matrix of `v`: `hat(v) x = v × x`.
///
/// `hat(v) = [[0, -v3, v2], [v3, 0, -v1], [-v2, v1, 0]]`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The inverse of [`hat`]: reads the vector out of a skew-symmetric matrix.
///
/// Only the antisymmetric part is used, `vee(M) = vee((M − Mᵀ)/2)`.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// A rotation, stored as a unit quaternion with non-negative scalar part.
///
/// `q` and `−q` are the same rotation; this type always stores the representative with
/// `qw ≥ 0`, so [`So3::quaternion`] is unique (up to the measure-zero set `qw = 0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct So3 {
    q: UnitQuaternion<f64>,
}

impl Default for So3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl So3 {
    /// The identity rotation.
    pub fn identity() -> Self {
        Self {
            q: UnitQuaternion::identity(),
        }
    }

    /// Wraps a nalgebra unit quaternion, standardizing its sign to `qw ≥ 0`.
    pub fn from_unit_quaternion(q: UnitQuaternion<f64>) -> Self {
        if q.w < 0.0 {
            Self {
                q: UnitQuaternion::new_unchecked(-q.into_inner()),
            }
        } else {
            Self { q }
        }
    }

    /// A rotation from quaternion coefficients `(qw, qx, qy, qz)` (scalar first, Hamilton).
    ///
    /// Quaternions whose norm is within `1 ± QUATERNION_NORM_TOLERANCE` are renormalized;
    /// others, and non-finite input, are errors.
    pub fn try_from_quaternion(w: f64, x: f64, y: f64, z: f64) -> Result<Self, LieError> {
        finite("quaternion", &[w, x, y, z])?;
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(LieError::NotUnitQuaternion { norm });
        }
        Ok(Self::from_unit_quaternion(UnitQuaternion::new_normalize(q)))
    }

    /// A rotation from a 3×3 matrix.
    ///
    /// The matrix must be orthonormal with determinant +1 to within
    /// `ROTATION_MATRIX_TOLERANCE`; it is then projected exactly onto SO(3).
    pub fn try_from_matrix(m: &Matrix3<f64>) -> Result<Self, LieError> {
        finite("rotation matrix", m.as_slice())?;
        let err = (m.transpose() * m - Matrix3::identity()).abs().max();
        let det = m.determinant();
        if err > ROTATION_MATRIX_TOLERANCE || (det - 1.0).abs() > ROTATION_MATRIX_TOLERANCE {
            return Err(LieError::NotRotation {
                what: "matrix",
                expected: "rotation matrix",
                reason: format!("max |RᵀR − I| = {err:e}, det = {det}"),
            });
        }
        let rot = Rotation3::from_matrix_unchecked(*m);
        Ok(Self::from_unit_quaternion(
            UnitQuaternion::from_rotation_matrix(&rot),
        ))
    }

    /// The quaternion coefficients `(qw, qx, qy, qz)` with `qw ≥ 0`.
    pub fn quaternion(&self) -> [f64; 4] {
        [self.q.w, self.q.i, self.q.j, self.q.k]
    }

    /// The underlying nalgebra unit quaternion (with `w ≥ 0`).
    pub fn unit_quaternion(&self) -> &UnitQuaternion<f64> {
        &self.q
    }

    /// The rotation matrix `R`.
    pub fn matrix(&self) -> Matrix3<f64> {
        self.q.to_rotation_matrix().into_inner()
    }

    /// The exponential map: the rotation by `|φ|` radians about `φ/|φ|`.
    ///
    /// Uses `q = (cos(θ/2), sin(θ/2)/θ · φ)` with a Taylor series of `sin(θ/2)/θ` near 0, so it
    /// is accurate for every `φ`.
    pub fn exp(phi: &Vector3<f64>) -> Self {
        let theta2 = phi.norm_squared();
        let theta = theta2.sqrt();
        let (w, s) = if theta < SMALL_ANGLE {
            // cos(θ/2) and sin(θ/2)/θ to O(θ⁶).
            (
                1.0 - theta2 / 8.0 + theta2 * theta2 / 384.0,
                0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0,
            )
        } else {
            let half = 0.5 * theta;
            (half.cos(), half.sin() / theta)
        };
        let q = Quaternion::new(w, s * phi.x, s * phi.y, s * phi.z);
        Self::from_unit_quaternion(UnitQuaternion::new_normalize(q))
    }

    /// The principal logarithm: the rotation vector `φ` with `|φ| ≤ π` and `exp(φ) = R`.
    ///
    /// Computed from the quaternion as `φ = 2·atan2(|v|, w) · v/|v|`, which stays accurate near
    /// π (where matrix-based formulas lose precision). At exactly π both `±φ` are valid; the
    /// sign follows the stored quaternion.
    pub fn log(&self) -> Vector3<f64> {
        let v = self.q.imag();
        let n = v.norm();
        let w = self.q.w;
        // factor = θ / sin(θ/2) = 2 atan2(n, w) / n
        let factor = if n < SMALL_ANGLE * 0.5 {
            // θ = 2 atan(n/w); 2 atan(x)/n with x = n/w: 2/w (1 − x²/3 + x⁴/5).
            let x2 = (n / w) * (n / w);
            2.0 / w * (1.0 - x2 / 3.0 + x2 * x2 / 5.0)
        } else {
            2.0 * n.atan2(w) / n
        };
        v * factor
    }

    /// The rotation angle in `[0, π]`.
    pub fn angle(&self) -> f64 {
        2.0 * self.q.imag().norm().atan2(self.q.w)
    }

    /// The inverse rotation `Rᵀ`.
    pub fn inverse(&self) -> Self {
        Self::from_unit_quaternion(self.q.inverse())
    }

    /// Rotates a vector: `R v`.
    pub fn rotate(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.q.transform_vector(v)
    }

    /// The adjoint of SO(3): `Ad_R = R`, so that `R exp(ω) Rᵀ = exp(R ω)`.
    pub fn adjoint(&self) -> Matrix3<f64> {
        self.matrix()
    }

    /// A Haar-uniform random rotation (a normalized 4-D Gaussian quaternion).
    pub fn sample_uniform<R: Rng + ?Sized>(rng: &mut R) -> Self {
        loop {
            let q = Quaternion::new(
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
            );
            if q.norm() > 1e-6 {
                return Self::from_unit_quaternion(UnitQuaternion::new_normalize(q));
            }
        }
    }

    /// The rotation by `angle` radians about a unit `axis`.
    pub fn from_axis_angle(axis: &nalgebra::Unit<Vector3<f64>>, angle: f64) -> Self {
        Self::exp(&(axis.into_inner() * angle))
    }
}

impl std::ops::Mul for So3 {
    type Output = So3;
    fn mul(self, rhs: So3) -> So3 {
        So3::from_unit_quaternion(self.q * rhs.q)
    }
}

impl std::ops::Mul<&So3> for &So3 {
    type Output = So3;
    fn mul(self, rhs: &So3) -> So3 {
        So3::from_unit_quaternion(self.q * rhs.q)
    }
}

/// Coefficients `(a, b) = ((1 − cos θ)/θ², (θ − sin θ)/θ³)` with Taylor series near 0.
fn jacobian_coefficients(theta2: f64) -> (f64, f64) {
    let theta = theta2.sqrt();
    if theta < SMALL_ANGLE * 10.0 {
        (
            0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
            1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0,
        )
    } else {
        let s = (0.5 * theta).sin();
        (
            2.0 * s * s / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    }
}

/// The left Jacobian of SO(3), `J_l(φ) = I + (1 − cos θ)/θ² K + (θ − sin θ)/θ³ K²`, `K = hat(φ)`.
///
/// It satisfies `exp(φ + δ) ≈ exp(J_l(φ) δ) exp(φ)` to first order in `δ`, and is the `V`
/// matrix of the SE(3) exponential.
pub fn left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let k = hat(phi);
    let (a, b) = jacobian_coefficients(phi.norm_squared());
    Matrix3::identity() + k * a + k * k * b
}

/// The right Jacobian of SO(3), `J_r(φ) = J_l(−φ) = J_l(φ)ᵀ`.
///
/// It satisfies `exp(φ + δ) ≈ exp(φ) exp(J_r(φ) δ)` to first order in `δ`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian(&-phi)
}

/// The inverse of the left Jacobian,
/// `J_l⁻¹(φ) = I − K/2 + (1/θ² − (1 + cos θ)/(2θ sin θ)) K²`.
///
/// Singular at `θ = 2π`; finite on the principal domain `θ < 2π` (and accurate up to π).
pub fn left_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let k = hat(phi);
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let c = if theta < SMALL_ANGLE * 10.0 {
        1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
    } else {
        // (1 + cos θ)/sin θ = cot(θ/2) avoids the 0/0 near π.
        1.0 / theta2 - 1.0 / (2.0 * theta * (0.5 * theta).tan())
    };
    Matrix3::identity() - k * 0.5 + k * k * c
}

/// The inverse of the right Jacobian, `J_r⁻¹(φ) = J_l⁻¹(−φ)`.
pub fn right_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian_inv(&-phi)
}
