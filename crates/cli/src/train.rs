//! `edf train`: the demonstration dataset and the six models of a task.
//!
//! 1. The dataset (`RUN/dataset/demos.mcap`): `--demos` episodes of the task's default
//!    scenario, demo split, each step scripted and kept only when it passes the physics
//!    evaluator (`edf_sim::demo::episode_demos`). Generated when missing, checked when present.
//! 2. The models: for each stage (pick, place) the low-resolution and high-resolution score
//!    models and the energy critic, with [`TrainConfig::sim`] / [`TrainConfig::critic`], the
//!    run's learning rate (`--lr`, default [`default_lr`]) and a seed derived from the run's seed
//!    and the model's name. `--jobs` models train at once (score models first), each in its own
//!    rayon pool; with one job they run in the order of [`ModelId::all`]. A progress bar per
//!    model; a checkpoint every `--checkpoint-every` steps, with the loss history
//!    (`metrics.jsonl`) and the loss curve (`loss.png`) beside it.
//!
//! An interrupted run resumes: a model whose checkpoint is complete is skipped, a partial one
//! continues from its last checkpoint (training is deterministic per step, so the result equals
//! an uninterrupted run's). A run directory only ever continues the run it was created for:
//! other settings are refused with a message.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use edf_data::{Dataset, DatasetMeta};
use edf_model::train::{MANIFEST, TrainEvent};
use edf_model::{LrSchedule, ModelConfig, TimeSampling, TrainConfig, Trainer, TrainingExample};
use edf_sim::demo::episode_demos;
use edf_sim::gripper::Gripper;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task as SimTask};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use crate::checkpoint::read_manifest;
use crate::plot::loss_curves;
use crate::progress::{say, say_trained};
use crate::run::{ModelId, ModelKind, PresetName, Role, RunDir, RunInfo, Stage};
use edf_data::atomic::write_file;

/// Arguments of `edf train`.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// The benchmark task: mug-on-hanger, bowls-on-dishes or bottles-on-shelf.
    #[arg(long, default_value = "mug-on-hanger")]
    pub task: SimTask,
    /// Model sizes: `cpu` (sized for a 2-core machine) or `reference` (the paper's).
    #[arg(long, default_value = "cpu")]
    pub preset: PresetName,
    /// The run directory [default: runs/TASK-PRESET-sSEED].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of every random choice of the run.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Demonstration episodes to generate (the paper's simulation uses 10).
    #[arg(long)]
    pub demos: Option<u64>,
    /// Optimizer steps of each pick score model [default: the preset's, see `default_steps`;
    /// with `--model se3dif` the pick model's, 2010].
    #[arg(long)]
    pub steps: Option<u64>,
    /// Optimizer steps of each place score model [default: `--steps` when given, else the
    /// preset's, see `default_place_steps`].
    #[arg(long)]
    pub place_steps: Option<u64>,
    /// Width multiplier of the place score models (place-low, place-high) over the preset's
    /// widths: features, embeddings, radial MLPs, time and length encodings [default: the
    /// preset's, see `default_place_width`].
    #[arg(long)]
    pub place_width: Option<usize>,
    /// Scale augmentation of the place score models: `LO,HI` draws one factor per step
    /// log-uniformly in [LO, HI] and trains on the demonstration scaled by it (clouds before
    /// the voxel filter and target translations; not in the reference) [default: none].
    #[arg(long, value_delimiter = ',')]
    pub place_scale_augment: Option<Vec<f64>>,
    /// Keep an exponential moving average of every model's parameters with this decay (for
    /// example 0.99) and run the trained models on it; not in the reference [default: none].
    #[arg(long)]
    pub ema: Option<f64>,
    /// Optimizer steps of each critic [default: half the pick score models' steps].
    #[arg(long)]
    pub critic_steps: Option<u64>,
    /// Train only these models (comma-separated, e.g. `pick-low,place-low`); lets several
    /// processes share the models of one run.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Models trained at the same time, each on its own share of the CPU threads [default:
    /// the number of CPU cores, at most the number of models].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Adam learning rate of every model [default: the preset's, see `default_lr`]; with
    /// `--model se3dif` the feature net's and energy head's, the encoders' half of it
    /// [default: 1e-3].
    #[arg(long)]
    pub lr: Option<f64>,
    /// Diffusion origins (noisy poses) per time interval in each pick score model's step, and
    /// in each place score model's unless `--place-origins` is given [default: the preset's,
    /// see `default_origins`]; with `--model se3dif` the noisy poses per step [default: the
    /// preset's, 64 for cpu, 200 for reference].
    #[arg(long)]
    pub origins: Option<usize>,
    /// Diffusion origins per time interval in each place score model's step [default: the
    /// pick models', `--origins`]. 100 for the cpu preset's mug place models placed two more
    /// of the 150 episodes of the precision issue's three scenarios and eleven fewer of the 150
    /// of the three harder ones, for 1.6 times the place step (docs/BENCHMARK.md, "More
    /// diffusion origins for the place models"); only a value given here is stored in
    /// `run.json`.
    #[arg(long)]
    pub place_origins: Option<usize>,
    /// Write a checkpoint every this many steps (and at the end).
    #[arg(long, default_value_t = 25)]
    pub checkpoint_every: u64,
    /// Camera resolution WIDTHxHEIGHT of the simulated cameras (demonstrations and, later,
    /// evaluation observations).
    #[arg(long, value_parser = parse_camera)]
    pub camera: Option<[usize; 2]>,
    /// No progress bars (one line per checkpoint instead).
    #[arg(long)]
    pub quiet: bool,
    /// The models to train: `edf` (the six Diffusion-EDFs models) or `se3dif` (the
    /// SE(3)-DiffusionFields baseline's pick and place models, docs/SE3DIF.md).
    #[arg(long, value_enum, default_value_t = ModelKind::Edf)]
    pub model: ModelKind,
    /// `--model se3dif` only: `on` shows the models only the target object's points (the
    /// clouds' object labels), `off` the whole scene [default: on].
    #[arg(long, value_enum)]
    pub segmentation: Option<OnOff>,
}

/// A switch on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OnOff {
    /// On.
    On,
    /// Off.
    Off,
}

impl OnOff {
    /// Whether it is on.
    pub fn is_on(self) -> bool {
        self == OnOff::On
    }
}

fn parse_camera(s: &str) -> Result<[usize; 2]> {
    let bad = || anyhow::anyhow!("expected WIDTHxHEIGHT in pixels, e.g. 320x240, got {s:?}");
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    let (w, h): (usize, usize) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
    crate::run::check_camera([w, h])?;
    Ok([w, h])
}

/// Arguments of `edf export`.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// The trained run directory.
    #[arg(long)]
    pub run: PathBuf,
    /// Where to write the parameter-only copy (outside the run).
    #[arg(long)]
    pub out: PathBuf,
    /// Allow an `--out` inside the repository's fixtures/ (replacing the shipped checkpoint).
    #[arg(long)]
    pub force: bool,
}

/// Steps per score model when `--steps` is not given: the reference simulation schedule
/// (10 demonstrations × 201 epochs, docs/METHOD.md §5) for the reference preset; for the cpu preset
/// the count that fits the time budget of docs/PERFORMANCE.md.
pub fn default_steps(preset: PresetName) -> u64 {
    match preset {
        PresetName::Reference => 2010,
        PresetName::Cpu => 500,
    }
}

/// Steps per place score model when neither `--place-steps` nor `--steps` is given: the same
/// as the pick models' ([`default_steps`]). A cpu-preset checkpoint with 1000 place steps
/// placed more on the reported default and unseen-distractor episodes but fewer with unseen
/// mug instances (docs/BENCHMARK.md, "Diagnosis of the place stage"), so the default stays at
/// the pick models' count.
pub fn default_place_steps(preset: PresetName) -> u64 {
    default_steps(preset)
}

/// Width multiplier of the place score models when `--place-width` is not given: 1, the
/// preset's own widths.
pub fn default_place_width(_preset: PresetName) -> usize {
    1
}

