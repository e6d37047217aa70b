//! The rapier world of one episode: fixed scene bodies, dynamic objects, the floating gripper,
//! and the contact queries the checks need.

use crate::convert;
use crate::geometry::{Part, placed};
use crate::gripper::{Finger, Gripper, GripperLink};
use crate::scene::Scene;
use crate::spec::{BodyKind, Role};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use super::EvalError;

/// The evaluator's physical parameters, frozen for benchmarking (docs/BENCHMARK.md,
/// "Physics evaluator").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalParams {
    /// Time step (s).
    pub dt: f64,
    /// Solver iterations per step.
    pub solver_iterations: usize,
    /// Rapier's length unit (m): scales the allowed penetration and prediction distance to the
    /// size of the objects.
    pub length_unit: f64,
    /// Natural frequency of contacts between moving bodies (Hz; rapier's default is 30).
    /// Rapier's contact softness is mass-scaled, so fingers squeezing a 5 mm wall with 20 N
    /// need stiffer contacts than the default (at 30 Hz they sink several millimetres in).
    pub contact_frequency: f64,
    /// Natural frequency of contacts with fixed bodies (Hz; rapier's default, 60). Stiffer
    /// static contacts make resting objects chatter at this time step.
    pub static_contact_frequency: f64,
    /// Angular damping of dynamic objects (1/s): stands in for the pivot and rolling friction
    /// rapier's point contacts lack (a mug hung on a peg otherwise keeps rocking against the
    /// post through the whole settle). It also slows creeping rotations, which makes the
    /// settle test less sensitive to marginal placements.
    pub object_angular_damping: f64,
    /// Friction of the finger pads.
    pub finger_friction: f64,
    /// Friction of manipulated objects and distractors.
    pub object_friction: f64,
    /// Friction of pegs (hanger parts).
    pub peg_friction: f64,
    /// Friction of the table, shelf, dishes and flat pedestals.
    pub env_friction: f64,
    /// Friction of an inclined pedestal's top (combine rule Max, so it is the contact's
    /// friction): what holds an object standing tilted by up to 45° on it (it needs more than
    /// tan 45° = 1; EDF's support box has a lateral friction of 3). A report written before the
    /// inclined pedestals existed reads as the frozen value: it had none for it to act on.
    #[serde(default = "default_support_friction")]
    pub support_friction: f64,
    /// Force cap of each finger motor (N); the URDF effort is 20 N.
    pub finger_force: f64,
    /// Finger motor stiffness (N/m).
    pub finger_stiffness: f64,
    /// Finger motor damping (N·s/m).
    pub finger_damping: f64,
    /// Finger mass (kg).
    pub finger_mass: f64,
    /// Closing and opening speed of the motor target (m/s, per finger).
    pub finger_speed: f64,
    /// Stiffness of the fingers' mimic coupling (N/m per finger; 0 turns it off): the URDF's
    /// right finger mimics the left (`<mimic>`, as the Franka hand's rack), which rapier cannot
    /// express as a joint, so a spring-damper, `f = −k·s − c·ṡ` with
    /// `s = (q_left − q_right)/2` on the left finger along its opening axis and `−f` on the
    /// right one along its own, pulls the pair back to the palm's centre (the two forces point
    /// the same way in the world: the rack's sideways reaction). The grip force, which the
    /// motors cap, is untouched. Without it, two force-saturated motors leave the pair and the
    /// held object free to float sideways in the hand (bottles ended 10–15 mm off-centre and
    /// one finger, at its limit, dragged them on the retreat). A report written before the
    /// coupling existed reads as 0, the evaluator it was run with.
    #[serde(default)]
    pub finger_coupling_stiffness: f64,
    /// Damping of the mimic coupling (N·s/m per finger).
    #[serde(default)]
    pub finger_coupling_damping: f64,
    /// Depth beyond which a convex–convex contact is recomputed from scratch and dropped if the
    /// fresh query does not see it (m; 0 turns the check off). Parry's persistent manifold can
    /// report deep contacts between shapes millimetres apart (bowls hopped on their dishes;
    /// `eval::dispatch` has the details). A report written before the check existed reads as
    /// 0, the evaluator it was run with.
    #[serde(default)]
    pub contact_guard_depth: f64,
    /// Pre-grasp distance along the TCP's −z (m).
    pub approach: f64,
    /// Contact distance below which two colliders count as touching (m).
    pub touch_tolerance: f64,
    /// Penetration allowed at the pre-grasp pose (m).
    pub pregrasp_penetration: f64,
    /// Gripper–environment penetration allowed on the approach and at the place pose (m).
    pub max_penetration: f64,
    /// Slip allowed between the end of the lift and the end of the shake (m).
    pub max_slip_translation: f64,
    /// Slip allowed (rad).
    pub max_slip_rotation: f64,
    /// Minimum height of the object's lowest point after the shake (m above the table).
    pub min_lift_height: f64,
    /// Settle time after the place (s).
    pub settle: f64,
    /// Largest speed over the last 0.5 s of the settle (m/s).
    pub max_settle_speed: f64,
    /// Largest angular speed over the last 0.5 s of the settle (rad/s).
    pub max_settle_spin: f64,
    /// Largest drift over the last 1 s of the settle (m).
    pub max_drift_translation: f64,
    /// Largest drift over the last 1 s of the settle (rad).
    pub max_drift_rotation: f64,
    /// Length of the free sweep looked for before the place (m).
    pub preplace_distance: f64,
    /// Tilt allowed for bowls (against the dish normal) and bottles (against z) (rad).
    pub max_tilt: f64,
}

