//! The arm's kinematics and what the evaluator tracks of it, free of the physics world: the
//! serial chain ([`ArmChain`], its forward kinematics, geometric Jacobian and damped
//! least-squares IK), the tracking recorded in reports ([`ArmTracking`]), and the state of an
//! arm in an episode's world ([`ArmInWorld`]), which `eval::arm` builds and drives and
//! `eval::world` holds.

use nalgebra::{Isometry3, Unit, UnitQuaternion, Vector3};
use rapier3d::prelude::{ColliderHandle, RigidBodyHandle};
use serde::{Deserialize, Serialize};

use super::policy::ArmCapsule;

/// One revolute joint of an [`ArmChain`].
#[derive(Debug, Clone, PartialEq)]
pub struct ArmJoint {
    /// The joint's name (for messages and replays).
    pub name: String,
    /// The joint frame in the previous moving frame (its zero position).
    pub origin: Isometry3<f64>,
    /// The rotation axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit (rad).
    pub lower: f64,
    /// Upper position limit (rad).
    pub upper: f64,
    /// Velocity limit (rad/s).
    pub velocity: f64,
    /// Torque limit (N·m): the cap of the joint's motor.
    pub effort: f64,
}

/// One moving frame of an [`ArmChain`]: its mass and its links' capsules in its coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmFrame {
    /// Mass of everything that rides with the frame (kg; the base frame's is not read).
    pub mass: f64,
    /// Collision capsules, `a` and `b` in the frame's coordinates.
    pub capsules: Vec<ArmCapsule>,
}

/// A serial arm as the evaluator simulates it: frame `i + 1` is frame `i` composed with
/// `joints[i].origin` and the rotation by the joint's position about its axis.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmChain {
    /// The base frame in the world.
    pub base: Isometry3<f64>,
    /// The joints, base to tip.
    pub joints: Vec<ArmJoint>,
    /// `frames[0]` is the base (fixed, no collider), `frames[i + 1]` the frame after joint `i`.
    pub frames: Vec<ArmFrame>,
    /// The TCP in the last frame.
    pub tcp: Isometry3<f64>,
    /// The links the evaluator's floating gripper stands for (the hand and its fingers): their
    /// capsules stop colliding when the arm follows the gripper through the pick.
    pub hand: Vec<String>,
}

/// How far the arm's best joint solution within its position limits may leave its TCP from the
/// hand's commanded TCP during the pick (m, rad) before the episode ends: the arm's reach, the
/// tolerance of a planned trajectory's end at the pre-grasp.
pub const ARM_FOLLOW_TOLERANCE: (f64, f64) = (0.005, 0.05);

/// How far the following arm's TCP may lag the hand's commanded TCP (m, rad) before the
/// episode ends. The following links are kinematic, so they lag only where joints are held at
/// their velocity limits; such a lag lasts a moment and catches up (a real hand would then
/// shake a little less), and the bound says when the arm no longer keeps up
/// (docs/MOTION.md, "Following the hand").
pub const ARM_FOLLOW_LAG: (f64, f64) = (0.02, 0.2);

impl ArmChain {
    /// World poses of every frame at joint positions `q`.
    pub fn frames_at(&self, q: &[f64]) -> Vec<Isometry3<f64>> {
        let mut out = Vec::with_capacity(self.joints.len() + 1);
        let mut t = self.base;
        out.push(t);
        for (j, &v) in self.joints.iter().zip(q) {
            t = t * j.origin * UnitQuaternion::from_axis_angle(&j.axis, v);
            out.push(t);
        }
        out
    }

    /// The TCP in the world at `q`.
    pub fn tcp_at(&self, q: &[f64]) -> Isometry3<f64> {
        self.frames_at(q).last().copied().unwrap_or(self.base) * self.tcp
    }

    /// The TCP at `q` and its geometric Jacobian: 6 × n, column `i` the TCP's world-frame
    /// linear (rows 0–2) and angular (rows 3–5) velocity per unit speed of joint `i`.
    pub fn jacobian(&self, q: &[f64]) -> (Isometry3<f64>, nalgebra::DMatrix<f64>) {
        let frames = self.frames_at(q);
        let tcp = frames[self.joints.len()] * self.tcp;
        let mut jac = nalgebra::DMatrix::<f64>::zeros(6, self.joints.len());
        for (i, j) in self.joints.iter().enumerate() {
            let at = frames[i] * j.origin;
            let w = at.rotation * j.axis.into_inner();
            let lin = w.cross(&(tcp.translation.vector - at.translation.vector));
            for r in 0..3 {
                jac[(r, i)] = lin[r];
                jac[(r + 3, i)] = w[r];
            }
        }
        (tcp, jac)
    }

