//! Scripted demonstrations: multimodal pick and place poses computed from the procedural
//! parameters (docs/BENCHMARK_DESIGN.md §3.5), human-like pose noise, and the demonstration records
//! (scene cloud, grasp cloud, target TCP pose for a pick and a place step).
//!
//! **Grasp frame:** the TCP frame approaches along +z and closes along ±y. A grasp is planned
//! in the object frame (`T_obj_tcp`), then mapped to the world with the object pose.
//!
//! **Modes** (the latent choice every record carries):
//! * mug pick: 70 % `rim` pinch at an azimuth outside ±40° of the handle (top-down, closing
//!   radially, TCP 1 cm under the rim), 30 % `handle` side grasp (closing across the handle
//!   plane, either flip); mug place: `peg_k` with the peg threaded through the handle loop at
//!   40–70 % of its length, the loop plane perpendicular to the peg, the centre of mass below
//!   the loop ± 20° of swing, either face of the loop toward the post;
//! * bowl pick: `rim` pinch at a uniform azimuth, TCP [`BOWL_RIM_DEPTH`] under the rim, tilted
//!   into the wall's meridian so the pads lie flat on it; bowl place: axis along the dish normal,
//!   centre within 1 cm, any yaw, 2 mm above (docs/BENCHMARK_DESIGN.md: 5 mm; `BOWL_PLACE_HEIGHT`);
//! * bottle pick: `side` grasp at 40–70 % of the body height, uniform azimuth, horizontal
//!   approach (docs/BENCHMARK_DESIGN.md §3.5 also has 25 % top-down neck grasps; they are left out because
//!   a short cylinder pinched between flat pads at 20 N cannot carry the shake); bottle place:
//!   `board_k`, upright at least `r + 2 cm` from the board edges, 5 mm above, yaw such that
//!   the gripper comes in from the open front (± 30°).
//!
//! **Noise:** every TCP pose is perturbed in its own frame, `T ← T · (R(ω), δ)`, with
//! `δ ~ N(0, σ_t² I₃ / 3)` and `ω ~ N(0, σ_r² I₃ / 3)`, so the RMS offsets are
//! σ_t = 3 mm and σ_r = 5° ([`DemoNoise`] holds one [`PoseNoise`] for the pick, one for the
//! place). The planned place pose uses the *noisy* in-hand transform of the pick. A bottle's
//! noisy place pose is then levelled ([`level_held`]: turned about the bottle's base centre
//! until its axis is vertical), so the bottle place keeps the translation and yaw noise but not
//! the tilt. Executed (by the calibration's oracle and by the physics filter of the
//! demonstrations), the place starts from the in-hand transform the evaluator measured after
//! the pick, `T_tcp = T_obj_place · T_tcp→obj⁻¹`, and a filtered demonstration records that
//! transform's grasp cloud ([`place_observation`]) and place pose.
//!
//! **Filtering:** candidate poses are resampled (up to [`MAX_TRIES`] picks × [`PLACE_TRIES`]
//! places) until the open
//! gripper at the pick pose and 10 cm before it, and the gripper with the held object at the
//! place pose, are free of interference with the scene ([`crate::collide`]). Executing each
//! demonstration in the rapier evaluator and keeping only successes comes with issue 6.

use crate::camera::{CameraError, CameraRig, CropBox, RayScene, RenderConfig};
use crate::collide::StaticWorld;
use crate::convert::ConvertError;
use crate::geometry::{Part, RenderPart, pose, z_to};
use crate::gripper::Gripper;
use crate::objects::Semantics;
use crate::scene::Scene;
use crate::spec::{EpisodeSpec, ObjectKind, SpecError, Task, TaskStep};
use edf_data::{DemoError, DemoMeta, DemoStep, Demonstration, PointCloud};
use nalgebra::{
    Isometry3, Matrix3, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3,
};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};
use thiserror::Error;

/// Resampling budget of pick candidates per step (as EDF retried IK 100 times).
pub const MAX_TRIES: usize = 100;
/// Place candidates tried per feasible pick.
pub const PLACE_TRIES: usize = 20;
/// Depth of the TCP below a bowl's rim in a rim pinch (m; at most 3/4 of the top band of the
/// faceted wall). docs/BENCHMARK_DESIGN.md §3.5 says 1 cm (as for the mug); 1.3 cm puts 20 mm of each
/// 54 mm pad on the wall (the pad reaches 7 mm past the TCP) instead of 17 mm, which is what
/// lets a 20 N pinch carry a 7.5 cm-radius bowl through the shake (docs/BENCHMARK.md,
/// "Calibration").
pub const BOWL_RIM_DEPTH: f64 = 0.013;
/// Room left for the pose noise between a placed bowl's lowest wall band and the dish's rim
/// (m).
pub const BOWL_PLACE_NOISE_MARGIN: f64 = 0.003;
/// Height of a placed bowl's foot above the dish's flat centre at the release (m, along the
/// dish normal). docs/BENCHMARK_DESIGN.md §3.5 says 5 mm; released that high, some bowls dropped onto the
/// dish while the opening fingers still held one side of the rim, slid sideways onto the
/// dish's rising rim and rocked there through the settle (`unstable`; 5 of the 6 `unstable`
/// unseen-pose episodes of the previous calibration pass at 2 mm; docs/BENCHMARK.md,
/// "Calibration"). The pose noise's 3 mm RMS still applies.
pub const BOWL_PLACE_HEIGHT: f64 = 0.002;
/// Height the hand must keep above the table top at a mug's planned hang pose (m). The
/// evaluator places from the measured in-hand transform, and a rim-pinched mug turns 10–15° in
/// the hand during the pick; on a low peg that swung a hand planned 5–6 mm above the table
/// 6–12 mm into it (`place_penetration`; docs/BENCHMARK.md, "Calibration").
pub const MUG_PLACE_HAND_CLEARANCE: f64 = 0.02;
/// Pre-grasp distance along the TCP's −z (Diffusion-EDFs `approach_len`).
pub const APPROACH: f64 = 0.10;