/// Adam learning rate when `--lr` is not given: the reference's for the reference preset; for
/// the cpu preset the rate chosen by measurement for its shorter schedule (docs/PERFORMANCE.md).
pub fn default_lr(preset: PresetName) -> f64 {
    match preset {
        PresetName::Reference => crate::run::reference_lr(),
        PresetName::Cpu => 5e-3,
    }
}

/// The most diffusion origins per time interval `--origins` accepts.
pub const MAX_ORIGINS: usize = 1000;

/// Diffusion origins per time interval of the pick score models when `--origins` is not
/// given: the reference's 10 for the reference preset; 40 for the cpu preset, whose short
/// schedule gets four times the noisy
/// poses per encoded scene for about 40 % more time per place step and less per pick step (the
/// encoders' passes are most of a step; docs/PERFORMANCE.md, "Training recipe of the cpu
/// preset").
pub fn default_origins(preset: PresetName) -> usize {
    match preset {
        PresetName::Reference => 10,
        PresetName::Cpu => 40,
    }
}

/// Training-time dropout `(alpha_drop, proj_drop)`: the reference's 0.1 and 0.1 for the
/// reference preset; none for the cpu preset, whose short schedule gave a 7 % higher held-out
/// loss with dropout (docs/PERFORMANCE.md, "Dropout in the cpu preset").
pub fn default_dropout(preset: PresetName) -> (f64, f64) {
    match preset {
        PresetName::Reference => (0.1, 0.1),
        PresetName::Cpu => (0.0, 0.0),
    }
}

/// The model and training configurations of one model of a run.
pub fn model_configs(
    info: &RunInfo,
    id: ModelId,
    checkpoint_every: u64,
) -> (ModelConfig, TrainConfig) {
    let task = id.stage;
    let preset = info.preset.preset();
    let seed = model_seed(info.seed, id);
    let (m, mut t) = match id.role.resolution() {
        Some(res) => (
            ModelConfig::preset_widened(preset, task, res, info.width_of(task)),
            TrainConfig::sim(res, info.steps_of(task), seed),
        ),
        None => (
            ModelConfig::critic_preset(preset, task),
            TrainConfig::critic(info.critic_steps, seed),
        ),
    };
    t.checkpoint_every = checkpoint_every;
    t.adam.lr = info.lr;
    t.ema_decay = info.ema;
    (t.alpha_drop, t.proj_drop) = default_dropout(info.preset);
    if id.role.resolution().is_some() {
        t.contact_radius_m = sim_contact_radius_m(info.task, id.stage);
        t.n_origins = info.origins_of(id.stage);
        if id.stage == Stage::Place {
            t.scale_augment = info.place_scale_augment;
        }
    } else {
        t.contact_radius_m = critic_contact_radius_m(info.task, id.stage);
    }
    (t.lr_schedule, t.time_sampling) = default_schedule(info.preset, id.role);
    (m, t)
}

/// Contact radius of the diffusion origins in metres (docs/METHOD.md §2.4): the reference's
/// simulation values (docs/METHOD.md §2.4, §4), pick 5 cm, place 3 cm for the mug, 5 cm for the bottle;
/// the bowl, which has no simulated reference, places with the mug's 3 cm.
pub fn sim_contact_radius_m(task: SimTask, stage: Stage) -> f64 {
    match (stage, task) {
        (Stage::Pick, _) | (Stage::Place, SimTask::BottlesOnShelf) => 0.05,
        (Stage::Place, SimTask::MugOnHanger | SimTask::BowlsOnDishes) => 0.03,
    }
}

/// Contact radius of a critic's diffusion origins in metres: the reference's 2 cm
/// (docs/METHOD.md §2.9), except for bowl picks. The open gripper of a bowl pick straddles a
/// 5 mm rim wall with its fingers 80 mm apart, so its nearest point sits 1.5–2.7 cm from the
/// scene cloud and a 2 cm radius finds no contact in some demonstrations; the bowl pick
/// critic takes the score models' 5 cm.
pub fn critic_contact_radius_m(task: SimTask, stage: Stage) -> f64 {
    match (stage, task) {
        (Stage::Pick, SimTask::BowlsOnDishes) => 0.05,
        _ => TrainConfig::critic(1, 0).contact_radius_m,
    }
}

/// The learning-rate schedule and the draw of diffusion times of a score model. The
/// reference preset keeps the reference's constant rate and uniform times. The cpu preset's
/// 500 steps at 5e-3 warm up over 25 steps and decay to 5 % of the rate on a half cosine, so
/// the last steps refine the weights rather than jitter at the full rate; its high-resolution
/// models draw their times log-uniformly, with the density the sampler's log-spaced schedule
/// visits them (docs/PERFORMANCE.md, "Training recipe").
pub fn default_schedule(preset: PresetName, role: Role) -> (LrSchedule, TimeSampling) {
    match preset {
        PresetName::Reference => (LrSchedule::Constant, TimeSampling::Uniform),
        PresetName::Cpu => (
            LrSchedule::WarmupCosine {
                warmup: 25,
                final_ratio: 0.05,
            },
            if role == Role::High {
                TimeSampling::LogUniform
            } else {
                TimeSampling::Uniform
            },
        ),
    }
}

/// A model's training seed: the run's seed mixed with the model's name (FNV-1a), so models
/// never share random streams.
pub fn model_seed(seed: u64, id: ModelId) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for b in id.name().bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .expect("valid progress template")
        .progress_chars("=> ")
}

/// Runs `edf train`.
///
/// # Errors
/// Bad arguments, a run directory created with other settings, a corrupt dataset or
/// checkpoint, a failing training step (non-finite loss), or I/O failure; each message names
/// the file or argument.
pub fn run(args: &TrainArgs) -> Result<()> {
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!(
            "{}-{}-s{}",
            args.task.name(),
            args.preset.name(),
            args.seed
        ))
    });
    crate::run::refuse_protected("--out", &out)?;
    if args.checkpoint_every == 0 {
        bail!("--checkpoint-every 0: expected a step interval of at least 1");
    }
    check_model_args(args)?;
    let run = RunDir::new(&out);
    let info = resolve_info(&run, args)?;
    if info.model == ModelKind::Se3dif {
        eprintln!(
            "run {}: SE(3)-DiF, {} {} preset, seed {}, {} demos, {} pick / {} place steps, \
             segmentation {}",
            out.display(),
            info.task.name(),
            info.preset.name(),
            info.seed,
            info.demos,
            info.score_steps,
            info.steps_of(Stage::Place),
            if info.segmentation.unwrap_or(false) {
                "on"
            } else {
                "off"
            }
        );
        let dataset = ensure_dataset(&run, &info, args.quiet)?;
        let total = Instant::now();
        crate::se3dif::train_all(&run, &info, &dataset, args.checkpoint_every, args.quiet)?;
        eprintln!(
            "done in {:.1} min: evaluate with `cargo xtask eval --run {}`",
            total.elapsed().as_secs_f64() / 60.0,
            out.display()
        );
        return Ok(());
    }
    let only = parse_models("--only", &args.only)?;
    eprintln!(
        "run {}: {} {} preset, seed {}, {} demos, {} pick / {} place score and {} critic steps",
        out.display(),
        info.task.name(),
        info.preset.name(),
        info.seed,
        info.demos,
        info.score_steps,
        info.steps_of(Stage::Place),
        info.critic_steps
    );
    let dataset = ensure_dataset(&run, &info, args.quiet)?;
    let total = Instant::now();
    train_all(&run, &info, only, &dataset, args, None)?;
    eprintln!(
        "done in {:.1} min: evaluate with `cargo xtask eval --run {}`",
        total.elapsed().as_secs_f64() / 60.0,
        out.display()
    );
    Ok(())
}

/// Called after every optimizer step of a model with the model, the steps it has done, its
/// step count and the step's loss; an error stops the training there (the model keeps its
/// last checkpoint) and is returned. With `--jobs` above 1 it is called from several threads.
pub type Progress<'a> = &'a (dyn Fn(ModelId, u64, u64, f64) -> Result<()> + Sync);

