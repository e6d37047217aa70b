//! edf-data: point clouds, demonstration records and datasets stored as MCAP files that
//! Foxglove opens.
//!
//! **Owns:** [`PointCloud`] (positions in metres as `f32`, RGB in `[0, 1]`, optional per-point
//! labels), pose validation for nalgebra [`Isometry3<f64>`](nalgebra::Isometry3) poses, the
//! demonstration record of docs/METHOD.md §7 ([`Demonstration`]: a pick [`DemoStep`] and a place
//! [`DemoStep`], each with a world-frame scene cloud, an end-effector-frame grasp cloud and one or
//! more target poses), [`Dataset`] files ([`write_dataset`], [`read_dataset`]), the workspace's
//! one Foxglove MCAP writer ([`foxglove`]: the bundled schemas and the channel and message
//! plumbing that datasets, evaluation replays and episode logs share), the one pose 7-vector
//! codec ([`pose::to_vec7`], [`pose::try_from_vec7`]), the one pick/place kind ([`StepKind`])
//! PLY export ([`write_ply`]), and reading and checking a user's own clouds ([`input`]:
//! PLY or MCAP in, [`check_cloud`] before any model sees them).
//!
//! **Not for:** producing the data (that is `edf-sim`), preprocessing for the network
//! (voxelization and rescaling live with the model), physics or tensors.
//!
//! **Key decision:** a dataset is one MCAP file in Foxglove's well-known schemas with the JSON
//! encoding (`foxglove.PointCloud`, `foxglove.PosesInFrame`, `foxglove.FrameTransform`), so a
//! person can drop it into Foxglove and look at every demonstration, while the reader gets every
//! float back bit for bit (point data as raw little-endian bytes in base64; poses as shortest
//! round-trip JSON numbers parsed with correct rounding). JSON rather than protobuf keeps the
//! schemas readable text with no code generation. The byte-level specification is
//! `docs/DATA_FORMAT.md` and the [`mcap_io`] module doc.
//!
//! **Conventions:** metres; poses `T_ab` map frame `b` to frame `a` (`p_a = R p_b + t`); target
//! poses are `T_world_tcp`; quaternions are stored with `qw ≥ 0` and never renormalized; pose
//! vectors are `(qw, qx, qy, qz, x, y, z)` ([`pose::to_vec7`], [`pose::try_from_vec7`]). Files are written atomically
//! (temporary file in the same directory, fsync, rename), and the bytes of a dataset file depend
//! only on its content and the [`WriteOptions`].
//!
//! # Example
//!
//! ```
//! use edf_data::{
//!     read_dataset, write_dataset, Dataset, DemoMeta, DemoStep, Demonstration, PointCloud,
//!     WriteOptions,
//! };
//! use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let scene = PointCloud::try_new(
//!     vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.1, 0.0, 0.02)],
//!     vec![[0.8, 0.8, 0.8], [0.9, 0.1, 0.1]],
//!     None,
//! )?;
//! let gripper = PointCloud::try_new(vec![Point3::new(0.0, 0.0, -0.1)], vec![[0.2; 3]], None)?;
//! let grasp = Isometry3::from_parts(
//!     Translation3::new(0.1, 0.0, 0.03),
//!     UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
//! );
//! let pick = DemoStep::try_new(scene.clone(), gripper.clone(), vec![grasp])?;
//! let place = DemoStep::try_new(scene, gripper, vec![Isometry3::translation(0.0, 0.2, 0.1)])?;
//! let meta = DemoMeta { task: "mug_on_hanger".into(), seed: 7, ..DemoMeta::default() };
//! let dataset = Dataset { demos: vec![Demonstration { meta, pick, place }], ..Dataset::default() };
//!
//! let path = std::env::temp_dir().join(format!("edf-data-doc-{}.mcap", std::process::id()));
//! write_dataset(&path, &dataset, &WriteOptions::default())?;
//! assert_eq!(read_dataset(&path)?, dataset);
//! # std::fs::remove_file(&path)?;
//! # Ok(())
//! # }
//! ```

pub mod atomic;
pub mod cloud;
pub mod demo;
pub mod foxglove;
pub mod input;
pub mod mcap_io;
pub mod ply;
pub mod pose;
pub mod protect;

pub use cloud::{Aabb, CloudError, Labels, PointCloud, Rgb};
pub use demo::{Dataset, DatasetMeta, DemoError, DemoMeta, DemoStep, Demonstration, StepKind};
pub use input::{
    CheckedCloud, CloudCheckError, CloudLimits, CloudReadError, RawCloud, check_cloud,
    read_cloud_file,
};
pub use mcap_io::{
    Compression, Location, ReadError, ReadProblem, WriteError, WriteOptions, decode_dataset,
    encode_dataset, read_dataset, write_dataset,
};
pub use ply::{PlyError, PlyFormat, write_ply, write_ply_to};
pub use pose::PoseError;
