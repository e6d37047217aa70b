//! One evaluation episode: observe the scene as the demonstrations do, sample a pick pose,
//! execute it in the rapier evaluator, and — from the measured in-hand pose — render the grasp
//! cloud, sample a place pose and execute it; every step of the task in turn.

use std::cell::RefCell;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use edf_data::PointCloud;
use edf_model::{preprocess_grasp, preprocess_scene};
use edf_sim::camera::{CameraRig, RenderConfig};
use edf_sim::demo::{DemoNoise, grasp_cloud, place_observation, script_step};
use edf_sim::eval::{EpisodeOutcome, Evaluator, StepOutcome, Trace};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeSpec, pose7};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::mcap::{LogCloud, StepLog, write_episode_log};
use super::policy::{Policy, StageSample};
use super::render::{Overlay, render_overlay};
use super::stats::EpisodeResult;
use crate::run::Stage;

/// How episodes are observed and what is written per episode.
pub struct EpisodeContext<'a> {
    /// The trained policy.
    pub policy: &'a Policy<'a>,
    /// The physics evaluator of the task.
    pub evaluator: &'a Evaluator,
    /// The ceiling cameras.
    pub rig: CameraRig,
    /// Scene rendering (the task's workspace crop), as the demonstrations.
    pub scene_cfg: RenderConfig,
    /// Grasp-camera rendering, as the demonstrations.
    pub grasp_cfg: RenderConfig,
    /// Where the per-episode PNGs and MCAP logs go (`None`: nowhere).
    pub out_dir: Option<PathBuf>,
    /// Write PNG renders of the sampled poses.
    pub png: bool,
    /// Write an MCAP log per episode.
    pub mcap: bool,
    /// Size of each of the two panels of a PNG render.
    pub png_size: (usize, usize),
    /// Execute the scripted oracle's pick (with its pose noise) instead of sampling one, which
    /// isolates the place models.
    pub scripted_pick: bool,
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
            chosen: pose7::to_vec7(&s.best),
            energy: s.kept.get(s.chosen).map(|k| k.energy),
            collisions: s.collisions.clone(),
            pushed_m: s.pushed,
            samples: s
                .poses
                .iter()
                .map(|g| pose7::to_vec7(&g.to_isometry()))
                .collect(),
            kept: s.kept.iter().map(|k| (k.index, k.energy)).collect(),
            encode_s: s.encode_time.as_secs_f64(),
            sample_s: s.sample_time.as_secs_f64(),
            rank_s: s.rank_time.as_secs_f64(),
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

/// A pose the evaluator rejects as invalid input (non-finite), returned by the place
/// callback when the place could not be sampled, so the error surfaces instead of a bogus
/// placement.
fn invalid_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(f64::NAN, f64::NAN, f64::NAN),
        UnitQuaternion::identity(),
    )
}

/// The place stage's result, handed out of the evaluator's callback.
struct PlaceResult {
    sample: StageSample,
    grasp: PointCloud,
    tcp_obj: Isometry3<f64>,
    opening: f64,
    observe: Duration,
}

