//! The rigid-motion group SE(3) and its body-frame twists.
//!
//! A pose `g = (R, p)` maps points as `x' = R x + p` (column vectors). The 7-vector layout is
//! `(qw, qx, qy, qz, x, y, z)` and the 4×4 layout `[[R, p], [0, 1]]`.
//!
//! Twists are ordered **rotation first**, `ξ = (ω, ν)`, and are body-frame: `g · exp(ξ)`. This
//! is the order of the scores in Diffusion-EDFs. The exponential, pytorch3d and the reference's
//! `se3_exp_map` order twists translation first, `(ν, ω)` (also written `(ρ, φ)`);
//! [`Twist::from_trans_first`] and [`Twist::to_trans_first`] convert.

use nalgebra::{Isometry3, Matrix3, Matrix4, Matrix6, Point3, Translation3, Vector3, Vector6};

use crate::error::{LieError, ROTATION_MATRIX_TOLERANCE, finite};
use crate::so3::{So3, hat, left_jacobian, left_jacobian_inv};

/// A tangent vector of SE(3) in rotation-first order: angular part `ω`, linear part `ν`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Angular part (radians), the rotation vector `ω`.
    pub omega: Vector3<f64>,
    /// Linear part `ν` (length units of the poses).
    pub nu: Vector3<f64>,
}

impl Twist {
    /// A twist from its angular and linear parts.
    pub fn new(omega: Vector3<f64>, nu: Vector3<f64>) -> Self {
        Self { omega, nu }
    }

    /// The zero twist.
    pub fn zero() -> Self {
        Self::default()
    }

    /// From the rotation-first 6-vector `(ω, ν)`.
    pub fn from_rot_first(v: &Vector6<f64>) -> Self {
        Self::new(v.fixed_rows::<3>(0).into(), v.fixed_rows::<3>(3).into())
    }

    /// The rotation-first 6-vector `(ω, ν)`.
    pub fn to_rot_first(&self) -> Vector6<f64> {
        let mut v = Vector6::zeros();
        v.fixed_rows_mut::<3>(0).copy_from(&self.omega);
        v.fixed_rows_mut::<3>(3).copy_from(&self.nu);
        v
    }

    /// From the translation-first 6-vector `(ν, ω)` (pytorch3d, `se3_exp_map`).
    pub fn from_trans_first(v: &Vector6<f64>) -> Self {
        Self::new(v.fixed_rows::<3>(3).into(), v.fixed_rows::<3>(0).into())
    }

    /// The translation-first 6-vector `(ν, ω)`.
    pub fn to_trans_first(&self) -> Vector6<f64> {
        let mut v = Vector6::zeros();
        v.fixed_rows_mut::<3>(0).copy_from(&self.nu);
        v.fixed_rows_mut::<3>(3).copy_from(&self.omega);
        v
    }

    /// The 4×4 matrix `[[hat(ω), ν], [0, 0]]` of the Lie algebra.
    pub fn hat(&self) -> Matrix4<f64> {
        let mut m = Matrix4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat(&self.omega));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.nu);
        m
    }

    /// Scales both parts.
    pub fn scale(&self, s: f64) -> Self {
        Self::new(self.omega * s, self.nu * s)
    }
}

impl std::ops::Add for Twist {
    type Output = Twist;
    fn add(self, rhs: Twist) -> Twist {
        Twist::new(self.omega + rhs.omega, self.nu + rhs.nu)
    }
}

impl std::ops::Sub for Twist {
    type Output = Twist;
    fn sub(self, rhs: Twist) -> Twist {
        Twist::new(self.omega - rhs.omega, self.nu - rhs.nu)
    }
}

/// A rigid transform `g = (R, p)`: `x ↦ R x + p`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Se3 {
    rotation: So3,
    translation: Vector3<f64>,
}

impl Se3 {
    /// The identity.
    pub fn identity() -> Self {
        Self::default()
    }