/// The frozen [`EvalParams::support_friction`].
pub const SUPPORT_FRICTION: f64 = 1.5;

fn default_support_friction() -> f64 {
    SUPPORT_FRICTION
}

impl Default for EvalParams {
    fn default() -> Self {
        Self {
            dt: 1.0 / 480.0,
            solver_iterations: 4,
            length_unit: 0.1,
            contact_frequency: 30.0,
            static_contact_frequency: 60.0,
            object_angular_damping: 5.0,
            finger_friction: 1.0,
            object_friction: 0.7,
            peg_friction: 0.2,
            env_friction: 0.5,
            support_friction: SUPPORT_FRICTION,
            finger_force: 20.0,
            finger_stiffness: 2000.0,
            finger_damping: 40.0,
            finger_mass: 0.5,
            finger_speed: 0.05,
            finger_coupling_stiffness: 5000.0,
            finger_coupling_damping: 100.0,
            contact_guard_depth: 0.001,
            approach: 0.10,
            touch_tolerance: 0.001,
            pregrasp_penetration: 0.002,
            max_penetration: 0.005,
            max_slip_translation: 0.02,
            max_slip_rotation: 20f64.to_radians(),
            min_lift_height: 0.10,
            settle: 3.0,
            max_settle_speed: 0.01,
            max_settle_spin: 0.1,
            max_drift_translation: 0.005,
            max_drift_rotation: 3f64.to_radians(),
            preplace_distance: 0.06,
            max_tilt: 15f64.to_radians(),
        }
    }
}

/// Who owns a collider.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Owner {
    /// Scene object `index`, collision part `part` (fixed bodies have one collider per part;
    /// dynamic bodies one compound, part 0).
    Object { index: usize, part: usize },
    /// A gripper link.
    Gripper(GripperLink),
    /// Capsule `k` of a simulated arm (in the order the arm's colliders were added).
    Arm(usize),
}

const GRIPPER_TAG: u128 = 1 << 100;
const ARM_TAG: u128 = 1 << 101;

pub(super) fn encode(o: Owner) -> u128 {
    match o {
        Owner::Arm(k) => ARM_TAG | k as u128,
        Owner::Object { index, part } => (index as u128) | ((part as u128) << 32),
        Owner::Gripper(l) => {
            GRIPPER_TAG
                | match l {
                    GripperLink::Palm => 0,
                    GripperLink::LeftFinger => 1,
                    GripperLink::RightFinger => 2,
                }
        }
    }
}

fn decode(u: u128) -> Owner {
    if u & ARM_TAG != 0 {
        Owner::Arm((u & 0xffff_ffff) as usize)
    } else if u & GRIPPER_TAG != 0 {
        Owner::Gripper(match u & 3 {
            0 => GripperLink::Palm,
            1 => GripperLink::LeftFinger,
            _ => GripperLink::RightFinger,
        })
    } else {
        Owner::Object {
            index: (u & 0xffff_ffff) as usize,
            part: ((u >> 32) & 0xffff_ffff) as usize,
        }
    }
}

/// Fixed scene bodies.
pub(super) const G_ENV: Group = Group::GROUP_1;
/// Gripper links.
const G_GRIP: Group = Group::GROUP_2;
/// Dynamic objects.
pub(super) const G_OBJ: Group = Group::GROUP_3;
/// The links of a simulated arm ([`super::arm`]).
pub(super) const G_ARM: Group = Group::GROUP_4;

/// A recorded instant: poses of every scene object and of the gripper links.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Simulated time (s).
    pub time: f64,
    /// Phase name when the frame was recorded.
    pub phase: &'static str,
    /// Object poses in scene order (fixed bodies included).
    pub objects: Vec<Isometry3<f64>>,
    /// Palm, left finger, right finger poses (`None` when the gripper is not in the world).
    pub gripper: Option<[Isometry3<f64>; 3]>,
    /// A simulated arm's frame poses, base first (`None` when no arm is in the world;
    /// [`super::arm`]).
    pub arm: Option<Vec<Isometry3<f64>>>,
}

