//! The seam between a policy and the physics: a [`Policy`] decides a pick TCP pose and then,
//! from the grasp the evaluator measured, a place TCP pose, each from an
//! [`Observation`](crate::observe::Observation); [`Evaluator::run_step`] and
//! [`Evaluator::run_episode`](super::Evaluator::run_episode) execute the decisions.
//!
//! [`Evaluator::run_step`]: super::Evaluator::run_step

use crate::eval::outcome::ArmFailure;
use crate::observe::Observation;
use nalgebra::{Isometry3, Point3};
use thiserror::Error;

/// Why a policy gave no pose.
#[derive(Debug, Error)]
pub enum PolicyError {
    /// The policy has no pose to offer for this observation (the scripted oracle found no
    /// interference-free one). An outcome, not an error: the episode ends there and is labelled
    /// `oracle_no_pose`.
    #[error(transparent)]
    NoPose(Box<dyn std::error::Error + Send + Sync>),
    /// The policy failed (a model, a sampler, a render): the episode is not judged.
    #[error(transparent)]
    Failed(Box<dyn std::error::Error + Send + Sync>),
    /// An arm-mode policy found no trajectory to any pose it would execute. An outcome: the
    /// episode ends there and is labelled with the [`ArmFailure`]'s label.
    #[error("{}: {source}", failure.label())]
    Arm {
        /// Why the arm cannot execute the pose.
        failure: ArmFailure,
        /// The planner's account.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl PolicyError {
    /// A failure with the error `e`.
    pub fn failed(e: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        Self::Failed(e.into())
    }
}

/// One decision: the TCP pose to execute and what the policy wants the caller to keep of it
/// (its samples, energies, timings; whatever [`Policy::Record`] is).
#[derive(Debug, Clone, PartialEq)]
pub struct Decision<R> {
    /// The TCP pose to execute (world frame).
    pub tcp: Isometry3<f64>,
    /// The policy's record of the decision.
    pub record: R,
    /// An arm-mode pick's motion to the pose, which the evaluator checks against the scene's
    /// true geometry before the pick test (`None`: a floating gripper; a place decision's is
    /// not read, the place has no arm yet).
    pub arm: Option<ArmSweep>,
}

impl<R> Decision<R> {
    /// A floating-gripper decision: `tcp` with its record, no arm.
    pub fn new(tcp: Isometry3<f64>, record: R) -> Self {
        Self {
            tcp,
            record,
            arm: None,
        }
    }
}

/// One capsule of an arm link in the world frame: the segment `a`–`b` and its radius (m).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmCapsule {
    /// The link it belongs to (for the failure's account).
    pub link: String,
    /// One end of the segment.
    pub a: Point3<f64>,
    /// The other end.
    pub b: Point3<f64>,
    /// The radius (m).
    pub radius: f64,
}

/// An arm's motion to a pick: the capsules of the links it moves, at each sample of the
/// trajectory from the start to the grasp. The evaluator measures it against every body of the
/// scene as the physics holds it before the pick test (fixed and dynamic, the object to grasp
/// included) and ends the episode with `arm_contact` when a capsule penetrates one
/// ([`ArmFailure::ArmContact`]). The planner leaves out what the pick test itself moves (the
/// hand on its final approach) and what stands on the table (the base).
///
/// With a [`motion`](Self::motion) the arm is also simulated: the evaluator builds it as a
/// rapier multibody, drives it to the pre-grasp under joint position control, ends the episode
/// with `arm_contact` when it touches the scene, and starts the pick where it stopped
/// ([`super::arm`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ArmSweep {
    /// Capsules per sample, in time order.
    pub samples: Vec<Vec<ArmCapsule>>,
    /// The arm and its joint trajectory from the start to the pre-grasp, to execute in the
    /// physics (`None`: the sweep is measured only).
    pub motion: Option<super::ArmMotion>,
}

/// A pick-and-place policy: the scripted oracle (`edf_sim::demo::ScriptedOracle`), the learned
/// EDF policy of `edf-cli`, any baseline.
///
/// The runner asks for the pick from the step's pick observation, executes it and, when the
/// object is held, asks for the place from the place observation (the grasp cloud rendered at
/// the measured in-hand pose). A policy may keep state between the two calls of one step (the
/// oracle plans both poses at the pick).
pub trait Policy {
    /// What the caller keeps of each decision (one per stage).
    type Record;

    /// The pick TCP pose for `obs`.
    ///
    /// # Errors
    /// [`PolicyError::NoPose`] when the policy has no pose, [`PolicyError::Failed`] otherwise.
    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Self::Record>, PolicyError>;

    /// The place TCP pose for `obs` (whose [`Observation::grasp`] is set).
    ///
    /// # Errors
    /// As [`Policy::pick`].
    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Self::Record>, PolicyError>;
}

impl<P: Policy + ?Sized> Policy for &mut P {
    type Record = P::Record;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Self::Record>, PolicyError> {
        (**self).pick(obs)
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Self::Record>, PolicyError> {
        (**self).place(obs)
    }
}

impl<P: Policy + ?Sized> Policy for Box<P> {
    type Record = P::Record;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Self::Record>, PolicyError> {
        (**self).pick(obs)
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Self::Record>, PolicyError> {
        (**self).place(obs)
    }
}

/// A policy of given poses: `pick` and, from the measured in-hand transform (object pose in
/// the TCP frame), `place_of(tcp_obj)` ([`Evaluator::evaluate_step_with`]).
///
/// [`Evaluator::evaluate_step_with`]: super::Evaluator::evaluate_step_with
pub(crate) struct Given<'f> {
    pub pick: Isometry3<f64>,
    pub place_of: &'f dyn Fn(&Isometry3<f64>) -> Isometry3<f64>,
}

impl Policy for Given<'_> {
    type Record = ();

    fn pick(&mut self, _: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        Ok(Decision::new(self.pick, ()))
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        let g = obs.grasp().expect("the runner sets the grasp at the place");
        Ok(Decision::new((self.place_of)(&g.tcp_obj), ()))
    }
}