    /// A pose from its rotation and translation.
    pub fn new(rotation: So3, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// A pure translation `Tr(p)`.
    pub fn from_translation(translation: Vector3<f64>) -> Self {
        Self::new(So3::identity(), translation)
    }

    /// A pure rotation.
    pub fn from_rotation(rotation: So3) -> Self {
        Self::new(rotation, Vector3::zeros())
    }

    /// From the 7-vector `(qw, qx, qy, qz, x, y, z)`.
    ///
    /// The quaternion is validated and renormalized as in [`So3::try_from_quaternion`].
    pub fn try_from_vec7(v: &[f64; 7]) -> Result<Self, LieError> {
        finite("pose 7-vector", v)?;
        let rotation = So3::try_from_quaternion(v[0], v[1], v[2], v[3])?;
        Ok(Self::new(rotation, Vector3::new(v[4], v[5], v[6])))
    }

    /// The 7-vector `(qw, qx, qy, qz, x, y, z)` with `qw ≥ 0`.
    pub fn to_vec7(&self) -> [f64; 7] {
        let [w, x, y, z] = self.rotation.quaternion();
        let p = self.translation;
        [w, x, y, z, p.x, p.y, p.z]
    }

    /// From a 4×4 homogeneous matrix `[[R, p], [0, 1]]`.
    pub fn try_from_matrix(m: &Matrix4<f64>) -> Result<Self, LieError> {
        finite("pose matrix", m.as_slice())?;
        let bottom = Vector6::new(m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)] - 1.0, 0.0, 0.0);
        if bottom.abs().max() > ROTATION_MATRIX_TOLERANCE {
            return Err(LieError::NotRotation {
                what: "pose matrix",
                expected: "rigid transform [[R, p], [0, 1]]",
                reason: format!(
                    "last row is {:?}, expected [0, 0, 0, 1]",
                    [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]]
                ),
            });
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into();
        let rotation = So3::try_from_matrix(&r)?;
        Ok(Self::new(rotation, m.fixed_view::<3, 1>(0, 3).into()))
    }

    /// The 4×4 homogeneous matrix.
    pub fn matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// The rotation part.
    pub fn rotation(&self) -> &So3 {
        &self.rotation
    }

    /// The translation part `p`.
    pub fn translation(&self) -> &Vector3<f64> {
        &self.translation
    }

    /// The inverse `g⁻¹ = (Rᵀ, −Rᵀ p)`.
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.inverse();
        Self::new(r_inv, -r_inv.rotate(&self.translation))
    }

    /// Applies the transform to a point: `R x + p`.
    pub fn transform_point(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.rotate(x) + self.translation
    }

    /// Applies the rotation only: `R v`.
    pub fn transform_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.rotate(v)
    }

    /// The exponential map, `exp([[hat ω, ν], [0, 0]]) = (exp(ω), J_l(ω) ν)`.
    pub fn exp(xi: &Twist) -> Self {
        Self::new(So3::exp(&xi.omega), left_jacobian(&xi.omega) * xi.nu)
    }

    /// The principal logarithm, the inverse of [`Se3::exp`] with `|ω| ≤ π`:
    /// `ω = log R`, `ν = J_l(ω)⁻¹ p`.
    pub fn log(&self) -> Twist {
        let omega = self.rotation.log();
        Twist::new(omega, left_jacobian_inv(&omega) * self.translation)
    }

    /// The adjoint in rotation-first order, `Ad_g = [[R, 0], [hat(p) R, R]]`, so that
    /// `g exp(ξ) g⁻¹ = exp(Ad_g ξ)`.
    ///
    /// Its inverse transpose maps body-frame wrenches (scores) between frames.
    pub fn adjoint(&self) -> Matrix6<f64> {
        let r = self.rotation.matrix();
        let mut ad = Matrix6::zeros();
        ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
        ad.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(hat(&self.translation) * r));
        ad
    }

    /// Applies the adjoint to a twist without forming the matrix:
    /// `(R ω, p × R ω + R ν)`.
    pub fn adjoint_apply(&self, xi: &Twist) -> Twist {
        let omega = self.rotation.rotate(&xi.omega);
        Twist::new(
            omega,
            self.translation.cross(&omega) + self.rotation.rotate(&xi.nu),
        )
    }

    /// Converts to a nalgebra isometry.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.translation),
            *self.rotation.unit_quaternion(),
        )
    }

    /// Converts from a nalgebra isometry (its quaternion is standardized to `qw ≥ 0`).
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        Self::new(
            So3::from_unit_quaternion(iso.rotation),
            iso.translation.vector,
        )
    }

    /// Applies the transform to a nalgebra point.
    pub fn transform_point3(&self, x: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.transform_point(&x.coords))
    }
}

