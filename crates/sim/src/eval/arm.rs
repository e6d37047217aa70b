//! An arm as a simulated body: a serial chain of revolute joints built as a rapier multibody in
//! the episode's world, its joints under position control along a planned joint trajectory.
//!
//! **What it models.** Each moving frame of the chain is one dynamic rigid body carrying its
//! links' capsules; consecutive frames are joined by multibody revolute joints with the
//! description's position limits and a position motor per joint (target position and
//! velocity from the trajectory, rapier's acceleration-based model, capped at the joint's
//! effort). The links have no weight: the gravity scale is 0, as under Franka's
//! gravity-compensating controller. The base frame is fixed and carries no collider (it is
//! mounted on the table, which its description overlaps by design). The arm's capsules collide
//! with, and are solved against, every scene body: a fixed one (the table, the hanger) stops
//! the arm, a dynamic one (a mug, a distractor) is pushed; arm links never collide with each
//! other.
//!
//! **What the evaluator takes from it** ([`SimWorld::execute_arm`]): the deepest contact of the
//! arm with the scene over the motion (any touch within the evaluator's touch tolerance ends the
//! episode as `arm_contact`), the tracking error of the TCP against the commanded
//! trajectory, and the TCP the arm reached, from which the floating gripper's approach starts.
//!
//! **Through the pick** ([`ArmMotion::through_pick`]). The hand itself stays the evaluator's
//! floating gripper (its palm a kinematic body, its fingers the gripper model's joints), and
//! the arm's links of [`ArmChain::hand`] stop colliding. The rest of the arm stays in the world
//! through the approach, the closing, the lift and the shake and follows the hand: before
//! every physics step damped least-squares IK, warm-started at the previous step's targets,
//! turns the hand's commanded TCP into joint targets, within the joint position limits and
//! moving no joint faster than its velocity limit, and the links, kinematic from here on as
//! the hand is, move to those joints' forward kinematics. A touch of a scene body (the grasped
//! object included) ends the episode as `arm_contact`; a command whose best joint solution
//! within the position limits is more than [`ARM_FOLLOW_TOLERANCE`] off (out of reach), or an
//! arm TCP lagging the hand's by more than [`ARM_FOLLOW_LAG`] (it cannot keep up), ends it as
//! `joint_limit` when a joint sat at a position (reach) or velocity (lag) limit, else as
//! `ik_infeasible`. The arm leaves the world when the pick
//! test ends: the carry to the place and the place are the floating gripper's. Without
//! `through_pick` the arm is removed before the pick test.

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

use super::EvalError;
use super::chain::{
    ARM_FOLLOW_LAG, ARM_FOLLOW_TOLERANCE, ArmChain, ArmInWorld, ArmMiss, ArmStop, ArmTouch,
    ArmTracking, follow_ik, pose_error,
};
use super::world::{G_ARM, G_ENV, G_OBJ, Owner, SimWorld, encode};
use crate::convert;

/// An arm motion for the evaluator to execute: the chain and a joint trajectory through
/// `waypoints` (each one position per joint, the first the arm's start), each segment
/// traversed at constant joint velocity in `segment_time` seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmMotion {
    /// The arm.
    pub chain: ArmChain,
    /// Joint positions, in time order; the last is where the arm stops (a pick's pre-grasp).
    pub waypoints: Vec<Vec<f64>>,
    /// Seconds per segment.
    pub segment_time: f64,
    /// Whether the arm stays in the world and follows the hand through the pick test (the
    /// module documentation), rather than leaving it at the pre-grasp.
    pub through_pick: bool,
}

/// The joint position controller of a simulated arm (rapier's acceleration-based motor:
/// the gains act on each joint's acceleration, independent of the links' inertia).
///
/// The default, 40 Hz critically damped, was chosen by measurement on the Panda's mug picks
/// (docs/MOTION.md, "The simulated arm"): at 10 Hz the arm still lagged 3 mm at the end of the
/// 0.2 s hold, at 40 Hz it ends within 0.05 mm and lags at most about 3 mm during the motion
/// (where the trajectory's joint velocities step at its waypoints).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmController {
    /// Stiffness (1/s²): `(2π · 40 Hz)²` by default.
    pub stiffness: f64,
    /// Damping (1/s): critical for the stiffness by default.
    pub damping: f64,
    /// Time the arm holds the last waypoint before the pick starts (s).
    pub hold: f64,
}

impl Default for ArmController {
    fn default() -> Self {
        let w = 2.0 * std::f64::consts::PI * 40.0;
        Self {
            stiffness: w * w,
            damping: 2.0 * w,
            hold: 0.2,
        }
    }
}

