//! `edf eval`: sample poses with a run's trained models, execute them in the physics
//! evaluator, and write a report.
//!
//! Per episode of the eval split ([`episode`]): the scene is built from its spec and observed
//! as the demonstrations are (`edf_sim::observe::Observer`: the nine ceiling cameras cropped
//! to the task's workspace; the grasp cameras around the open gripper for the pick, around the
//! closed gripper with the held object at its *measured* in-hand pose for the place; the place
//! scene cloud without the held object). Each stage ([`policy`]) preprocesses and encodes the
//! clouds with its low-resolution, high-resolution and critic models, runs the annealed
//! Langevin cascade of `edf-sampler` (low model, then high model), ranks the final samples
//! with the critic and returns the lowest-energy kept pose; `edf_sim::eval::Evaluator::run_episode`
//! builds the observations and executes the poses ([`policies`] has the policies `--policy`
//! selects). Bowls-on-dishes runs its three steps in turn, each later step seeing every object
//! where the physics left it.
//!
//! The report ([`report`]): `report.{md,csv,json}` with pick success, place success given
//! pick, total, each with a 95 % Wilson interval ([`stats`]), per scenario; the failure labels
//! counted; the legacy z-drop beside the physics test; per episode a PNG render of the sampled
//! poses per stage ([`render`]) and an MCAP log for Foxglove ([`mod@mcap`]). Every file is written
//! atomically.
//!
//! **Schedule.** The default is `SchedulePreset::Simulation` (the reference's simulation
//! configs: low-res `[1 → 0.15] → [0.15 → 0.05]`, high-res `[0.1 → 0.03] → [0.03 → 0.003]`,
//! 250 steps each), whose time ranges are the intervals the models are trained on
//! (`TrainConfig::sim`); `--langevin-steps N` keeps the time ranges and runs `N` steps per
//! piece instead (for quick checks; fewer steps are a coarser integration of the same anneal).
//!
//! **Determinism.** Every episode draws from its own ChaCha8 stream derived from `--seed`, the
//! scenario and the episode index, so results do not depend on which episodes run with it.
//!
//! **Sharding.** `--shard I/N` runs the episodes at positions `k % N == I` of the range
//! ([`shard`]) and records the shard in the report's settings; `edf merge-reports`
//! ([`merge`]) checks that the shards' reports belong together and writes the report of the
//! whole range.
//!
//! **The whole table.** `edf eval --task all` ([`table`]) evaluates every task's shipped
//! checkpoint in sharded child processes, merges each task's shards, and writes the benchmark
//! table beside the paper's numbers; rerunning it resumes.

pub mod arm;
pub mod episode;
pub mod mcap;
pub mod merge;
pub mod policies;
pub mod policy;
pub mod render;
pub mod report;
pub mod se3dif;
pub mod shard;
pub mod stats;
pub mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use edf_sampler::{InitialPoses, Piece, RankConfig, Sampler, SamplerConfig, SchedulePreset};
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::observe::Observer;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task as SimTask};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::{LoadedModel, load_model};
use crate::run::{ModelId, ModelKind, Role, RunDir, RunInfo, Stage};
use episode::{EpisodeContext, run_episode};
use policies::{Decided, Oracle, PolicyKind, ScriptedPick, Trained};
use policy::{Policy, StageModels};
use report::{EvalSettings, Report};
use se3dif::Se3DifPolicy;
use shard::Shard;

/// Where the shipped checkpoints live (relative to the repository root).
pub const SHIPPED_DIR: &str = "fixtures/checkpoints";

/// Default of `--initial-height`: the reference's simulation seed, 0.3 m above the table top.
pub const DEFAULT_INITIAL_HEIGHT_M: f64 = 0.3;

/// Default of `--refine-steps` (docs/BENCHMARK.md, "Learned policy").
pub const DEFAULT_REFINE_STEPS: usize = 0;

/// Default of `--collision-radius-mm`: the place radius of the EDF authors' real-robot
/// feasibility check (docs/METHOD.md §6).
pub const DEFAULT_COLLISION_RADIUS_MM: f64 = 1.5;

/// Default of `--push-out-mm`.
pub const DEFAULT_PUSH_OUT_MM: f64 = 15.0;

/// The largest `--push-out-mm`.
pub const MAX_PUSH_OUT_MM: f64 = 50.0;

/// The largest `--collision-radius-mm`.
pub const MAX_COLLISION_RADIUS_MM: f64 = 50.0;