impl std::ops::Mul for Se3 {
    type Output = Se3;
    fn mul(self, rhs: Se3) -> Se3 {
        Se3::new(
            self.rotation * rhs.rotation,
            self.rotation.rotate(&rhs.translation) + self.translation,
        )
    }
}

impl std::ops::Mul<&Se3> for &Se3 {
    type Output = Se3;
    fn mul(self, rhs: &Se3) -> Se3 {
        *self * *rhs
    }
}

/// Barfoot's `Q(ω, ν)`, the off-diagonal block of the SE(3) left Jacobian.
fn q_block(omega: &Vector3<f64>, nu: &Vector3<f64>) -> Matrix3<f64> {
    let w = hat(omega);
    let v = hat(nu);
    let theta2 = omega.norm_squared();
    let theta = theta2.sqrt();
    let (c1, c2, c3) = if theta < 1e-2 {
        let t4 = theta2 * theta2;
        (
            1.0 / 6.0 - theta2 / 120.0 + t4 / 5040.0,
            1.0 / 24.0 - theta2 / 720.0 + t4 / 40320.0,
            1.0 / 120.0 - theta2 / 2520.0 + t4 / 120960.0,
        )
    } else {
        let (s, c) = theta.sin_cos();
        let t3 = theta2 * theta;
        let t4 = theta2 * theta2;
        let t5 = t4 * theta;
        let c1 = (theta - s) / t3;
        let c2 = (theta2 + 2.0 * c - 2.0) / (2.0 * t4);
        let c3 = (2.0 * theta - 3.0 * s + theta * c) / (2.0 * t5);
        (c1, c2, c3)
    };
    let wv = w * v;
    let vw = v * w;
    let wvw = wv * w;
    v * 0.5 + (wv + vw + wvw) * c1 + (w * wv + vw * w - wvw * 3.0) * c2 + (wvw * w + w * wvw) * c3
}

/// The left Jacobian of SE(3) in rotation-first order,
/// `J_l(ξ) = [[J_l(ω), 0], [Q(ω, ν), J_l(ω)]]`, with `exp(ξ + δ) ≈ exp(J_l(ξ) δ) exp(ξ)`.
pub fn se3_left_jacobian(xi: &Twist) -> Matrix6<f64> {
    let j = left_jacobian(&xi.omega);
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&j);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&j);
    m.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&q_block(&xi.omega, &xi.nu));
    m
}

/// The inverse of [`se3_left_jacobian`]:
/// `[[J⁻¹, 0], [−J⁻¹ Q J⁻¹, J⁻¹]]`.
pub fn se3_left_jacobian_inv(xi: &Twist) -> Matrix6<f64> {
    let ji = left_jacobian_inv(&xi.omega);
    let q = q_block(&xi.omega, &xi.nu);
    let mut m = Matrix6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&ji);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&ji);
    m.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-(ji * q * ji)));
    m
}

/// The right Jacobian of SE(3), `J_r(ξ) = J_l(−ξ)`, with `exp(ξ + δ) ≈ exp(ξ) exp(J_r(ξ) δ)`.
pub fn se3_right_jacobian(xi: &Twist) -> Matrix6<f64> {
    se3_left_jacobian(&xi.scale(-1.0))
}

/// The inverse of [`se3_right_jacobian`].
pub fn se3_right_jacobian_inv(xi: &Twist) -> Matrix6<f64> {
    se3_left_jacobian_inv(&xi.scale(-1.0))
}