/// What [`SimWorld::execute_arm`] measured.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ArmExecution {
    /// The TCP the arm holds at the end.
    pub tcp: Isometry3<f64>,
    /// Tracking errors.
    pub tracking: ArmTracking,
    /// The deepest touch of the scene, if any capsule came within the touch tolerance.
    pub touch: Option<ArmTouch>,
}

/// The rotation taking the joint frame's x axis (rapier's revolute axis) to `axis`.
fn x_to(axis: &Unit<Vector3<f64>>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::x(), axis).unwrap_or_else(|| {
        // Antiparallel: half a turn about z.
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    })
}

fn lerp(a: &[f64], b: &[f64], u: f64) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + (y - x) * u).collect()
}

impl SimWorld {
    /// Builds `motion`'s arm in this world at its first waypoint, drives it along the
    /// waypoints under `controller`, holds the last one, measures contacts and tracking, and
    /// removes the arm again. Scene objects move with the physics meanwhile (time passes).
    ///
    /// # Errors
    /// [`EvalError::Arm`] for a chain or trajectory that does not fit together.
    pub(crate) fn execute_arm(
        &mut self,
        motion: &ArmMotion,
        controller: &ArmController,
    ) -> Result<ArmExecution, EvalError> {
        let chain = &motion.chain;
        chain.validate().map_err(EvalError::Arm)?;
        let n = chain.joints.len();
        if motion.waypoints.is_empty() {
            return Err(EvalError::Arm("the trajectory has no waypoint".into()));
        }
        for (k, w) in motion.waypoints.iter().enumerate() {
            if w.len() != n || w.iter().any(|v| !v.is_finite()) {
                return Err(EvalError::Arm(format!(
                    "waypoint {k} has {} values (expected {n} finite joint positions)",
                    w.len()
                )));
            }
        }
        if !(motion.segment_time.is_finite() && motion.segment_time > 0.0) {
            return Err(EvalError::Arm(format!(
                "segment_time must be positive, got {}",
                motion.segment_time
            )));
        }
        let q0 = &motion.waypoints[0];
        let start = chain.frames_at(q0);
        let friction = self.params.env_friction as f32;
        let groups = InteractionGroups::new(G_ARM, G_ENV | G_OBJ, InteractionTestMode::And);
        let root = self
            .w
            .bodies
            .insert(RigidBodyBuilder::fixed().pose(convert::pose(&start[0])));
        let mut bodies = vec![root];
        let mut colliders: Vec<(ColliderHandle, String)> = Vec::new();
        let mut joints = Vec::with_capacity(n);
        for i in 1..=n {
            let frame = &chain.frames[i];
            let body = self.w.bodies.insert(
                RigidBodyBuilder::dynamic()
                    .pose(convert::pose(&start[i]))
                    .gravity_scale(0.0)
                    .can_sleep(false),
            );
            let m = frame.mass / frame.capsules.len().max(1) as f64;
            for c in &frame.capsules {
                let collider = ColliderBuilder::capsule_from_endpoints(
                    convert::point(&c.a),
                    convert::point(&c.b),
                    c.radius as f32,
                )
                .mass(m as f32)
                .friction(friction)
                .restitution(0.0)
                .user_data(encode(Owner::Arm(colliders.len())))
                .collision_groups(groups)
                .solver_groups(groups);
                let h = self
                    .w
                    .colliders
                    .insert_with_parent(collider, body, &mut self.w.bodies);
                colliders.push((h, c.link.clone()));
            }
            if frame.capsules.is_empty() {
                // A frame without geometry still needs mass to be a dynamic link.
                let collider = ColliderBuilder::ball(0.01)
                    .mass(frame.mass as f32)
                    .collision_groups(InteractionGroups::none())
                    .solver_groups(InteractionGroups::none());
                self.w
                    .colliders
                    .insert_with_parent(collider, body, &mut self.w.bodies);
            }
            let j = &chain.joints[i - 1];
            let a = Isometry3::from_parts(Translation3::identity(), x_to(&j.axis));
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(convert::pose(&(j.origin * a)))
                .local_frame2(convert::pose(&a))
                .limits(JointAxis::AngX, [j.lower as f32, j.upper as f32])
                .motor_model(JointAxis::AngX, MotorModel::AccelerationBased)
                .set_motor(
                    JointAxis::AngX,
                    q0[i - 1] as f32,
                    0.0,
                    controller.stiffness as f32,
                    controller.damping as f32,
                )
                .motor_max_force(JointAxis::AngX, j.effort as f32)
                .contacts_enabled(false);
            let h = self
                .w
                .multibody_joints
                .insert(bodies[i - 1], body, joint, true)
                .ok_or_else(|| {
                    EvalError::Arm(format!("joint {:?} does not make a chain", j.name))
                })?;
            joints.push(h);
            bodies.push(body);
        }
        // The multibody's coordinates start at zero: move them to the first waypoint.
        {
            let (mb, _) = self
                .w
                .multibody_joints
                .get_mut(joints[0])
                .expect("just inserted");
            let mut disp = vec![0.0f32; mb.ndofs()];
            for link in mb.links() {
                if let Some(k) = bodies[1..]
                    .iter()
                    .position(|b| *b == link.rigid_body_handle())
                {
                    disp[link.assembly_id()] = q0[k] as f32;
                }
            }
            mb.apply_displacements(&disp);
            mb.forward_kinematics(&self.w.bodies, true);
            mb.update_rigid_bodies(&mut self.w.bodies, false);
        }

        let mut tracking = ArmTracking {
            max_position: 0.0,
            max_rotation: 0.0,
            end_position: 0.0,
            end_rotation: 0.0,
            duration: 0.0,
            pick_max_position: None,
            pick_max_rotation: None,
            pick_max_speed: None,
        };
        self.arm = Some(ArmInWorld {
            chain: chain.clone(),
            bodies: bodies.clone(),
            colliders: Vec::new(),
            q: q0.clone(),
            since: self.time,
            tracking,
            stop: None,
            following: false,
        });
        let phase = std::mem::replace(&mut self.phase, "arm");
        let seg = motion.segment_time;
        let moving = seg * (motion.waypoints.len() - 1) as f64;
        let total = moving + controller.hold.max(0.0);
        let steps = self.n_steps(total);
        let last = motion.waypoints.last().expect("checked non-empty");
        tracking.duration = steps as f64 * self.params.dt;
        let mut touch: Option<ArmTouch> = None;
        let tip = *bodies.last().expect("at least one joint");
        for s in 1..=steps {
            let t = s as f64 * self.params.dt;
            let (q, qd) = if t >= moving {
                (last.clone(), vec![0.0; n])
            } else {
                let k = ((t / seg).floor() as usize).min(motion.waypoints.len() - 2);
                let (a, b) = (&motion.waypoints[k], &motion.waypoints[k + 1]);
                let u = (t - k as f64 * seg) / seg;
                (
                    lerp(a, b, u),
                    a.iter().zip(b).map(|(x, y)| (y - x) / seg).collect(),
                )
            };
            for (k, h) in joints.iter().enumerate() {
                if let Some((mb, id)) = self.w.multibody_joints.get_mut(*h)
                    && let Some(link) = mb.link_mut(id)
                {
                    link.joint.data.set_motor(
                        JointAxis::AngX,
                        q[k] as f32,
                        qd[k] as f32,
                        controller.stiffness as f32,
                        controller.damping as f32,
                    );
                }
            }
            self.step_to(None);
            let actual = convert::from_pose(self.w.bodies[tip].position()) * chain.tcp;
            let (dp, dr) = pose_error(&actual, &chain.tcp_at(&q));
            tracking.max_position = tracking.max_position.max(dp);
            tracking.max_rotation = tracking.max_rotation.max(dr);
            tracking.end_position = dp;
            tracking.end_rotation = dr;
            if let Some(now) = self.deepest_touch(&colliders, t, "arm")
                && touch.as_ref().is_none_or(|d| now.depth > d.depth)
            {
                touch = Some(now);
            }
        }
        let tcp = convert::from_pose(self.w.bodies[tip].position()) * chain.tcp;
        self.phase = phase;
        if motion.through_pick && touch.is_none() {
            // The hand's links are the floating gripper's from here on.
            let mut keep = Vec::with_capacity(colliders.len());
            for (h, link) in colliders {
                if chain.hand.contains(&link) {
                    if let Some(c) = self.w.colliders.get_mut(h) {
                        c.set_collision_groups(InteractionGroups::none());
                        c.set_solver_groups(InteractionGroups::none());
                    }
                } else {
                    keep.push((h, link));
                }
            }
            // The arm follows the kinematic hand kinematically: its links go where the joint
            // targets put them, each step.
            for h in joints.iter().rev() {
                self.w.remove_multibody_joint(*h);
            }
            for b in &bodies[1..] {
                if let Some(body) = self.w.bodies.get_mut(*b) {
                    body.set_body_type(RigidBodyType::KinematicPositionBased, true);
                }
            }
            let time = self.time;
            let arm = self.arm.as_mut().expect("inserted above");
            arm.colliders = keep;
            arm.q = last.clone();
            arm.since = time;
            arm.following = true;
            arm.tracking = ArmTracking {
                pick_max_position: Some(0.0),
                pick_max_rotation: Some(0.0),
                pick_max_speed: Some(0.0),
                ..tracking
            };
        } else {
            self.remove_arm();
        }
        Ok(ArmExecution {
            tcp,
            tracking,
            touch,
        })
    }