/// `edf train` on the demonstrations of the MCAP file `dataset` instead of generated ones:
/// the dataset is copied into the run (`RUN/dataset/demos.mcap`), `args.demos` is its number
/// of episodes, `args.camera` the resolution it records (key `camera`, else the default) and
/// `args.task` is checked against its demonstrations' task (any task name is accepted when
/// none parses as a benchmark task). A run continues only with the same file (byte for byte)
/// and settings; `progress` sees every step. Returns the run directory.
///
/// # Errors
/// A dataset that does not read, is empty, or holds another task's demonstrations; a run
/// holding another dataset; as [`run`] otherwise. Each message names the file or argument.
pub fn run_on_dataset(
    args: &TrainArgs,
    dataset: &Path,
    progress: Option<Progress<'_>>,
) -> Result<RunDir> {
    let bytes = std::fs::read(dataset)
        .with_context(|| format!("reading the dataset {}", dataset.display()))?;
    let ds = edf_data::decode_dataset(&bytes, dataset)?;
    if ds.demos.is_empty() {
        bail!("{}: the dataset holds no demonstration", dataset.display());
    }
    for d in &ds.demos {
        if let Ok(t) = d.meta.task.parse::<SimTask>()
            && t != args.task
        {
            bail!(
                "{}: episode {} is a demonstration of {t}, the run trains {} (pass task={t})",
                dataset.display(),
                d.meta.episode,
                args.task
            );
        }
    }
    let episodes: std::collections::BTreeSet<u64> =
        ds.demos.iter().map(|d| d.meta.episode).collect();
    let camera = match ds.meta.extra.get(DATASET_CAMERA) {
        Some(c) => Some(parse_camera(c).with_context(|| {
            format!(
                "{}: the dataset's `{DATASET_CAMERA}` entry",
                dataset.display()
            )
        })?),
        None => args.camera,
    };
    let args = TrainArgs {
        demos: Some(episodes.len() as u64),
        camera,
        ..args.clone()
    };
    let out = args
        .out
        .clone()
        .context("training on a dataset needs an output directory")?;
    crate::run::refuse_protected("out", &out)?;
    if args.checkpoint_every == 0 {
        bail!("checkpoint_every 0: expected a step interval of at least 1");
    }
    let run = RunDir::new(&out);
    let path = run.dataset_path();
    let other_dataset = || {
        anyhow::anyhow!(
            "{}: the run was started on another dataset than {}; pass a new output directory",
            path.display(),
            dataset.display()
        )
    };
    if path.exists() {
        let have = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        if have != bytes {
            return Err(other_dataset());
        }
    }
    let info = resolve_info(&run, &args)?;
    let only = parse_models("only", &args.only)?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    // Created exclusively, as `run.json`: a process that loses the race to another one
    // starting the run compares the dataset that one copied.
    if !edf_data::atomic::create_file(&path, &bytes)? {
        let have = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        if have != bytes {
            return Err(other_dataset());
        }
    }
    train_all(&run, &info, only, &ds, &args, progress)?;
    Ok(run)
}