/// Errors of the demonstration generator.
#[derive(Debug, Error)]
pub enum DemoGenError {
    /// The episode could not be generated.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// A shape could not be converted.
    #[error(transparent)]
    Convert(#[from] ConvertError),
    /// Rendering failed.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The record was rejected by `edf-data`.
    #[error(transparent)]
    Record(#[from] DemoError),
    /// The physics evaluator rejected its input or failed.
    #[error(transparent)]
    Eval(#[from] Box<crate::eval::EvalError>),
    /// No scripted candidate passed the physics evaluator.
    #[error(
        "{task} episode {index}, step {step}: none of {tries} scripted candidates passed the \
         physics evaluator (pick and place); raise DemoFilter::Physics::max_tries or fix the oracle"
    )]
    NoPassingDemo {
        /// Task.
        task: Task,
        /// Episode index.
        index: u64,
        /// Step within the episode.
        step: usize,
        /// Candidates tried.
        tries: usize,
    },
    /// No interference-free pose was found.
    #[error(
        "{task} episode {index}, step {step}: no interference-free {what} pose after {MAX_TRIES} tries"
    )]
    NoFeasiblePose {
        /// Task.
        task: Task,
        /// Episode index.
        index: u64,
        /// Step within the episode.
        step: usize,
        /// `"pick"` or `"place"`.
        what: &'static str,
    },
    /// The step's object or target is not of the family the task expects.
    #[error("step {step}: object {object:?} / target {target:?} are not a pair the oracle knows")]
    WrongFamilies {
        /// Step.
        step: usize,
        /// Object name.
        object: String,
        /// Target name.
        target: String,
    },
}

/// Pose-noise magnitudes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseNoise {
    /// RMS translation offset (m).
    pub translation: f64,
    /// RMS rotation angle (rad).
    pub rotation: f64,
}

impl Default for PoseNoise {
    /// 3 mm and 5° (docs/BENCHMARK_DESIGN.md §3.5).
    fn default() -> Self {
        Self {
            translation: 0.003,
            rotation: 5f64.to_radians(),
        }
    }
}

/// The pose noise of a scripted step: one magnitude for the pick pose, one for the place pose.
/// Its default is the design's 3 mm / 5° on both, for the demonstrations and the scripted
/// oracle of the calibration alike (docs/BENCHMARK.md, "Scripted demonstrations": accepted
/// demonstrations clear the place gate with this noise and with 10° on the place).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DemoNoise {
    /// Noise of the pick TCP pose.
    pub pick: PoseNoise,
    /// Noise of the place TCP pose.
    pub place: PoseNoise,
}

impl DemoNoise {
    /// The same magnitudes for both poses.
    pub fn same(noise: PoseNoise) -> Self {
        Self {
            pick: noise,
            place: noise,
        }
    }
}

impl PoseNoise {
    /// `T · (R(ω), δ)` with the distributions of the module docs.
    pub fn apply(&self, t: &Isometry3<f64>, rng: &mut impl Rng) -> Isometry3<f64> {
        let gauss = |s: f64, rng: &mut dyn rand::RngCore| -> Vector3<f64> {
            if s <= 0.0 {
                return Vector3::zeros();
            }
            let n = Normal::new(0.0, s / 3f64.sqrt()).expect("finite sigma");
            Vector3::new(n.sample(rng), n.sample(rng), n.sample(rng))
        };
        let d = gauss(self.translation, rng);
        let w = gauss(self.rotation, rng);
        t * Isometry3::from_parts(Translation3::from(d), UnitQuaternion::from_scaled_axis(w))
    }
}

/// A planned grasp in the object frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspPlan {
    /// Mode label (`"rim"`, `"handle"`, `"side"`).
    pub mode: String,
    /// TCP pose in the object frame.
    pub obj_tcp: Isometry3<f64>,
    /// Finger opening when closed on the object (contact width).
    pub closed_opening: f64,
}

/// One scripted pick-and-place step.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptedStep {
    /// The task step.
    pub step: TaskStep,
    /// Pick mode.
    pub pick_mode: String,
    /// Place mode.
    pub place_mode: String,
    /// TCP pose of the pick (world, noisy).
    pub pick_tcp: Isometry3<f64>,
    /// TCP pose of the place (world, noisy).
    pub place_tcp: Isometry3<f64>,
    /// Object pose in the TCP frame while held (from the noisy pick).
    pub tcp_obj: Isometry3<f64>,
    /// Finger opening while holding.
    pub closed_opening: f64,
    /// The object's pose after the place (the oracle's intended pose; the physics settle comes
    /// with the evaluator).
    pub placed_obj: Isometry3<f64>,
}