    /// The deepest contact of `colliders` (an arm's, with their links' names) with a scene
    /// body after this step, within the evaluator's touch tolerance.
    fn deepest_touch(
        &self,
        colliders: &[(ColliderHandle, String)],
        time: f64,
        phase: &'static str,
    ) -> Option<ArmTouch> {
        let tol = self.params.touch_tolerance;
        let handles: Vec<ColliderHandle> = colliders.iter().map(|(h, _)| *h).collect();
        let mut touch: Option<ArmTouch> = None;
        self.for_pairs(&handles, |other, depth, pair| {
            let Owner::Object { index, .. } = other else {
                return;
            };
            if depth < -tol || touch.as_ref().is_some_and(|t| t.depth >= depth) {
                return;
            }
            let link = colliders
                .iter()
                .find(|(h, _)| *h == pair.collider1 || *h == pair.collider2)
                .map(|(_, l)| l.clone())
                .unwrap_or_default();
            touch = Some(ArmTouch {
                link,
                object: index,
                depth,
                time,
                phase,
            });
        });
        touch
    }

    /// Removes a simulated arm from the world and returns its tracking (with what the
    /// following measured, when it followed the pick).
    pub(crate) fn remove_arm(&mut self) -> Option<ArmTracking> {
        let arm = self.arm.take()?;
        for b in arm.bodies.iter().rev() {
            self.w.remove_body_with_colliders(*b, true);
        }
        Some(arm.tracking)
    }

