//! edf-data: point clouds, demonstration records and datasets stored as MCAP files that
//! Foxglove opens.
//!
//! **Owns:** [`PointCloud`] (positions in metres as `f32`, RGB in `[0, 1]`, optional per-point
//! labels), pose validation for nalgebra [`Isometry3<f64>`](nalgebra::Isometry3) poses, the
//! demonstration record of method.md §7 ([`Demonstration`]: a pick [`DemoStep`] and a place
//! [`DemoStep`], each with a world-frame scene cloud, an end-effector-frame grasp cloud and one or
//! more target poses), and [`Dataset`] files.
//!
//! **Not for:** producing the data (that is `edf-sim`), preprocessing for the network
//! (voxelization and rescaling live with the model), physics or tensors.
//!
//! **Conventions:** metres; poses `T_ab` map frame `b` to frame `a` (`p_a = R p_b + t`); target
//! poses are `T_world_tcp`; quaternions are stored with `qw ≥ 0` and never renormalized; pose
//! vectors are `(qw, qx, qy, qz, x, y, z)` ([`pose::to_vec7`]).

pub mod cloud;
pub mod demo;
pub mod pose;

pub use cloud::{Aabb, CloudError, Labels, PointCloud, Rgb};
pub use demo::{Dataset, DatasetMeta, DemoError, DemoMeta, DemoStep, Demonstration, StepKind};
pub use pose::PoseError;
