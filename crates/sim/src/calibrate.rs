//! Oracle calibration and negative controls (docs/BENCHMARK_DESIGN.md §3.7): the scripted
//! oracle through the evaluator's runner on evaluation episodes, and poses the evaluator must
//! reject.

use crate::collide::StaticWorld;
use crate::demo::{DemoGenError, DemoNoise, script_step};
use crate::eval::{EpisodeOutcome, EvalParams, Evaluator, StepOutcome};
use crate::geometry::{Part, min_z, pose};
use crate::objects::Semantics;
use crate::scene::Scene;
use crate::spec::{EpisodeId, EpisodeSpec, ObjectKind, Scenario, Split, Task};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::FRAC_PI_2;

/// Success counts of one task × scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioStats {
    /// Task.
    pub task: Task,
    /// Scenario.
    pub scenario: Scenario,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes whose every pick succeeded.
    pub picks: usize,
    /// Episodes whose every step succeeded.
    pub places: usize,
    /// Episodes the legacy z-drop test accepts.
    pub zdrop: usize,
    /// First failure label → count.
    pub labels: BTreeMap<String, usize>,
    /// Median in-hand slip over successful picks (m).
    pub median_slip: f64,
    /// Steps whose pick was attempted (over all episodes; a failed step ends its episode).
    #[serde(default)]
    pub step_attempts: usize,
    /// Steps whose pick succeeded.
    #[serde(default)]
    pub step_picks: usize,
    /// Steps whose pick and place succeeded.
    #[serde(default)]
    pub step_places: usize,
}

impl ScenarioStats {
    /// Pick rate.
    pub fn pick_rate(&self) -> f64 {
        self.picks as f64 / self.episodes.max(1) as f64
    }

    /// Place rate conditional on the pick (EDF's convention).
    pub fn place_rate(&self) -> f64 {
        self.places as f64 / self.picks.max(1) as f64
    }

    /// Pick rate per attempted step (differs from [`Self::pick_rate`] for multi-step tasks,
    /// where a failed place ends the episode before its later picks).
    pub fn step_pick_rate(&self) -> f64 {
        self.step_picks as f64 / self.step_attempts.max(1) as f64
    }

    /// Place rate per step, conditional on the step's pick.
    pub fn step_place_rate(&self) -> f64 {
        self.step_places as f64 / self.step_picks.max(1) as f64
    }
}

/// The calibration of several task × scenario pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReport {
    /// The evaluator's parameters.
    pub params: EvalParams,
    /// Oracle pose noise (m, rad).
    pub noise: [f64; 2],
    /// One entry per task × scenario.
    pub scenarios: Vec<ScenarioStats>,
    /// Negative controls.
    pub controls: Vec<ControlResult>,
}

/// Runs the scripted oracle on evaluation episodes `first..first + n` of one scenario, in
/// parallel over episodes (rayon; each episode is single-threaded and deterministic).
///
/// # Errors
/// The first [`DemoGenError`] of any episode.
pub fn calibrate_scenario(
    ev: &Evaluator,
    scenario: Scenario,
    first: u64,
    n: u64,
    noise: &DemoNoise,
) -> Result<(ScenarioStats, Vec<EpisodeOutcome>), DemoGenError> {
    let outcomes: Vec<EpisodeOutcome> = (first..first + n)
        .into_par_iter()
        .map(|i| -> Result<_, DemoGenError> {
            let id = EpisodeId::try_new(ev.task(), scenario, Split::Eval, i)?;
            let spec = EpisodeSpec::generate(id)?;
            Ok(ev.oracle_episode(&spec, noise)?)
        })
        .collect::<Result<_, _>>()?;
    let mut labels = BTreeMap::new();
    let mut slips = Vec::new();
    for o in &outcomes {
        if let Some(l) = o.failure_label() {
            *labels.entry(l.to_owned()).or_insert(0) += 1;
        }
        for s in &o.steps {
            if s.pick.success() {
                slips.push(s.pick.slip_translation);
            }
        }
    }
    slips.sort_by(f64::total_cmp);
    let stats = ScenarioStats {
        task: ev.task(),
        scenario,
        episodes: outcomes.len(),
        picks: outcomes.iter().filter(|o| o.pick_success()).count(),
        places: outcomes.iter().filter(|o| o.place_success()).count(),
        zdrop: outcomes.iter().filter(|o| o.zdrop_success()).count(),
        labels,
        median_slip: slips.get(slips.len() / 2).copied().unwrap_or(f64::NAN),
        step_attempts: outcomes.iter().map(|o| o.steps.len()).sum(),
        step_picks: outcomes
            .iter()
            .flat_map(|o| &o.steps)
            .filter(|s| s.pick.success())
            .count(),
        step_places: outcomes
            .iter()
            .flat_map(|o| &o.steps)
            .filter(|s| s.success())
            .count(),
    };
    Ok((stats, outcomes))
}