/// Runs every step of one episode.
///
/// # Errors
/// Observation, model, sampler or evaluator failures, and file writes; a failed pick or
/// place is a result, not an error.
pub fn run_episode(
    ctx: &EpisodeContext<'_>,
    spec: &EpisodeSpec,
    rng: &mut ChaCha8Rng,
) -> Result<EpisodeRecord> {
    let start = Instant::now();
    let ep = spec.id.index;
    let gripper = ctx.evaluator.gripper();
    let mut scene = Scene::build(spec);
    let mut steps = Vec::new();
    let mut outcomes = Vec::new();
    let mut logs = Vec::new();
    let (mut sampling, mut simulation) = (Duration::ZERO, Duration::ZERO);
    // The oracle's stream, as `Evaluator::oracle_episode` draws it.
    let mut oracle_rng = spec.id.pose_rng();
    oracle_rng.set_word_pos(1 << 40);
    for (k, ts) in spec.steps.iter().enumerate() {
        let obj = ts.object;
        let pick_scene = ctx
            .rig
            .scene_cloud(&scene, &ctx.scene_cfg, &[])
            .with_context(|| format!("episode {ep} step {k}: rendering the scene"))?;
        let pick_grasp = grasp_cloud(gripper, gripper.max_opening(), None, &ctx.grasp_cfg)
            .with_context(|| format!("episode {ep} step {k}: rendering the open gripper"))?;
        let place_scene = ctx
            .rig
            .scene_cloud(&scene, &ctx.scene_cfg, &[obj])
            .with_context(|| format!("episode {ep} step {k}: rendering the scene"))?;
        let pick = if ctx.scripted_pick {
            let s = script_step(
                spec,
                &scene,
                k,
                gripper,
                &DemoNoise::default(),
                &mut oracle_rng,
            )
            .with_context(|| format!("episode {ep} step {k}: the scripted pick"))?;
            StageSample::scripted(s.pick_tcp)
        } else {
            ctx.policy
                .sample(Stage::Pick, &pick_scene, &pick_grasp, rng)
                .with_context(|| format!("episode {ep} step {k}"))?
        };
        sampling += pick.total_time();

        let placed: RefCell<Option<Result<PlaceResult>>> = RefCell::new(None);
        let rng_cell = RefCell::new(&mut *rng);
        let object = &scene.objects[obj];
        let place_of = |tcp_obj: &Isometry3<f64>| -> Isometry3<f64> {
            let t = Instant::now();
            let res = (|| -> Result<PlaceResult> {
                let (grasp, opening) = place_observation(gripper, object, tcp_obj, &ctx.grasp_cfg)
                    .context("rendering the grasp cloud of the held object")?;
                let observe = t.elapsed();
                let mut r = rng_cell.borrow_mut();
                let sample = ctx
                    .policy
                    .sample(Stage::Place, &place_scene, &grasp, &mut **r)?;
                Ok(PlaceResult {
                    sample,
                    grasp,
                    tcp_obj: *tcp_obj,
                    opening,
                    observe,
                })
            })();
            let pose = res
                .as_ref()
                .map_or_else(|_| invalid_pose(), |p| p.sample.best);
            *placed.borrow_mut() = Some(res);
            pose
        };
        let mut trace = Trace::default();
        let t = Instant::now();
        let outcome = ctx.evaluator.evaluate_step_with(
            spec,
            &scene,
            k,
            &pick.best,
            &place_of,
            Some(&mut trace),
        );
        let elapsed = t.elapsed();
        let place = placed
            .into_inner()
            .transpose()
            .with_context(|| format!("episode {ep} step {k}: place"))?;
        let (outcome, poses_after) =
            outcome.with_context(|| format!("episode {ep} step {k}: evaluator"))?;
        let place_time = place
            .as_ref()
            .map_or(Duration::ZERO, |p| p.sample.total_time() + p.observe);
        sampling += place
            .as_ref()
            .map_or(Duration::ZERO, |p| p.sample.total_time());
        simulation += elapsed.saturating_sub(place_time);

        if let (Some(dir), true) = (&ctx.out_dir, ctx.png) {
            let base = dir.join(format!("episode_{ep:04}_step_{k}"));
            render_overlay(
                &base.with_file_name(format!("episode_{ep:04}_step_{k}_pick.png")),
                &scene,
                &[],
                gripper,
                &Overlay::new(&pick, gripper.max_opening(), None),
                ctx.png_size,
            )?;
            if let Some(p) = &place {
                render_overlay(
                    &base.with_file_name(format!("episode_{ep:04}_step_{k}_place.png")),
                    &scene,
                    &[obj],
                    gripper,
                    &Overlay::new(&p.sample, p.opening, Some((object, p.tcp_obj))),
                    ctx.png_size,
                )?;
            }
        }

        steps.push(StepRecord {
            step: k,
            object: object.name.clone(),
            target: scene.objects[ts.target].name.clone(),
            pick: StageRecord::new(&pick),
            place: place.as_ref().map(|p| StageRecord::new(&p.sample)),
            in_hand: place.as_ref().map(|p| pose7::to_vec7(&p.tcp_obj)),
            grasp_opening: place.as_ref().map(|p| p.opening),
            outcome: StepVerdict::new(&outcome),
        });
        let ok = outcome.success();
        outcomes.push(outcome);
        if ctx.mcap {
            let pre = &ctx.policy.pick.low.config().preprocess;
            let u = pre.unit_per_metre;
            let scene_log = |c: &PointCloud| -> Result<LogCloud> {
                Ok(LogCloud::from_model(&preprocess_scene(c, pre)?, u))
            };
            let grasp_log = |c: &PointCloud| -> Result<LogCloud> {
                Ok(LogCloud::from_model(&preprocess_grasp(c, pre)?, u))
            };
            logs.push(StepLog {
                step: k,
                pick_scene: scene_log(&pick_scene)?,
                pick_grasp: grasp_log(&pick_grasp)?,
                place_scene: scene_log(&place_scene)?,
                pick,
                place: match place {
                    Some(p) => Some((p.sample, grasp_log(&p.grasp)?)),
                    None => None,
                },
                trace,
            });
        }
        if !ok {
            break;
        }
        // Later steps see every object where the physics left it (the placed one and any the
        // step nudged).
        for (o, p) in scene.objects.iter_mut().zip(poses_after) {
            o.pose = p;
        }
    }
    if let (Some(dir), true) = (&ctx.out_dir, ctx.mcap) {
        write_episode_log(&dir.join(format!("episode_{ep:04}.mcap")), &scene, &logs)?;
    }
    let outcome = EpisodeOutcome {
        index: ep,
        steps: outcomes,
        n_steps: spec.steps.len(),
        oracle_infeasible: false,
    };
    Ok(EpisodeRecord {
        result: EpisodeResult {
            index: ep,
            pick_success: outcome.pick_success(),
            success: outcome.place_success(),
            zdrop_success: outcome.zdrop_success(),
            failure: outcome.failure_label().map(str::to_owned),
            sampling_s: sampling.as_secs_f64(),
            simulation_s: simulation.as_secs_f64(),
            total_s: start.elapsed().as_secs_f64(),
        },
        seed: spec.seed,
        steps,
    })
}