    /// One damped least-squares step (damping 0.01) of `q` toward the TCP `target`, limits
    /// ignored; returns the error before the step (|Δp| + |Δθ|, metres plus radians).
    pub fn dls_step(&self, q: &mut [f64], target: &Isometry3<f64>) -> f64 {
        const LAMBDA: f64 = 0.01;
        let (tcp, jac) = self.jacobian(q);
        let dp = target.translation.vector - tcp.translation.vector;
        let dr = (target.rotation * tcp.rotation.inverse()).scaled_axis();
        let err = dp.norm() + dr.norm();
        if err < 1e-12 {
            return err;
        }
        let e = nalgebra::DVector::from_iterator(6, dp.iter().chain(dr.iter()).copied());
        let mut jjt = &jac * jac.transpose();
        for r in 0..6 {
            jjt[(r, r)] += LAMBDA * LAMBDA;
        }
        if let Some(chol) = jjt.cholesky() {
            let step = jac.transpose() * chol.solve(&e);
            for (v, d) in q.iter_mut().zip(step.iter()) {
                *v += d;
            }
        }
        err
    }

    /// Inverse kinematics from `seed`: up to `iterations` damped least-squares steps, each
    /// followed by clamping to the joint limits. Returns the joints and the TCP's remaining
    /// position and rotation error (m, rad).
    pub fn inverse_kinematics(
        &self,
        seed: &[f64],
        target: &Isometry3<f64>,
        iterations: usize,
    ) -> (Vec<f64>, (f64, f64)) {
        let mut q = seed.to_vec();
        for _ in 0..iterations {
            if self.dls_step(&mut q, target) < 1e-10 {
                break;
            }
            for (v, j) in q.iter_mut().zip(&self.joints) {
                *v = v.clamp(j.lower, j.upper);
            }
        }
        let err = pose_error(&self.tcp_at(&q), target);
        (q, err)
    }

    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.joints.is_empty() || self.frames.len() != self.joints.len() + 1 {
            return Err(format!(
                "{} joints need {} frames (the base and one per joint), got {}",
                self.joints.len(),
                self.joints.len() + 1,
                self.frames.len()
            ));
        }
        for j in &self.joints {
            if !(j.lower.is_finite() && j.upper.is_finite() && j.lower < j.upper) {
                return Err(format!(
                    "joint {:?}: limits {}..{} must be finite and increasing",
                    j.name, j.lower, j.upper
                ));
            }
            if !(j.effort.is_finite() && j.effort > 0.0) {
                return Err(format!(
                    "joint {:?}: effort must be positive, got {}",
                    j.name, j.effort
                ));
            }
        }
        for (i, f) in self.frames.iter().enumerate().skip(1) {
            if !(f.mass.is_finite() && f.mass > 0.0) {
                return Err(format!(
                    "frame {i} (after joint {:?}): mass must be positive, got {}",
                    self.joints[i - 1].name,
                    f.mass
                ));
            }
        }
        Ok(())
    }
}

/// What the simulated arm did ([`PickOutcome::arm_tracking`](super::PickOutcome)).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmTracking {
    /// Largest TCP position error against the commanded trajectory over the motion (m).
    pub max_position: f64,
    /// Largest TCP rotation error over the motion (rad).
    pub max_rotation: f64,
    /// TCP position error at the end of the hold, where the pick starts (m).
    pub end_position: f64,
    /// TCP rotation error there (rad).
    pub end_rotation: f64,
    /// Simulated time of the motion and the hold (s).
    pub duration: f64,
    /// Through the pick ([`ArmMotion::through_pick`](super::ArmMotion::through_pick)): the largest distance of the arm's TCP
    /// from the hand's commanded one while it followed the pick test (m; absent when the arm
    /// left at the pre-grasp).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pick_max_position: Option<f64>,
    /// The largest rotation between them (rad).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pick_max_rotation: Option<f64>,
    /// The largest joint speed the following commanded, as a fraction of that joint's
    /// velocity limit (1 when a joint was held at its limit).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pick_max_speed: Option<f64>,
}