/// A negative control of docs/BENCHMARK_DESIGN.md §3.7.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlKind {
    /// Uniformly random pick and place TCP poses (mug task): success should be about 0 %.
    RandomPoses,
    /// The oracle's hang pose pushed 3 cm down, into the hanger (gripper place).
    MugIntoHanger,
    /// The mug set upright on the table 16 cm beside the hanger (gripper place).
    MugBesideHanger,
    /// The bottle lying on its side on the lowest board (object-only place).
    BottleLying,
    /// The bowl upside down on its dish (object-only place).
    BowlUpsideDown,
    /// The mug slipped over a peg by its rim, the peg inside the cup (object-only place).
    MugByRim,
}

impl ControlKind {
    /// Every control.
    pub const ALL: [ControlKind; 6] = [
        ControlKind::RandomPoses,
        ControlKind::MugIntoHanger,
        ControlKind::MugBesideHanger,
        ControlKind::BottleLying,
        ControlKind::BowlUpsideDown,
        ControlKind::MugByRim,
    ];

    /// The label the control must fail with (`None`: any failure).
    pub fn expected(self) -> Option<&'static str> {
        match self {
            ControlKind::RandomPoses => None,
            ControlKind::MugIntoHanger => Some("place_penetration"),
            ControlKind::MugBesideHanger => Some("fell"),
            ControlKind::BottleLying => Some("tilt"),
            ControlKind::BowlUpsideDown => Some("orientation"),
            ControlKind::MugByRim => Some("not_by_handle"),
        }
    }

    /// The task it runs on.
    pub fn task(self) -> Task {
        match self {
            ControlKind::BottleLying => Task::BottlesOnShelf,
            ControlKind::BowlUpsideDown => Task::BowlsOnDishes,
            _ => Task::MugOnHanger,
        }
    }

    /// The snake-case name.
    pub fn name(self) -> &'static str {
        match self {
            ControlKind::RandomPoses => "random_poses",
            ControlKind::MugIntoHanger => "mug_into_hanger",
            ControlKind::MugBesideHanger => "mug_beside_hanger",
            ControlKind::BottleLying => "bottle_lying",
            ControlKind::BowlUpsideDown => "bowl_upside_down",
            ControlKind::MugByRim => "mug_by_rim",
        }
    }
}

/// Outcome counts of one negative control.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlResult {
    /// Which control.
    pub kind: ControlKind,
    /// Trials run.
    pub trials: usize,
    /// Trials that (wrongly) passed the physics test.
    pub successes: usize,
    /// Trials that failed with the expected label (all failures for `random_poses`), counting
    /// those whose first failure was `unstable` (the control pose kept moving through the
    /// settle) when the task relation judged on their final state has the expected label.
    pub expected_label: usize,
    /// Of `expected_label`, the trials that first failed as `unstable`.
    #[serde(default)]
    pub expected_after_unstable: usize,
    /// Trials the legacy z-drop test would count as a success (placed ones only).
    pub zdrop_successes: usize,
    /// Trials that reached the place check (the pick succeeded).
    pub placed: usize,
    /// Label → count.
    pub labels: BTreeMap<String, usize>,
}