/// Trains `ids` with `--jobs` worker threads, each taking the next untrained model from a
/// queue (score models first: they take the longest) and running it inside its own rayon pool
/// of `cores / jobs` threads. After a failure no worker starts another model; the first error
/// is returned once every running model has stopped (each keeps its last good checkpoint).
fn train_all(
    run: &RunDir,
    info: &RunInfo,
    mut ids: Vec<ModelId>,
    ds: &Dataset,
    args: &TrainArgs,
    progress: Option<Progress<'_>>,
) -> Result<()> {
    if args.jobs == Some(0) {
        bail!("--jobs 0: expected at least 1");
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = args.jobs.unwrap_or(cores).clamp(1, ids.len().max(1));
    if jobs == 1 {
        let multi = MultiProgress::new();
        for id in ids {
            train_model(run, info, id, ds, args, &multi, progress)?;
        }
        return Ok(());
    }
    // Score models before critics (stable: pick before place within each role).
    ids.sort_by_key(|id| id.role.resolution().is_none());
    let threads = (cores / jobs).max(1);
    let queue = std::sync::Mutex::new(std::collections::VecDeque::from(ids));
    let stop = std::sync::atomic::AtomicBool::new(false);
    let multi = MultiProgress::new();
    let errors: Vec<anyhow::Error> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs)
            .map(|w| {
                let (queue, stop, multi) = (&queue, &stop, &multi);
                scope.spawn(move || -> Result<()> {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .thread_name(move |i| format!("train-{w}-{i}"))
                        .build()
                        .context("starting a training thread pool")?;
                    loop {
                        if stop.load(std::sync::atomic::Ordering::SeqCst) {
                            return Ok(());
                        }
                        let Some(id) = queue.lock().expect("queue lock").pop_front() else {
                            return Ok(());
                        };
                        if let Err(e) =
                            pool.install(|| train_model(run, info, id, ds, args, multi, progress))
                        {
                            stop.store(true, std::sync::atomic::Ordering::SeqCst);
                            return Err(e);
                        }
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .filter_map(|h| match h.join() {
                Ok(r) => r.err(),
                Err(_) => Some(anyhow::anyhow!("a training thread panicked")),
            })
            .collect()
    });
    match errors.into_iter().next() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// The models named in `names` (`pick-low`, …; all six when empty), for the error message of
/// argument `flag`.
///
/// # Errors
/// An unknown model name.
pub fn parse_models(flag: &str, names: &[String]) -> Result<Vec<ModelId>> {
    if names.is_empty() {
        return Ok(ModelId::all());
    }
    names
        .iter()
        .map(|s| {
            ModelId::all()
                .into_iter()
                .find(|id| id.name() == *s)
                .with_context(|| {
                    format!(
                        "{flag}: unknown model {s:?} (expected pick-low, pick-high, \
                         pick-critic, place-low, place-high or place-critic)"
                    )
                })
        })
        .collect()
}

/// Refuses the arguments that do not apply to `--model`: `--segmentation` with the EDF
/// models; `--only`, `--jobs` and `--critic-steps` (the EDF models' names, parallel jobs and
/// critics) with SE(3)-DiF.
///
/// # Errors
/// The first argument that does not apply, naming it and the model.
pub fn check_model_args(args: &TrainArgs) -> Result<()> {
    match args.model {
        ModelKind::Edf => {
            if args.segmentation.is_some() {
                bail!(
                    "--segmentation: only for --model se3dif (the EDF models always see the \
                     whole scene)"
                );
            }
        }
        ModelKind::Se3dif => {
            let unused = [
                ("--only", !args.only.is_empty()),
                ("--jobs", args.jobs.is_some()),
                ("--critic-steps", args.critic_steps.is_some()),
            ];
            if let Some((flag, _)) = unused.iter().find(|(_, given)| *given) {
                bail!(
                    "{flag}: not used by --model se3dif (it trains one pick and one place \
                     model, one after the other, and has no critic); drop the argument"
                );
            }
        }
    }
    Ok(())
}

/// The run description: from the arguments for a new run; for an existing one, the stored
/// description, after checking that the arguments do not ask for something else.
fn resolve_info(run: &RunDir, args: &TrainArgs) -> Result<RunInfo> {
    let se3dif = args.model == ModelKind::Se3dif;
    let default_steps = if se3dif {
        crate::se3dif::DEFAULT_STEPS
    } else {
        default_steps(args.preset)
    };
    let default_place_steps = if se3dif {
        default_steps
    } else {
        default_place_steps(args.preset)
    };
    let score_steps = args.steps.unwrap_or(default_steps);
    let wanted = RunInfo {
        task: args.task,
        preset: args.preset,
        seed: args.seed,
        demos: args.demos.unwrap_or(10),
        score_steps,
        place_steps: Some(
            args.place_steps
                .or(args.steps)
                .unwrap_or(default_place_steps),
        ),
        place_width: match args.place_width.unwrap_or(default_place_width(args.preset)) {
            1 => None,
            w => Some(w),
        },
        place_scale_augment: match args.place_scale_augment.as_deref() {
            None => None,
            Some(&[lo, hi]) if lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi => {
                Some([lo, hi])
            }
            Some(v) => bail!(
                "--place-scale-augment {v:?}: expected LO,HI with 0 < LO <= HI (e.g. 0.8,1.25)"
            ),
        },
        ema: args.ema,
        critic_steps: if se3dif {
            0
        } else {
            args.critic_steps.unwrap_or(score_steps.div_ceil(2))
        },
        camera: args.camera.unwrap_or_else(crate::run::default_camera),
        lr: args.lr.unwrap_or(if se3dif {
            crate::se3dif::default_lr()
        } else {
            default_lr(args.preset)
        }),
        origins: args.origins.unwrap_or(if se3dif {
            crate::se3dif::default_poses(args.preset)
        } else {
            default_origins(args.preset)
        }),
        place_origins: args.place_origins,
        model: args.model,
        segmentation: se3dif.then(|| args.segmentation.is_none_or(OnOff::is_on)),
    };
    if !(1..=MAX_ORIGINS).contains(&wanted.origins) {
        bail!(
            "--origins {}: expected 1 to {MAX_ORIGINS} diffusion origins per time interval",
            wanted.origins
        );
    }
    if let Some(n) = wanted.place_origins
        && (se3dif || !(1..=MAX_ORIGINS).contains(&n))
    {
        bail!(
            "--place-origins {n}: expected 1 to {MAX_ORIGINS} diffusion origins per time \
             interval (EDF models only)"
        );
    }
    if !(wanted.lr.is_finite() && wanted.lr > 0.0 && wanted.lr < 1.0) {
        bail!("--lr {}: expected a learning rate in (0, 1)", wanted.lr);
    }
    if let Some(d) = wanted.ema
        && (se3dif || !(d > 0.0 && d < 1.0))
    {
        bail!("--ema {d}: expected a decay in (0, 1), for example 0.99 (EDF models only)");
    }
    if args.place_width == Some(0) || (se3dif && wanted.place_width.is_some()) {
        bail!("--place-width: expected a width multiplier of at least 1 (EDF models only)");
    }
    if wanted.demos == 0
        || wanted.score_steps == 0
        || wanted.steps_of(Stage::Place) == 0
        || (wanted.critic_steps == 0 && !se3dif)
    {
        bail!("--demos, --steps, --place-steps and --critic-steps must be at least 1");
    }
    if wanted.demos > edf_sim::spec::EVAL_SEED_OFFSET {
        bail!(
            "--demos {}: at most {} (the demonstration split's seeds end there)",
            wanted.demos,
            edf_sim::spec::EVAL_SEED_OFFSET
        );
    }
    // Created exclusively: of processes starting one run at once (one per model with
    // `--only`), one writes `run.json` and the others compare their settings with it below.
    if run.create_info(&wanted)? {
        return Ok(wanted);
    }
    let have = run.read_info()?;
    let mut clash = Vec::new();
    if have.model != wanted.model {
        clash.push(format!(
            "--model {} (run: {})",
            wanted.model.name(),
            have.model.name()
        ));
    }
    if args.segmentation.is_some() && have.model == wanted.model {
        let on = |s: Option<bool>| if s.unwrap_or(false) { "on" } else { "off" };
        if have.segmentation != wanted.segmentation {
            clash.push(format!(
                "--segmentation {} (run: {})",
                on(wanted.segmentation),
                on(have.segmentation)
            ));
        }
    }
    if have.task != wanted.task {
        clash.push(format!(
            "--task {} (run: {})",
            wanted.task.name(),
            have.task.name()
        ));
    }
    if have.preset != wanted.preset {
        clash.push(format!(
            "--preset {} (run: {})",
            wanted.preset.name(),
            have.preset.name()
        ));
    }
    if have.seed != wanted.seed {
        clash.push(format!("--seed {} (run: {})", wanted.seed, have.seed));
    }
    if args.demos.is_some() && wanted.demos != have.demos {
        clash.push(format!("--demos {} (run: {})", wanted.demos, have.demos));
    }
    // Step counts may grow (the run continues: every step's random draws depend only on the
    // seed and the step index, so the result equals a run started with the larger count, as
    // long as the learning rates of the steps already taken do not depend on the count either;
    // `extend_checkpoint` refuses a model for which they do).
    let mut grown = have.clone();
    let grow = |given: Option<u64>, have: u64, flag: &str, clash: &mut Vec<String>| match given {
        Some(want) if want < have => {
            clash.push(format!(
                "{flag} {want} (run: {have}; step counts can only grow)"
            ));
            have
        }
        Some(want) => want,
        None => have,
    };
    grown.score_steps = grow(args.steps, have.score_steps, "--steps", &mut clash);
    // A run written before `place_steps` existed trained its place models `score_steps`.
    let have_place = have.steps_of(Stage::Place);
    let place = grow(
        args.place_steps.or(args.steps),
        have_place,
        "--place-steps",
        &mut clash,
    );
    if have.place_steps.is_some() || place != have_place {
        grown.place_steps = Some(place);
    }
    grown.critic_steps = grow(
        args.critic_steps,
        have.critic_steps,
        "--critic-steps",
        &mut clash,
    );
    if args.camera.is_some() && wanted.camera != have.camera {
        clash.push(format!(
            "--camera {}x{} (run: {}x{})",
            wanted.camera[0], wanted.camera[1], have.camera[0], have.camera[1]
        ));
    }
    if args.origins.is_some() && wanted.origins != have.origins {
        clash.push(format!(
            "--origins {} (run: {})",
            wanted.origins, have.origins
        ));
    }
    if (args.place_origins.is_some() || args.origins.is_some())
        && wanted.origins_of(Stage::Place) != have.origins_of(Stage::Place)
    {
        clash.push(format!(
            "--place-origins {} (run: {})",
            wanted.origins_of(Stage::Place),
            have.origins_of(Stage::Place)
        ));
    }
    if args.place_width.is_some() && wanted.width_of(Stage::Place) != have.width_of(Stage::Place) {
        clash.push(format!(
            "--place-width {} (run: {})",
            wanted.width_of(Stage::Place),
            have.width_of(Stage::Place)
        ));
    }
    if args.place_scale_augment.is_some() && wanted.place_scale_augment != have.place_scale_augment
    {
        clash.push(format!(
            "--place-scale-augment {:?} (run: {:?})",
            wanted.place_scale_augment, have.place_scale_augment
        ));
    }
    if args.ema.is_some() && wanted.ema != have.ema {
        clash.push(format!("--ema {:?} (run: {:?})", wanted.ema, have.ema));
    }
    if args.lr.is_some() && wanted.lr != have.lr {
        clash.push(format!("--lr {} (run: {})", wanted.lr, have.lr));
    }
    if !clash.is_empty() {
        bail!(
            "{} belongs to another run: {}; resume it with its own settings or pass a new --out",
            run.info_path().display(),
            clash.join(", ")
        );
    }
    if grown != have {
        eprintln!(
            "extending {}: pick score models {} → {} steps, place {} → {}, critics {} → {}",
            run.root().display(),
            have.score_steps,
            grown.score_steps,
            have_place,
            grown.steps_of(Stage::Place),
            have.critic_steps,
            grown.critic_steps
        );
        run.write_info(&grown)?;
    }
    Ok(grown)
}

/// Loads the run's dataset, generating it first when it is missing.
fn ensure_dataset(run: &RunDir, info: &RunInfo, quiet: bool) -> Result<Dataset> {
    let path = run.dataset_path();
    if path.exists() {
        let ds = edf_data::read_dataset(&path).with_context(|| {
            format!(
                "{} is corrupt; delete it and run `cargo xtask train` again to regenerate it",
                path.display()
            )
        })?;
        check_dataset(&ds, info, &path)?;
        return Ok(ds);
    }
    let ds = generate_dataset(info, quiet)?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    edf_data::write_dataset(&path, &ds, &edf_data::WriteOptions::default())
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "wrote {} ({} demonstrations)",
        path.display(),
        ds.demos.len()
    );
    Ok(ds)
}

/// The dataset key recording the camera resolution the demonstrations were rendered at.
pub const DATASET_CAMERA: &str = "camera";

/// Checks that the dataset at `path` is the one this run generates: its task, the default
/// scenario's demo split, episodes `0..demos` each with its episode's seed, and (when recorded)
/// the camera resolution.
///
/// # Errors
/// The first difference, naming the file, the field and both values.
pub fn check_dataset(ds: &Dataset, info: &RunInfo, path: &Path) -> Result<()> {
    let fix = "delete the file to regenerate it";
    for d in &ds.demos {
        let m = &d.meta;
        if m.task != info.task.name() {
            bail!(
                "{}: holds demonstrations of task {:?}, the run is {}; {fix}",
                path.display(),
                m.task,
                info.task.name()
            );
        }
        if m.scenario != Scenario::Default.name() || m.split != Split::Demo.name() {
            bail!(
                "{}: episode {} is of scenario {:?}, split {:?}; the run's demonstrations are \
                 the default scenario's demo split; {fix}",
                path.display(),
                m.episode,
                m.scenario,
                m.split
            );
        }
        let want = EpisodeId::try_new(info.task, Scenario::Default, Split::Demo, m.episode)
            .with_context(|| format!("{}: episode {}", path.display(), m.episode))?
            .seed();
        if m.seed != want {
            bail!(
                "{}: episode {} was generated with seed {}, this version derives seed {want}; \
                 {fix}",
                path.display(),
                m.episode,
                m.seed
            );
        }
    }
    let episodes: std::collections::BTreeSet<u64> =
        ds.demos.iter().map(|d| d.meta.episode).collect();
    if episodes != (0..info.demos).collect::<std::collections::BTreeSet<u64>>() {
        bail!(
            "{}: holds {} episodes ({}), the run asks for episodes 0 to {}; {fix}",
            path.display(),
            episodes.len(),
            episodes
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            info.demos - 1
        );
    }
    let camera = format!("{}x{}", info.camera[0], info.camera[1]);
    if let Some(have) = ds.meta.extra.get(DATASET_CAMERA)
        && *have != camera
    {
        bail!(
            "{}: rendered with cameras of {have} pixels, the run's camera is {camera}; {fix}",
            path.display()
        );
    }
    Ok(())
}

/// Scripted, physics-filtered demonstrations of the task's default scenario (demo split).
pub fn generate_dataset(info: &RunInfo, quiet: bool) -> Result<Dataset> {
    generate_episodes(info, 0..info.demos, quiet)
}

/// [`generate_dataset`] for the demo-split episodes `episodes` (those from `info.demos` on
/// are demonstrations the run never trained on).
pub fn generate_episodes(
    info: &RunInfo,
    episodes: std::ops::Range<u64>,
    quiet: bool,
) -> Result<Dataset> {
    let gripper = Gripper::franka();
    let cfg = info.demo_config();
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(episodes.end.saturating_sub(episodes.start))
    };
    bar.set_style(style(
        "demos      [{bar:30}] {pos}/{len} {elapsed} eta {eta}",
    ));
    let mut demos = Vec::new();
    for i in episodes {
        let id = EpisodeId::try_new(info.task, Scenario::Default, Split::Demo, i)?;
        let spec = EpisodeSpec::generate(id)?;
        let d = episode_demos(&spec, &gripper, &cfg)
            .with_context(|| format!("scripting demonstration episode {i}"))?;
        demos.extend(d);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(Dataset {
        meta: DatasetMeta {
            name: format!("{}/demo", info.task.name()),
            extra: [(
                DATASET_CAMERA.to_owned(),
                format!("{}x{}", info.camera[0], info.camera[1]),
            )]
            .into(),
        },
        demos,
    })
}

/// The training examples of one stage, preprocessed for `cfg`; with `rescalable`, each keeps
/// its raw clouds for scale augmentation ([`TrainingExample::from_step_rescalable`]).
pub fn examples(
    ds: &Dataset,
    id: ModelId,
    cfg: &ModelConfig,
    rescalable: bool,
) -> Result<Vec<TrainingExample>> {
    let kind = id.stage;
    ds.demos
        .iter()
        .enumerate()
        .map(|(k, d)| {
            let name = format!(
                "{}/{}/{}/{}",
                d.meta.task,
                d.meta.episode,
                d.meta.extra.get("step").map_or("0", String::as_str),
                id.stage.name()
            );
            let step = d.step(kind);
            if rescalable {
                TrainingExample::from_step_rescalable(&name, step, cfg)
            } else {
                TrainingExample::from_step(&name, step, cfg)
            }
            .with_context(|| format!("preprocessing demonstration {k} ({name})"))
        })
        .collect()
}

/// One `metrics.jsonl` line: the fields of a [`TrainEvent::Step`], untagged, so the file's
/// format does not follow the event enum's serde representation.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Metric {
    step: u64,
    example: usize,
    loss: f64,
    angular: f64,
    linear: f64,
    steps_per_second: f64,
}

/// The `metrics.jsonl` lines of the steps before `before`. A last line without its newline
/// (a process killed while appending it) is dropped; any other line that does not parse is an
/// error naming the file and the line.
fn read_metrics(path: &Path, before: u64) -> Result<Vec<Metric>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => "",
    };
    complete
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str::<Metric>(l)
                .with_context(|| format!("{}:{}: not a metrics line", path.display(), i + 1))
        })
        .filter(|m| m.as_ref().map_or(true, |m| m.step < before))
        .collect()
}