/// Poses over time, for replays.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Trace {
    /// Frames at the recording rate.
    pub frames: Vec<Frame>,
}

pub(crate) struct GripperBodies {
    pub palm: RigidBodyHandle,
    pub fingers: [RigidBodyHandle; 2],
    pub joints: [ImpulseJointHandle; 2],
    pub colliders: Vec<ColliderHandle>,
    pub finger_colliders: [Vec<ColliderHandle>; 2],
    /// Current motor target (per-finger joint value, m).
    pub target: f64,
    /// Asymmetry `(q_left − q_right)/2` of the previous step (m), for the coupling's damping.
    pub asymmetry: Option<f64>,
}

pub(crate) struct ObjectBody {
    pub body: RigidBodyHandle,
    pub colliders: Vec<ColliderHandle>,
    pub dynamic: bool,
}

/// One episode's rapier world.
pub(crate) struct SimWorld {
    pub w: PhysicsWorld,
    pub params: EvalParams,
    pub gripper_model: Gripper,
    pub gripper: Option<GripperBodies>,
    pub objects: Vec<Option<ObjectBody>>,
    pub time: f64,
    pub phase: &'static str,
    record_every: usize,
    steps: usize,
    pub trace: Option<Trace>,
    /// A simulated arm while it is in the world.
    pub arm: Option<super::chain::ArmInWorld>,
}

/// The physics shapes of a scene's objects, converted once and shared by every world built
/// from the scene (the pick-and-place world, the z-drop world, later steps of an episode).
/// Computing a compound's mass properties is a large share of a world's cost otherwise.
pub(crate) struct SceneShapes {
    objects: Vec<ObjectShapes>,
}

enum ObjectShapes {
    /// One collider per part (a half-space made a bounded slab, see [`bounded`]).
    Fixed(Vec<(Pose, SharedShape)>),
    /// One convex compound with its mass properties (mass from the spec).
    Dynamic(SharedShape, MassProperties),
}

impl SceneShapes {
    /// Converts every object of `scene` (visual-only ones too; worlds skip them).
    pub fn new(scene: &Scene) -> Result<Self, EvalError> {
        let objects = scene
            .objects
            .iter()
            .map(|o| {
                Ok(match o.body {
                    BodyKind::Fixed => ObjectShapes::Fixed(
                        o.geometry
                            .collision
                            .iter()
                            .map(|p| convert::part(&bounded(p)))
                            .collect::<Result<_, _>>()?,
                    ),
                    BodyKind::Dynamic { mass } => {
                        let shape = convert::compound(&o.geometry.collision)?;
                        let mut mp = shape.mass_properties(1.0);
                        mp.set_mass(mass as f32, true);
                        ObjectShapes::Dynamic(shape, mp)
                    }
                })
            })
            .collect::<Result<_, EvalError>>()?;
        Ok(Self { objects })
    }
}

/// Which scene objects go into a world.
pub(crate) struct Include<'a> {
    /// Skip these object indices.
    pub skip: &'a [usize],
    /// Skip every object with this role.
    pub skip_environment: bool,
}