/// A frame from its approach (z) and closing (y) axes and its origin.
fn frame(z: Vector3<f64>, y: Vector3<f64>, origin: Point3<f64>) -> Isometry3<f64> {
    let z = z.normalize();
    let y = (y - z * y.dot(&z)).normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        origin.coords.into(),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn radial(phi: f64) -> Vector3<f64> {
    Vector3::new(phi.cos(), phi.sin(), 0.0)
}

/// Wraps an angle to `(−π, π]`.
fn wrap(a: f64) -> f64 {
    let mut a = a.rem_euclid(TAU);
    if a > PI {
        a -= TAU;
    }
    a
}

/// Radii of a revolved wall's outer and inner profiles at height `z` (linear interpolation).
fn wall_at(outer: &[(f64, f64)], inner: &[(f64, f64)], z: f64) -> (f64, f64) {
    let interp = |p: &[(f64, f64)]| {
        for w in p.windows(2) {
            let ((r0, z0), (r1, z1)) = (w[0], w[1]);
            if (z0 <= z && z <= z1) || (z1 <= z && z <= z0) {
                let s = if (z1 - z0).abs() < 1e-12 {
                    0.0
                } else {
                    (z - z0) / (z1 - z0)
                };
                return r0 + s * (r1 - r0);
            }
        }
        p.last().map_or(0.0, |q| q.0)
    };
    (interp(outer), interp(inner))
}

/// Largest tilt of a bowl rim pinch away from top-down (rad): the bowl sampler's bound on the
/// top wall band ([`crate::objects::bowl::MAX_TOP_BAND_TILT`]), so the pads lie flat on the
/// wall of every bowl. (Clamped at 15°, the pads met the 35–54° top band of a conical unseen
/// bowl on two lines, rim and fingertip; the closing pinch turned the bowl 15–30° in the hand,
/// or the bowl slid out of it in the lift: docs/BENCHMARK.md, "Calibration".)
const MAX_WALL_TILT: f64 = crate::objects::bowl::MAX_TOP_BAND_TILT;

/// Unit direction `(dr, dz)` of a revolved wall profile (points ordered upward) at height `z`,
/// pointing up along the wall.
fn wall_direction(profile: &[(f64, f64)], z: f64) -> (f64, f64) {
    let seg = profile
        .windows(2)
        .find(|w| w[0].1 <= z && z <= w[1].1)
        .or_else(|| profile.windows(2).last());
    match seg {
        Some(w) => {
            // Tilted by at most `MAX_WALL_TILT` (a steeper flare would turn the hand sideways).
            let (dr, dz) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
            if dz <= 0.0 {
                return (0.0, 1.0);
            }
            let a = dr.atan2(dz).clamp(-MAX_WALL_TILT, MAX_WALL_TILT);
            (a.sin(), a.cos())
        }
        None => (0.0, 1.0),
    }
}

/// Half the open gripper's pad gap, a finger's thickness behind its pad and half its width (m; the bundled
/// Franka hand, `fixtures/gripper/franka_hand.urdf`): the evaluator always opens fully.
const OPEN_HALF_GAP: f64 = 0.040;
const FINGER_THICKNESS: f64 = 0.018;
const FINGER_HALF_WIDTH: f64 = 0.0105;

/// How far a mug rim pinch's TCP moves outward from the middle of the wall (m) so that the
/// open inner finger, pad and body, stays 3 mm clear of the far inner wall: zero for every mug
/// of the train box (worst case 4 mm to spare), up to 15 mm for the narrowest unseen ones, whose
/// far wall the fully open inner finger met (`oracle_no_pose`). Closing, the inner finger
/// then reaches the wall first and pushes the mug outward by the offset until the other pad
/// meets it. `z` is the pinch height; the fingertip reaches 7 mm deeper.
fn rim_pinch_offset(m: &crate::objects::mug::MugParams, z: f64) -> f64 {
    let r_mid = m.outer_radius(z) - 0.5 * m.wall;
    // The far back corners of the open inner finger (half its 21 mm width to each side) must
    // stay inside the inner wall circle at the fingertip's depth, 3 mm to spare.
    let r_in_tip = m.outer_radius(z - 0.007) - m.wall - 0.003;
    let reach = (r_in_tip * r_in_tip - FINGER_HALF_WIDTH * FINGER_HALF_WIDTH)
        .max(0.0)
        .sqrt();
    (OPEN_HALF_GAP + FINGER_THICKNESS - r_mid - reach).clamp(0.0, 0.015)
}

/// A mug whose axis is more than this far from vertical is grasped with
/// [`lying_mug_grasp`] (rad).
const MUG_UPRIGHT_LIMIT: f64 = 45.0 * PI / 180.0;

/// Side rim pinch of a mug that is not upright (docs/BENCHMARK_DESIGN.md §3.5, "a lying mug is rim- or
/// handle-grasped from the side"): the fingers straddle the wall 1 cm inside the rim at an
/// azimuth within ± 20° of the horizontal on the side away from the handle, closing radially;
/// the approach runs along the wall into the opening, pitched 15–40° down from the axis
/// direction so that the hand's body clears the support. `up` is world +z in the mug frame.
/// (The upright mixture's rim pinch keeps its 80 mm-long hand across the horizontal, which
/// meets the table or the mug whenever the axis lies down; its handle grasp finds the handle
/// resting on the support.)
fn lying_mug_grasp(
    m: &crate::objects::mug::MugParams,
    up: &Vector3<f64>,
    rng: &mut impl Rng,
) -> GraspPlan {
    // The two horizontal radial directions; the one farther from the handle (+x).
    let side = Vector3::new(-up.y, up.x, 0.0);
    let side = if side.norm() < 1e-9 {
        Vector3::y()
    } else {
        side.normalize()
    };
    let side = if side.x > 0.0 { -side } else { side };
    let exclude = 40f64.to_radians();
    let phi = loop {
        let phi = side.y.atan2(side.x) + rng.random_range(-20f64..=20.0).to_radians();
        if wrap(phi).abs() > exclude {
            break phi;
        }
    };
    let pitch = rng.random_range(15f64..=40.0).to_radians();
    let z = m.height - 0.01;
    let r = m.outer_radius(z) - 0.5 * m.wall + rim_pinch_offset(m, z);
    let tangent = Vector3::z().cross(&radial(phi));
    // Down the wall's plane: the approach gains a downward component.
    let tangent = if tangent.dot(up) > 0.0 {
        -tangent
    } else {
        tangent
    };
    let approach = -Vector3::z() * pitch.cos() + tangent * pitch.sin();
    GraspPlan {
        mode: "rim_side".to_owned(),
        obj_tcp: frame(
            approach,
            radial(phi),
            Point3::from(radial(phi) * r + Vector3::z() * z),
        ),
        closed_opening: m.wall,
    }
}

/// Plans a grasp for a manipulated object (object frame); `up` is world +z in the object
/// frame (it selects [`lying_mug_grasp`] for a mug that is not upright).
pub fn plan_grasp(kind: &ObjectKind, up: &Vector3<f64>, rng: &mut impl Rng) -> Option<GraspPlan> {
    Some(match kind {
        ObjectKind::Mug(m) if up.z < MUG_UPRIGHT_LIMIT.cos() => lying_mug_grasp(m, up, rng),
        ObjectKind::Mug(m) => {
            if rng.random_bool(0.7) {
                let exclude = 40f64.to_radians();
                let phi = loop {
                    let phi = rng.random_range(0.0..TAU);
                    if wrap(phi).abs() > exclude {
                        break phi;
                    }
                };
                let z = m.height - 0.01;
                let r = m.outer_radius(z) - 0.5 * m.wall + rim_pinch_offset(m, z);
                GraspPlan {
                    mode: "rim".to_owned(),
                    obj_tcp: frame(
                        -Vector3::z(),
                        radial(phi),
                        Point3::from(radial(phi) * r + Vector3::z() * z),
                    ),
                    closed_opening: m.wall,
                }
            } else {
                // The outermost point of the handle's centre line; where several tie (the
                // straight outer bar of a D-shaped handle), the middle of them. (The first of
                // them was the bar's top corner: the pads held the tube only at the bend, and
                // three of the unseen-instance mugs slipped in the shake.)
                let c = m.centerline(40);
                let x_max = c.iter().map(|q| q.x).fold(f64::NEG_INFINITY, f64::max);
                let tied: Vec<Point3<f64>> =
                    c.iter().copied().filter(|q| q.x >= x_max - 1e-9).collect();
                let p = Point3::from(
                    tied.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / tied.len() as f64,
                );
                let flip = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                GraspPlan {
                    mode: "handle".to_owned(),
                    obj_tcp: frame(-Vector3::x(), Vector3::y() * flip, p),
                    closed_opening: 2.0 * m.handle_radius,
                }
            }
        }
        ObjectKind::Bowl(b) => {
            let phi = rng.random_range(0.0..TAU);
            let outer = b.outer_profile();
            // Within the top band of the faceted wall (3/4 of its height at most: a shallow or
            // conical bowl's top band is shorter than the nominal depth).
            let band = outer
                .windows(2)
                .last()
                .map_or(BOWL_RIM_DEPTH, |w| (w[1].1 - w[0].1).abs());
            let z = b.height - BOWL_RIM_DEPTH.min(0.75 * band);
            let (ro, ri) = wall_at(&outer, &b.inner_profile(), z);
            // Top-down, tilted into the wall's meridian so both pads lie flat on it (a bowl
            // wall flares by about 10° near the rim; vertical pads would touch it on two lines,
            // one at the rim and one at the fingertip).
            let (dr, dz) = wall_direction(&outer, z);
            GraspPlan {
                mode: "rim".to_owned(),
                obj_tcp: frame(
                    -(radial(phi) * dr + Vector3::z() * dz),
                    radial(phi) * dz - Vector3::z() * dr,
                    Point3::from(radial(phi) * 0.5 * (ro + ri) + Vector3::z() * z),
                ),
                closed_opening: (ro - ri).abs() * dz,
            }
        }
        ObjectKind::Bottle(b) => {
            // Side grasps only: a top-down cap (or neck) pinch holds a tall bottle by a short
            // cylinder between flat pads, which cannot carry the shake (docs/BENCHMARK.md).
            let phi = rng.random_range(0.0..TAU);
            let z = rng.random_range(0.4..=0.7) * b.body_height;
            let tangent = Vector3::new(-phi.sin(), phi.cos(), 0.0);
            GraspPlan {
                mode: "side".to_owned(),
                obj_tcp: frame(-radial(phi), tangent, Point3::new(0.0, 0.0, z)),
                closed_opening: 2.0 * b.body_radius,
            }
        }
        _ => return None,
    })
}

/// The pose of mug `m` hung by its handle on the peg from `a` (root) to `b` (tip) of radius
/// `peg_radius`, all in one frame: the peg axis through the handle loop at `insertion` of the
/// peg's length, the loop plane perpendicular to the peg with its face `flip` = ±1 toward the
/// post, the centre of mass below the loop centre turned by `swing` (rad) about the peg, and the
/// mug lifted along the peg normal by up to 1 cm while the peg stays 2 mm clear of the loop's
/// inner boundary (docs/BENCHMARK_DESIGN.md §3.5, "Mug place").
pub fn hang_pose(
    m: &crate::objects::mug::MugParams,
    a: &Point3<f64>,
    b: &Point3<f64>,
    peg_radius: f64,
    insertion: f64,
    flip: f64,
    swing: f64,
) -> Isometry3<f64> {
    let d = (b - a).normalize();
    let p = a + (b - a) * insertion;
    // The loop plane is perpendicular to the peg (so the peg stays clear of the body on both
    // sides of the loop), either face of the loop toward the post.
    let y_w = d * flip;
    // Hanging: the centre of mass below the loop centre (gravity projected onto the loop
    // plane), ± the swing about the peg.
    let lc = m.loop_center();
    let com = Point3::new(0.0, 0.0, 0.5 * m.height);
    let v = (com - lc).normalize(); // in the mug's x–z plane
    let down = (-Vector3::z() + d * d.z).normalize();
    let t = UnitQuaternion::from_axis_angle(&Unit::new_normalize(y_w), swing) * down;
    let src = Matrix3::from_columns(&[v, Vector3::y(), v.cross(&Vector3::y())]);
    let dst = Matrix3::from_columns(&[t, y_w, t.cross(&y_w)]);
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        dst * src.transpose(),
    ));
    // Hanging, the loop's vertical extent is the handle clearance (the wall below, the handle
    // tube above the peg).
    let up = -down;
    let inner_half = 0.5 * m.handle_clearance;
    let lift = (inner_half - peg_radius - 0.002).clamp(0.0, 0.01);
    let origin = p + up * lift - r * lc.coords;
    pose(r, origin.coords)
}