/// The training time of the model in `model_dir` in seconds: the sum of the step times its
/// `metrics.jsonl` records (`1 / steps_per_second` per step), so the compute the model took
/// under whatever load it trained beside, whether in one process or across resumed ones.
///
/// # Errors
/// A missing or unreadable `metrics.jsonl`, a line that does not parse, or a step time that is
/// not positive; the message names the file.
pub fn training_seconds(model_dir: &Path) -> Result<f64> {
    let path = model_dir.join("metrics.jsonl");
    if !path.exists() {
        bail!(
            "{}: no such file (the model's training log)",
            path.display()
        );
    }
    let metrics = read_metrics(&path, u64::MAX)?;
    metrics.iter().try_fold(0.0, |sum, m| {
        if m.steps_per_second.is_finite() && m.steps_per_second > 0.0 {
            Ok(sum + 1.0 / m.steps_per_second)
        } else {
            bail!(
                "{}: step {}: steps_per_second {} (expected a positive rate)",
                path.display(),
                m.step,
                m.steps_per_second
            )
        }
    })
}

fn metric_line(m: &Metric) -> Result<String> {
    let mut line = serde_json::to_string(m)?;
    line.push('\n');
    Ok(line)
}

/// Replaces `metrics.jsonl` with `metrics`, atomically.
fn write_metrics(path: &Path, metrics: &[Metric]) -> Result<()> {
    let mut text = String::new();
    for m in metrics {
        text.push_str(&metric_line(m)?);
    }
    Ok(write_file(path, text.as_bytes())?)
}

/// Draws `loss.png` from the loss history.
fn plot_metrics(dir: &Path, id: ModelId, metrics: &[Metric]) -> Result<()> {
    let col = |f: fn(&Metric) -> f64| metrics.iter().map(f).collect::<Vec<_>>();
    loss_curves(
        dir,
        &id.to_string(),
        &metrics.iter().map(|m| m.step).collect::<Vec<_>>(),
        [
            ("total", col(|m| m.loss)),
            ("angular", col(|m| m.angular)),
            ("linear", col(|m| m.linear)),
        ],
    )
}

/// Removes the tensor files of older checkpoints (the manifest names the current one).
fn prune_checkpoints(dir: &Path) -> Result<()> {
    let keep = read_manifest(dir)?.tensors;
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name().to_string_lossy().into_owned();
        if name.starts_with("step_") && name.ends_with(".safetensors") && name != keep {
            std::fs::remove_file(dir.join(&name))
                .with_context(|| format!("removing {}", dir.join(&name).display()))?;
        }
    }
    Ok(())
}

/// Unwinds out of [`Trainer::run`] when the event handler of [`train_model`] fails (the
/// trainer's callback cannot return an error); raised with `resume_unwind`, so no panic
/// message is printed, and caught in [`train_model`].
struct StopTraining;