/// Runs every control of `kinds` on `trials` default-scenario evaluation episodes each
/// (episodes whose control pose would intersect the scene statically are skipped, up to
/// `4 · trials` episodes are looked at). Parallel over trials.
///
/// # Errors
/// The first [`DemoGenError`].
pub fn negative_controls(
    params: &EvalParams,
    kinds: &[ControlKind],
    trials: usize,
    noise: &DemoNoise,
) -> Result<Vec<ControlResult>, DemoGenError> {
    kinds
        .iter()
        .map(|&kind| {
            let ev = Evaluator::new(kind.task(), params.clone());
            // Chunks of `trials` episodes until enough fit the control (or 4 chunks).
            let mut runs: Vec<Trial> = Vec::new();
            for chunk in 0..4u64 {
                let lo = chunk * trials as u64;
                let got: Vec<Option<Trial>> = (lo..lo + trials as u64)
                    .into_par_iter()
                    .map(|i| control_trial(&ev, kind, i, noise))
                    .collect::<Result<_, _>>()?;
                runs.extend(got.into_iter().flatten());
                if runs.len() >= trials {
                    break;
                }
            }
            let mut r = ControlResult {
                kind,
                trials: 0,
                successes: 0,
                expected_label: 0,
                expected_after_unstable: 0,
                zdrop_successes: 0,
                placed: 0,
                labels: BTreeMap::new(),
            };
            for (label, relation, zdrop, placed) in runs.into_iter().take(trials) {
                r.trials += 1;
                match label {
                    None => r.successes += 1,
                    Some(l) => {
                        *r.labels.entry(l.to_owned()).or_insert(0) += 1;
                        if kind.expected().is_none_or(|e| e == l) {
                            r.expected_label += 1;
                        } else if l == "unstable" && kind.expected() == relation {
                            r.expected_label += 1;
                            r.expected_after_unstable += 1;
                        }
                    }
                }
                r.zdrop_successes += usize::from(zdrop);
                r.placed += usize::from(placed);
            }
            Ok(r)
        })
        .collect()
}

/// `(failure label, final-state relation label, z-drop success, placed)` of one control trial.
type Trial = (Option<&'static str>, Option<&'static str>, bool, bool);

/// One control trial on evaluation episode `i` (see [`Trial`]), or `None` when the control
/// pose does not fit this episode.
fn control_trial(
    ev: &Evaluator,
    kind: ControlKind,
    i: u64,
    noise: &DemoNoise,
) -> Result<Option<Trial>, DemoGenError> {
    let id = EpisodeId::try_new(kind.task(), Scenario::Default, Split::Eval, i)?;
    let spec = EpisodeSpec::generate(id)?;
    let scene = Scene::build(&spec);
    let step = spec.steps[0];
    let (obj, target) = (step.object, step.target);
    let o = &scene.objects[obj];
    let t = &scene.objects[target];
    let mut rng = spec.id.pose_rng();
    rng.set_word_pos(1 << 40);
    let step_outcome = |out: StepOutcome| {
        let label = out.pick.failure.map(|f| f.label()).or_else(|| {
            out.place
                .as_ref()
                .and_then(|p| p.failure.map(|f| f.label()))
        });
        let zd = out.place.as_ref().is_some_and(|p| p.zdrop.success);
        let relation = out
            .place
            .as_ref()
            .and_then(|p| p.relation_failure.map(|f| f.label()));
        (label, relation, zd, out.place.is_some())
    };
    match kind {
        ControlKind::RandomPoses => {
            let mut r = ChaCha12Rng::seed_from_u64(0xC0_0000 + i);
            let random_pose = |r: &mut ChaCha12Rng| {
                let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    gauss(r),
                    gauss(r),
                    gauss(r),
                    gauss(r),
                ));
                pose(
                    q,
                    Vector3::new(
                        r.random_range(-0.4..0.4),
                        r.random_range(-0.3..0.3),
                        r.random_range(0.0..0.3),
                    ),
                )
            };
            let pick = random_pose(&mut r);
            let place = random_pose(&mut r);
            let (out, _) = ev.evaluate_step(&spec, &scene, 0, &pick, &place, None)?;
            Ok(Some(step_outcome(out)))
        }
        ControlKind::MugIntoHanger | ControlKind::MugBesideHanger => {
            let s = script_step(&spec, &scene, 0, ev.gripper(), noise, &mut rng)?;
            let obj_place = match kind {
                ControlKind::MugIntoHanger => {
                    pose(UnitQuaternion::identity(), Vector3::new(0.0, 0.0, -0.03)) * s.placed_obj
                }
                _ => {
                    let h = t.pose.translation.vector;
                    let m = o.pose.translation.vector;
                    let mut d = m - h;
                    d.z = 0.0;
                    let d = d.normalize();
                    let xy = h + d * 0.16;
                    let lowest = min_z(
                        &o.geometry.collision,
                        &pose(o.pose.rotation, Vector3::zeros()),
                    );
                    pose(o.pose.rotation, Vector3::new(xy.x, xy.y, 0.005 - lowest))
                }
            };
            let (out, _) = ev.evaluate_step_with(
                &spec,
                &scene,
                0,
                &s.pick_tcp,
                &|tcp_obj| obj_place * tcp_obj.inverse(),
                None,
            )?;
            Ok(Some(step_outcome(out)))
        }
        ControlKind::BottleLying | ControlKind::BowlUpsideDown | ControlKind::MugByRim => {
            let Some(p) = object_control_pose(kind, &scene, obj, target) else {
                return Ok(None);
            };
            let out = ev.evaluate_object_place(&spec, &scene, 0, &p)?;
            Ok(Some((
                out.failure.map(|f| f.label()),
                out.relation_failure.map(|f| f.label()),
                out.zdrop.success,
                true,
            )))
        }
    }
}

