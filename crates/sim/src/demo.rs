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

use crate::camera::{CameraError, RenderConfig};
use crate::convert::ConvertError;
use crate::eval::{
    Decision, EpisodeOutcome, Evaluator, Policy, PolicyError, RunOptions, StepOutcome, Trace,
};
use crate::geometry::{Part, pose, z_to};
use crate::gripper::Gripper;
use crate::objects::Semantics;
use crate::objects::mesh_mug::MugSemantics;
use crate::observe::{Grasp, Observation, Observer, grasp_render_config};
use crate::scene::Scene;
use crate::spec::{EpisodeSpec, ObjectKind, SpecError, Task, TaskStep};
use edf_data::{DemoError, DemoMeta, DemoStep, Demonstration};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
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

impl DemoGenError {
    /// The evaluator's error, unwrapped when it carries the scripted oracle's own error.
    pub fn from_eval(e: crate::eval::EvalError) -> Self {
        use crate::eval::{EvalError, PolicyError};
        match e {
            EvalError::Policy(
                PolicyError::NoPose(b)
                | PolicyError::Failed(b)
                | PolicyError::Arm { source: b, .. },
            ) => match b.downcast::<DemoGenError>() {
                Ok(d) => *d,
                Err(b) => Self::Eval(Box::new(EvalError::Policy(PolicyError::Failed(b)))),
            },
            e => Self::Eval(Box::new(e)),
        }
    }
}

impl From<crate::eval::EvalError> for DemoGenError {
    fn from(e: crate::eval::EvalError) -> Self {
        Self::from_eval(e)
    }
}

/// The scripted oracle as a [`Policy`]: at the pick it plans the step ([`script_step`], with
/// `noise`, drawing from `rng`) and returns its pick pose; at the place it puts the object
/// where the plan did from the in-hand transform the evaluator measured,
/// `T_tcp = T_obj_place · T_tcp→obj⁻¹` (docs/BENCHMARK_DESIGN.md §3.5), as EDF's oracles did.
/// It reads the ground truth of the observation (the scene and the measured grasp), never a
/// cloud.
///
/// Its record is the [`ScriptedStep`]: as planned at the pick; at the place with `tcp_obj`
/// the measured in-hand transform and `place_tcp` the pose derived from it (`placed_obj`
/// unchanged). A step with no interference-free pose is [`PolicyError::NoPose`] (carrying the
/// [`DemoGenError::NoFeasiblePose`]).
#[derive(Debug)]
pub struct ScriptedOracle<R> {
    noise: DemoNoise,
    rng: R,
    planned: Option<ScriptedStep>,
}

impl<R: Rng> ScriptedOracle<R> {
    /// The oracle with pose noise `noise`, drawing from `rng`.
    pub fn new(noise: DemoNoise, rng: R) -> Self {
        Self {
            noise,
            rng,
            planned: None,
        }
    }
}

impl ScriptedOracle<rand_chacha::ChaCha12Rng> {
    /// The oracle of episode `spec`: its stream is the episode's oracle stream
    /// ([`EpisodeId::oracle_rng`](crate::spec::EpisodeId::oracle_rng)), as the demonstrations
    /// and the calibration draw it.
    pub fn for_episode(spec: &EpisodeSpec, noise: DemoNoise) -> Self {
        Self::new(noise, spec.id.oracle_rng())
    }
}

impl<R: Rng> Policy for ScriptedOracle<R> {
    type Record = ScriptedStep;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<ScriptedStep>, PolicyError> {
        let s = script_step(
            obs.spec(),
            obs.scene(),
            obs.step(),
            obs.gripper(),
            &self.noise,
            &mut self.rng,
        )
        .map_err(|e| match e {
            DemoGenError::NoFeasiblePose { .. } => PolicyError::NoPose(Box::new(e)),
            e => PolicyError::failed(e),
        })?;
        self.planned = Some(s.clone());
        Ok(Decision::new(s.pick_tcp, s))
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<ScriptedStep>, PolicyError> {
        let (Some(mut s), Some(g)) = (self.planned.take(), obs.grasp()) else {
            return Err(PolicyError::failed(
                "the scripted oracle was asked for a place before its pick",
            ));
        };
        s.tcp_obj = g.tcp_obj;
        s.place_tcp = s.placed_obj * g.tcp_obj.inverse();
        Ok(Decision::new(s.place_tcp, s))
    }
}

impl Evaluator {
    /// The scripted oracle ([`ScriptedOracle::for_episode`], noise `noise`) on every step of
    /// `spec` ([`Evaluator::run_episode`]).
    ///
    /// # Errors
    /// [`EvalError`](crate::eval::EvalError) for invalid input; an oracle that finds no
    /// interference-free pose is an outcome (`oracle_no_pose`).
    pub fn oracle_episode(
        &self,
        spec: &EpisodeSpec,
        noise: &DemoNoise,
    ) -> Result<EpisodeOutcome, crate::eval::EvalError> {
        let mut oracle = ScriptedOracle::for_episode(spec, *noise);
        let observer = Observer::demonstrations(self.task());
        Ok(self
            .run_episode(spec, &observer, &mut oracle, &RunOptions::default())?
            .outcome())
    }

