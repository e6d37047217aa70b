//! edf-equivariant: irreps mathematics that matches e3nn, point-cloud ops and Equiformer layers.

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