/// Arguments of `edf eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// The benchmark task: mug-on-hanger, bowls-on-dishes or bottles-on-shelf [default: the
    /// run's task]. On the command line `--task` is [`table::EvalCommand`]'s, which also takes
    /// `all` (the whole benchmark table).
    #[arg(skip)]
    pub task: Option<SimTask>,
    /// Scenario: default, unseen-instances, unseen-poses (the lying kind; also
    /// unseen-poses-lying), unseen-poses-pedestal, unseen-distractors, combined, a comma list
    /// of them, or `all` for the six in turn.
    #[arg(long, default_value = "default")]
    pub scenario: String,
    /// Episodes per scenario.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    /// Index of the first episode of the eval split.
    #[arg(long, default_value_t = 0)]
    pub first_episode: u64,
    /// Run one shard of the episode range: `I/N` (0 <= I < N) takes the episodes at positions
    /// I, I + N, I + 2N, … of `--first-episode F --episodes E` (position 0 is episode F), in
    /// every scenario. `edf merge-reports` joins the N shards' reports into the report of the
    /// whole range.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// The trained run directory [default: the shipped checkpoint
    /// fixtures/checkpoints/TASK-cpu].
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Where to write the report [default: RUN/eval; for the shipped checkpoint
    /// runs/shipped-TASK-cpu/eval].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of the sampler's random streams.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sampler schedule: simulation, real-server, real-mug, real-bowl or real-bottle.
    #[arg(long, default_value = "simulation")]
    pub schedule: String,
    /// Langevin steps per schedule piece instead of the preset's (same time ranges); for an
    /// SE(3)-DiF run, this many annealed and this many noise-free steps instead of 70 and 50.
    #[arg(long)]
    pub langevin_steps: Option<usize>,
    /// Noise-free refinement steps appended to the high-resolution stage at its smallest
    /// diffusion time, with its last piece's Δτ: the annealed chain ends still moving, and
    /// these drift-only steps let the samples settle on their mode (docs/BENCHMARK.md,
    /// "Learned policy").
    #[arg(long, default_value_t = DEFAULT_REFINE_STEPS)]
    pub refine_steps: usize,
    /// Height (metres above the table top, world z) of the pose every sample starts from
    /// (identity rotation over the table centre). The reference's simulation seed
    /// `(0, 0, 0.8)` m sits 0.3 m above its table, whose top is near z = 0.5 m there; ours is
    /// at z = 0.
    #[arg(long, default_value_t = DEFAULT_INITIAL_HEIGHT_M)]
    pub initial_height: f64,
    /// Pick poses sampled per step (the paper: 20).
    #[arg(long, default_value_t = 20)]
    pub pick_samples: usize,
    /// Place poses sampled per step (the paper: 10).
    #[arg(long, default_value_t = 10)]
    pub place_samples: usize,
    /// Lowest-energy samples the critic ranking drops [default: 2].
    #[arg(long)]
    pub drop_lowest: Option<usize>,
    /// Highest-energy samples the critic ranking drops [default: 3; 2 for bottles].
    #[arg(long)]
    pub drop_highest: Option<usize>,
    /// Radius (mm) of the observed collision check of the place samples: the first kept
    /// sample, in critic order, whose grasp cloud keeps this far from every point of the
    /// observed scene cloud is executed (else the one with the fewest points closer). 0
    /// executes the critic's first choice (docs/BENCHMARK.md, "Learned policy").
    #[arg(long, default_value_t = DEFAULT_COLLISION_RADIUS_MM)]
    pub collision_radius_mm: f64,
    /// Push the chosen place pose out of the observed scene cloud by translation, at most
    /// this far (mm): while grasp points come within 3 mm of scene points, step 0.5 mm along
    /// their summed repulsion. 0: no push-out.
    #[arg(long, default_value_t = DEFAULT_PUSH_OUT_MM)]
    pub push_out_mm: f64,
    /// Record the denoising trajectory every this many Langevin steps (for the MCAP logs).
    #[arg(long, default_value_t = 10)]
    pub record_every: usize,
    /// Execute the scripted oracle's pick instead of sampling one (evaluates the place models
    /// alone; the report marks the pick poses `scripted`).
    #[arg(long)]
    pub scripted_pick: bool,
    /// Arm mode: plan each pick for a Franka Panda beside the table and execute only a grasp
    /// the arm reaches without collision: `decoupled` (the best kept sample with a feasible
    /// trajectory) or `joint` (grasp and trajectory optimized together with the learned energy
    /// as a cost: the Diffusion-EDFs critic's, or an SE(3)-DiF run's pick model's;
    /// docs/MOTION.md). The executed motion is checked against the scene's true geometry and
    /// simulated (the arm as a rapier multibody under joint position control drives to the
    /// pre-grasp; any touch of the scene is `arm_contact`); the floating gripper then executes
    /// the grasp from where the arm stopped, the arm following it through the pick test (see
    /// --arm-through). Trained policies only (not with the oracle or --scripted-pick).
    #[arg(long, value_enum)]
    pub arm: Option<arm::ArmPlanner>,
    /// The arm's base on the table top, `X,Y,YAW` (metres, metres, degrees).
    #[arg(long, value_name = "X,Y,YAW", value_parser = arm::parse_base, default_value = "-0.6,0,0")]
    pub arm_base: [f64; 3],
    /// With `--arm joint`: keep each optimized grasp within this many millimetres of the sample
    /// it starts from (rotations at 0.2 m per radian: 10 mm is 2.9°). Unset, the learned
    /// energy alone decides how far the grasp moves (SE(3)-DiF's formulation).
    #[arg(long, value_name = "MM", value_parser = arm::parse_trust_mm)]
    pub arm_trust_mm: Option<f64>,
    /// With `--arm`: how far the simulated arm carries the hand. `pick`: it stays and follows
    /// the hand through the approach, the closing, the lift and the shake (a touch of the scene
    /// is `arm_contact`; the hand leaving the arm's reach, or the arm falling more than 2 cm
    /// behind it, is `joint_limit` with a joint at a limit, else `ik_infeasible`). `pregrasp`: it leaves at the pre-grasp and the floating gripper picks
    /// alone (the evaluator before the arm followed the pick).
    #[arg(long, value_enum, default_value_t = arm::ArmThrough::Pick)]
    pub arm_through: arm::ArmThrough,
    /// The policy to evaluate: `trained` (the models of --run, EDF or SE(3)-DiF as the run
    /// records), `se3dif` (the same for an SE(3)-DiF run, refused for an EDF one) or `oracle`
    /// (the scripted oracle, which reads the scene's ground truth; --run still gives the task
    /// and the cameras).
    #[arg(long, value_enum, default_value_t = PolicyKind::Trained, conflicts_with = "scripted_pick")]
    pub policy: PolicyKind,
    /// Continue the report already in the output directory: its episodes (made with the same
    /// settings) are kept instead of run again.
    #[arg(long)]
    pub resume: bool,
    /// Replace the report already in the output directory (without it, an existing report is
    /// kept and the evaluation refused; see --resume).
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// Write no MCAP logs.
    #[arg(long)]
    pub no_mcap: bool,
    /// Write no PNG renders.
    #[arg(long)]
    pub no_png: bool,
    /// No progress bar (one line per episode instead).
    #[arg(long)]
    pub quiet: bool,
}

