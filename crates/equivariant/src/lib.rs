//! edf-equivariant: the E(3)-equivariant building blocks of Diffusion-EDFs, numerically
//! identical to e3nn 0.6, and the Equiformer layers built on them.
//!
//! # What this crate owns
//!
//! * **Irreps mathematics** (no tensor framework): [`irreps`] (parsed, printable `Irreps`
//!   values), [`sh`] (real spherical harmonics with analytic gradients, `f32`/`f64`, batch and
//!   parallel), [`wigner`] (Wigner-D from a rotation matrix or quaternion), [`cg`] (real-basis
//!   Clebsch–Gordan tensors), [`tp`] (tensor-product plans as explicit data with a reference
//!   forward/backward), [`linear`] (e3nn's `o3.Linear`) and [`equivariance`]
//!   (`assert_equivariant` for the tests of this and downstream crates).
//! * [`pointcloud`]: voxel downsampling, farthest point sampling, radius graphs.
//! * `nn` (feature `nn`, on by default): the Equiformer layers on candle with fused CPU kernels,
//!   built on the plans above.
//!
//! It is **not** for poses, Lie groups or diffusion (`edf-lie`), files or datasets.
//!
//! # Key design decision
//!
//! The irreps mathematics never touches candle: a tensor product is a plain
//! [`tp::TensorProductPlan`] (paths, path weights, weight offsets) evaluated by an f64/f32
//! reference that is tested against e3nn to 1e-12; the candle layers and fused kernels consume
//! the same plan and are tested against this reference. Exactness lives in one place.
//!
//! # Conventions (identical to e3nn 0.6)
//!
//! * Rotations act actively on column vectors (`x' = R x`); quaternions are `(w, x, y, z)`,
//!   Hamilton, scalar first.
//! * Real harmonics use e3nn's basis (`y` is the polar axis); the `l = 1` block is ordered
//!   `(x, y, z)`; block `l` of the harmonics is at `[l², (l+1)²)`, indexed by `m + l`.
//! * Features are **mul-major**: `index = block_offset + u·(2l+1) + (m+l)`.
//! * Harmonics normalizations `component` (default; `Σ_m Y² = 2l+1`), `integral`, `norm`;
//!   tensor products use e3nn's `component` irrep normalization and `element` (default),
//!   `path` or `none` path normalization; CG tensors are Frobenius-normalized.
//! * `D_l(R)` satisfies `Y_l(R x) = D_l(R) Y_l(x)`, `D_1(R) = R`.
//!
//! # Example
//!
//! ```
//! use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
//! use edf_equivariant::tp::{TensorProductPlan, TpNormalization, Weights};
//! use edf_equivariant::{Irreps, Parallelism};
//!
//! let feats: Irreps = "4x0e+2x1o".parse()?;
//! let sh = SphericalHarmonics::new(2, ShNormalization::Component, true);
//! let plan = TensorProductPlan::fully_connected(
//!     &feats,
//!     &sh.irreps(),
//!     &"2x0e+2x1o+1x2e".parse()?,
//!     TpNormalization::default(),
//! );
//! let edge = [[0.0, 0.0, 1.0], [1.0, 1.0, 0.0]];
//! let mut y = vec![0.0; 2 * sh.dim()];
//! sh.eval_batch(&edge, &mut y, Parallelism::Sequential)?;
//! let x = vec![0.1; 2 * feats.dim()];
//! let w = vec![1.0; plan.weight_numel()];
//! let mut out = vec![0.0; 2 * plan.irreps_out().dim()];
//! plan.forward(&x, &y, Weights::Shared(&w), &mut out)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod cg;
pub mod equivariance;
pub mod error;
pub mod irreps;
pub mod linear;
pub mod pointcloud;
pub mod real;
pub mod sh;
pub mod tp;
pub mod wigner;

#[cfg(feature = "nn")]
pub mod nn;

pub use error::{Parallelism, ShapeError};
pub use irreps::{Irrep, Irreps, IrrepsParseError, MulIrrep};
pub use real::Real;
pub use sh::{ShNormalization, SphericalHarmonics};
