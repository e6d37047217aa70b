//! Oracle calibration and negative controls (docs/BENCHMARK_DESIGN.md §3.7): the scripted
//! oracle through the evaluator's runner on evaluation episodes, and poses the evaluator must
//! reject.
//!
//! A [`CalibrationReport`] can be built incrementally and resumed: it records the run's
//! [`CalibrationSettings`], the finished cells (task × scenario), the [`EpisodeSummary`] of
//! every finished episode of the cell in progress, and the finished negative controls.

use crate::demo::{DemoGenError, DemoNoise, script_step};
use crate::eval::{EpisodeOutcome, EvalParams, Evaluator, StepOutcome};
use crate::geometry::{Part, min_z, pose};
use crate::objects::Semantics;
use crate::scene::Scene;
use crate::spec::{
    EpisodeId, EpisodeSpec, MAX_EVAL_INDEX, ObjectKind, Scenario, SpecError, Split, Task,
};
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
    /// Median in-hand slip over successful picks (m); NaN without one (`null` in JSON).
    #[serde(deserialize_with = "nan_if_null")]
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
    /// The failed episodes: index and first failure label, by index.
    #[serde(default)]
    pub failed: Vec<(u64, String)>,
}

/// `null` (how JSON writes NaN) as NaN.
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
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

    /// The counts of one cell from its episodes' summaries (in index order).
    pub fn from_summaries(task: Task, scenario: Scenario, episodes: &[EpisodeSummary]) -> Self {
        let mut labels = BTreeMap::new();
        let mut failed = Vec::new();
        for e in episodes {
            if let Some(l) = &e.failure {
                *labels.entry(l.clone()).or_insert(0) += 1;
                failed.push((e.index, l.clone()));
            }
        }
        let mut slips: Vec<f64> = episodes.iter().flat_map(|e| e.slips.clone()).collect();
        slips.sort_by(f64::total_cmp);
        let count = |f: fn(&EpisodeSummary) -> bool| episodes.iter().filter(|e| f(e)).count();
        Self {
            task,
            scenario,
            episodes: episodes.len(),
            picks: count(|e| e.pick),
            places: count(|e| e.place),
            zdrop: count(|e| e.zdrop),
            labels,
            median_slip: slips.get(slips.len() / 2).copied().unwrap_or(f64::NAN),
            step_attempts: episodes.iter().map(|e| e.steps).sum(),
            step_picks: episodes.iter().map(|e| e.step_picks).sum(),
            step_places: episodes.iter().map(|e| e.step_places).sum(),
            failed,
        }
    }
}

/// What one oracle episode contributes to its cell's [`ScenarioStats`]; a partial report keeps
/// these for the episodes of the cell in progress, so a resumed run counts exactly what an
/// uninterrupted one does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Evaluation episode index.
    pub index: u64,
    /// Every pick succeeded.
    pub pick: bool,
    /// Every step succeeded.
    pub place: bool,
    /// The legacy z-drop test accepts every step.
    pub zdrop: bool,
    /// The first failure label, if any.
    pub failure: Option<String>,
    /// Steps attempted.
    pub steps: usize,
    /// Steps whose pick succeeded.
    pub step_picks: usize,
    /// Steps whose pick and place succeeded.
    pub step_places: usize,
    /// In-hand slip (m) of each successful pick.
    pub slips: Vec<f64>,
}

impl EpisodeSummary {
    /// The summary of an oracle episode.
    pub fn of(o: &EpisodeOutcome) -> Self {
        Self {
            index: o.index,
            pick: o.pick_success(),
            place: o.place_success(),
            zdrop: o.zdrop_success(),
            failure: o.failure_label().map(str::to_owned),
            steps: o.steps.len(),
            step_picks: o.steps.iter().filter(|s| s.pick.success()).count(),
            step_places: o.steps.iter().filter(|s| s.success()).count(),
            slips: o
                .steps
                .iter()
                .filter(|s| s.pick.success())
                .map(|s| s.pick.slip_translation)
                .collect(),
        }
    }
}

/// What a calibration run was asked for; a run resumes a report only with the same settings
/// (and the same evaluator parameters and oracle noise).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSettings {
    /// First evaluation episode of every cell.
    pub first: u64,
    /// Episodes per cell.
    pub episodes: u64,
    /// Trials per negative control (0: none).
    pub controls: usize,
    /// Tasks, in run order.
    pub tasks: Vec<Task>,
    /// Scenarios of each task, in run order.
    pub scenarios: Vec<Scenario>,
}

impl CalibrationSettings {
    /// The cells (task × scenario) in run order: tasks outer, scenarios inner.
    pub fn cells(&self) -> Vec<(Task, Scenario)> {
        self.tasks
            .iter()
            .flat_map(|&t| self.scenarios.iter().map(move |&s| (t, s)))
            .collect()
    }
}