impl EvalArgs {
    /// The defaults of the command line (what `edf eval` with no arguments does).
    pub fn defaults() -> Self {
        Self {
            task: None,
            scenario: "default".into(),
            episodes: 10,
            first_episode: 0,
            shard: None,
            run: None,
            out: None,
            seed: 0,
            schedule: "simulation".into(),
            langevin_steps: None,
            refine_steps: DEFAULT_REFINE_STEPS,
            initial_height: DEFAULT_INITIAL_HEIGHT_M,
            pick_samples: 20,
            place_samples: 10,
            drop_lowest: None,
            drop_highest: None,
            collision_radius_mm: DEFAULT_COLLISION_RADIUS_MM,
            push_out_mm: DEFAULT_PUSH_OUT_MM,
            record_every: 10,
            scripted_pick: false,
            policy: PolicyKind::Trained,
            arm: None,
            arm_base: [-0.6, 0.0, 0.0],
            arm_trust_mm: None,
            arm_through: arm::ArmThrough::Pick,
            resume: false,
            force: false,
            no_mcap: false,
            no_png: false,
            quiet: false,
        }
    }
}

/// Parses `--scenario`.
///
/// # Errors
/// An unknown name, with the valid ones.
pub fn parse_scenarios(s: &str) -> Result<Vec<Scenario>> {
    if s == "all" {
        return Ok(Scenario::ALL.to_vec());
    }
    let mut out: Vec<Scenario> = Vec::new();
    for name in s.split(',').map(str::trim) {
        let sc = name.parse::<Scenario>().map_err(|e| {
            anyhow::anyhow!(
                "--scenario: {e}, or `all` for the seven in turn (a comma list runs several)"
            )
        })?;
        if out.contains(&sc) {
            bail!("--scenario: {name} is listed twice");
        }
        out.push(sc);
    }
    Ok(out)
}

/// Parses `--schedule`.
///
/// # Errors
/// An unknown name, with the valid ones.
pub fn parse_schedule(s: &str) -> Result<SchedulePreset> {
    Ok(match s {
        "simulation" => SchedulePreset::Simulation,
        "real-server" => SchedulePreset::RealServer,
        "real-mug" => SchedulePreset::RealMugNotebook,
        "real-bowl" => SchedulePreset::RealBowlNotebook,
        "real-bottle" => SchedulePreset::RealBottleNotebook,
        other => bail!(
            "--schedule: unknown schedule {other:?} (expected simulation, real-server, \
             real-mug, real-bowl or real-bottle)"
        ),
    })
}

/// The sampler configuration of the arguments.
///
/// # Errors
/// An unknown schedule, or a configuration the sampler rejects (e.g. `--langevin-steps 0`).
pub fn sampler_config(args: &EvalArgs) -> Result<SamplerConfig> {
    let mut cfg = SamplerConfig::preset(parse_schedule(&args.schedule)?);
    if let Some(n) = args.langevin_steps {
        for stage in &mut cfg.stages {
            for p in &mut stage.pieces {
                p.steps = n;
            }
        }
    }
    if args.refine_steps > 0 {
        let last = cfg.stages.last_mut().expect("a preset has stages");
        let end = *last.pieces.last().expect("a stage has pieces");
        last.pieces
            .push(Piece::refinement(end.t_min, args.refine_steps, end.dtau));
    }
    if !(args.initial_height.is_finite() && (0.0..=2.0).contains(&args.initial_height)) {
        bail!(
            "--initial-height {}: expected a height above the table in metres, in [0, 2]",
            args.initial_height
        );
    }
    cfg.initial = InitialPoses::Fixed {
        pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, args.initial_height],
    };
    cfg.record_every = (!args.no_mcap).then_some(args.record_every);
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("sampler configuration: {e}"))?;
    Ok(cfg)
}

/// The repository root this binary was built from (for the shipped checkpoint when `edf`
/// runs outside the repository).
fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The shipped checkpoint of `task`, `SHIPPED_DIR/TASK-cpu`: under the current directory when
/// it has a `SHIPPED_DIR` (a checkout of the repository), else under the repository this
/// binary was built from.
pub fn shipped_run_dir(task: SimTask) -> PathBuf {
    let root = if Path::new(SHIPPED_DIR).exists() {
        PathBuf::new()
    } else {
        repo_root()
    };
    root.join(SHIPPED_DIR).join(format!("{}-cpu", task.name()))
}

