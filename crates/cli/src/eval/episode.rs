//! One evaluation episode: observe the scene as the demonstrations do, sample a pick pose,
//! execute it in the rapier evaluator, and — from the measured in-hand pose — render the grasp
//! cloud, sample a place pose and execute it; every step of the task in turn.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use edf_data::PointCloud;
use edf_data::pose;
use edf_model::{PreprocessConfig, preprocess_grasp, preprocess_scene};
use edf_sim::eval::{
    Decision, EvalError, Evaluator, Policy as SimPolicy, PolicyError, RunOptions, StepOutcome,
};
use edf_sim::observe::{Observation, Observer};
use edf_sim::scene::Scene;
use edf_sim::spec::EpisodeSpec;
use serde::{Deserialize, Serialize};

use super::mcap::{LogCloud, StepLog, write_episode_log};
use super::policies::Decided;
use super::policy::StageSample;
use super::render::{Overlay, render_overlay};
use super::stats::EpisodeResult;

/// How episodes are observed and what is written per episode.
pub struct EpisodeContext<'a> {
    /// The physics evaluator of the task.
    pub evaluator: &'a Evaluator,
    /// How observations are rendered (as the run's demonstrations).
    pub observer: Observer,
    /// The preprocessing the MCAP logs show the clouds after (the pick low model's).
    pub log_preprocess: PreprocessConfig,
    /// Where the per-episode PNGs and MCAP logs go (`None`: nowhere).
    pub out_dir: Option<PathBuf>,
    /// Write PNG renders of the sampled poses.
    pub png: bool,
    /// Write an MCAP log per episode.
    pub mcap: bool,
    /// Size of each of the two panels of a PNG render.
    pub png_size: (usize, usize),
    /// The arm of arm mode (`edf eval --arm`), drawn in the MCAP logs.
    pub arm: Option<&'a edf_motion::Arm>,
}

/// One stage's samples as the report keeps them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    /// `policy` (sampled and ranked) or `scripted` (the oracle's pose, `--scripted-pick`).
    pub source: String,
    /// The executed TCP pose `(qw, qx, qy, qz, x, y, z)`.
    pub chosen: [f64; 7],
    /// Its critic energy (`None` for a scripted pose).
    pub energy: Option<f64>,
    /// Per sample (as `samples`): grasp points within the collision radius of the observed
    /// scene (empty when the stage ran no collision check, and in older reports).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub collisions: Vec<usize>,
    /// How far the push-out moved the chosen sample to `chosen` (m; absent without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pushed_m: Option<f64>,
    /// Every final sample, in sample order.
    pub samples: Vec<[f64; 7]>,
    /// Indices of the kept samples by ascending energy, with their energies.
    pub kept: Vec<(usize, f64)>,
    /// Preprocessing and encoding time (s).
    pub encode_s: f64,
    /// Langevin sampling time (s).
    pub sample_s: f64,
    /// Critic ranking time (s).
    pub rank_s: f64,
    /// The arm's plan (arm mode only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm: Option<super::policy::ArmRecord>,
}

impl StageRecord {
    fn new(s: &StageSample) -> Self {
        Self {
            source: if s.kept.is_empty() {
                "scripted"
            } else {
                "policy"
            }
            .to_owned(),
            chosen: pose::to_vec7(&s.best),
            energy: s.kept.get(s.chosen).map(|k| k.energy),
            collisions: s.collisions.clone(),
            pushed_m: s.pushed,
            samples: s
                .poses
                .iter()
                .map(|g| pose::to_vec7(&g.to_isometry()))
                .collect(),
            kept: s.kept.iter().map(|k| (k.index, k.energy)).collect(),
            encode_s: s.encode_time.as_secs_f64(),
            sample_s: s.sample_time.as_secs_f64(),
            rank_s: s.rank_time.as_secs_f64(),
            arm: s.arm.clone(),
        }
    }
}

/// One evaluated task step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step index within the episode.
    pub step: usize,
    /// The manipulated object.
    pub object: String,
    /// Its target.
    pub target: String,
    /// Pick samples.
    pub pick: StageRecord,
    /// Place samples (only when the pick succeeded).
    pub place: Option<StageRecord>,
    /// The measured in-hand object pose (TCP frame) the place was sampled for.
    pub in_hand: Option<[f64; 7]>,
    /// The finger opening the place grasp cloud was rendered with (m).
    pub grasp_opening: Option<f64>,
    /// The evaluator's verdict.
    pub outcome: StepVerdict,
}

