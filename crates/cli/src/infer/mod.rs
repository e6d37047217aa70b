//! `edf infer`: sample and rank pick or place poses for a user's own point clouds with a
//! trained run, and `edf example-clouds`: clouds from the simulator to try it on.
//!
//! Frames and units (README.md, "Inference on your own clouds"): the scene cloud is in the
//! world frame the poses are returned in, metres, with the table top at z = 0 and the
//! workspace the models were trained on ([`engine::Engine::scene_limits`]; for mug-on-hanger
//! x, y in [−0.4, 0.4] m, z in [−0.02, 0.6] m); the grasp cloud is in the TCP frame (between the
//! fingertips, +z the approach direction, fingers closing along ±y), metres. Poses are
//! `T_world_tcp` as `(qw, qx, qy, qz, x, y, z)`.
//!
//! The pipeline: read the clouds ([`edf_data::input`]: PLY or a `foxglove.PointCloud` in an
//! MCAP file), check and crop them ([`edf_data::check_cloud`] through
//! [`engine::Engine::check_scene`]), sample with the run's cascade, rank with its critic and
//! choose as `edf eval` does ([`engine::Engine::infer`]), and write `infer.json`
//! ([`InferReport`]) and `infer.mcap` ([`log`]).

pub mod engine;
pub mod example;
pub mod log;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use edf_data::PointCloud;
use edf_data::atomic::write_file;
use edf_data::pose::to_vec7;
use serde::{Deserialize, Serialize};

use crate::run::Stage;
use engine::{CloudId, Engine, Inference, SamplingArgs, SceneEncodings};

/// `--stage`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum StageArg {
    /// Where to grasp the object (the grasp cloud is the gripper).
    Pick,
    /// Where to put the held object (the grasp cloud is the gripper holding it).
    Place,
}

impl From<StageArg> for Stage {
    fn from(s: StageArg) -> Self {
        match s {
            StageArg::Pick => Stage::Pick,
            StageArg::Place => Stage::Place,
        }
    }
}

/// Arguments of `edf infer`.
#[derive(Debug, Clone, clap::Args)]
pub struct InferArgs {
    /// The run's models and the sampling settings.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// pick or place.
    #[arg(long, value_enum)]
    pub stage: StageArg,
    /// The scene cloud: world frame, metres (.ply, or .mcap with a foxglove.PointCloud).
    #[arg(long)]
    pub scene: PathBuf,
    /// The grasp cloud: TCP frame, metres (.ply or .mcap). Optional for the pick (default:
    /// the open gripper as the run's grasp cameras render it); required for the place (the
    /// gripper holding the object).
    #[arg(long)]
    pub grasp: Option<PathBuf>,
    /// The MCAP topic of the scene cloud (needed when several topics carry point clouds).
    #[arg(long)]
    pub scene_topic: Option<String>,
    /// The MCAP topic of the grasp cloud.
    #[arg(long)]
    pub grasp_topic: Option<String>,
    /// Which message of the topic to read (0: the first).
    #[arg(long, default_value_t = 0)]
    pub message: usize,
    /// Seed of the Langevin cascade.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Poses to sample [default: 20 for the pick, 10 for the place].
    #[arg(long)]
    pub samples: Option<usize>,
    /// Output directory (infer.json, infer.mcap).
    #[arg(long)]
    pub out: PathBuf,
}

/// One kept sample of the ranking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RankedEntry {
    /// Position in the ranking (0: lowest energy).
    pub rank: usize,
    /// Index among all samples (`samples_all`).
    pub sample: usize,
    /// `T_world_tcp` as `(qw, qx, qy, qz, x, y, z)`, metres.
    pub pose: [f64; 7],
    /// Critic energy (lower is better).
    pub energy: f64,
    /// Place only: grasp-cloud points within the collision radius of the scene cloud.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collisions: Option<usize>,
}