    /// [`Evaluator::oracle_episode`], also recording every step into `trace` (for a replay
    /// of the whole episode): each step's frames follow the previous step's, their times
    /// shifted so that the episode's clock runs on.
    ///
    /// # Errors
    /// As [`Evaluator::oracle_episode`].
    pub fn oracle_episode_traced(
        &self,
        spec: &EpisodeSpec,
        noise: &DemoNoise,
        trace: &mut Trace,
    ) -> Result<EpisodeOutcome, crate::eval::EvalError> {
        let mut oracle = ScriptedOracle::for_episode(spec, *noise);
        let observer = Observer::demonstrations(self.task());
        let opts = RunOptions {
            trace: true,
            keep_observations: false,
        };
        let run = self.run_episode(spec, &observer, &mut oracle, &opts)?;
        for s in &run.steps {
            let Some(step_trace) = &s.trace else { continue };
            let start = trace
                .frames
                .last()
                .map_or(0.0, |f| f.time + self.params().dt);
            trace
                .frames
                .extend(step_trace.frames.iter().cloned().map(|mut f| {
                    f.time += start;
                    f
                }));
        }
        Ok(run.outcome())
    }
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
fn rim_pinch_offset(m: &(impl MugSemantics + ?Sized), z: f64) -> f64 {
    let r_mid = m.outer_radius_at(z) - 0.5 * m.wall_thickness();
    // The far back corners of the open inner finger (half its 21 mm width to each side) must
    // stay inside the inner wall circle at the fingertip's depth, 3 mm to spare.
    let r_in_tip = m.outer_radius_at(z - 0.007) - m.wall_thickness() - 0.003;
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
    m: &(impl MugSemantics + ?Sized),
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
    let z = m.rim_height() - 0.01;
    let r = m.outer_radius_at(z) - 0.5 * m.wall_thickness() + rim_pinch_offset(m, z);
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
        closed_opening: m.wall_thickness(),
    }
}

/// The upright mixture of mug grasps (docs/BENCHMARK.md, "Scripted demonstrations"): 70 % rim
/// pinch, 30 % handle grasp; [`lying_mug_grasp`] for a mug that is not upright.
fn mug_grasp(m: &(impl MugSemantics + ?Sized), up: &Vector3<f64>, rng: &mut impl Rng) -> GraspPlan {
    if up.z < MUG_UPRIGHT_LIMIT.cos() {
        return lying_mug_grasp(m, up, rng);
    }
    if rng.random_bool(0.7) {
        let exclude = 40f64.to_radians();
        let phi = loop {
            let phi = rng.random_range(0.0..TAU);
            if wrap(phi).abs() > exclude {
                break phi;
            }
        };
        let z = m.rim_height() - 0.01;
        let r = m.outer_radius_at(z) - 0.5 * m.wall_thickness() + rim_pinch_offset(m, z);
        GraspPlan {
            mode: "rim".to_owned(),
            obj_tcp: frame(
                -Vector3::z(),
                radial(phi),
                Point3::from(radial(phi) * r + Vector3::z() * z),
            ),
            closed_opening: m.wall_thickness(),
        }
    } else {
        // The outermost point of the handle's centre line; where several tie (the straight
        // outer bar of a D-shaped handle), the middle of them. (The first of them was the
        // bar's top corner: the pads held the tube only at the bend, and three of the
        // unseen-instance mugs slipped in the shake.)
        let c = m.grasp_centerline();
        let x_max = c.iter().map(|q| q.x).fold(f64::NEG_INFINITY, f64::max);
        let tied: Vec<Point3<f64>> = c.iter().copied().filter(|q| q.x >= x_max - 1e-9).collect();
        let p = Point3::from(
            tied.iter().fold(Vector3::zeros(), |a, q| a + q.coords) / tied.len() as f64,
        );
        let flip = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        GraspPlan {
            mode: "handle".to_owned(),
            obj_tcp: frame(-Vector3::x(), Vector3::y() * flip, p),
            closed_opening: 2.0 * m.handle_half_thickness(),
        }
    }
}

/// Plans a grasp for a manipulated object (object frame); `up` is world +z in the object
/// frame (it selects [`lying_mug_grasp`] for a mug that is not upright).
pub fn plan_grasp(kind: &ObjectKind, up: &Vector3<f64>, rng: &mut impl Rng) -> Option<GraspPlan> {
    Some(match kind {
        ObjectKind::Mug(_) | ObjectKind::MeshMug(_) => {
            mug_grasp(kind.mug().expect("a mug"), up, rng)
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
        (ObjectKind::Mug(_) | ObjectKind::MeshMug(_), Semantics::Hanger { pegs }) => {
            let m = kind.mug().expect("a mug");
            let k = rng.random_range(0..pegs.len());
            let s = &pegs[k];
            let insertion = rng.random_range(0.4..=0.7);
            let flip = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let swing = rng.random_range(-20f64..=20.0).to_radians();
            Some((
                format!("peg_{k}"),
                crate::objects::mug::hang_pose(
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
    let everything = scene.static_world(&[])?;
    let others = scene.static_world(&[step.object])?;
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
            let clear = !matches!(obj.kind, ObjectKind::Mug(_) | ObjectKind::MeshMug(_))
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

/// Resamples scripted demonstrations of step `step` until one passes the evaluator (pick and
/// place), up to `max_tries` candidates. Returns the accepted step, its outcome and the number
/// of candidates tried, or `None` when none passed. The demo writer can call this in place of
/// [`script_step`].
///
/// Each candidate places as the oracle of the calibration does: from the in-hand transform the
/// evaluator measured after the pick, `T_tcp = T_obj_place · T_tcp→obj⁻¹`, so the object goes
/// where the noisy plan put it whatever it turned in the hand. The accepted step carries what
/// was executed: `tcp_obj` is the measured in-hand transform and `place_tcp` the place pose
/// derived from it (`placed_obj` is unchanged), so a demonstration records the observation and
/// the action the evaluator will see.
///
/// # Errors
/// [`DemoGenError`] for invalid input or an oracle failure.
pub fn filter_scripted_step(
    ev: &Evaluator,
    spec: &EpisodeSpec,
    scene: &Scene,
    step: usize,
    noise: &DemoNoise,
    rng: &mut impl Rng,
    max_tries: usize,
) -> Result<Option<(ScriptedStep, StepOutcome, usize)>, DemoGenError> {
    // The oracle renders nothing: any observer will do.
    let observer = Observer::demonstrations(ev.task());
    let mut oracle = ScriptedOracle::new(*noise, rng);
    for k in 1..=max_tries {
        let run = ev
            .run_step(
                &observer,
                spec,
                scene,
                step,
                &mut oracle,
                &RunOptions::default(),
            )
            .map_err(DemoGenError::from_eval)?;
        if run.outcome.success()
            && let Some(place) = run.place
        {
            return Ok(Some((place.record, run.outcome, k)));
        }
    }
    Ok(None)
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
    /// ([`filter_scripted_step`]): candidates are resampled until one passes.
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
            grasp: grasp_render_config(),
            noise: DemoNoise::default(),
            filter: DemoFilter::physics(),
        }
    }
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
    let mut rng = spec.id.oracle_rng();
    let observer = Observer::new(spec.id.task, &cfg.scene, &cfg.grasp);
    let evaluator = match &cfg.filter {
        DemoFilter::Geometric => None,
        DemoFilter::Physics { params, max_tries } => {
            Some((Evaluator::new(spec.id.task, (**params).clone()), *max_tries))
        }
    };
    let mut out = Vec::with_capacity(spec.steps.len());
    for k in 0..spec.steps.len() {
        let s = match &evaluator {
            None => script_step(spec, &scene, k, gripper, &cfg.noise, &mut rng)?,
            Some((ev, max_tries)) => {
                filter_scripted_step(ev, spec, &scene, k, &cfg.noise, &mut rng, *max_tries)?
                    .map(|(s, _, _)| s)
                    .ok_or(DemoGenError::NoPassingDemo {
                        task: spec.id.task,
                        index: spec.id.index,
                        step: k,
                        tries: *max_tries,
                    })?
            }
        };
        let obj = s.step.object;
        // The observations the evaluator gives a policy: the place one at the in-hand
        // transform the physics filter measured (the planned one without physics).
        let pick_obs = observer
            .observe(gripper, spec, &scene, k, None)
            .into_clouds()?;
        let place_obs = observer
            .observe(
                gripper,
                spec,
                &scene,
                k,
                Some(Grasp {
                    tcp_obj: s.tcp_obj,
                    finger_opening: None,
                }),
            )
            .into_clouds()?;
        let (pick_scene, pick_grasp) = (pick_obs.scene, pick_obs.grasp);
        let (place_scene, place_grasp) = (place_obs.scene, place_obs.grasp);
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
