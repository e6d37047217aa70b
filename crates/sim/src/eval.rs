//! The rapier floating-gripper evaluator (docs/BENCHMARK_DESIGN.md §3.1, §3.6–3.8): executes a pick and a
//! place in physics, with the environment's collisions on throughout, and labels every failure.
//!
//! **The seam to policies.** A [`Policy`] decides the pick from the step's
//! [`Observation`](crate::observe::Observation) and the place from the observation of the
//! grasp the evaluator measured; [`Evaluator::run_step`] and [`Evaluator::run_episode`] are the
//! one runner, for the scripted oracle, the demonstrations' physics filter and learned
//! policies alike.
//!
//! **What it replaces.** The original benchmark switched the environment's collisions off and
//! checked whether the object fell ("z-drop"). That test accepts interpenetrating, wedged or
//! wrongly related placements and never checks the approach. Here the policy's TCP poses are
//! executed by a floating Franka-sized gripper ([`crate::gripper::Gripper`]): a kinematic palm
//! driven along SE(3) paths and two dynamic fingers on prismatic joints with force-capped
//! position motors. The legacy z-drop runs beside it on the same snapshot ([`zdrop`]), so the
//! numbers can be set against the paper's.
//!
//! **Key design decision: the gripper is infinitely strong against the fixed environment.**
//! Gripper colliders *detect* contacts with fixed bodies (rapier skips kinematic–fixed pairs
//! unless `ActiveCollisionTypes::KINEMATIC_FIXED` is set, and we set it) but never *solve*
//! them (solver groups exclude the pair). The penetration depth is then exactly how far the
//! commanded gripper would be inside the table or the hanger, which is what the
//! `approach_collision` / `place_penetration` gates measure; an arm could not go there, so it
//! must not matter whether a simulated one could be pushed aside. Gripper–object contacts are
//! solved normally (pushing an object is real physics).
//!
//! **Conventions:** as the crate (metres, z up, table top at z = 0, TCP approach +z, fingers
//! close along ±y). Rapier runs single-threaded in `f32` per episode; episodes run in
//! parallel with rayon ([`calibrate`]). The same inputs give the same outcome bit for bit on
//! the same build (rapier's `enhanced-determinism` feature, which would extend this across
//! platforms, is not enabled).
//!
//! ```no_run
//! use edf_sim::eval::{EvalParams, Evaluator};
//! use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
//! use edf_sim::scene::Scene;
//!
//! let id = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 0).unwrap();
//! let spec = EpisodeSpec::generate(id).unwrap();
//! let ev = Evaluator::new(Task::MugOnHanger, EvalParams::default());
//! let outcome = ev.oracle_episode(&spec, &Default::default()).unwrap();
//! println!("pick {} place {}", outcome.pick_success(), outcome.place_success());
//! # let _ = Scene::build(&spec);
//! ```

pub mod arm;
pub mod chain;
mod checks;
mod dispatch;
mod episode;
mod outcome;
mod policy;
pub mod replay;
mod world;

pub use arm::{ArmController, ArmMotion};
pub use chain::{ARM_FOLLOW_LAG, ARM_FOLLOW_TOLERANCE, ArmChain, ArmFrame, ArmJoint, ArmTracking};
pub use episode::{
    EpisodeRun, Evaluator, PickRun, PlaceRun, RunOptions, StepObservations, StepRun, validate_pose,
    zdrop,
};
pub use outcome::{
    ArmFailure, EpisodeOutcome, PickFailure, PickOutcome, PlaceFailure, PlaceOutcome, StepOutcome,
    ZDropOutcome,
};
pub use policy::{ArmCapsule, ArmSweep, Decision, Policy, PolicyError};
pub use world::{EvalParams, Frame, SUPPORT_FRICTION, Trace};

use crate::ConvertError;
use crate::spec::Task;
use thiserror::Error;

/// Invalid input to the evaluator (never a silent failure label).
#[derive(Debug, Error)]
pub enum EvalError {
    /// A pose has a non-finite component.
    #[error("{what}: pose has a non-finite component {value:?} (expected finite numbers)")]
    NonFinitePose {
        /// Which pose (`"pick_tcp"`, `"place_tcp"`, ...).
        what: &'static str,
        /// The pose vector `(qw, qx, qy, qz, x, y, z)` as given.
        value: [f64; 7],
    },
    /// A pose's quaternion is not of unit norm.
    #[error("{what}: quaternion norm {norm} (expected 1 within 1e-6)")]
    NonUnitQuaternion {
        /// Which pose.
        what: &'static str,
        /// Its norm.
        norm: f64,
    },
    /// The episode belongs to another task.
    #[error("episode spec is for task {found} but this evaluator judges {expected}")]
    WrongTask {
        /// The evaluator's task.
        expected: Task,
        /// The spec's task.
        found: Task,
    },
    /// A step index beyond the spec's steps.
    #[error("step {step} out of range (the episode has {steps} steps)")]
    StepOutOfRange {
        /// Index given.
        step: usize,
        /// Number of steps.
        steps: usize,
    },
    /// The scene does not match the spec (other objects or another order).
    #[error("scene has {scene} objects but the spec has {spec} (expected Scene::build(spec))")]
    SceneMismatch {
        /// Objects in the scene.
        scene: usize,
        /// Objects in the spec.
        spec: usize,
    },
    /// An object index outside the scene.
    #[error("object index {index} out of range (the scene has {objects} objects)")]
    ObjectOutOfRange {
        /// The index asked for.
        index: usize,
        /// Objects in the scene.
        objects: usize,
    },
    /// The step's object is not a dynamic body.
    #[error("step object {0:?} is not a dynamic body (expected a manipulated object)")]
    NotDynamic(String),
    /// A shape could not be converted.
    #[error(transparent)]
    Convert(#[from] ConvertError),
    /// The policy gave no pose ([`PolicyError`]).
    #[error(transparent)]
    Policy(#[from] PolicyError),
    /// An observation could not be rendered.
    #[error(transparent)]
    Camera(#[from] crate::camera::CameraError),
    /// An arm motion whose chain or trajectory does not fit together.
    #[error("arm motion: {0}")]
    Arm(String),
    /// The replay file could not be written.
    #[error("replay {path}: {message}")]
    Replay {
        /// File.
        path: String,
        /// What went wrong.
        message: String,
    },
}