/// The run to evaluate and the report directory.
fn resolve_dirs(args: &EvalArgs) -> Result<(RunDir, PathBuf, bool)> {
    match &args.run {
        Some(r) => {
            let run = RunDir::new(r);
            Ok((
                run.clone(),
                args.out.clone().unwrap_or_else(|| run.eval_dir()),
                false,
            ))
        }
        None => {
            let task = args.task.unwrap_or(SimTask::MugOnHanger);
            let name = format!("{}-cpu", task.name());
            let dir = shipped_run_dir(task);
            if !dir.join(crate::run::RUN_INFO).exists() {
                bail!(
                    "the shipped checkpoint {} is missing (it comes with the repository): \
                     restore it with `git checkout -- {SHIPPED_DIR}/{name}`, or train one with \
                     `cargo xtask train --task {task}` and evaluate it with `cargo xtask eval \
                     --run runs/{task}-cpu-s0`, or pass another run with --run",
                    dir.display()
                );
            }
            let base = if Path::new(SHIPPED_DIR).exists() {
                PathBuf::from("runs")
            } else {
                repo_root().join("runs")
            };
            let out = args
                .out
                .clone()
                .unwrap_or_else(|| base.join(format!("shipped-{name}")).join("eval"));
            Ok((RunDir::new(dir), out, true))
        }
    }
}

/// Loads the six models of `run`, each checked against the configuration the run's
/// description implies.
///
/// # Errors
/// A missing, corrupt or incompatible checkpoint; the message names the file and what to run.
pub fn load_models(run: &RunDir, info: &RunInfo) -> Result<Vec<(ModelId, LoadedModel)>> {
    ModelId::all()
        .into_iter()
        .map(|id| {
            let (cfg, _) = crate::train::model_configs(info, id, 0);
            let m = load_model(&run.model_dir(id), Some(&cfg)).with_context(|| {
                format!(
                    "loading the {id} model of {} ({} preset, task {})",
                    run.root().display(),
                    info.preset.name(),
                    info.task
                )
            })?;
            Ok((id, m))
        })
        .collect()
}

fn model(models: &[(ModelId, LoadedModel)], stage: Stage, role: Role) -> &LoadedModel {
    &models
        .iter()
        .find(|(id, _)| id.stage == stage && id.role == role)
        .expect("all six models are loaded")
        .1
}

/// The three models of `stage` among the six of [`load_models`], with the critic's time.
///
/// # Errors
/// A critic with no training time (its checkpoint names none).
pub fn stage_models(models: &[(ModelId, LoadedModel)], stage: Stage) -> Result<StageModels<'_>> {
    let critic = model(models, stage, Role::Critic);
    let critic_t = critic
        .manifest
        .train
        .time_intervals
        .first()
        .map(|iv| iv[0])
        .with_context(|| format!("{}: the critic has no training time", critic.dir.display()))?;
    Ok(StageModels {
        low: &model(models, stage, Role::Low).model,
        high: &model(models, stage, Role::High).model,
        critic: &critic.model,
        critic_t,
    })
}

/// Checks the sample counts, `--collision-radius-mm` and `--push-out-mm` against their limits
/// (the checks `edf eval` makes before reading the run).
///
/// # Errors
/// A value outside its range, naming the argument, the value and the range.
pub fn check_sampling_limits(args: &EvalArgs) -> Result<()> {
    for (what, n) in [
        ("--pick-samples", args.pick_samples),
        ("--place-samples", args.place_samples),
    ] {
        if n > MAX_SAMPLES {
            bail!("{what} {n}: at most {MAX_SAMPLES} samples per step");
        }
    }
    let r = args.collision_radius_mm;
    if !(r.is_finite() && (0.0..=MAX_COLLISION_RADIUS_MM).contains(&r)) {
        bail!(
            "--collision-radius-mm {r}: expected 0 (no check) to {MAX_COLLISION_RADIUS_MM} \
             millimetres"
        );
    }
    let push = args.push_out_mm;
    if !(push.is_finite() && (0.0..=MAX_PUSH_OUT_MM).contains(&push)) {
        bail!("--push-out-mm {push}: expected 0 (no push-out) to {MAX_PUSH_OUT_MM} millimetres");
    }
    Ok(())
}

/// The critic ranking of `args` for `task` (`--drop-lowest` default 2, `--drop-highest`
/// default 3, 2 for bottles), checked against the sample counts.
///
/// # Errors
/// A sample count too small for the ranking to keep a sample.
pub fn rank_config(args: &EvalArgs, task: SimTask) -> Result<RankConfig> {
    let rank = RankConfig {
        drop_lowest: args.drop_lowest.unwrap_or(2),
        drop_highest: args.drop_highest.unwrap_or(match task {
            SimTask::BottlesOnShelf => RankConfig::bottle().drop_highest,
            _ => RankConfig::default().drop_highest,
        }),
    };
    for (what, n) in [
        ("--pick-samples", args.pick_samples),
        ("--place-samples", args.place_samples),
    ] {
        if n < rank.drop_lowest + rank.drop_highest + 1 {
            bail!(
                "{what} {n}: the critic ranking drops the {} lowest and {} highest, so at least \
                 {} samples are needed (or lower --drop-lowest / --drop-highest)",
                rank.drop_lowest,
                rank.drop_highest,
                rank.drop_lowest + rank.drop_highest + 1
            );
        }
    }
    Ok(rank)
}

/// The trained policy `edf eval` runs with `args` over `models` (all six, from
/// [`load_models`]) of a run of `task`: the cascade of [`sampler_config`], the ranking of
/// [`rank_config`], the place collision check and push-out.
///
/// # Errors
/// As [`sampler_config`], [`check_sampling_limits`] and [`rank_config`]; a critic without a
/// training time.
pub fn build_policy<'a>(
    models: &'a [(ModelId, LoadedModel)],
    args: &EvalArgs,
    task: SimTask,
) -> Result<Policy<'a>> {
    check_sampling_limits(args)?;
    let rank = rank_config(args, task)?;
    let (r, push) = (args.collision_radius_mm, args.push_out_mm);
    Ok(Policy {
        pick: stage_models(models, Stage::Pick)?,
        place: stage_models(models, Stage::Place)?,
        sampler: Sampler::new(sampler_config(args)?)
            .map_err(|e| anyhow::anyhow!("sampler: {e}"))?,
        pick_samples: args.pick_samples,
        place_samples: args.place_samples,
        rank,
        place_collision_radius: (r > 0.0).then_some(r * 1e-3),
        place_push_out: (push > 0.0).then_some(push * 1e-3),
    })
}