impl SimWorld {
    /// Builds the scene's bodies (visual-only objects are left out) at `poses` (scene order;
    /// `None` uses the scene's poses).
    pub fn new(
        scene: &Scene,
        shapes: &SceneShapes,
        poses: Option<&[Isometry3<f64>]>,
        params: &EvalParams,
        gripper: &Gripper,
        include: &Include<'_>,
    ) -> Result<Self, EvalError> {
        let mut w = PhysicsWorld::new();
        w.narrow_phase = NarrowPhase::with_query_dispatcher(super::dispatch::GuardedDispatcher {
            guard_depth: params.contact_guard_depth as f32,
        });
        w.gravity = Vector::new(0.0, 0.0, -9.81);
        w.integration_parameters.dt = params.dt as f32;
        w.integration_parameters.num_solver_iterations = params.solver_iterations;
        w.integration_parameters.length_unit = params.length_unit as f32;
        // Recycled manifolds keep stale distances; the checks read them, so every step
        // recomputes them.
        w.integration_parameters.contact_recycling = false;
        // One Coulomb cone per contact point: the simplified model (one cone per four points
        // plus a twist constraint) lets pinched objects pivot between the fingers.
        w.integration_parameters.friction_model = FrictionModel::Coulomb;
        let f = params.contact_frequency as f32;
        w.integration_parameters.contact_softness.natural_frequency = f;
        w.integration_parameters
            .static_contact_softness
            .natural_frequency = params.static_contact_frequency as f32;
        let mut objects = Vec::with_capacity(scene.objects.len());
        for (i, o) in scene.objects.iter().enumerate() {
            let skip = o.visual_only
                || include.skip.contains(&i)
                || (include.skip_environment && o.role == Role::Environment);
            if skip {
                objects.push(None);
                continue;
            }
            let pose = poses.map_or(o.pose, |p| p[i]);
            match &shapes.objects[i] {
                ObjectShapes::Fixed(parts) => {
                    let body = w
                        .bodies
                        .insert(RigidBodyBuilder::fixed().pose(convert::pose(&pose)));
                    let (friction, combine) = match o.kind {
                        crate::spec::ObjectKind::Hanger(_) => {
                            (params.peg_friction, CoefficientCombineRule::Average)
                        }
                        crate::spec::ObjectKind::TiltedPedestal { .. } => {
                            (params.support_friction, CoefficientCombineRule::Max)
                        }
                        _ => (params.env_friction, CoefficientCombineRule::Average),
                    };
                    let mut colliders = Vec::new();
                    for (k, (ppose, shape)) in parts.iter().enumerate() {
                        let c = ColliderBuilder::new(shape.clone())
                            .position(*ppose)
                            .friction(friction as f32)
                            .friction_combine_rule(combine)
                            .restitution(0.0)
                            .user_data(encode(Owner::Object { index: i, part: k }))
                            .collision_groups(InteractionGroups::new(
                                G_ENV,
                                G_GRIP | G_OBJ | G_ARM,
                                InteractionTestMode::And,
                            ))
                            .solver_groups(InteractionGroups::new(
                                G_ENV,
                                G_OBJ | G_ARM,
                                InteractionTestMode::And,
                            ))
                            .active_collision_types(
                                ActiveCollisionTypes::default()
                                    | ActiveCollisionTypes::KINEMATIC_FIXED,
                            );
                        colliders.push(w.colliders.insert_with_parent(c, body, &mut w.bodies));
                    }
                    objects.push(Some(ObjectBody {
                        body,
                        colliders,
                        dynamic: false,
                    }));
                }
                ObjectShapes::Dynamic(shape, mprops) => {
                    let body = w.bodies.insert(
                        RigidBodyBuilder::dynamic()
                            .pose(convert::pose(&pose))
                            .ccd_enabled(true)
                            .angular_damping(params.object_angular_damping as f32)
                            .can_sleep(false),
                    );
                    let c = ColliderBuilder::new(shape.clone())
                        .mass_properties(*mprops)
                        .friction(params.object_friction as f32)
                        .restitution(0.0)
                        .user_data(encode(Owner::Object { index: i, part: 0 }))
                        .collision_groups(InteractionGroups::new(
                            G_OBJ,
                            Group::ALL,
                            InteractionTestMode::And,
                        ))
                        .solver_groups(InteractionGroups::new(
                            G_OBJ,
                            Group::ALL,
                            InteractionTestMode::And,
                        ));
                    let h = w.colliders.insert_with_parent(c, body, &mut w.bodies);
                    objects.push(Some(ObjectBody {
                        body,
                        colliders: vec![h],
                        dynamic: true,
                    }));
                }
            }
        }
        Ok(Self {
            w,
            params: params.clone(),
            gripper_model: gripper.clone(),
            gripper: None,
            objects,
            time: 0.0,
            phase: "setup",
            record_every: 8,
            steps: 0,
            trace: None,
            arm: None,
        })
    }

    /// Starts recording a frame every `every` steps.
    pub fn record(&mut self, every: usize) {
        self.record_every = every.max(1);
        self.trace = Some(Trace::default());
        self.push_frame();
    }

    fn push_frame(&mut self) {
        let objects = (0..self.objects.len())
            .map(|i| self.object_pose(i).unwrap_or_else(Isometry3::identity))
            .collect();
        let gripper = self.gripper.as_ref().map(|g| {
            [
                convert::from_pose(self.w.bodies[g.palm].position()),
                convert::from_pose(self.w.bodies[g.fingers[0]].position()),
                convert::from_pose(self.w.bodies[g.fingers[1]].position()),
            ]
        });
        let arm = self.arm.as_ref().map(|a| {
            a.bodies
                .iter()
                .map(|h| convert::from_pose(self.w.bodies[*h].position()))
                .collect()
        });
        let f = Frame {
            time: self.time,
            phase: self.phase,
            objects,
            gripper,
            arm,
        };
        if let Some(t) = &mut self.trace {
            t.frames.push(f);
        }
    }