fn gauss(r: &mut ChaCha12Rng) -> f64 {
    use rand_distr::{Distribution, StandardNormal};
    StandardNormal.sample(r)
}

/// The object pose of an object-only control, lowered onto its support, or `None` if it
/// intersects the scene statically at every height tried.
fn object_control_pose(
    kind: ControlKind,
    scene: &Scene,
    obj: usize,
    target: usize,
) -> Option<Isometry3<f64>> {
    let o = &scene.objects[obj];
    let t = &scene.objects[target];
    let parts: &[Part] = &o.geometry.collision;
    let candidate: Isometry3<f64> = match (kind, t.semantics(), &o.kind) {
        (ControlKind::BottleLying, Semantics::Shelf { boards }, _) => {
            let b = boards.first()?;
            let r =
                t.pose.rotation * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2);
            let top = t.pose * b.center;
            let lowest = min_z(parts, &pose(r, Vector3::zeros()));
            // Centre the lying bottle's middle over the board centre.
            let along = r * Vector3::z();
            let h = match &o.kind {
                ObjectKind::Bottle(p) => p.height(),
                _ => 0.0,
            };
            let c = top.coords - along * 0.5 * h;
            pose(r, Vector3::new(c.x, c.y, top.z - lowest + 0.005))
        }
        (ControlKind::BowlUpsideDown, Semantics::Dish { center, normal, .. }, _) => {
            let n = t.pose.rotation * normal;
            let r = crate::geometry::z_to(&-n);
            let c = t.pose * center;
            let lowest = min_z(parts, &pose(r, Vector3::zeros()));
            pose(r, Vector3::new(c.x, c.y, c.z - lowest + 0.005))
        }
        (ControlKind::MugByRim, Semantics::Hanger { pegs }, ObjectKind::Mug(m)) => {
            let s = pegs.first()?;
            let (a, b) = (t.pose * s.a, t.pose * s.b);
            let len = (b - a).norm();
            let d = (b - a) / len;
            // Mug axis against the peg: the opening faces the post, the peg inside the cup
            // just under the upper inner wall.
            let up = (Vector3::z() - d * d.z).normalize();
            let r_in = m.rim_radius - m.wall;
            let off = r_in - s.radius - 0.002;
            let rot = crate::geometry::z_to(&-d);
            let depth =
                (len + crate::objects::mug::BOTTOM + s.radius + 0.004 - m.height).max(0.5 * len);
            let origin = a + d * (depth + m.height) + up * off;
            pose(rot, origin.coords)
        }
        _ => return None,
    };
    let world = StaticWorld::new(scene, &[obj]).ok()?;
    for k in 0..7 {
        let lift = pose(
            UnitQuaternion::identity(),
            Vector3::new(0.0, 0.0, 0.005 * k as f64),
        ) * candidate;
        if world
            .first_hit(&crate::geometry::placed(parts, &lift))
            .ok()?
            .is_none()
        {
            return Some(lift);
        }
    }
    None
}