/// Resumes the checkpoint in `dir` for `mcfg` / `tcfg` (the run's configurations of the
/// model): the tensor file is checked first (every parameter and Adam tensor present, of its
/// shape and finite; nothing else), then the checkpoint's configurations must be the run's.
///
/// # Errors
/// A missing, truncated or corrupt manifest or tensor file, a missing, extra, mis-shaped or
/// non-finite tensor (the message names the file and the tensor), or another configuration.
pub fn resume_trainer(dir: &Path, mcfg: &ModelConfig, tcfg: &TrainConfig) -> Result<Trainer> {
    extend_checkpoint(dir, tcfg)?;
    let manifest = read_manifest(dir)?;
    let same_train = TrainConfig {
        checkpoint_every: tcfg.checkpoint_every,
        ..manifest.train.clone()
    } == *tcfg;
    if manifest.model != *mcfg || !same_train {
        bail!(
            "{}: the checkpoint was trained with another configuration than this run's \
             model (another version or preset); delete the directory to retrain it",
            dir.join(MANIFEST).display()
        );
    }
    crate::checkpoint::verify_tensors(dir, &manifest, crate::checkpoint::Contents::Training)
        .context("delete the directory to retrain the model")?;
    let tr = Trainer::resume(dir).with_context(|| {
        format!(
            "resuming from {} (delete the directory to retrain it)",
            dir.display()
        )
    })?;
    Ok(tr)
}

fn train_model(
    run: &RunDir,
    info: &RunInfo,
    id: ModelId,
    ds: &Dataset,
    args: &TrainArgs,
    multi: &MultiProgress,
    progress: Option<Progress<'_>>,
) -> Result<()> {
    let (mcfg, tcfg) = model_configs(info, id, args.checkpoint_every);
    let dir = run.model_dir(id);
    // Held until this function returns: no other process checkpoints or prunes this model.
    let _lock = crate::run::ModelLock::acquire(&dir)?;
    for p in edf_data::atomic::remove_orphaned_temp_files(&dir)? {
        say(
            multi,
            format!("{id}: removed {} (an interrupted write)", p.display()),
        );
    }
    let mut trainer = if dir.join(MANIFEST).exists() {
        resume_trainer(&dir, &mcfg, &tcfg).with_context(|| format!("resuming {id}"))?
    } else {
        Trainer::new(&mcfg, tcfg.clone())?
    };
    let done = trainer.steps_done();
    let steps = trainer.config().steps;
    let every = trainer.config().checkpoint_every;
    if done >= steps {
        say(multi, format!("{id}: already trained ({done} steps)"));
        return Ok(());
    }
    let data = examples(ds, id, &mcfg, tcfg.scale_augment.is_some())?;
    // The history up to the checkpoint (lines of steps after it, written before a kill, and a
    // torn last line are dropped); each step's line is then appended as the step finishes and
    // synced before the checkpoint that includes it, so the history never has a gap.
    let mpath = dir.join("metrics.jsonl");
    let mut metrics = read_metrics(&mpath, done)?;
    if metrics.len() as u64 != done {
        say(
            multi,
            format!(
                "{id}: {} holds {} of the {done} steps before the checkpoint",
                mpath.display(),
                metrics.len()
            ),
        );
    }
    write_metrics(&mpath, &metrics)?;
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(&mpath)
        .with_context(|| format!("opening {}", mpath.display()))?;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        multi.add(ProgressBar::new(steps))
    };
    bar.set_style(style(
        "{prefix:12} [{bar:30}] {pos}/{len} {msg} {elapsed} eta {eta}",
    ));
    bar.set_prefix(id.name());
    bar.set_position(done);
    let started = Instant::now();
    let mut failed: Option<anyhow::Error> = None;
    let mut on_event = |ev: &TrainEvent| -> Result<()> {
        match ev {
            TrainEvent::Step {
                step,
                example,
                loss,
                angular,
                linear,
                steps_per_second,
            } => {
                let m = Metric {
                    step: *step,
                    example: *example,
                    loss: *loss,
                    angular: *angular,
                    linear: *linear,
                    steps_per_second: *steps_per_second,
                };
                use std::io::Write;
                log.write_all(metric_line(&m)?.as_bytes())
                    .with_context(|| format!("appending to {}", mpath.display()))?;
                // The trainer writes a checkpoint after this step: the line goes to disk first.
                let n = step + 1;
                if n == steps || n.is_multiple_of(every) {
                    log.sync_data()
                        .with_context(|| format!("syncing {}", mpath.display()))?;
                }
                metrics.push(m);
                bar.set_position(n);
                bar.set_message(format!("loss {loss:.4} {steps_per_second:.2} step/s"));
                if let Some(report) = progress {
                    report(id, n, steps, *loss)?;
                }
            }
            TrainEvent::Checkpoint { step, .. } => {
                prune_checkpoints(&dir)?;
                plot_metrics(&dir, id, &metrics)?;
                if args.quiet {
                    let recent = &metrics[metrics.len().saturating_sub(25)..];
                    let mean =
                        recent.iter().map(|m| m.loss).sum::<f64>() / recent.len().max(1) as f64;
                    eprintln!(
                        "{id}: checkpoint at step {step}, mean loss of the last {} steps {mean:.4}",
                        recent.len()
                    );
                }
            }
        }
        Ok(())
    };
    // An error of the handler (a full disk while appending the metrics, a failed prune) stops
    // the training at once; the last checkpoint on disk stays the last good one.
    let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        trainer.run(&data, Some(&dir), |ev| {
            if let Err(e) = on_event(ev) {
                failed = Some(e);
                std::panic::resume_unwind(Box::new(StopTraining));
            }
        })
    }));
    bar.finish_and_clear();
    let res = match res {
        Ok(r) => r,
        Err(payload) if payload.is::<StopTraining>() => {
            let e = failed.take().expect("set before unwinding");
            return Err(e.context(format!(
                "training {id} stopped (last good checkpoint in {})",
                dir.display()
            )));
        }
        Err(payload) => std::panic::resume_unwind(payload),
    };
    res.with_context(|| format!("training {id} (last good checkpoint in {})", dir.display()))?;
    let losses: Vec<f64> = metrics.iter().map(|m| m.loss).collect();
    say_trained(multi, &id.to_string(), steps as u64, started, &losses, &dir);
    Ok(())
}

/// When the run's step count grew, raises the step count recorded in the checkpoint's
/// manifest (nothing else may differ), so that the trainer resumes towards the new count.
///
/// # Errors
/// The learning-rate schedule of the steps already taken depends on the step count (a
/// warm-up and cosine decay past its warm-up): the extended model would not be the one a run
/// started with the larger count trains, so it is refused.
fn extend_checkpoint(dir: &Path, tcfg: &TrainConfig) -> Result<()> {
    let mut m = read_manifest(dir)?;
    if m.train.steps >= tcfg.steps {
        return Ok(());
    }
    let (old, new, schedule) = (m.train.steps, tcfg.steps, m.train.lr_schedule);
    if (0..m.step).any(|k| schedule.factor(k, old) != schedule.factor(k, new)) {
        bail!(
            "{}: {} of its {old} steps were taken at the learning rates of a {old}-step \
             schedule ({schedule:?}), which differ from a {new}-step one's; extending it would \
             not give the model a {new}-step run trains. Delete the directory to retrain the \
             model with {new} steps, or keep the run's step count",
            dir.display(),
            m.step
        );
    }
    let same = TrainConfig {
        steps: tcfg.steps,
        checkpoint_every: tcfg.checkpoint_every,
        ..m.train.clone()
    } == *tcfg;
    if !same {
        // Reported by the configuration check after the resume.
        return Ok(());
    }
    m.train.steps = tcfg.steps;
    Ok(write_file(
        &dir.join(MANIFEST),
        &serde_json::to_vec_pretty(&m)?,
    )?)
}