/// The evaluator's verdict on one step, as the report stores it (measurements the test did
/// not reach are `None`, so the JSON round-trips; the evaluator's own type uses NaN).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepVerdict {
    /// The pick succeeded.
    pub pick_success: bool,
    /// The pick's failure label.
    pub pick_failure: Option<String>,
    /// Deepest gripper penetration at the pre-grasp pose (m).
    pub pregrasp_penetration: Option<f64>,
    /// Deepest gripper–environment penetration on the approach (m).
    pub approach_penetration: Option<f64>,
    /// In-hand slip over the shake (m).
    pub slip_translation: Option<f64>,
    /// In-hand slip over the shake (rad).
    pub slip_rotation: Option<f64>,
    /// The place succeeded (`None`: not run).
    pub place_success: Option<bool>,
    /// The place's failure label.
    pub place_failure: Option<String>,
    /// Deepest object/gripper–environment penetration at the place pose (m).
    pub place_penetration: Option<f64>,
    /// No collision-free pre-place sweep was found (the gripper was teleported).
    pub no_free_approach: Option<bool>,
    /// The object's final pose `(qw, qx, qy, qz, x, y, z)`.
    pub final_pose: Option<[f64; 7]>,
    /// The legacy z-drop test passed.
    pub zdrop_success: Option<bool>,
    /// Height of the object after the z-drop (m).
    pub zdrop_final_z: Option<f64>,
    /// Arm mode: the smallest clearance of the arm's motion to the pick from the scene's true
    /// geometry (m; absent with a floating gripper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_clearance: Option<f64>,
    /// Arm mode: how the simulated arm followed its trajectory to the pre-grasp (absent with
    /// a floating gripper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_tracking: Option<edf_sim::eval::ArmTracking>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl StepVerdict {
    /// The verdict of `o`.
    pub fn new(o: &StepOutcome) -> Self {
        let p = o.place.as_ref();
        Self {
            pick_success: o.pick.success(),
            pick_failure: o.pick.failure.map(|f| f.label().to_owned()),
            pregrasp_penetration: finite(o.pick.pregrasp_penetration),
            approach_penetration: finite(o.pick.approach_penetration),
            slip_translation: finite(o.pick.slip_translation),
            slip_rotation: finite(o.pick.slip_rotation),
            place_success: p.map(|p| p.success()),
            place_failure: p.and_then(|p| p.failure).map(|f| f.label().to_owned()),
            place_penetration: p.and_then(|p| finite(p.penetration)),
            no_free_approach: p.map(|p| p.no_free_approach),
            final_pose: p.map(|p| p.final_pose),
            zdrop_success: p.map(|p| p.zdrop.success),
            zdrop_final_z: p.and_then(|p| finite(p.zdrop.final_z)),
            arm_clearance: o.pick.arm_clearance,
            arm_tracking: o.pick.arm_tracking,
        }
    }
}

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Success, failure label and timings.
    pub result: EpisodeResult,
    /// The episode's scene seed.
    pub seed: u64,
    /// The steps that ran (a failed step ends the episode).
    pub steps: Vec<StepRecord>,
}

/// The evaluator's error as the CLI reports it: a policy's own failure (a model, the
/// sampler) with its whole message chain, anything else as the evaluator's.
fn policy_error(e: EvalError) -> anyhow::Error {
    match e {
        EvalError::Policy(PolicyError::Failed(b)) => anyhow::Error::from_boxed(b),
        e => anyhow::Error::new(e).context("evaluator"),
    }
}

/// A policy with the wall time spent in its calls summed.
struct Timed<'p> {
    inner: &'p mut dyn SimPolicy<Record = Decided>,
    spent: Duration,
}

impl SimPolicy for Timed<'_> {
    type Record = Decided;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        let t = Instant::now();
        let d = self.inner.pick(obs);
        self.spent += t.elapsed();
        d
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        let t = Instant::now();
        let d = self.inner.place(obs);
        self.spent += t.elapsed();
        d
    }
}