/// The executed pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Chosen {
    /// Its position in `ranked`.
    pub rank: usize,
    /// Its index among all samples.
    pub sample: usize,
    /// `T_world_tcp` after the place push-out, if any.
    pub pose: [f64; 7],
    /// Its critic energy.
    pub energy: f64,
    /// How far the place push-out moved it (metres); absent without push-out.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pushed_m: Option<f64>,
}

/// One input cloud.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CloudInfo {
    /// Where it came from (a file, a request field, or `default: …`).
    pub source: String,
    /// Points in the input.
    pub points: usize,
    /// Points kept by the crop to the region the models were trained on.
    pub points_in_crop: usize,
}

/// Wall times of one request (seconds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Waiting in the server's queue (server only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub queue_s: Option<f64>,
    /// Preprocessing and encoding the clouds (cached scene encodings cost nothing).
    pub encode_s: f64,
    /// The Langevin cascade.
    pub sample_s: f64,
    /// Critic ranking, collision check and push-out.
    pub rank_s: f64,
    /// Encode, sample and rank together.
    pub total_s: f64,
}

/// `infer.json`, and the body of the server's answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InferReport {
    /// The run directory.
    pub run: String,
    /// `pick` or `place`.
    pub stage: Stage,
    /// Seed of the cascade.
    pub seed: u64,
    /// Poses sampled.
    pub samples: usize,
    /// The frame and units of every pose.
    pub pose_format: String,
    /// Digest of the cropped scene cloud: the server's `scene_id`.
    pub scene_id: String,
    /// The scene cloud.
    pub scene: CloudInfo,
    /// The grasp cloud.
    pub grasp: CloudInfo,
    /// The kept samples by ascending critic energy.
    pub ranked: Vec<RankedEntry>,
    /// The executed pose.
    pub chosen: Chosen,
    /// Every final sample, in sampler order.
    pub samples_all: Vec<[f64; 7]>,
    /// Scene encodings reused from the cache (server; 0 for `edf infer`).
    pub cached_encodings: usize,
    /// Wall times.
    pub timings: Timings,
}

/// [`InferReport::pose_format`].
pub const POSE_FORMAT: &str =
    "T_world_tcp as (qw, qx, qy, qz, x, y, z): world (scene cloud) frame, metres";

impl InferReport {
    /// The report of `inf`.
    pub fn new(
        engine: &Engine,
        stage: Stage,
        seed: u64,
        scene_id: CloudId,
        scene: CloudInfo,
        grasp: CloudInfo,
        inf: &Inference,
    ) -> Self {
        let s = &inf.sample;
        let ranked: Vec<RankedEntry> = s
            .kept
            .iter()
            .enumerate()
            .map(|(rank, k)| RankedEntry {
                rank,
                sample: k.index,
                pose: to_vec7(&k.pose.to_isometry()),
                energy: k.energy,
                collisions: s.collisions.get(k.index).copied(),
            })
            .collect();
        let c = &s.kept[s.chosen];
        InferReport {
            run: engine.run().root().display().to_string(),
            stage,
            seed,
            samples: s.poses.len(),
            pose_format: POSE_FORMAT.into(),
            scene_id: scene_id.to_string(),
            scene,
            grasp,
            chosen: Chosen {
                rank: s.chosen,
                sample: c.index,
                pose: to_vec7(&s.best),
                energy: c.energy,
                pushed_m: s.pushed,
            },
            ranked,
            samples_all: s.poses.iter().map(|p| to_vec7(&p.to_isometry())).collect(),
            cached_encodings: inf.cached_encodings,
            timings: Timings {
                queue_s: None,
                encode_s: s.encode_time.as_secs_f64(),
                sample_s: s.sample_time.as_secs_f64(),
                rank_s: s.rank_time.as_secs_f64(),
                total_s: s.total_time().as_secs_f64(),
            },
        }
    }
}

/// `infer.json` in the output directory.
pub const INFER_JSON: &str = "infer.json";
/// `infer.mcap` in the output directory.
pub const INFER_MCAP: &str = "infer.mcap";