    /// Adds the floating gripper with its TCP at `tcp` and each finger at joint value `q`.
    pub fn add_gripper(&mut self, tcp: &Isometry3<f64>, q: f64) {
        let p = &self.params;
        let g = &self.gripper_model;
        let palm_pose = tcp * g.tcp.inverse();
        let palm = self
            .w
            .bodies
            .insert(RigidBodyBuilder::kinematic_position_based().pose(convert::pose(&palm_pose)));
        let grip_groups = (
            InteractionGroups::new(G_GRIP, G_ENV | G_OBJ, InteractionTestMode::And),
            InteractionGroups::new(G_GRIP, G_OBJ, InteractionTestMode::And),
        );
        let active = ActiveCollisionTypes::default() | ActiveCollisionTypes::KINEMATIC_FIXED;
        let mut colliders = Vec::new();
        for part in &g.palm_collision {
            let (pp, shape) = convert::part(part).expect("gripper boxes convert");
            let c = ColliderBuilder::new(shape)
                .position(pp)
                .friction(p.finger_friction as f32)
                .user_data(encode(Owner::Gripper(GripperLink::Palm)))
                .collision_groups(grip_groups.0)
                .solver_groups(grip_groups.1)
                .active_collision_types(active);
            colliders.push(
                self.w
                    .colliders
                    .insert_with_parent(c, palm, &mut self.w.bodies),
            );
        }
        let mut fingers = Vec::new();
        let mut joints = Vec::new();
        let mut finger_colliders: [Vec<ColliderHandle>; 2] = [Vec::new(), Vec::new()];
        for (k, (link, f)) in [
            (GripperLink::LeftFinger, &g.left),
            (GripperLink::RightFinger, &g.right),
        ]
        .into_iter()
        .enumerate()
        {
            let fpose = palm_pose * finger_local(f, q);
            let body = self.w.bodies.insert(
                RigidBodyBuilder::dynamic()
                    .pose(convert::pose(&fpose))
                    .can_sleep(false)
                    .gravity_scale(0.0),
            );
            let n = f.collision.len().max(1) as f64;
            for part in &f.collision {
                let (pp, shape) = convert::part(part).expect("gripper boxes convert");
                let c = ColliderBuilder::new(shape)
                    .position(pp)
                    .mass((p.finger_mass / n) as f32)
                    .friction(p.finger_friction as f32)
                    .friction_combine_rule(CoefficientCombineRule::Max)
                    .user_data(encode(Owner::Gripper(link)))
                    .collision_groups(grip_groups.0)
                    .solver_groups(grip_groups.1)
                    .active_collision_types(active);
                let h = self
                    .w
                    .colliders
                    .insert_with_parent(c, body, &mut self.w.bodies);
                colliders.push(h);
                finger_colliders[k].push(h);
            }
            let axis1 = convert::vector(&(f.origin.rotation * f.axis));
            let joint = PrismaticJointBuilder::new(axis1)
                .local_anchor1(convert::vector(&f.origin.translation.vector))
                .local_anchor2(Vector::ZERO)
                .local_axis1(axis1)
                .local_axis2(convert::vector(&f.axis))
                .limits([f.limits.0 as f32, f.limits.1 as f32])
                .motor_model(MotorModel::ForceBased)
                .motor_position(q as f32, p.finger_stiffness as f32, p.finger_damping as f32)
                .motor_max_force(p.finger_force as f32);
            joints.push(self.w.impulse_joints.insert(palm, body, joint, true));
            fingers.push(body);
        }
        self.gripper = Some(GripperBodies {
            palm,
            fingers: [fingers[0], fingers[1]],
            joints: [joints[0], joints[1]],
            colliders,
            finger_colliders,
            target: q,
            asymmetry: None,
        });
    }

    /// The TCP pose of the palm (commanded = actual: the palm is kinematic).
    pub fn tcp(&self) -> Isometry3<f64> {
        let g = self.gripper.as_ref().expect("gripper present");
        convert::from_pose(self.w.bodies[g.palm].position()) * self.gripper_model.tcp
    }

    /// Current joint value of each finger (m).
    pub fn finger_q(&self) -> [f64; 2] {
        let g = self.gripper.as_ref().expect("gripper present");
        let palm = convert::from_pose(self.w.bodies[g.palm].position());
        let fs = [&self.gripper_model.left, &self.gripper_model.right];
        [0, 1].map(|k| {
            let f = convert::from_pose(self.w.bodies[g.fingers[k]].position());
            let rel = palm.inverse() * f;
            let d = rel.translation.vector - fs[k].origin.translation.vector;
            d.dot(&(fs[k].origin.rotation * fs[k].axis))
        })
    }