/// The pick stage's grasp cloud (TCP frame, metres) of a run: the open Franka gripper rendered
/// by the grasp cameras at the run's camera resolution, exactly what `edf eval` observes for
/// every pick (`edf_sim::observe::Observation::grasp_cloud` without a held object).
///
/// # Errors
/// A gripper shape that cannot be rendered.
pub fn pick_grasp_cloud(info: &RunInfo) -> Result<edf_data::PointCloud> {
    let gripper = edf_sim::gripper::Gripper::franka();
    let cfg = info.demo_config();
    edf_sim::observe::grasp_cloud(&gripper, gripper.max_opening(), None, &cfg.grasp)
        .context("rendering the open gripper's grasp cloud")
}

/// The most poses `--pick-samples` and `--place-samples` may ask for per step (the paper
/// samples 20 and 10; each sample runs the whole Langevin cascade).
pub const MAX_SAMPLES: usize = 1000;

/// The evaluation episodes an index may name: [`episode_rng`] gives each index below 2³² its
/// own random stream (and eval seeds `10 000 + index` stay far from the end of `u64`).
pub const MAX_EPISODE_INDEX: u64 = (1 << 32) - 1;

/// Checks `--first-episode` and `--episodes`: at least one episode, and every index
/// `first..first + episodes` at most [`MAX_EPISODE_INDEX`].
///
/// # Errors
/// An empty or out-of-range range, naming both arguments and the limit.
pub fn check_episode_range(first: u64, episodes: u64) -> Result<()> {
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    match first.checked_add(episodes - 1) {
        Some(last) if last <= MAX_EPISODE_INDEX => Ok(()),
        _ => bail!(
            "--first-episode {first} --episodes {episodes}: the last episode index would pass \
             {MAX_EPISODE_INDEX} (2^32 - 1, the indices with their own random stream)"
        ),
    }
}

/// The ChaCha8 stream of one episode: `seed`, stream = scenario id × 2³² + index (the
/// scenario's stable [`Scenario::id`], never its position in [`Scenario::ALL`]; indices up to
/// [`MAX_EPISODE_INDEX`], see [`check_episode_range`]).
pub fn episode_rng(seed: u64, scenario: Scenario, index: u64) -> ChaCha8Rng {
    let s = scenario.id();
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream((s << 32) | (index & 0xFFFF_FFFF));
    r
}

/// The episodes of the report in `dir` by scenario, for `--resume`; empty when there is none.
///
/// # Errors
/// A report that does not parse, or one made with other settings (only the episode range,
/// the shard, the thread count and the machine may differ).
fn previous_episodes(
    dir: &Path,
    settings: &EvalSettings,
) -> Result<BTreeMap<String, Vec<episode::EpisodeRecord>>> {
    let p = dir.join(report::REPORT_JSON);
    let Ok(bytes) = std::fs::read(&p) else {
        return Ok(BTreeMap::new());
    };
    let prev: Report = serde_json::from_slice(&bytes).with_context(|| {
        format!(
            "{}: not a report of this version (delete it, or run without --resume)",
            p.display()
        )
    })?;
    let comparable = |s: &EvalSettings| EvalSettings {
        episodes: 0,
        first_episode: 0,
        shard: None,
        threads: 0,
        hardware: String::new(),
        ..s.clone()
    };
    if comparable(&prev.settings) != comparable(settings) {
        bail!(
            "--resume: {} was made with other settings (run, schedule, start height, samples, \
             ranking, collision check, seed or cameras differ); choose another --out or run \
             without --resume",
            p.display()
        );
    }
    Ok(prev
        .scenarios
        .iter()
        .map(|s| s.scenario.clone())
        .zip(prev.episodes)
        .collect())
}

/// A trained policy as the episode runs it: with its picks planned for `arm` in arm mode
/// (`--arm`), behind the oracle's picks with `--scripted-pick` (the two are refused together),
/// or as it is.
fn planned<'a, P: arm::ArmPlannable + 'a>(
    inner: P,
    arm: Option<(&'a edf_motion::Arm, arm::ArmPlanner, arm::ArmThrough)>,
    config: &'a edf_motion::PlanConfig,
    scripted_pick: bool,
    spec: &EpisodeSpec,
) -> Box<dyn edf_sim::eval::Policy<Record = Decided> + 'a> {
    match arm {
        Some((arm, planner, through)) => Box::new(arm::ArmPlanned {
            inner,
            arm,
            planner,
            config,
            through,
        }),
        None => ScriptedPick::boxed_if(scripted_pick, spec, inner),
    }
}

/// Runs `edf eval`: [`evaluate`], then the report's table on stdout.
///
/// # Errors
/// As [`evaluate`].
pub fn run(args: &EvalArgs) -> Result<()> {
    let (report, _) = evaluate(args)?;
    print!("{}", report.markdown());
    Ok(())
}

/// The checks `edf eval` makes of its arguments before reading anything: the scenarios, the
/// sampler settings, the episode range, the sampling limits and the arm options.
///
/// # Errors
/// The first bad argument, named, with what was expected.
pub fn check_args(args: &EvalArgs) -> Result<()> {
    parse_scenarios(&args.scenario)?;
    sampler_config(args)?;
    check_episode_range(args.first_episode, args.episodes)?;
    check_sampling_limits(args)?;
    check_arm(args)
}