    /// Why the arm following the hand ended the pick, if it did.
    pub(crate) fn arm_stop(&self) -> Option<&ArmStop> {
        self.arm.as_ref().and_then(|a| a.stop.as_ref())
    }

    /// Before a physics step: the following arm's joints for the hand's commanded `tcp` (where
    /// the arm is when `None`), its kinematic links sent there. Returns the command and the
    /// joint a velocity limit held, for [`SimWorld::arm_follow_after`].
    pub(crate) fn arm_follow_before(
        &mut self,
        tcp: Option<&Isometry3<f64>>,
    ) -> Option<(Isometry3<f64>, Option<String>)> {
        let dt = self.params.dt;
        let arm = self.arm.as_mut().filter(|a| a.following)?;
        let target = tcp.copied().unwrap_or_else(|| arm.chain.tcp_at(&arm.q));
        let step = follow_ik(&arm.chain, &arm.q, &target, dt);
        let q = step.q;
        let name = |k: usize, what: &str| format!("{} at its {what}", arm.chain.joints[k].name);
        if arm.stop.is_none()
            && (step.reach.0 > ARM_FOLLOW_TOLERANCE.0 || step.reach.1 > ARM_FOLLOW_TOLERANCE.1)
        {
            arm.stop = Some(ArmStop::Unreachable(ArmMiss {
                error: step.reach,
                time: self.time - arm.since,
                phase: self.phase,
                limited: step.at_position_limit.map(|k| name(k, "position limit")),
            }));
        }
        let lagging = step.at_velocity_limit.map(|k| name(k, "velocity limit"));
        for (b, f) in arm.bodies.iter().zip(arm.chain.frames_at(&q)).skip(1) {
            if let Some(body) = self.w.bodies.get_mut(*b) {
                body.set_next_kinematic_position(convert::pose(&f));
            }
        }
        arm.q = q;
        let s = arm.tracking.pick_max_speed.get_or_insert(0.0);
        *s = s.max(step.speed);
        Some((target, lagging))
    }

    /// After a physics step: measures the following arm against the hand's command and the
    /// scene, and records the first reason to end the pick.
    pub(crate) fn arm_follow_after(&mut self, command: (Isometry3<f64>, Option<String>)) {
        let Some(arm) = self.arm.as_ref() else {
            return;
        };
        let (target, limited) = command;
        let tip = *arm.bodies.last().expect("at least one joint");
        let actual = convert::from_pose(self.w.bodies[tip].position()) * arm.chain.tcp;
        let (dp, dr) = pose_error(&actual, &target);
        let time = self.time - arm.since;
        let phase = self.phase;
        let touch = self.deepest_touch(&arm.colliders, time, phase);
        let arm = self.arm.as_mut().expect("checked above");
        let t = &mut arm.tracking;
        for (max, v) in [
            (&mut t.pick_max_position, dp),
            (&mut t.pick_max_rotation, dr),
        ] {
            let m = max.get_or_insert(0.0);
            *m = m.max(v);
        }
        if arm.stop.is_some() {
            return;
        }
        if let Some(touch) = touch {
            arm.stop = Some(ArmStop::Touch(touch));
        } else if dp > ARM_FOLLOW_LAG.0 || dr > ARM_FOLLOW_LAG.1 {
            arm.stop = Some(ArmStop::Lost(ArmMiss {
                error: (dp, dr),
                time,
                phase,
                limited,
            }));
        }
    }
}
