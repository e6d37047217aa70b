//! # edf-lie
//!
//! SO(3) and SE(3) in f64, the isotropic Gaussian IGSO(3) on rotations, and the SE(3)
//! Brownian diffusion kernel that Diffusion-EDFs train and sample with.
//!
//! **What it owns.** Rotation and pose types ([`So3`], [`Se3`]) with 7-vector and 4×4
//! conversions, composition, inverse, exponential and logarithm stable at 0 and near π,
//! Jacobians and adjoints; Haar-uniform sampling; IGSO(3)(ε) ([`Igso3`]): density, its
//! derivative, the angle marginal and CDF, the score, and an exact inverse-CDF sampler; the
//! diffusion kernel ([`Se3Kernel`]) with the contact-origin perturbation and the denoising
//! target score.
//!
//! **What it is not for.** It knows nothing of tensors, files or physics; the network, the
//! sampler and the simulator build on it.
//!
//! **Key design decision.** Everything is f64 and body-frame. Tangent vectors and scores are
//! [`Twist`]s ordered **rotation first**, `(ω, ν)`, used as `g · exp(ξ)`; this is the order of
//! Diffusion-EDFs' scores. The SE(3) exponential of pytorch3d and the reference code orders
//! twists translation first; [`Twist::from_trans_first`] converts.
//!
//! **Conventions.** Quaternions are `(qw, qx, qy, qz)` (Hamilton, scalar first), stored with
//! `qw ≥ 0`. Pose 7-vectors are `(qw, qx, qy, qz, x, y, z)`. Rotations act actively on column
//! vectors (`x' = R x`) and poses map `x ↦ R x + p`. Quaternions within
//! [`QUATERNION_NORM_TOLERANCE`] of unit norm are renormalized, others are rejected;
//! non-finite input, `ε ≤ 0`, `t ≤ 0` and non-positive scales are [`LieError`]s, never NaN.
//!
//! ```
//! use edf_lie::{Se3, Se3Kernel, So3, Twist};
//! use nalgebra::Vector3;
//! use rand::SeedableRng;
//!
//! let g = Se3::try_from_vec7(&[1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3])?;
//! let xi = Twist::new(Vector3::new(0.0, 0.0, 0.5), Vector3::new(0.01, 0.0, 0.0));
//! let moved = g * Se3::exp(&xi);
//! assert!((moved.rotation().angle() - 0.5).abs() < 1e-12);
//!
//! // The reference kernel (centimetres): sigma_t = 15 sqrt(t), eps_t = 2.5^2 t / 2.
//! let kernel = Se3Kernel::new(15.0, 2.5)?.at(0.01)?;
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
//! let origin = Vector3::new(0.0, 0.0, 10.0);
//! let (noisy, target) = kernel.sampler().diffuse(&kernel, &g, &origin, &mut rng)?;
//! assert!(noisy.translation().norm().is_finite() && target.nu.norm().is_finite());
//! # let _ = So3::identity();
//! # Ok::<(), edf_lie::LieError>(())
//! ```

mod error;
mod igso3;
mod kernel;
mod se3;
mod so3;

pub use error::{LieError, QUATERNION_NORM_TOLERANCE, ROTATION_MATRIX_TOLERANCE};
pub use igso3::{Igso3, Igso3Sampler};
pub use kernel::{
    KernelAt, KernelSampler, REFERENCE_ANG_MULT, REFERENCE_LIN_MULT_CM, Se3Kernel,
    carry_score_to_origin, perturb_about,
};
pub use se3::{
    Se3, Twist, se3_left_jacobian, se3_left_jacobian_inv, se3_right_jacobian,
    se3_right_jacobian_inv,
};
pub use so3::{
    So3, hat, left_jacobian, left_jacobian_inv, right_jacobian, right_jacobian_inv, vee,
};