/// Plans where the object goes (its world pose) given the target and the in-hand transform
/// `obj_tcp` (TCP in the object frame). Returns `(mode, object pose)`.
pub fn plan_place(
    kind: &ObjectKind,
    target: &crate::scene::SceneObject,
    obj_tcp: &Isometry3<f64>,
    rng: &mut impl Rng,
) -> Option<(String, Isometry3<f64>)> {
    let tp = target.pose;
    match (kind, target.semantics()) {
        (ObjectKind::Mug(m), Semantics::Hanger { pegs }) => {
            let k = rng.random_range(0..pegs.len());
            let s = &pegs[k];
            let insertion = rng.random_range(0.4..=0.7);
            let flip = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let swing = rng.random_range(-20f64..=20.0).to_radians();
            Some((
                format!("peg_{k}"),
                hang_pose(
                    m,
                    &(tp * s.a),
                    &(tp * s.b),
                    s.radius,
                    insertion,
                    flip,
                    swing,
                ),
            ))
        }
        (
            ObjectKind::Bowl(bowl),
            Semantics::Dish {
                center,
                normal,
                flat_radius,
                ..
            },
        ) => {
            let c = tp * center;
            let n = tp.rotation * normal;
            let r = z_to(&n)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(0.0..TAU));
            // Centre within 1 cm, but never so far off that the bowl's lowest wall band (nearly
            // flat: it runs from the foot out to about 0.4 of the rim radius) reaches over the
            // dish's rising rim, less 3 mm for the pose noise: set down there, the bowl lands
            // tilted on the rim and rocks (docs/BENCHMARK.md, "Calibration").
            let band = bowl.outer_profile().get(1).map_or(0.0, |p| p.0);
            let room = (flat_radius - band - BOWL_PLACE_NOISE_MARGIN).clamp(0.0, 0.01);
            let rho = room * rng.random::<f64>().sqrt();
            let th = rng.random_range(0.0..TAU);
            let off = tp.rotation * (radial(th) * rho);
            Some((
                "dish".to_owned(),
                pose(r, (c + off + n * BOWL_PLACE_HEIGHT).coords),
            ))
        }
        (ObjectKind::Bottle(b), Semantics::Shelf { boards }) => {
            let k = rng.random_range(0..boards.len());
            let bd = &boards[k];
            let m = b.body_radius + 0.02;
            let x = rng.random_range(-(bd.half_width - m)..=(bd.half_width - m));
            let y = rng.random_range(-(bd.half_depth - m)..=(bd.half_depth - m));
            let base = tp * (bd.center + Vector3::new(x, y, 0.0));
            // Yaw so that the gripper's approach axis points into the shelf (+y of the shelf)
            // ± 30°; any yaw for a vertical approach.
            let a = obj_tcp.rotation * Vector3::z();
            let yaw = if (a.x * a.x + a.y * a.y).sqrt() > 0.5 {
                let want = tp.rotation * Vector3::y();
                want.y.atan2(want.x) - a.y.atan2(a.x) + rng.random_range(-30f64..=30.0).to_radians()
            } else {
                rng.random_range(0.0..TAU)
            };
            let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
            Some((
                format!("board_{k}"),
                pose(r, base.coords + Vector3::z() * 0.005),
            ))
        }
        _ => None,
    }
}

