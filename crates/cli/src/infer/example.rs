//! `edf example-clouds`: the clouds of one simulated episode as PLY files, to try `edf infer`
//! on (README.md, "Inference on your own clouds").
//!
//! The episode is one of the evaluation split (never seen in training), observed as the
//! demonstrations are (the run's cameras, the task's workspace crop); the place clouds come
//! from the scripted oracle's demonstration of the episode (statically checked, no physics),
//! so the place grasp cloud holds the object at the oracle's planned in-hand pose. Writes
//! `pick_scene.ply`, `pick_grasp.ply`, `place_scene.ply`, `place_grasp.ply` (binary
//! little-endian; scene clouds in the world frame, grasp clouds in the TCP frame, metres) and
//! `targets.json` (the oracle's pick and place poses, `(qw, qx, qy, qz, x, y, z)`, for
//! comparison).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use edf_data::pose::to_vec7;
use edf_data::{PlyFormat, StepKind, write_ply};
use edf_sim::demo::{DemoFilter, episode_demos};
use edf_sim::gripper::Gripper;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task as SimTask};
use serde_json::json;

use crate::run::RunDir;

/// Arguments of `edf example-clouds`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExampleArgs {
    /// Take the task and the camera resolution from this run [default: mug-on-hanger at
    /// 320x240, the shipped checkpoint's].
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Scenario of the episode.
    #[arg(long, default_value = "default")]
    pub scenario: Scenario,
    /// Index of the evaluation episode.
    #[arg(long, default_value_t = 0)]
    pub episode: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// The files `edf example-clouds` writes, in order.
pub const FILES: [&str; 5] = [
    "pick_scene.ply",
    "pick_grasp.ply",
    "place_scene.ply",
    "place_grasp.ply",
    "targets.json",
];

/// Runs `edf example-clouds`.
///
/// # Errors
/// A missing run, an episode index out of range, the oracle finding no demonstration for the
/// episode, I/O.
pub fn run(args: &ExampleArgs) -> Result<()> {
    crate::run::refuse_protected("--out", &args.out)?;
    let (task, camera) = match &args.run {
        Some(r) => {
            let info = RunDir::new(r).read_info()?;
            (info.task, info.camera)
        }
        None => (SimTask::MugOnHanger, [320, 240]),
    };
    if task == SimTask::BowlsOnDishes {
        bail!(
            "--run: bowls-on-dishes has three steps per episode; example-clouds writes the \
             first step's clouds only for single-step tasks (mug-on-hanger, bottles-on-shelf)"
        );
    }
    let id = EpisodeId::try_new(task, args.scenario, Split::Eval, args.episode)?;
    let spec = EpisodeSpec::generate(id)
        .with_context(|| format!("{task} {} episode {}", args.scenario, args.episode))?;
    let mut cfg = edf_sim::demo::DemoConfig::default();
    [cfg.scene.width, cfg.scene.height] = camera;
    [cfg.grasp.width, cfg.grasp.height] = camera;
    cfg.filter = DemoFilter::Geometric;
    let demos = episode_demos(&spec, &Gripper::franka(), &cfg).with_context(|| {
        format!(
            "{task} {} episode {}: the oracle's demonstration",
            args.scenario, args.episode
        )
    })?;
    let demo = demos.first().context("the episode has no step")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut targets = serde_json::Map::new();
    for kind in StepKind::ALL {
        let step = demo.step(kind);
        let k = kind.name();
        write_ply(
            &args.out.join(format!("{k}_scene.ply")),
            step.scene_cloud(),
            PlyFormat::BinaryLittleEndian,
        )?;
        write_ply(
            &args.out.join(format!("{k}_grasp.ply")),
            step.grasp_cloud(),
            PlyFormat::BinaryLittleEndian,
        )?;
        targets.insert(
            k.to_string(),
            json!(step.target_poses().iter().map(to_vec7).collect::<Vec<_>>()),
        );
    }
    let doc = json!({
        "task": task.name(),
        "scenario": args.scenario.name(),
        "episode": args.episode,
        "pose_format": super::POSE_FORMAT,
        "oracle_targets": targets,
    });
    edf_data::atomic::write_file(
        &args.out.join("targets.json"),
        &serde_json::to_vec_pretty(&doc).expect("JSON"),
    )?;
    eprintln!(
        "{task} {} episode {}: wrote {} into {}",
        args.scenario,
        args.episode,
        FILES.join(", "),
        args.out.display()
    );
    Ok(())
}