/// The finished episodes of the cell in progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PartialCell {
    /// Task.
    pub task: Task,
    /// Scenario.
    pub scenario: Scenario,
    /// One summary per finished episode, from the run's first episode on, in index order.
    pub episodes: Vec<EpisodeSummary>,
}

/// The calibration of several task × scenario pairs, complete or in progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationReport {
    /// The evaluator's parameters.
    pub params: EvalParams,
    /// Oracle pose noise (m, rad).
    pub noise: [f64; 2],
    /// What the run was asked for (absent in reports written before runs could resume).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub settings: Option<CalibrationSettings>,
    /// One entry per finished task × scenario, in run order.
    pub scenarios: Vec<ScenarioStats>,
    /// The cell in progress, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partial: Option<PartialCell>,
    /// Finished negative controls, in [`ControlKind::ALL`] order.
    pub controls: Vec<ControlResult>,
    /// Every cell and control of the settings is in the report.
    #[serde(default = "finished")]
    pub complete: bool,
}

/// Reports from before resumable runs were written only once finished.
fn finished() -> bool {
    true
}

impl CalibrationReport {
    /// The empty report of a run asked for with `settings`, `params` and `noise` (m, rad).
    pub fn new(settings: CalibrationSettings, params: EvalParams, noise: [f64; 2]) -> Self {
        Self {
            params,
            noise,
            settings: Some(settings),
            scenarios: Vec::new(),
            partial: None,
            controls: Vec::new(),
            complete: false,
        }
    }

    /// Checks that `self`, a report read back from disk, can be continued by the run whose
    /// empty report is `asked` ([`CalibrationReport::new`]).
    ///
    /// # Errors
    /// A message naming the first command-line setting that differs (`--episodes`, `--first`,
    /// `--controls`, `--tasks`, `--scenarios`, `--param NAME`, `--noise`) with both values, or
    /// what is inconsistent in the report.
    pub fn check_resumable(&self, asked: &CalibrationReport) -> Result<(), String> {
        let (Some(have), Some(want)) = (&self.settings, &asked.settings) else {
            return Err(
                "the report records no run settings (written before runs could \
                        resume), so it cannot be continued"
                    .into(),
            );
        };
        let names = |v: &[Task]| v.iter().map(|t| t.name()).collect::<Vec<_>>().join(",");
        let scen = |v: &[Scenario]| v.iter().map(|s| s.name()).collect::<Vec<_>>().join(",");
        let differ = |flag: &str, was: String, now: String| {
            Err(format!(
                "the report was made with {flag}{was}, this run asks for {flag}{now}"
            ))
        };
        if have.episodes != want.episodes {
            return differ(
                "--episodes ",
                have.episodes.to_string(),
                want.episodes.to_string(),
            );
        }
        if have.first != want.first {
            return differ("--first ", have.first.to_string(), want.first.to_string());
        }
        if have.controls != want.controls {
            return differ(
                "--controls ",
                have.controls.to_string(),
                want.controls.to_string(),
            );
        }
        if have.tasks != want.tasks {
            return differ("--tasks ", names(&have.tasks), names(&want.tasks));
        }
        if have.scenarios != want.scenarios {
            return differ("--scenarios ", scen(&have.scenarios), scen(&want.scenarios));
        }
        let to_map = |p: &EvalParams| match serde_json::to_value(p) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => serde_json::Map::new(),
        };
        let (hp, wp) = (to_map(&self.params), to_map(&asked.params));
        for (k, v) in &wp {
            let was = hp
                .get(k)
                .map_or_else(|| "(absent)".to_owned(), ToString::to_string);
            if hp.get(k) != Some(v) {
                return differ(&format!("--param {k}="), was, v.to_string());
            }
        }
        if let Some(k) = hp.keys().find(|k| !wp.contains_key(*k)) {
            return Err(format!(
                "the report has an evaluator parameter {k} this build does not know"
            ));
        }
        if self.noise != asked.noise {
            // As `--noise MM,DEG` takes it, rounded to a micrometre and a millidegree.
            let short = |v: f64| {
                let t = format!("{v:.3}");
                t.trim_end_matches('0').trim_end_matches('.').to_owned()
            };
            let mm_deg =
                |n: [f64; 2]| format!("{},{}", short(1e3 * n[0]), short(n[1].to_degrees()));
            return differ("--noise ", mm_deg(self.noise), mm_deg(asked.noise));
        }
        // The finished cells are the first cells of the run, in order; the partial one is next.
        let cells = want.cells();
        if self.scenarios.len() > cells.len() {
            return Err(format!(
                "the report holds {} cells, the run has {}",
                self.scenarios.len(),
                cells.len()
            ));
        }
        for (s, &(t, c)) in self.scenarios.iter().zip(&cells) {
            if (s.task, s.scenario) != (t, c) || s.episodes as u64 != want.episodes {
                return Err(format!(
                    "its cell {} {} ({} episodes) is not the run's cell {t} {c} ({} episodes)",
                    s.task, s.scenario, s.episodes, want.episodes
                ));
            }
        }
        if let Some(p) = &self.partial {
            match cells.get(self.scenarios.len()) {
                Some(&(t, c)) if (p.task, p.scenario) == (t, c) => {}
                _ => {
                    return Err(format!(
                        "its cell in progress {} {} is not the run's next cell",
                        p.task, p.scenario
                    ));
                }
            }
            let indices_ok = p.episodes.len() as u64 <= want.episodes
                && p.episodes
                    .iter()
                    .zip(want.first..)
                    .all(|(e, i)| e.index == i);
            if !indices_ok {
                return Err(format!(
                    "its cell in progress {} {} does not hold episodes {}, {}, … in order",
                    p.task,
                    p.scenario,
                    want.first,
                    want.first + 1
                ));
            }
        }
        let n_controls = if want.controls > 0 {
            ControlKind::ALL.len()
        } else {
            0
        };
        let controls_ok = self.controls.len() <= n_controls
            && self
                .controls
                .iter()
                .zip(ControlKind::ALL)
                .all(|(c, k)| c.kind == k);
        if !controls_ok || (!self.controls.is_empty() && self.scenarios.len() < cells.len()) {
            return Err("its negative controls are not the run's first ones in order".into());
        }
        Ok(())
    }
}