/// The place TCP pose `tcp` turned about the held object's origin so that the object's axis
/// (`tcp_obj`: object in the TCP frame) points straight up: a bottle is set down upright, as a
/// person would. The noise's translation and its rotation about the vertical stay; only its
/// tilt goes. A bottle released tilted by the 5° noise lands on the rim of its base, and
/// rapier keeps it rolling there (it approximates a cylinder's cap by a square turned toward
/// each contact), so the settle test failed on a simulator artifact rather than on the place
/// (docs/BENCHMARK.md, "Calibration").
pub fn level_held(tcp: &Isometry3<f64>, tcp_obj: &Isometry3<f64>) -> Isometry3<f64> {
    let held = tcp * tcp_obj;
    let axis = held.rotation * Vector3::z();
    let Some(q) = UnitQuaternion::rotation_between(&axis, &Vector3::z()) else {
        // Upside down: nothing sensible to level (the oracle never holds a bottle so).
        return *tcp;
    };
    let o = held.translation.vector;
    Isometry3::from_parts(Translation3::from(o - q * o), q) * tcp
}

/// Gripper collision parts in the world at TCP pose `tcp` and `opening`.
fn gripper_world(g: &Gripper, tcp: &Isometry3<f64>, opening: f64) -> Vec<Part> {
    g.collision_parts(opening)
        .into_iter()
        .map(|(_, p)| Part {
            shape: p.shape,
            pose: tcp * p.pose,
        })
        .collect()
}

