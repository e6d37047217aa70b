//! edf-sim: procedural pick-and-place scenes, simulated depth cameras, the gripper description
//! and scripted demonstrations for the Diffusion-EDFs benchmark (docs/BENCHMARK_DESIGN.md §3).
//!
//! **Owns:** the object families and their train/unseen parameter boxes ([`objects`]), episode
//! specifications derived from `(task, scenario, split, index)` by seeded ChaCha streams
//! ([`spec`]), built scenes ([`scene`]), the ray-cast depth/RGB cameras and point-cloud fusion
//! ([`camera`]), the URDF gripper ([`gripper`]) and what a policy observes ([`observe`]): the
//! world layer. The rapier floating-gripper evaluator ([`eval`]) runs any [`eval::Policy`]
//! through one episode runner, executes its pick and place poses in physics and reports
//! labelled failures beside the legacy z-drop test; [`foxglove`] draws every body of a scene
//! and the gripper's links as Foxglove scene entities for its replays. The scripted demonstration oracle
//! ([`demo`]) is such a policy; it writes the demonstrations (filtered through the same
//! runner) and is calibrated by [`calibrate`]. Each layer uses only the ones before it
//! (docs/ARCHITECTURE.md).
//!
//! **Not for:** storing datasets (that is `edf-data`, whose [`edf_data::PointCloud`] and
//! [`edf_data::Demonstration`] this crate produces), learning, or sampling poses.
//!
//! **Key design decision:** one parameter set per object yields *all* of its geometry — convex
//! collision parts, render parts and semantic geometry (handle loop, rim circle, pegs, boards,
//! dish centre) — as `f64` nalgebra values ([`geometry::Part`]). Parry/rapier (glam, `f32`) see
//! them only through the single conversion module `convert`, so no glam type leaks out of
//! this crate and the physics and the cameras can never disagree about a shape.
//!
//! **Conventions:** metres, z up, the table top at z = 0; poses map the child frame into the
//! parent (`p_world = R p_object + t`); pose vectors `(qw, qx, qy, qz, x, y, z)` with `qw ≥ 0`;
//! gripper: approach along +z, fingers close along ±y, TCP 0.105 m from the palm origin;
//! cameras: OpenCV pinhole frames (x right, y down, z forward), depth along the optical axis.
//!
//! ```
//! use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
//! use edf_sim::scene::Scene;
//! use edf_sim::camera::{CameraRig, RenderConfig};
//!
//! let id = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Demo, 0).unwrap();
//! let spec = EpisodeSpec::generate(id).unwrap();
//! let scene = Scene::build(&spec);
//! let cfg = RenderConfig { width: 32, height: 24, ..RenderConfig::default() };
//! let cloud = CameraRig::ceiling(cfg.width, cfg.height).scene_cloud(&scene, &cfg, &[]).unwrap();
//! assert!(cloud.len() > 100);
//! ```

pub mod assets;
pub mod calibrate;
pub mod camera;
pub mod collide;
pub(crate) mod convert;
pub mod demo;
pub mod eval;
pub mod foxglove;
pub mod geometry;
pub mod gripper;
pub mod image;
pub mod objects;
pub mod observe;
pub mod scene;
pub mod sdf;
pub mod spec;

pub use convert::ConvertError;