/// The arm's deepest contact with a scene body.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ArmTouch {
    /// The link whose capsule touched.
    pub link: String,
    /// The scene object.
    pub object: usize,
    /// Penetration depth (m; negative: a gap within the touch tolerance).
    pub depth: f64,
    /// Time since the motion started (s).
    pub time: f64,
    /// The evaluator's phase then (`"arm"`, `"approach"`, `"shake"`, …).
    pub phase: &'static str,
}

/// Why a following arm ended the pick (`SimWorld::arm_stop` in `eval::arm`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum ArmStop {
    /// A capsule touched a scene body.
    Touch(ArmTouch),
    /// The hand's commanded TCP left the arm's reach: the IK solution within the joint
    /// position limits is more than [`ARM_FOLLOW_TOLERANCE`] off it (`limited`: the joint a
    /// position limit held).
    Unreachable(ArmMiss),
    /// The arm's TCP fell more than [`ARM_FOLLOW_LAG`] behind the hand's (`limited`: the joint
    /// a velocity limit held).
    Lost(ArmMiss),
}

/// How far the following arm missed the hand's TCP ([`ArmStop`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ArmMiss {
    /// Position and rotation error (m, rad).
    pub error: (f64, f64),
    /// Time since the pick started (s).
    pub time: f64,
    /// The pick test's phase then.
    pub phase: &'static str,
    /// The joint held at a limit, if any (`"panda_joint4 at its velocity limit"`).
    pub limited: Option<String>,
}

/// A simulated arm in the world: its bodies, and while it follows the hand, what the following
/// measured.
pub(crate) struct ArmInWorld {
    pub(crate) chain: ArmChain,
    /// Base first, then one body per joint.
    pub(crate) bodies: Vec<RigidBodyHandle>,
    /// The colliders that stay active while following, with their links' names.
    pub(crate) colliders: Vec<(ColliderHandle, String)>,
    /// The joint positions of the last step (the following's; the trajectory's start before).
    pub(crate) q: Vec<f64>,
    /// When the following started (the world's time, s).
    pub(crate) since: f64,
    pub(crate) tracking: ArmTracking,
    /// The first reason to end the pick.
    pub(crate) stop: Option<ArmStop>,
    /// Whether the arm follows the hand (after its motion, through the pick).
    pub(crate) following: bool,
}

pub(crate) fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

/// One step of the following arm ([`follow_ik`]).
pub(crate) struct FollowStep {
    /// The joint positions the links go to this step.
    pub(crate) q: Vec<f64>,
    /// How far the IK solution within the joint position limits leaves the TCP from the
    /// command (m, rad): the reach, whatever the speed.
    pub(crate) reach: (f64, f64),
    /// The first joint the position limits held.
    pub(crate) at_position_limit: Option<usize>,
    /// The first joint the velocity limits held.
    pub(crate) at_velocity_limit: Option<usize>,
    /// The largest speed as a fraction of its joint's limit.
    pub(crate) speed: f64,
}

/// Joint targets that bring `chain`'s TCP from `q` to `target` within one step of `dt`:
/// damped least-squares iterations ([`ArmChain::dls_step`]) to convergence (at most 20), each
/// joint kept within its position limits (the reach), then moved at most its velocity limit
/// × `dt` (where the links go).
pub(crate) fn follow_ik(
    chain: &ArmChain,
    q: &[f64],
    target: &Isometry3<f64>,
    dt: f64,
) -> FollowStep {
    let mut x = q.to_vec();
    for _ in 0..20 {
        if chain.dls_step(&mut x, target) < 1e-9 {
            break;
        }
    }
    let mut out = FollowStep {
        q: x,
        reach: (0.0, 0.0),
        at_position_limit: None,
        at_velocity_limit: None,
        speed: 0.0,
    };
    for (i, j) in chain.joints.iter().enumerate() {
        let v = &mut out.q[i];
        if *v <= j.lower || *v >= j.upper {
            *v = v.clamp(j.lower, j.upper);
            out.at_position_limit = out.at_position_limit.or(Some(i));
        }
    }
    out.reach = pose_error(&chain.tcp_at(&out.q), target);
    for (i, j) in chain.joints.iter().enumerate() {
        let max = j.velocity * dt;
        let d = out.q[i] - q[i];
        if d.abs() > max {
            out.q[i] = q[i] + d.clamp(-max, max);
            out.at_velocity_limit = out.at_velocity_limit.or(Some(i));
        }
        if max > 0.0 {
            out.speed = out.speed.max((out.q[i] - q[i]).abs() / max);
        }
    }
    out
}