    /// Finger speeds relative to the palm along their axes (m/s).
    pub fn finger_speed(&self) -> f64 {
        let g = self.gripper.as_ref().expect("gripper present");
        let palm = &self.w.bodies[g.palm];
        let vp = convert::from_vector(palm.linvel());
        g.fingers
            .iter()
            .map(|h| (convert::from_vector(self.w.bodies[*h].linvel()) - vp).norm())
            .fold(0.0, f64::max)
    }

    /// Sets the finger motor target (joint value, m).
    pub fn set_finger_target(&mut self, q: f64) {
        let p = &self.params;
        let g = self.gripper.as_mut().expect("gripper present");
        g.target = q;
        for j in g.joints {
            if let Some(joint) = self.w.impulse_joints.get_mut(j, true) {
                joint.data.set_motor_position(
                    JointAxis::LinX,
                    q as f32,
                    p.finger_stiffness as f32,
                    p.finger_damping as f32,
                );
            }
        }
    }

    /// Moves the gripper (and, when `held` is given, that object rigidly with it) to `tcp`
    /// instantly, with zero velocities; the fingers keep their joint values.
    pub fn teleport(&mut self, tcp: &Isometry3<f64>, held: Option<(usize, &Isometry3<f64>)>) {
        let q = self.finger_q();
        let g = self.gripper.as_ref().expect("gripper present");
        let palm_pose = tcp * self.gripper_model.tcp.inverse();
        let (palm, fingers) = (g.palm, g.fingers);
        let set = |w: &mut PhysicsWorld, h: RigidBodyHandle, p: &Isometry3<f64>| {
            let b = &mut w.bodies[h];
            b.set_position(convert::pose(p), true);
            if b.is_kinematic() {
                b.set_next_kinematic_position(convert::pose(p));
            }
            b.set_linvel(Vector::ZERO, true);
            b.set_angvel(Vector::ZERO, true);
        };
        set(&mut self.w, palm, &palm_pose);
        let fs = [
            self.gripper_model.left.clone(),
            self.gripper_model.right.clone(),
        ];
        for k in 0..2 {
            set(
                &mut self.w,
                fingers[k],
                &(palm_pose * finger_local(&fs[k], q[k])),
            );
        }
        if let Some((i, tcp_obj)) = held {
            let h = self.objects[i].as_ref().expect("object present").body;
            set(&mut self.w, h, &(tcp * tcp_obj));
        }
    }

    /// Sets an object's pose with zero velocity.
    pub fn set_object_pose(&mut self, i: usize, pose: &Isometry3<f64>) {
        let h = self.objects[i].as_ref().expect("object present").body;
        let b = &mut self.w.bodies[h];
        b.set_position(convert::pose(pose), true);
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(Vector::ZERO, true);
    }

    /// One step; the palm goes to `tcp` by the end of it, and a simulated arm that follows the
    /// hand through the pick is driven toward it ([`SimWorld::arm_follow_before`]).
    pub fn step_to(&mut self, tcp: Option<&Isometry3<f64>>) {
        if let (Some(tcp), Some(g)) = (tcp, &self.gripper) {
            let palm_pose = tcp * self.gripper_model.tcp.inverse();
            self.w.bodies[g.palm].set_next_kinematic_position(convert::pose(&palm_pose));
        }
        self.couple_fingers();
        let follow = self.arm_follow_before(tcp);
        self.w.step();
        self.time += self.params.dt;
        self.steps += 1;
        if let Some(command) = follow {
            self.arm_follow_after(command);
        }
        if self.trace.is_some() && self.steps.is_multiple_of(self.record_every) {
            self.push_frame();
        }
    }

    /// The mimic coupling's force for the coming step (see
    /// [`EvalParams::finger_coupling_stiffness`]); `ṡ` by finite difference over one step.
    fn couple_fingers(&mut self) {
        let (k, c) = (
            self.params.finger_coupling_stiffness,
            self.params.finger_coupling_damping,
        );
        if self.gripper.is_none() || (k == 0.0 && c == 0.0) {
            return;
        }
        let q = self.finger_q();
        let s = 0.5 * (q[0] - q[1]);
        let dt = self.params.dt;
        let g = self.gripper.as_mut().expect("gripper present");
        let ds = g.asymmetry.map_or(0.0, |s0| (s - s0) / dt);
        g.asymmetry = Some(s);
        let f = -k * s - c * ds;
        let palm = convert::from_pose(self.w.bodies[g.palm].position());
        for (k, fm) in [&self.gripper_model.left, &self.gripper_model.right]
            .into_iter()
            .enumerate()
        {
            // +f opens the left finger and closes the right one by the same amount.
            let sign = if k == 0 { 1.0 } else { -1.0 };
            let axis = palm.rotation * (fm.origin.rotation * fm.axis);
            let b = &mut self.w.bodies[g.fingers[k]];
            b.reset_forces(false);
            b.add_force(convert::vector(&(axis * (sign * f))), true);
        }
    }

