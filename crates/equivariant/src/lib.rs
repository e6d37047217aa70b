//! edf-equivariant: irreps mathematics that matches e3nn, point-cloud ops and Equiformer layers.
//!
//! (Crate documentation to be written with the modules below.)

pub mod cg;
pub mod equivariance;
pub mod irreps;
pub mod linear;
pub mod pointcloud;
pub mod sh;
pub mod tp;
pub mod wigner;

#[cfg(feature = "nn")]
pub mod nn;