/// Runs every step of one episode with `policy` ([`Evaluator::run_episode`]).
///
/// # Errors
/// Observation, model, sampler or evaluator failures, and file writes; a failed pick or
/// place is a result, not an error.
pub fn run_episode(
    ctx: &EpisodeContext<'_>,
    spec: &EpisodeSpec,
    policy: &mut dyn SimPolicy<Record = Decided>,
) -> Result<EpisodeRecord> {
    let start = Instant::now();
    let ep = spec.id.index;
    let gripper = ctx.evaluator.gripper();
    let opts = RunOptions {
        trace: ctx.mcap,
        keep_observations: ctx.mcap,
    };
    let mut timed = Timed {
        inner: policy,
        spent: Duration::ZERO,
    };
    let run = ctx
        .evaluator
        .run_episode(spec, &ctx.observer, &mut timed, &opts)
        .map_err(policy_error)
        .with_context(|| format!("episode {ep}"))?;
    let total = start.elapsed();
    // Everything the policy did (observing, encoding, sampling, ranking, planning an arm) is
    // its time, also in a decision the runner drops (an arm failure).
    let policy_time = timed.spent;
    let outcome = run.outcome();
    let failure_account = run.arm_account.clone();
    let mut scene = Scene::build(spec);
    let mut steps = Vec::new();
    let mut logs = Vec::new();
    let mut sampling = Duration::ZERO;
    for (k, step) in run.steps.into_iter().enumerate() {
        let ts = spec.steps[k];
        let obj = ts.object;
        let pick = &step.pick.record;
        sampling += pick.sample.total_time();
        if let Some(p) = &step.place {
            sampling += p.record.sample.total_time();
        }
        let object = &scene.objects[obj];
        // The opening the place grasp cloud was rendered with (when the policy looked at it).
        let place_opening = step.place.as_ref().and_then(|p| p.grasp_opening);

        if let (Some(dir), true) = (&ctx.out_dir, ctx.png) {
            let base = dir.join(format!("episode_{ep:04}_step_{k}"));
            render_overlay(
                &base.with_file_name(format!("episode_{ep:04}_step_{k}_pick.png")),
                &scene,
                &[],
                gripper,
                &Overlay::new(&pick.sample, gripper.max_opening(), None),
                ctx.png_size,
            )?;
            if let Some(p) = &step.place {
                let opening = place_opening.unwrap_or(gripper.max_opening());
                render_overlay(
                    &base.with_file_name(format!("episode_{ep:04}_step_{k}_place.png")),
                    &scene,
                    &[obj],
                    gripper,
                    &Overlay::new(&p.record.sample, opening, Some((object, p.grasp.tcp_obj))),
                    ctx.png_size,
                )?;
            }
        }

        steps.push(StepRecord {
            step: k,
            object: object.name.clone(),
            target: scene.objects[ts.target].name.clone(),
            pick: StageRecord::new(&pick.sample),
            place: step
                .place
                .as_ref()
                .map(|p| StageRecord::new(&p.record.sample)),
            in_hand: step.place.as_ref().map(|p| pose::to_vec7(&p.grasp.tcp_obj)),
            grasp_opening: place_opening,
            outcome: StepVerdict::new(&step.outcome),
        });
        if ctx.mcap {
            let observed = step
                .observed
                .as_ref()
                .context("the runner keeps the observations for the log")?;
            let pre = &ctx.log_preprocess;
            let u = pre.unit_per_metre;
            let scene_log = |c: &PointCloud| -> Result<LogCloud> {
                Ok(LogCloud::from_model(&preprocess_scene(c, pre)?, u))
            };
            let grasp_log = |c: &PointCloud| -> Result<LogCloud> {
                Ok(LogCloud::from_model(&preprocess_grasp(c, pre)?, u))
            };
            logs.push(StepLog {
                step: k,
                pick_scene: scene_log(&observed.pick.scene)?,
                pick_grasp: grasp_log(&observed.pick.grasp)?,
                place_scene: scene_log(&observed.place_scene)?,
                pick: step.pick.record.sample.clone(),
                place: match (&step.place, &observed.place) {
                    (Some(p), Some(o)) => Some((p.record.sample.clone(), grasp_log(&o.grasp)?)),
                    _ => None,
                },
                trace: step.trace.clone().unwrap_or_default(),
            });
        }
        if !step.outcome.success() {
            break;
        }
        // Later steps see every object where the physics left it, as the runner did.
        for (o, p) in scene.objects.iter_mut().zip(&step.poses) {
            o.pose = *p;
        }
    }
    if let (Some(dir), true) = (&ctx.out_dir, ctx.mcap) {
        write_episode_log(
            &dir.join(format!("episode_{ep:04}.mcap")),
            &scene,
            gripper,
            ctx.arm,
            &logs,
        )?;
    }
    Ok(EpisodeRecord {
        result: EpisodeResult {
            index: ep,
            pick_success: outcome.pick_success(),
            success: outcome.place_success(),
            zdrop_success: outcome.zdrop_success(),
            failure: outcome.failure_label().map(str::to_owned),
            failure_account,
            sampling_s: sampling.as_secs_f64(),
            simulation_s: total.saturating_sub(policy_time).as_secs_f64(),
            total_s: start.elapsed().as_secs_f64(),
        },
        seed: spec.seed,
        steps,
    })
}