    /// Holds the gripper still for `seconds`.
    pub fn hold(&mut self, seconds: f64) {
        let tcp = self.gripper.as_ref().map(|_| self.tcp());
        for _ in 0..self.n_steps(seconds) {
            self.step_to(tcp.as_ref());
        }
    }

    /// Number of steps in `seconds` (at least 1).
    pub fn n_steps(&self, seconds: f64) -> usize {
        ((seconds / self.params.dt).round() as usize).max(1)
    }

    /// Pose of scene object `i` (`None` if it is not in the world).
    pub fn object_pose(&self, i: usize) -> Option<Isometry3<f64>> {
        self.objects[i]
            .as_ref()
            .map(|o| convert::from_pose(self.w.bodies[o.body].position()))
    }

    /// Linear and angular speed of object `i`.
    pub fn object_speed(&self, i: usize) -> (f64, f64) {
        let o = self.objects[i].as_ref().expect("object present");
        let b = &self.w.bodies[o.body];
        (
            convert::from_vector(b.linvel()).norm(),
            convert::from_vector(b.angvel()).norm(),
        )
    }

    /// Lowest z of object `i`'s colliders (AABB).
    pub fn object_min_z(&self, i: usize) -> f64 {
        let o = self.objects[i].as_ref().expect("object present");
        o.colliders
            .iter()
            .map(|c| f64::from(self.w.colliders[*c].compute_aabb().mins.z))
            .fold(f64::INFINITY, f64::min)
    }

    /// Owner of a collider.
    pub fn owner(&self, c: ColliderHandle) -> Owner {
        decode(self.w.colliders[c].user_data)
    }