/// Plans one step with resampling until the poses are interference-free.
///
/// # Errors
/// [`DemoGenError::NoFeasiblePose`] after [`MAX_TRIES`] rejected candidates.
pub fn script_step(
    spec: &EpisodeSpec,
    scene: &Scene,
    step_index: usize,
    gripper: &Gripper,
    noise: &DemoNoise,
    rng: &mut impl Rng,
) -> Result<ScriptedStep, DemoGenError> {
    let step = spec.steps[step_index];
    let obj = &scene.objects[step.object];
    let target = &scene.objects[step.target];
    let wrong = || DemoGenError::WrongFamilies {
        step: step_index,
        object: obj.name.clone(),
        target: target.name.clone(),
    };
    let infeasible = |what| DemoGenError::NoFeasiblePose {
        task: spec.id.task,
        index: spec.id.index,
        step: step_index,
        what,
    };
    let everything = StaticWorld::new(scene, &[])?;
    let others = StaticWorld::new(scene, &[step.object])?;
    let open = gripper.max_opening();
    let back = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, -APPROACH),
        UnitQuaternion::identity(),
    );
    // A pick that admits no place (e.g. a handle grasp whose fingers leave no room for the
    // peg) is resampled too: up to `MAX_TRIES` picks, each with up to `PLACE_TRIES` places.
    let mut any_pick = false;
    for _ in 0..MAX_TRIES {
        let up = obj.pose.rotation.inverse() * Vector3::z();
        let g = plan_grasp(&obj.kind, &up, rng).ok_or_else(wrong)?;
        let pick_tcp = noise.pick.apply(&(obj.pose * g.obj_tcp), rng);
        if everything
            .first_hit(&gripper_world(gripper, &pick_tcp, open))?
            .is_some()
            || everything
                .first_hit(&gripper_world(gripper, &(pick_tcp * back), open))?
                .is_some()
        {
            continue;
        }
        any_pick = true;
        let tcp_obj = pick_tcp.inverse() * obj.pose;
        let obj_tcp = tcp_obj.inverse();
        for _ in 0..PLACE_TRIES {
            let (mode, placed) = plan_place(&obj.kind, target, &obj_tcp, rng).ok_or_else(wrong)?;
            let mut place_tcp = noise.place.apply(&(placed * obj_tcp), rng);
            if matches!(obj.kind, ObjectKind::Bottle(_)) {
                place_tcp = level_held(&place_tcp, &tcp_obj);
            }
            let held_at = place_tcp * tcp_obj;
            let mut parts = gripper_world(gripper, &place_tcp, g.closed_opening);
            parts.extend(crate::geometry::placed(&obj.geometry.collision, &held_at));
            // A hung mug's hand must stay `MUG_PLACE_HAND_CLEARANCE` above the table.
            let clear = !matches!(obj.kind, ObjectKind::Mug(_))
                || crate::geometry::min_z(
                    &gripper_world(gripper, &place_tcp, g.closed_opening),
                    &Isometry3::identity(),
                ) >= MUG_PLACE_HAND_CLEARANCE;
            if clear && others.first_hit(&parts)?.is_none() {
                return Ok(ScriptedStep {
                    step,
                    pick_mode: g.mode,
                    place_mode: mode,
                    pick_tcp,
                    place_tcp,
                    tcp_obj,
                    closed_opening: g.closed_opening,
                    placed_obj: held_at,
                });
            }
        }
    }
    Err(infeasible(if any_pick { "place" } else { "pick" }))
}

/// Demonstration rendering options.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoConfig {
    /// Scene cameras (the crop is replaced by the task's workspace).
    pub scene: RenderConfig,
    /// Grasp cameras.
    pub grasp: RenderConfig,
    /// Pose noise of the pick and the place.
    pub noise: DemoNoise,
    /// Which check a scripted candidate must pass to be kept.
    pub filter: DemoFilter,
}

