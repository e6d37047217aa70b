//! # edf-motion
//!
//! A Franka Panda arm and joint grasp-and-motion optimization: SE(3)-DiffusionFields' headline
//! formulation, in which the learned SE(3) grasp energy is one cost term of a trajectory
//! optimization beside collision, joint limits and smoothness, so that the grasp and the motion
//! that reaches it are chosen together.
//!
//! **What it owns.**
//! - [`arm`]: a serial arm read from a URDF with urdf-rs (the bundled Panda,
//!   `fixtures/arm/panda.urdf`: Franka's published kinematics, position and velocity limits,
//!   capsule collision geometry, the benchmark's hand at the flange): forward kinematics, the
//!   TCP's body Jacobian, point Jacobians, capsules in the world.
//! - [`ik`]: damped least-squares IK with seeded restarts.
//! - [`distance`]: closest-point queries from capsules to an observed scene point cloud.
//! - [`energy`]: the [`GraspEnergy`] trait every grasp model implements (energies of TCP poses,
//!   and a body-frame gradient, by default from central differences), and a closed-form
//!   [`PoseSetEnergy`].
//! - [`trajectory`]: the Levenberg–Marquardt trajectory optimizer (faer's Cholesky for the
//!   normal equations) with a fixed grasp pose or the energy as the goal.
//! - [`synthetic`]: top-down grasps, planes, spheres and rim energies for tests and examples.
//! - [`plan`]: the decoupled and joint planners, the feasibility assessment and the failure
//!   labels `ik_infeasible`, `arm_collision`, `joint_limit`.
//!
//! **What it is not for.** It knows no tensors, no files but the URDF, and no physics: the
//! physics evaluator executes what it plans.
//!
//! **Conventions.** Metres and radians; poses are [`edf_lie::Se3`] of the TCP frame; body-frame
//! tangents ordered `(ω, ν)`; every planner is deterministic (IK restarts draw from a ChaCha8
//! stream of [`IkConfig::seed`]).
//!
//! ```
//! use edf_motion::{Arm, PANDA_READY};
//!
//! let arm = Arm::panda();
//! let tcp = arm.tcp(&PANDA_READY);
//! // Franka's ready pose: the TCP about 0.31 m in front of the base, pointing down.
//! assert!((tcp.translation().x - 0.307).abs() < 1e-3);
//! assert!(tcp.rotation().matrix()[(2, 2)] < -0.999);
//! ```

pub mod arm;
pub mod distance;
pub mod energy;
mod error;
pub mod ik;
pub mod plan;
pub mod synthetic;
pub mod trajectory;

pub use arm::{Arm, Capsule, Joint, Kinematics, PANDA_READY, PANDA_URDF, PANDA_URDF_PATH};
pub use distance::{Closest, PointGrid};
pub use energy::{GraspEnergy, PoseSetEnergy};
pub use error::{MotionError, Result};
pub use ik::{IkConfig, IkSolution, solve_ik};
pub use plan::{
    Assessment, Plan, PlanConfig, PlanFailure, SweptCapsule, assess, plan_decoupled, plan_joint,
    swept_capsules,
};
pub use trajectory::{Goal, Problem, Trajectory, TrajectoryConfig};