/// Runs `edf export`: parameter-only copies of the six models of a run, with `run.json`.
///
/// # Errors
/// A missing or corrupt run or checkpoint, an `--out` inside the run or inside `fixtures/`
/// (the shipped checkpoint is replaced by hand, see docs), or I/O failure.
pub fn export_run(args: &ExportArgs) -> Result<()> {
    let run = RunDir::new(&args.run);
    let info = run.read_info()?;
    let (from, to) = (
        crate::run::resolve_path(&args.run)?,
        crate::run::resolve_path(&args.out)?,
    );
    if to == from || to.starts_with(&from) {
        bail!(
            "--out {}: resolves to {}, inside the run being exported ({}); the export would \
             replace the run's checkpoints (and their optimizer state) with parameter-only \
             copies; choose a directory outside the run",
            args.out.display(),
            to.display(),
            from.display()
        );
    }
    if from.starts_with(&to) {
        bail!(
            "--out {}: contains the run being exported ({}); choose a directory outside it",
            args.out.display(),
            from.display()
        );
    }
    if !args.force {
        crate::run::refuse_protected("--out", &args.out)
            .context("pass --force to replace the shipped checkpoint")?;
    }
    if info.model != ModelKind::Edf {
        bail!(
            "--run {}: an SE(3)-DiF run; `edf export` copies the six EDF models only (its \
             checkpoints in models/*-se3dif/ are evaluated in place)",
            args.run.display()
        );
    }
    let out = RunDir::new(&args.out);
    let mut bytes = 0;
    for id in ModelId::all() {
        let m = read_manifest(&run.model_dir(id))?;
        let (_, want) = model_configs(&info, id, m.train.checkpoint_every);
        if m.step < want.steps {
            bail!(
                "{}: the {id} model has {} of its {} steps; finish training first",
                run.model_dir(id).display(),
                m.step,
                want.steps
            );
        }
        bytes += crate::checkpoint::export(&run.model_dir(id), &out.model_dir(id))?;
    }
    out.write_info(&info)?;
    eprintln!(
        "exported {} ({:.1} MB)",
        args.out.display(),
        bytes as f64 / 1e6
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-demonstration, two-step mug run in `dir/run` with the defaults otherwise.
    fn tiny_args(dir: &Path) -> TrainArgs {
        TrainArgs {
            task: SimTask::MugOnHanger,
            preset: PresetName::Cpu,
            out: Some(dir.join("run")),
            seed: 0,
            demos: Some(1),
            steps: Some(2),
            place_steps: None,
            place_width: None,
            place_scale_augment: None,
            ema: None,
            critic_steps: Some(1),
            only: Vec::new(),
            jobs: Some(1),
            lr: None,
            origins: None,
            place_origins: None,
            checkpoint_every: 25,
            camera: None,
            quiet: true,
            model: ModelKind::Edf,
            segmentation: None,
        }
    }

    #[test]
    fn processes_starting_one_run_at_once_agree_on_its_description() {
        let tmp = tempfile::tempdir().unwrap();
        let args = |seed: u64| TrainArgs {
            seed,
            ..tiny_args(tmp.path())
        };
        let run = RunDir::new(tmp.path().join("run"));
        // Eight starts at once with two different seeds: one `run.json` is written, the
        // starts with its seed continue it and the others are refused, naming the clash.
        let results: Vec<(u64, Result<RunInfo>)> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..8u64)
                .map(|i| {
                    let (run, a) = (&run, args(i % 2));
                    s.spawn(move || (a.seed, resolve_info(run, &a)))
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let stored = run.read_info().unwrap();
        for (seed, r) in &results {
            match r {
                Ok(info) => assert_eq!((info, *seed), (&stored, stored.seed)),
                Err(e) => {
                    let e = format!("{e:#}");
                    assert!(*seed != stored.seed, "{e}");
                    assert!(
                        e.contains("run.json belongs to another run")
                            && e.contains(&format!("--seed {seed} (run: {})", stored.seed)),
                        "{e}"
                    );
                }
            }
        }
        assert_eq!(results.iter().filter(|(_, r)| r.is_ok()).count(), 4);
    }

    #[test]
    fn place_width_widens_the_place_score_models_alone_and_a_resume_must_keep_it() {
        let tmp = tempfile::tempdir().unwrap();
        let args = |place_width: Option<usize>| TrainArgs {
            place_width,
            ..tiny_args(tmp.path())
        };
        let run = RunDir::new(tmp.path().join("run"));
        let e = format!("{:#}", resolve_info(&run, &args(Some(0))).unwrap_err());
        assert!(e.contains("--place-width"), "{e}");
        let info = resolve_info(&run, &args(Some(2))).unwrap();
        assert_eq!(
            (info.place_width, info.width_of(Stage::Place)),
            (Some(2), 2)
        );
        assert_eq!(info.width_of(Stage::Pick), 1);
        // Resuming without the flag keeps the stored width; another width is refused.
        assert_eq!(resolve_info(&run, &args(None)).unwrap(), info);
        let e = format!("{:#}", resolve_info(&run, &args(Some(3))).unwrap_err());
        assert!(e.contains("--place-width 3 (run: 2)"), "{e}");
        let features = |id: ModelId| model_configs(&info, id, 25).0.field.irreps_out;
        for id in ModelId::all() {
            let want = match (id.stage, id.role.resolution()) {
                (Stage::Place, Some(_)) => "32x0e+16x1e+8x2e",
                _ => "16x0e+8x1e+4x2e",
            };
            assert_eq!(features(id), want, "{id}");
        }
        // The defaults write neither field, so run.json reads as before they existed.
        let tmp2 = tempfile::tempdir().unwrap();
        let plain = RunDir::new(tmp2.path().join("run"));
        let info = resolve_info(&plain, &tiny_args(tmp2.path())).unwrap();
        assert_eq!((info.place_width, info.place_scale_augment), (None, None));
        let text = std::fs::read_to_string(plain.info_path()).unwrap();
        assert!(
            !text.contains("place_width") && !text.contains("place_scale_augment"),
            "{text}"
        );
    }

    #[test]
    fn place_scale_augment_reaches_the_place_score_models_alone() {
        let tmp = tempfile::tempdir().unwrap();
        let args = |aug: Option<Vec<f64>>| TrainArgs {
            place_scale_augment: aug,
            ..tiny_args(tmp.path())
        };
        let run = RunDir::new(tmp.path().join("run"));
        for bad in [
            vec![1.25, 0.8],
            vec![0.8],
            vec![0.0, 1.0],
            vec![0.8, f64::NAN],
        ] {
            let e = format!(
                "{:#}",
                resolve_info(&run, &args(Some(bad.clone()))).unwrap_err()
            );
            assert!(e.contains("--place-scale-augment"), "{bad:?}: {e}");
        }
        let info = resolve_info(&run, &args(Some(vec![0.8, 1.25]))).unwrap();
        assert_eq!(info.place_scale_augment, Some([0.8, 1.25]));
        for id in ModelId::all() {
            let want =
                (id.stage == Stage::Place && id.role.resolution().is_some()).then_some([0.8, 1.25]);
            assert_eq!(model_configs(&info, id, 25).1.scale_augment, want, "{id}");
        }
        let e = format!(
            "{:#}",
            resolve_info(&run, &args(Some(vec![0.9, 1.1]))).unwrap_err()
        );
        assert!(e.contains("--place-scale-augment"), "{e}");
        assert_eq!(resolve_info(&run, &args(None)).unwrap(), info);
    }

    #[test]
    fn place_origins_reach_the_place_score_models_alone_and_a_resume_must_keep_them() {
        let tmp = tempfile::tempdir().unwrap();
        let args = |origins: Option<usize>, place_origins: Option<usize>| TrainArgs {
            origins,
            place_origins,
            ..tiny_args(tmp.path())
        };
        let n_origins = |info: &RunInfo| {
            ModelId::all()
                .into_iter()
                .map(|id| model_configs(info, id, 25).1.n_origins)
                .collect::<Vec<_>>()
        };
        // pick-low, pick-high, pick-critic, place-low, place-high, place-critic.
        let critic = TrainConfig::critic(1, 0).n_origins;
        for (i, (o, p, want)) in [
            (None, None, [40, 40, 40]),
            (Some(16), None, [16, 16, 16]),
            (None, Some(7), [40, 40, 7]),
            (Some(16), Some(7), [16, 16, 7]),
        ]
        .into_iter()
        .enumerate()
        {
            let run = RunDir::new(tmp.path().join(format!("run{i}")));
            let info = resolve_info(&run, &args(o, p)).unwrap();
            assert_eq!(
                n_origins(&info),
                [want[0], want[1], critic, want[2], want[2], critic],
                "{o:?} {p:?}"
            );
        }
        let run = RunDir::new(tmp.path().join("run3"));
        let e = format!(
            "{:#}",
            resolve_info(&run, &args(None, Some(8))).unwrap_err()
        );
        assert!(e.contains("--place-origins 8 (run: 7)"), "{e}");
        let e = format!(
            "{:#}",
            resolve_info(&run, &args(None, Some(0))).unwrap_err()
        );
        assert!(e.contains("--place-origins 0"), "{e}");
        // Without the flag run.json stores no `place_origins`, and the place models take
        // `origins`, as in every run written before the field existed.
        let plain = RunDir::new(tmp.path().join("run1"));
        assert_eq!(
            resolve_info(&plain, &args(None, None))
                .unwrap()
                .place_origins,
            None
        );
        let text = std::fs::read_to_string(plain.info_path()).unwrap();
        assert!(!text.contains("place_origins"), "{text}");
    }

    #[test]
    fn ema_reaches_every_model_and_a_resume_must_keep_it() {
        let tmp = tempfile::tempdir().unwrap();
        let args = |ema: Option<f64>| TrainArgs {
            ema,
            ..tiny_args(tmp.path())
        };
        let run = RunDir::new(tmp.path().join("run"));
        for bad in [0.0, 1.0, -0.5, f64::NAN] {
            let e = format!("{:#}", resolve_info(&run, &args(Some(bad))).unwrap_err());
            assert!(e.contains("--ema"), "{bad}: {e}");
        }
        let info = resolve_info(&run, &args(Some(0.99))).unwrap();
        assert_eq!(info.ema, Some(0.99));
        for id in ModelId::all() {
            assert_eq!(model_configs(&info, id, 25).1.ema_decay, Some(0.99), "{id}");
        }
        let e = format!("{:#}", resolve_info(&run, &args(Some(0.9))).unwrap_err());
        assert!(e.contains("--ema Some(0.9) (run: Some(0.99))"), "{e}");
        assert_eq!(resolve_info(&run, &args(None)).unwrap(), info);
        // Without it, run.json has no such field and the models keep no average.
        let tmp2 = tempfile::tempdir().unwrap();
        let plain = RunDir::new(tmp2.path().join("run"));
        let info = resolve_info(&plain, &tiny_args(tmp2.path())).unwrap();
        assert_eq!(
            model_configs(&info, ModelId::all()[0], 25).1.ema_decay,
            None
        );
        let text = std::fs::read_to_string(plain.info_path()).unwrap();
        assert!(!text.contains("ema"), "{text}");
    }

    #[test]
    fn place_models_use_the_reference_simulation_contact_radius_and_the_cpu_recipe() {
        let info = |task, preset| RunInfo {
            task,
            preset,
            seed: 0,
            demos: 10,
            score_steps: 500,
            place_steps: Some(1000),
            place_width: None,
            place_scale_augment: None,
            ema: None,
            critic_steps: 250,
            camera: crate::run::default_camera(),
            lr: default_lr(preset),
            origins: default_origins(preset),
            place_origins: None,
            model: Default::default(),
            segmentation: None,
        };
        let radius = |task, stage, role| {
            model_configs(&info(task, PresetName::Cpu), ModelId { stage, role }, 0)
                .1
                .contact_radius_m
        };
        assert_eq!(radius(SimTask::MugOnHanger, Stage::Pick, Role::High), 0.05);
        assert_eq!(radius(SimTask::MugOnHanger, Stage::Place, Role::Low), 0.03);
        assert_eq!(
            radius(SimTask::BowlsOnDishes, Stage::Place, Role::High),
            0.03
        );
        assert_eq!(
            radius(SimTask::BottlesOnShelf, Stage::Place, Role::High),
            0.05
        );
        // The critics keep the critic preset's radius but for bowl picks, where the open
        // gripper never comes within it of the rim.
        for task in [SimTask::MugOnHanger, SimTask::BottlesOnShelf] {
            for stage in [Stage::Pick, Stage::Place] {
                assert_eq!(
                    radius(task, stage, Role::Critic),
                    TrainConfig::critic(1, 0).contact_radius_m
                );
            }
        }
        assert_eq!(
            radius(SimTask::BowlsOnDishes, Stage::Place, Role::Critic),
            0.02
        );
        assert_eq!(
            radius(SimTask::BowlsOnDishes, Stage::Pick, Role::Critic),
            0.05
        );
        let cfg = |preset, role| {
            model_configs(
                &info(SimTask::MugOnHanger, preset),
                ModelId {
                    stage: Stage::Place,
                    role,
                },
                0,
            )
            .1
        };
        let hi = cfg(PresetName::Cpu, Role::High);
        assert_eq!(hi.time_sampling, TimeSampling::LogUniform);
        assert!(matches!(
            hi.lr_schedule,
            LrSchedule::WarmupCosine { warmup: 25, .. }
        ));
        assert_eq!(
            cfg(PresetName::Cpu, Role::Low).time_sampling,
            TimeSampling::Uniform
        );
        let reference = cfg(PresetName::Reference, Role::High);
        assert_eq!(
            (reference.lr_schedule, reference.time_sampling),
            (LrSchedule::Constant, TimeSampling::Uniform)
        );
        // The score models take the run's origins; the critics keep the critic preset's.
        assert_eq!((hi.n_origins, reference.n_origins), (40, 10));
        assert_eq!(
            cfg(PresetName::Cpu, Role::Critic).n_origins,
            TrainConfig::critic(1, 0).n_origins
        );
        // The place score models train the run's place steps, the pick ones its score steps;
        // a run written before `place_steps` existed trained both the same.
        assert_eq!(
            (hi.steps, cfg(PresetName::Cpu, Role::Critic).steps),
            (1000, 250)
        );
        let old = RunInfo {
            place_steps: None,
            place_width: None,
            place_scale_augment: None,
            ema: None,
            ..info(SimTask::MugOnHanger, PresetName::Cpu)
        };
        let place_low = ModelId {
            stage: Stage::Place,
            role: Role::Low,
        };
        assert_eq!(model_configs(&old, place_low, 0).1.steps, 500);
        assert_eq!(
            (
                default_steps(PresetName::Cpu),
                default_place_steps(PresetName::Cpu)
            ),
            (500, 500)
        );
    }

    /// A checkpoint's step count grows only while the steps it took keep their learning
    /// rates: inside the warm-up of a warm-up and cosine schedule, or under a constant rate.
    #[test]
    fn extending_a_checkpoint_keeps_the_learning_rates_of_the_steps_taken() {
        let dir = tempfile::tempdir().unwrap();
        let (model, mut train) = model_configs(
            &RunInfo {
                task: SimTask::MugOnHanger,
                preset: PresetName::Cpu,
                seed: 0,
                demos: 1,
                score_steps: 40,
                place_steps: None,
                place_width: None,
                place_scale_augment: None,
                ema: None,
                critic_steps: 20,
                camera: crate::run::default_camera(),
                lr: 5e-3,
                origins: 1,
                place_origins: None,
                model: Default::default(),
                segmentation: None,
            },
            ModelId::all()[0],
            0,
        );
        assert!(matches!(
            train.lr_schedule,
            LrSchedule::WarmupCosine { warmup: 25, .. }
        ));
        let write = |step: u64, train: &TrainConfig| {
            let m = edf_model::train::CheckpointManifest {
                step,
                tensors: "step_x.safetensors".into(),
                model: model.clone(),
                train: train.clone(),
            };
            write_file(
                &dir.path().join(MANIFEST),
                &serde_json::to_vec_pretty(&m).unwrap(),
            )
            .unwrap();
        };
        let longer = TrainConfig {
            steps: 80,
            ..train.clone()
        };
        // Inside the warm-up the rates do not depend on the count.
        write(20, &train);
        extend_checkpoint(dir.path(), &longer).unwrap();
        assert_eq!(read_manifest(dir.path()).unwrap().train.steps, 80);
        // Past it they do.
        write(30, &train);
        let err = extend_checkpoint(dir.path(), &longer)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("30 of its 40 steps") && err.contains("Delete"),
            "{err}"
        );
        assert_eq!(read_manifest(dir.path()).unwrap().train.steps, 40);
        // A constant rate extends at any step.
        train.lr_schedule = LrSchedule::Constant;
        write(30, &train);
        extend_checkpoint(
            dir.path(),
            &TrainConfig {
                steps: 80,
                ..train.clone()
            },
        )
        .unwrap();
        assert_eq!(read_manifest(dir.path()).unwrap().train.steps, 80);
    }
}