/// The check that scripted demonstration candidates must pass.
#[derive(Debug, Clone, PartialEq)]
pub enum DemoFilter {
    /// Only the static interference check of [`script_step`] (no physics).
    Geometric,
    /// The interference check, then the rapier evaluator's pick and place tests
    /// ([`crate::eval::filter_scripted_step`]): candidates are resampled until one passes.
    Physics {
        /// Evaluator parameters (the frozen benchmark values by default).
        params: Box<crate::eval::EvalParams>,
        /// Candidates to try per step before giving up with [`DemoGenError::NoPassingDemo`].
        max_tries: usize,
    },
}

impl DemoFilter {
    /// The physics filter with the frozen evaluator parameters and 100 tries per step.
    pub fn physics() -> Self {
        Self::Physics {
            params: Box::default(),
            max_tries: 100,
        }
    }

    /// The label recorded in each demonstration's metadata (`extra["filter"]`).
    pub fn label(&self) -> &'static str {
        match self {
            Self::Geometric => "static interference check only",
            Self::Physics { .. } => {
                "static interference check, then the rapier evaluator (pick and place)"
            }
        }
    }
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            scene: RenderConfig::default(),
            grasp: RenderConfig {
                crop: Some(CropBox::cube(0.2)),
                ..RenderConfig::default()
            },
            noise: DemoNoise::default(),
            filter: DemoFilter::physics(),
        }
    }
}

/// The scene workspace crop of a task (z up to 0.6 m; 0.8 m for the shelf, whose top board
/// can stand higher).
pub fn workspace(task: Task) -> CropBox {
    match task {
        Task::BottlesOnShelf => CropBox::workspace(0.8),
        _ => CropBox::workspace(0.6),
    }
}

/// Label of gripper points in grasp clouds; held-object points carry label 1.
pub const GRIPPER_LABEL: usize = 0;

/// The grasp cloud (TCP frame): the gripper at `opening`, plus the held object at `tcp_obj`.
///
/// # Errors
/// [`CameraError`] if a shape cannot be built.
pub fn grasp_cloud(
    gripper: &Gripper,
    opening: f64,
    held: Option<(&crate::scene::SceneObject, &Isometry3<f64>)>,
    cfg: &RenderConfig,
) -> Result<PointCloud, CameraError> {
    let mut parts: Vec<(usize, RenderPart)> = gripper
        .render_parts(opening)
        .into_iter()
        .map(|r| (GRIPPER_LABEL, r))
        .collect();
    if let Some((o, tcp_obj)) = held {
        for r in &o.geometry.render {
            let mut r = r.clone();
            r.part.pose = tcp_obj * r.part.pose;
            parts.push((1, r));
        }
    }
    let rs = RayScene::new(&parts)?;
    let rig = CameraRig::grasp(cfg.width, cfg.height);
    crate::camera::fuse(&rig.render(&rs, cfg), cfg.crop.as_ref())
}

/// The finger opening when closed on the held object at `tcp_obj` (object pose in the TCP
/// frame): rays from both finger pads at full opening toward each other, over a 7 × 7 grid of
/// the pad area,
/// give how far each finger travels before it touches the object; the fingers stop there.
/// Falls back to the fully closed opening when the object is not between the pads.
///
/// The evaluator does not expose the fingers' joint values after the pick, so the opening is
/// recomputed from the geometry, identically for demonstrations and evaluation
/// ([`place_observation`]); for a centred grasp it reproduces the planned contact width.
///
/// # Errors
/// [`CameraError`] if the object's shapes cannot be built.
pub fn closed_opening(
    gripper: &Gripper,
    object: &crate::scene::SceneObject,
    tcp_obj: &Isometry3<f64>,
) -> Result<f64, CameraError> {
    // The collision shapes: what the evaluator's fingers close on.
    let parts: Vec<_> = object
        .geometry
        .collision
        .iter()
        .map(|p| {
            let part = Part {
                shape: p.shape.clone(),
                pose: tcp_obj * p.pose,
            };
            (
                1,
                RenderPart {
                    part,
                    color: [0.5; 3],
                },
            )
        })
        .collect();
    let rs = RayScene::new(&parts)?;
    let max = gripper.max_opening();
    let min = gripper.left.limits.0 + gripper.right.limits.0;
    let [l, r] = gripper.pad_centers(max);
    let gap = (r - l).norm();
    if gap <= 0.0 {
        return Ok(min);
    }
    let dir = (r - l) / gap;
    // The pad area: the finger's extent across (x) and along (z) the TCP frame, whose axes the
    // finger frames share.
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    for (a, b) in gripper.left.collision.iter().filter_map(|p| p.bounds()) {
        lo = lo.inf(&a.coords);
        hi = hi.sup(&b.coords);
    }
    if !(lo.x < hi.x && lo.z < hi.z) {
        lo = Vector3::zeros();
        hi = Vector3::zeros();
    }
    let (mut dl, mut dr) = (gap, gap);
    const N: usize = 7;
    for i in 0..N {
        for j in 0..N {
            let s = |k: usize| 0.05 + 0.9 * k as f64 / (N - 1) as f64;
            let dx = lo.x + (hi.x - lo.x) * s(i) - 0.5 * (lo.x + hi.x);
            let dz = lo.z + (hi.z - lo.z) * s(j) - 0.5 * (lo.z + hi.z);
            let off = Vector3::new(dx, 0.0, dz);
            if let Some(h) = rs.cast(&(l + off), &dir, gap) {
                dl = dl.min(h.t);
            }
            if let Some(h) = rs.cast(&(r + off), &-dir, gap) {
                dr = dr.min(h.t);
            }
        }
    }
    if dl + dr >= gap {
        return Ok(min);
    }
    Ok((max - dl - dr).clamp(min, max))
}