/// `first..first + n` when its last index is a valid evaluation index.
fn eval_range(first: u64, n: u64) -> Result<std::ops::Range<u64>, DemoGenError> {
    if n == 0 {
        return Ok(first..first);
    }
    match first.checked_add(n - 1) {
        Some(last) if last <= MAX_EVAL_INDEX => Ok(first..last + 1),
        _ => Err(DemoGenError::from(SpecError::EvalIndexOutOfRange(
            first.saturating_add(n - 1),
        ))),
    }
}

/// Runs the scripted oracle on evaluation episodes `first..first + n` of one scenario, in
/// parallel over episodes (rayon; each episode is single-threaded and deterministic), and
/// returns their outcomes in index order.
///
/// # Errors
/// An out-of-range episode index, or the first [`DemoGenError`] of any episode.
pub fn calibrate_episodes(
    ev: &Evaluator,
    scenario: Scenario,
    first: u64,
    n: u64,
    noise: &DemoNoise,
) -> Result<Vec<EpisodeOutcome>, DemoGenError> {
    eval_range(first, n)?
        .into_par_iter()
        .map(|i| -> Result<_, DemoGenError> {
            let id = EpisodeId::try_new(ev.task(), scenario, Split::Eval, i)?;
            let spec = EpisodeSpec::generate(id)?;
            Ok(ev.oracle_episode(&spec, noise)?)
        })
        .collect()
}

/// Runs the scripted oracle on evaluation episodes `first..first + n` of one scenario
/// ([`calibrate_episodes`]) and counts them ([`ScenarioStats::from_summaries`]).
///
/// # Errors
/// An out-of-range episode index, or the first [`DemoGenError`] of any episode.
pub fn calibrate_scenario(
    ev: &Evaluator,
    scenario: Scenario,
    first: u64,
    n: u64,
    noise: &DemoNoise,
) -> Result<(ScenarioStats, Vec<EpisodeOutcome>), DemoGenError> {
    let outcomes = calibrate_episodes(ev, scenario, first, n, noise)?;
    let summaries: Vec<EpisodeSummary> = outcomes.iter().map(EpisodeSummary::of).collect();
    let stats = ScenarioStats::from_summaries(ev.task(), scenario, &summaries);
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
            let per = trials as u64;
            eval_range(0, per.saturating_mul(4))?;
            for chunk in 0..4u64 {
                let lo = chunk * per;
                let got: Vec<Option<Trial>> = (lo..lo + per)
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
    let mut rng = spec.id.oracle_rng();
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
        (ControlKind::MugByRim, Semantics::Hanger { pegs }, kind) if kind.mug().is_some() => {
            let m = kind.mug()?;
            let s = pegs.first()?;
            let (a, b) = (t.pose * s.a, t.pose * s.b);
            let len = (b - a).norm();
            let d = (b - a) / len;
            // Mug axis against the peg: the opening faces the post, the peg inside the cup
            // just under the upper inner wall.
            let up = (Vector3::z() - d * d.z).normalize();
            let r_in = m.rim_outer_radius() - m.wall_thickness();
            let off = r_in - s.radius - 0.002;
            let rot = crate::geometry::z_to(&-d);
            let depth = (len + m.inner_bottom() + s.radius + 0.004 - m.rim_height()).max(0.5 * len);
            let origin = a + d * (depth + m.rim_height()) + up * off;
            pose(rot, origin.coords)
        }
        _ => return None,
    };
    let world = scene.static_world(&[obj]).ok()?;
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