    /// Calls `f(other owner, deepest penetration, manifolds)` for every contact pair of the
    /// colliders in `set`.
    pub(crate) fn for_pairs(
        &self,
        set: &[ColliderHandle],
        mut f: impl FnMut(Owner, f64, &ContactPair),
    ) {
        for &c in set {
            for pair in self.w.narrow_phase.contact_pairs_with(c) {
                let other = if pair.collider1 == c {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let mut deepest = f64::NEG_INFINITY;
                for m in pair.manifolds() {
                    for pt in &m.points {
                        deepest = deepest.max(-f64::from(pt.dist));
                    }
                }
                if deepest > f64::NEG_INFINITY {
                    f(self.owner(other), deepest, pair);
                }
            }
        }
    }

    /// Deepest penetration between the gripper and colliders whose owner passes `filter`
    /// (0 when nothing touches).
    pub fn gripper_penetration(&self, filter: impl Fn(Owner) -> bool) -> f64 {
        let g = self.gripper.as_ref().expect("gripper present");
        let mut d: f64 = 0.0;
        self.for_pairs(&g.colliders, |o, depth, _| {
            if filter(o) {
                d = d.max(depth);
            }
        });
        d
    }

    /// Deepest penetration between object `i` and colliders whose owner passes `filter`.
    pub fn object_penetration(&self, i: usize, filter: impl Fn(Owner) -> bool) -> f64 {
        let o = self.objects[i].as_ref().expect("object present");
        let mut d: f64 = 0.0;
        self.for_pairs(&o.colliders, |ow, depth, _| {
            if filter(ow) {
                d = d.max(depth);
            }
        });
        d
    }

    /// Whether the owner is a fixed scene body.
    pub fn is_fixed(&self, o: Owner) -> bool {
        match o {
            Owner::Object { index, .. } => self.objects[index].as_ref().is_some_and(|b| !b.dynamic),
            Owner::Gripper(_) | Owner::Arm(_) => false,
        }
    }

    /// Scene objects a finger touches (sorted, unique).
    pub fn finger_touches(&self, k: usize) -> Vec<usize> {
        let g = self.gripper.as_ref().expect("gripper present");
        let tol = self.params.touch_tolerance;
        let mut out = Vec::new();
        self.for_pairs(&g.finger_colliders[k], |o, depth, _| {
            if let Owner::Object { index, .. } = o
                && depth >= -tol
            {
                out.push(index);
            }
        });
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Everything object `i` touches: `(owner, contact pair)` for touching pairs.
    pub fn object_touches(&self, i: usize) -> Vec<Owner> {
        let o = self.objects[i].as_ref().expect("object present");
        let tol = self.params.touch_tolerance;
        let mut out = Vec::new();
        self.for_pairs(&o.colliders, |ow, depth, _| {
            if depth >= -tol && !out.contains(&ow) {
                out.push(ow);
            }
        });
        out
    }

    /// Sum of normal impulses between object `i` and object `j`, split into contacts whose
    /// world normal has `|n_z| > 0.8` and the rest.
    pub fn impulse_split(&self, i: usize, j: usize) -> (f64, f64) {
        let o = self.objects[i].as_ref().expect("object present");
        let (mut vertical, mut other) = (0.0, 0.0);
        self.for_pairs(&o.colliders, |ow, _, pair| {
            if let Owner::Object { index, .. } = ow
                && index == j
            {
                for m in pair.solver_manifolds() {
                    let nz = f64::from(m.data.normal.z).abs();
                    for pt in &m.points {
                        let imp = f64::from(pt.data.impulse).abs();
                        if nz > 0.8 {
                            vertical += imp;
                        } else {
                            other += imp;
                        }
                    }
                }
            }
        });
        (vertical, other)
    }

    /// World poses and shapes of every collider of the scene's objects, fixed and dynamic, with
    /// the object's index in the scene (the gripper's left out).
    pub fn object_shapes(&self) -> Vec<(usize, Pose, SharedShape)> {
        let mut out = Vec::new();
        for (i, ob) in self.objects.iter().enumerate() {
            for c in ob.iter().flat_map(|ob| &ob.colliders) {
                let col = &self.w.colliders[*c];
                out.push((i, *col.position(), col.shared_shape().clone()));
            }
        }
        out
    }

    /// World poses and shapes of every fixed collider (for sweeps and static gates).
    pub fn fixed_shapes(&self) -> Vec<(Pose, SharedShape)> {
        let mut out = Vec::new();
        for ob in self.objects.iter().flatten() {
            if ob.dynamic {
                continue;
            }
            for c in &ob.colliders {
                let col = &self.w.colliders[*c];
                out.push((*col.position(), col.shared_shape().clone()));
            }
        }
        out
    }
}

/// Half extent of the slab that stands in for a half-space (m): far wider than any scene.
const SLAB_HALF_WIDTH: f64 = 20.0;
/// Half thickness of that slab (m).
const SLAB_HALF_THICKNESS: f64 = 0.5;

/// A fixed part as the physics world holds it: a half-space (the floor) becomes a thick slab
/// under the same plane. Nothing falls farther than the floor, and a bounded collider keeps the
/// broad phase from pairing the floor with every body in the scene (with an unbounded AABB each
/// step computed a manifold for every convex part of every object against it).
fn bounded(p: &Part) -> Part {
    match &p.shape {
        crate::geometry::Shape::HalfSpace { normal } => {
            let n = normal.normalize();
            let frame = Isometry3::from_parts(
                Translation3::from(-n * SLAB_HALF_THICKNESS),
                crate::geometry::z_to(&n),
            );
            Part {
                shape: crate::geometry::Shape::Cuboid {
                    half_extents: Vector3::new(
                        SLAB_HALF_WIDTH,
                        SLAB_HALF_WIDTH,
                        SLAB_HALF_THICKNESS,
                    ),
                },
                pose: p.pose * frame,
            }
        }
        _ => p.clone(),
    }
}

/// Pose of a finger link in the palm frame at joint value `q` (not clamped).
pub(crate) fn finger_local(f: &Finger, q: f64) -> Isometry3<f64> {
    f.origin * Translation3::from(f.axis * q)
}

/// Parts of the gripper (TCP frame) at per-finger joint values `q`, and of a held object.
pub(crate) fn held_parts(
    g: &Gripper,
    q: [f64; 2],
    held: Option<(&[Part], &Isometry3<f64>)>,
) -> Vec<Part> {
    let to_tcp = g.tcp.inverse();
    let mut out = placed(&g.palm_collision, &to_tcp);
    for (k, f) in [&g.left, &g.right].into_iter().enumerate() {
        out.extend(placed(&f.collision, &(to_tcp * finger_local(f, q[k]))));
    }
    if let Some((parts, tcp_obj)) = held {
        out.extend(placed(parts, tcp_obj));
    }
    out
}

/// Smooth interpolation between two poses (translation linear, rotation slerp) with the
/// smoothstep time law `s = 3u² − 2u³` (zero velocity at both ends).
pub(crate) fn interp(a: &Isometry3<f64>, b: &Isometry3<f64>, u: f64) -> Isometry3<f64> {
    let s = u * u * (3.0 - 2.0 * u);
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation.slerp(&b.rotation, s);
    Isometry3::from_parts(Translation3::from(t), r)
}

/// A translation as an isometry.
pub(crate) fn shift(v: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(v), UnitQuaternion::identity())
}