fn check_arm(args: &EvalArgs) -> Result<()> {
    if args.arm_trust_mm.is_some() && args.arm != Some(arm::ArmPlanner::Joint) {
        bail!("--arm-trust-mm bounds the joint planner's grasps; it needs --arm joint");
    }
    if args.arm_through != arm::ArmThrough::Pick && args.arm.is_none() {
        bail!("--arm-through says how far the simulated arm carries the hand; it needs --arm");
    }
    Ok(())
}

/// Evaluates as `edf eval` does (progress on stderr) and returns the report written, with the
/// folder it is in (`--out`, or its default).
///
/// # Errors
/// Unknown task, scenario or schedule; a run of another task; a missing, corrupt or
/// incompatible checkpoint; a report directory inside `fixtures/`; model, sampler or evaluator
/// failures; I/O. Each message says what is wrong and what to run instead.
pub fn evaluate(args: &EvalArgs) -> Result<(Report, PathBuf)> {
    let scenarios = parse_scenarios(&args.scenario)?;
    let sampler_cfg = sampler_config(args)?;
    check_episode_range(args.first_episode, args.episodes)?;
    check_sampling_limits(args)?;
    check_arm(args)?;
    let (r, push) = (args.collision_radius_mm, args.push_out_mm);
    let (run, out, shipped) = resolve_dirs(args)?;
    let info = run.read_info()?;
    if let Some(t) = args.task
        && t != info.task
    {
        bail!(
            "--task {t}: the run {} was trained for {} (evaluate it without --task, or train \
             {t} with `cargo xtask train --task {t}` and pass that run with --run)",
            run.root().display(),
            info.task
        );
    }
    let task = info.task;
    crate::run::refuse_protected("--out", &out)?;
    // Which models the policy samples with: the run's kind decides what `trained` loads.
    let se3dif = match (args.policy, info.model) {
        (PolicyKind::Se3dif, ModelKind::Edf) => bail!(
            "--policy se3dif: the run {} holds the EDF models; train SE(3)-DiF models with \
             `edf train --model se3dif` and pass that run with --run",
            run.root().display()
        ),
        (PolicyKind::Trained | PolicyKind::Se3dif, ModelKind::Se3dif) => true,
        _ => false,
    };
    if info.model == ModelKind::Se3dif {
        for (flag, given) in [
            ("--drop-lowest", args.drop_lowest.is_some()),
            ("--drop-highest", args.drop_highest.is_some()),
        ] {
            if given && se3dif {
                bail!(
                    "{flag}: the SE(3)-DiF policy has no critic ranking (it executes the \
                     lowest-energy sample); drop the argument"
                );
            }
        }
    }
    let rank = if info.model == ModelKind::Se3dif {
        for (what, n) in [
            ("--pick-samples", args.pick_samples),
            ("--place-samples", args.place_samples),
        ] {
            if n == 0 {
                bail!("{what} 0: at least one sample is needed");
            }
        }
        RankConfig {
            drop_lowest: 0,
            drop_highest: 0,
        }
    } else {
        rank_config(args, task)?
    };
    let models = if info.model == ModelKind::Edf {
        load_models(&run, &info)?
    } else {
        Vec::new()
    };
    let dif = if se3dif {
        Some(se3dif::Se3DifModels::load(
            &run,
            &info,
            se3dif::langevin_config(args.langevin_steps),
            args.pick_samples,
            args.place_samples,
        )?)
    } else {
        None
    };
    let (langevin_steps, policy) = if info.model == ModelKind::Edf {
        (
            sampler_cfg.total_steps(),
            Some(build_policy(&models, args, task)?),
        )
    } else {
        let c = se3dif::langevin_config(args.langevin_steps);
        (c.annealed_steps + c.final_steps, None)
    };
    // The SE(3)-DiF policy has no collision check and no push-out.
    let (r, push) = if info.model == ModelKind::Edf {
        (r, push)
    } else {
        (0.0, 0.0)
    };
    let evaluator = Evaluator::new(task, EvalParams::default());
    // Observed exactly as the run's demonstrations (camera resolution included).
    let demo = info.demo_config();
    let observer = Observer::new(task, &demo.scene, &demo.grasp);
    let settings = EvalSettings {
        task: task.name().into(),
        run: run.root().display().to_string(),
        preset: info.preset.name().into(),
        score_steps: info.score_steps,
        place_steps: info.place_steps,
        place_width: info.place_width,
        place_scale_augment: info.place_scale_augment,
        ema: info.ema,
        critic_steps: info.critic_steps,
        schedule: args.schedule.clone(),
        langevin_steps,
        initial_height_m: args.initial_height,
        pick_samples: args.pick_samples,
        place_samples: args.place_samples,
        drop_lowest: rank.drop_lowest,
        drop_highest: rank.drop_highest,
        collision_radius_mm: r,
        push_out_mm: push,
        seed: args.seed,
        first_episode: args.first_episode,
        episodes: args.episodes,
        shard: args.shard,
        threads: rayon::current_num_threads(),
        scripted_pick: args.scripted_pick,
        policy: if se3dif {
            PolicyKind::Se3dif.name().into()
        } else {
            args.policy.name().into()
        },
        segmentation: if se3dif { info.segmentation } else { None },
        arm: args.arm.map(|p| {
            format!(
                "{} base {},{},{}{}{}",
                p.name(),
                args.arm_base[0],
                args.arm_base[1],
                args.arm_base[2],
                args.arm_trust_mm
                    .map_or_else(String::new, |mm| format!(" trust {mm} mm")),
                // Reports from before the arm followed the pick carry no suffix: they resume
                // with `--arm-through pregrasp`.
                match args.arm_through {
                    arm::ArmThrough::Pick => " through the pick",
                    arm::ArmThrough::Pregrasp => "",
                }
            )
        }),
        camera: info.camera,
        hardware: report::hardware(),
    };
    if args.arm.is_some() && (args.policy == PolicyKind::Oracle || args.scripted_pick) {
        bail!(
            "--arm plans a trained policy's picks (Diffusion-EDFs or SE(3)-DiF); it cannot run \
             with --policy {} {}",
            settings.policy,
            if args.scripted_pick {
                "and --scripted-pick"
            } else {
                ""
            }
        );
    }
    let arm_model = args
        .arm
        .map(|_| edf_motion::Arm::panda().with_base(arm::base_pose(args.arm_base)));
    let arm_config = edf_motion::PlanConfig {
        joint_trust_radius: args.arm_trust_mm.map(|mm| 1e-3 * mm),
        ..edf_motion::PlanConfig::default()
    };
    let report_dir = out;
    let held = settings.episodes_held();
    eprintln!(
        "evaluating {} ({}{}) on {task}, {} × {held} episodes{}, schedule {} ({langevin_steps} \
         Langevin steps per pick or place); report in {}",
        run.root().display(),
        info.preset.name(),
        if shipped { ", shipped checkpoint" } else { "" },
        scenarios.len(),
        match args.shard {
            Some(sh) => format!(
                " (shard {sh} of episodes {}..{})",
                args.first_episode,
                args.first_episode + args.episodes
            ),
            None => String::new(),
        },
        args.schedule,
        report_dir.display()
    );
    if let Some(sh) = args.shard
        && held == 0
    {
        eprintln!(
            "--shard {sh}: no position of the {} episodes of the range is ≡ {} mod {}, so this \
             shard has none; its report is complete and empty",
            args.episodes,
            sh.index(),
            sh.count()
        );
    }
    if !args.resume && !args.force && report_dir.join(report::REPORT_JSON).exists() {
        bail!(
            "--out {}: {} already holds a report; pass --resume to continue it, --force to \
             replace it, or choose another --out",
            report_dir.display(),
            report_dir.join(report::REPORT_JSON).display()
        );
    }
    let previous = if args.resume {
        previous_episodes(&report_dir, &settings)?
    } else {
        BTreeMap::new()
    };
    // A scenario whose episodes cannot exist here (the mesh scenario without its asset, or for
    // a task with no mesh asset) is skipped with the reason; the report has no row for it.
    let scenarios: Vec<Scenario> = scenarios
        .into_iter()
        .filter(|&sc| match edf_sim::spec::check_available(task, sc) {
            Ok(()) => true,
            Err(e) => {
                eprintln!("{task} {sc}: skipped: {e}");
                false
            }
        })
        .collect();
    // At most 7 scenarios × 2^32 episodes (check_episode_range): no overflow.
    let total = scenarios.len() as u64 * held;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template("eval [{bar:30}] {pos}/{len} {elapsed} eta {eta} {msg}")
            .expect("valid progress template")
            .progress_chars("=> "),
    );
    let start = Instant::now();
    let mut per_scenario = Vec::new();
    for &scenario in &scenarios {
        let dir = report_dir.join(scenario.name());
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let ctx = EpisodeContext {
            evaluator: &evaluator,
            observer: observer.clone(),
            log_preprocess: match &policy {
                Some(p) => p.pick.low.config().preprocess.clone(),
                // The clouds of the logs as the EDF models of the run's preset would see them.
                None => {
                    edf_model::ModelConfig::preset(
                        info.preset.preset(),
                        Stage::Pick,
                        edf_model::Resolution::Low,
                    )
                    .preprocess
                }
            },
            out_dir: Some(dir),
            png: !args.no_png,
            mcap: !args.no_mcap,
            png_size: (480, 360),
            arm: arm_model.as_ref(),
        };
        per_scenario.push((scenario.name().to_owned(), Vec::new()));
        for index in settings.episode_indices() {
            if let Some(rec) = previous
                .get(scenario.name())
                .and_then(|v| v.iter().find(|r| r.result.index == index))
            {
                per_scenario
                    .last_mut()
                    .expect("pushed above")
                    .1
                    .push(rec.clone());
                bar.inc(1);
                continue;
            }
            let id = EpisodeId::try_new(task, scenario, Split::Eval, index)?;
            let spec = EpisodeSpec::generate(id)
                .with_context(|| format!("{task} {scenario} episode {index}: the scene spec"))?;
            let rng = || episode_rng(args.seed, scenario, index);
            let mut episode_policy: Box<dyn edf_sim::eval::Policy<Record = Decided>> =
                match (args.policy, &policy, &dif) {
                    (PolicyKind::Oracle, _, _) => Box::new(Oracle::for_episode(&spec)),
                    (_, Some(policy), _) => planned(
                        Trained { policy, rng: rng() },
                        arm_model
                            .as_ref()
                            .zip(args.arm)
                            .map(|(m, p)| (m, p, args.arm_through)),
                        &arm_config,
                        args.scripted_pick,
                        &spec,
                    ),
                    (_, None, Some(models)) => planned(
                        Se3DifPolicy { models, rng: rng() },
                        arm_model
                            .as_ref()
                            .zip(args.arm)
                            .map(|(m, p)| (m, p, args.arm_through)),
                        &arm_config,
                        args.scripted_pick,
                        &spec,
                    ),
                    (_, None, None) => unreachable!("a non-oracle policy has its models"),
                };
            let rec = run_episode(&ctx, &spec, episode_policy.as_mut())
                .with_context(|| format!("{task} {scenario} episode {index}"))?;
            let r = &rec.result;
            let line = format!(
                "{scenario} #{index}: {}{} (sampling {:.1} s, physics {:.1} s)",
                if r.success {
                    "success"
                } else {
                    r.failure.as_deref().unwrap_or("failure")
                },
                r.failure_account
                    .as_deref()
                    .map_or_else(String::new, |a| format!(": {a}")),
                r.sampling_s,
                r.simulation_s
            );
            if args.quiet {
                eprintln!("{line}");
            } else {
                bar.set_message(line);
            }
            bar.inc(1);
            per_scenario.last_mut().expect("pushed above").1.push(rec);
            // The report so far, so an interrupted evaluation keeps its results.
            Report::new(settings.clone(), per_scenario.clone()).write(&report_dir)?;
        }
    }
    bar.finish_and_clear();
    let report = Report::new(settings, per_scenario);
    report.write(&report_dir)?;
    eprintln!(
        "done in {:.1} min: {}",
        start.elapsed().as_secs_f64() / 60.0,
        report_dir.join(report::REPORT_MD).display()
    );
    Ok((report, report_dir))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        eval: EvalArgs,
    }

    fn d_initial() -> InitialPoses {
        sampler_config(&EvalArgs::defaults()).unwrap().initial
    }

    #[test]
    fn defaults_are_the_command_lines() {
        let parsed = Cli::try_parse_from(["edf"]).unwrap().eval;
        assert_eq!(format!("{parsed:?}"), format!("{:?}", EvalArgs::defaults()));
        let a = Cli::try_parse_from(["edf", "--scenario", "all", "--langevin-steps", "3"])
            .unwrap()
            .eval;
        assert_eq!(parse_scenarios(&a.scenario).unwrap().len(), 7);
        assert_eq!(
            parse_scenarios("default, combined").unwrap(),
            vec![Scenario::Default, Scenario::Combined]
        );
        assert!(parse_scenarios("default,default").is_err());
        assert!(parse_scenarios("default,nope").is_err());
        // The samples start 0.3 m above the table, identity rotation.
        assert_eq!(
            d_initial(),
            InitialPoses::Fixed {
                pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3]
            }
        );
        let mut high = EvalArgs::defaults();
        high.initial_height = f64::NAN;
        assert!(sampler_config(&high).is_err());
        let cfg = sampler_config(&a).unwrap();
        assert_eq!(cfg.total_steps(), 12);
        assert_eq!(cfg.record_every, Some(10));
        // The default schedule is the one the models are trained on: the low-resolution
        // stage spans the low model's training times, the high one the high model's.
        let d = sampler_config(&EvalArgs::defaults()).unwrap();
        let span = |s: &edf_sampler::StageSchedule| {
            let t = s.times();
            (
                t.iter().copied().fold(0.0, f64::max),
                t.iter().copied().fold(1.0, f64::min),
            )
        };
        for (stage, res) in d
            .stages
            .iter()
            .zip([edf_model::Resolution::Low, edf_model::Resolution::High])
        {
            let tc = edf_model::TrainConfig::sim(res, 1, 0);
            let hi = tc.time_intervals.iter().map(|iv| iv[0]).fold(0.0, f64::max);
            let lo = tc.time_intervals.iter().map(|iv| iv[1]).fold(1.0, f64::min);
            let (smax, smin) = span(stage);
            assert!(
                (smax - hi).abs() < 1e-12 && (smin - lo).abs() < 1e-12,
                "{smax} {smin} vs {hi} {lo}"
            );
        }
        // `--refine-steps N` appends N noise-free steps at the high stage's last time.
        let mut plain = EvalArgs::defaults();
        plain.refine_steps = 0;
        let p = sampler_config(&plain).unwrap();
        let mut tail = plain.clone();
        tail.refine_steps = 7;
        let t = sampler_config(&tail).unwrap();
        let last = t.stages[1].pieces.last().unwrap();
        let before = *p.stages[1].pieces.last().unwrap();
        assert_eq!(t.total_steps(), p.total_steps() + 7);
        assert_eq!(
            (
                last.steps,
                last.temperature,
                last.t_max,
                last.t_min,
                last.dtau
            ),
            (7, 0.0, before.t_min, before.t_min, before.dtau)
        );
        // `--shard I/N`: the error names the argument, the value and what was expected.
        let a = Cli::try_parse_from(["edf", "--shard", "1/3"]).unwrap().eval;
        assert_eq!(a.shard, Some(Shard::new(1, 3).unwrap()));
        for (bad, why) in [
            ("3/2", "below the count"),
            ("2/2", "below the count"),
            ("0/0", "at least 1"),
            ("1", "no `/`"),
            ("one/2", "not a non-negative integer"),
            ("1/x", "not a non-negative integer"),
        ] {
            let e = Cli::try_parse_from(["edf", "--shard", bad])
                .err()
                .unwrap_or_else(|| panic!("--shard {bad} parsed"))
                .to_string();
            assert!(
                e.contains("--shard") && e.contains(bad) && e.contains(why) && e.contains("I/N"),
                "{bad}: {e}"
            );
        }
        assert!(parse_schedule("fast").is_err());
        assert_ne!(
            format!("{:?}", episode_rng(0, Scenario::Default, 1).get_stream()),
            format!("{:?}", episode_rng(0, Scenario::Combined, 1).get_stream())
        );
    }
}