/// The place stage's grasp observation, built the same way for demonstrations and for
/// evaluation: the object held at `tcp_obj` (object pose in the TCP frame, as the evaluator
/// measured it after the pick), the fingers closed on it ([`closed_opening`]), rendered by the
/// grasp cameras. Returns the cloud and the opening.
///
/// # Errors
/// [`CameraError`] if a shape cannot be built.
pub fn place_observation(
    gripper: &Gripper,
    object: &crate::scene::SceneObject,
    tcp_obj: &Isometry3<f64>,
    cfg: &RenderConfig,
) -> Result<(PointCloud, f64), CameraError> {
    let opening = closed_opening(gripper, object, tcp_obj)?;
    let cloud = grasp_cloud(gripper, opening, Some((object, tcp_obj)), cfg)?;
    Ok((cloud, opening))
}

/// All demonstrations of one episode: one per task step (three for bowls-on-dishes, in colour
/// order; each later step sees the earlier bowls on their dishes).
///
/// # Errors
/// [`DemoGenError`].
pub fn episode_demos(
    spec: &EpisodeSpec,
    gripper: &Gripper,
    cfg: &DemoConfig,
) -> Result<Vec<Demonstration>, DemoGenError> {
    let mut scene = Scene::build(spec);
    let mut rng = spec.id.pose_rng();
    // Skip the draws that laid out the scene: a separate, fixed stream offset keeps the
    // oracle's choices independent of the layout sampler.
    rng.set_word_pos(1 << 40);
    let rig = CameraRig::ceiling(cfg.scene.width, cfg.scene.height);
    let scene_cfg = RenderConfig {
        crop: Some(workspace(spec.id.task)),
        ..cfg.scene.clone()
    };
    let evaluator = match &cfg.filter {
        DemoFilter::Geometric => None,
        DemoFilter::Physics { params, max_tries } => Some((
            crate::eval::Evaluator::new(spec.id.task, (**params).clone()),
            *max_tries,
        )),
    };
    let mut out = Vec::with_capacity(spec.steps.len());
    for k in 0..spec.steps.len() {
        let s = match &evaluator {
            None => script_step(spec, &scene, k, gripper, &cfg.noise, &mut rng)?,
            Some((ev, max_tries)) => crate::eval::filter_scripted_step(
                ev, spec, &scene, k, &cfg.noise, &mut rng, *max_tries,
            )
            .map_err(Box::new)?
            .map(|(s, _, _)| s)
            .ok_or(DemoGenError::NoPassingDemo {
                task: spec.id.task,
                index: spec.id.index,
                step: k,
                tries: *max_tries,
            })?,
        };
        let obj = s.step.object;
        // Every render of the episode draws its own depth-noise streams (when noise is on).
        let salt = |c: &RenderConfig, j: u64| RenderConfig {
            noise_seed: c.noise_seed.map(|n| {
                n ^ spec.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    ^ (4 * k as u64 + j).wrapping_mul(0xD1B5_4A32_D192_ED03)
            }),
            ..c.clone()
        };
        let pick_scene = rig.scene_cloud(&scene, &salt(&scene_cfg, 0), &[])?;
        let pick_grasp = grasp_cloud(gripper, gripper.max_opening(), None, &salt(&cfg.grasp, 1))?;
        let place_scene = rig.scene_cloud(&scene, &salt(&scene_cfg, 2), &[obj])?;
        // The place observation at the in-hand transform the physics filter measured (the
        // planned one without physics), built as the evaluation builds it.
        let (place_grasp, _) = place_observation(
            gripper,
            &scene.objects[obj],
            &s.tcp_obj,
            &salt(&cfg.grasp, 3),
        )?;
        let pick = DemoStep::try_new(pick_scene, pick_grasp, vec![s.pick_tcp])?
            .with_modes(vec![s.pick_mode.clone()])?;
        let place = DemoStep::try_new(place_scene, place_grasp, vec![s.place_tcp])?
            .with_modes(vec![s.place_mode.clone()])?;
        let mut extra = BTreeMap::new();
        extra.insert("object".to_owned(), scene.objects[obj].name.clone());
        extra.insert(
            "target".to_owned(),
            scene.objects[s.step.target].name.clone(),
        );
        extra.insert("step".to_owned(), k.to_string());
        extra.insert("filter".to_owned(), cfg.filter.label().to_owned());
        extra.insert(
            "spec".to_owned(),
            serde_json::to_string(spec).unwrap_or_default(),
        );
        out.push(Demonstration {
            meta: DemoMeta {
                task: spec.id.task.name().to_owned(),
                scenario: spec.id.scenario.name().to_owned(),
                split: spec.id.split.name().to_owned(),
                episode: spec.id.index,
                instance: spec.instance,
                seed: spec.seed,
                extra,
            },
            pick,
            place,
        });
        // Later steps see this object where the oracle put it.
        scene.objects[obj].pose = s.placed_obj;
    }
    Ok(out)
}