/// Reads and checks one cloud file.
fn read_checked(
    engine: &Engine,
    stage: Stage,
    path: &Path,
    topic: Option<&str>,
    message: usize,
    scene: bool,
) -> Result<(edf_data::CheckedCloud, String)> {
    let raw = edf_data::read_cloud_file(path, topic, message)?;
    let source = path.display().to_string();
    let checked = if scene {
        engine.check_scene(&raw, &source)?
    } else {
        engine.check_grasp(stage, &raw, &source)?
    };
    Ok((checked, source))
}

/// Runs `edf infer`.
///
/// # Errors
/// An unreadable or refused cloud (the message names the file and what is wrong), a missing
/// `--grasp` for the place, an invalid setting, a missing run, the models failing, I/O.
pub fn run(args: &InferArgs) -> Result<()> {
    let stage: Stage = args.stage.into();
    if stage == Stage::Place && args.grasp.is_none() {
        bail!(
            "--grasp is required for --stage place: the cloud of the gripper holding the \
             object, in the TCP frame, metres (for the pick it defaults to the open gripper)"
        );
    }
    crate::run::refuse_protected("--out", &args.out)?;
    let engine = Engine::load(&args.sampling)?;
    let samples = args.samples.unwrap_or(Engine::default_samples(stage));
    engine.check_samples("--samples", samples)?;
    let (scene, scene_src) = read_checked(
        &engine,
        stage,
        &args.scene,
        args.scene_topic.as_deref(),
        args.message,
        true,
    )?;
    let (grasp, grasp_src, grasp_points): (PointCloud, String, usize) = match &args.grasp {
        Some(p) => {
            let (g, s) = read_checked(
                &engine,
                stage,
                p,
                args.grasp_topic.as_deref(),
                args.message,
                false,
            )?;
            (g.cloud, s, g.input_points)
        }
        None => {
            let g = engine
                .default_grasp(stage)
                .expect("the pick has a default grasp cloud")
                .clone();
            let n = g.len();
            (g, DEFAULT_PICK_GRASP.into(), n)
        }
    };
    let scene_info = CloudInfo {
        source: scene_src,
        points: scene.input_points,
        points_in_crop: scene.cloud.len(),
    };
    let grasp_info = CloudInfo {
        source: grasp_src,
        points: grasp_points,
        points_in_crop: grasp.len(),
    };
    let mut enc = SceneEncodings::new(scene.cloud);
    eprintln!(
        "{stage}: {} scene points ({} in the workspace), {} grasp points, {samples} samples, \
         seed {}",
        scene_info.points, scene_info.points_in_crop, grasp_info.points_in_crop, args.seed
    );
    let inf = engine
        .infer(stage, &mut enc, &grasp, args.seed, samples)
        .with_context(|| format!("sampling {stage} poses for {}", args.scene.display()))?;
    let report = InferReport::new(
        &engine,
        stage,
        args.seed,
        enc.id(),
        scene_info,
        grasp_info,
        &inf,
    );
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let json = serde_json::to_vec_pretty(&report).expect("a report serializes");
    write_file(&args.out.join(INFER_JSON), &json)?;
    log::write_infer_log(
        &args.out.join(INFER_MCAP),
        stage,
        enc.cloud(),
        &grasp,
        &inf.sample,
    )?;
    let c = &report.chosen;
    eprintln!(
        "chosen: rank {} (sample {}), energy {:.4}, pose {:?}; encode {:.2} s, sample {:.2} s, \
         rank {:.2} s; wrote {} and {}",
        c.rank,
        c.sample,
        c.energy,
        c.pose,
        report.timings.encode_s,
        report.timings.sample_s,
        report.timings.rank_s,
        args.out.join(INFER_JSON).display(),
        args.out.join(INFER_MCAP).display()
    );
    Ok(())
}

/// [`CloudInfo::source`] of the default pick grasp cloud.
pub const DEFAULT_PICK_GRASP: &str =
    "default: the open gripper rendered by the run's grasp cameras (TCP frame)";
