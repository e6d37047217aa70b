//! The run directory: where `edf train` writes and `edf eval` reads.
//!
//! ```text
//! RUN/
//!   run.json                 RunInfo: task, preset, seed, dataset, steps per model
//!   dataset/demos.mcap       the demonstration dataset (generated when missing)
//!   models/pick-low/         one directory per model (ModelRole::ALL):
//!     checkpoint.json        edf_model::train::CheckpointManifest (full model + train config)
//!     step_XXXXXXXX.safetensors   parameters (+ Adam state in training runs)
//!     metrics.jsonl          one line per step: step, example, loss, angular, linear, steps_per_second
//!     loss.png               the loss curve
//!   models/pick-high/ … models/place-critic/
//!   eval/                    reports of `edf eval`
//! ```
//!
//! An SE(3)-DiF run (`edf train --model se3dif`, `run.json` field `model: "se3dif"`) holds
//! two models instead of six, `models/pick-se3dif/` and `models/place-se3dif/`, each an
//! `edf_se3dif::checkpoint` training checkpoint (`config.json`, `train.json`,
//! `model.safetensors` with the optimizer state) with its `metrics.jsonl` and `loss.png`.
//!
//! A shipped checkpoint (`fixtures/checkpoints/…`) has the same layout without the dataset,
//! and its tensor files hold the parameters only (`edf export`).

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{Context, Result, bail};
use edf_data::atomic::write_file;
use edf_model::{Preset, Resolution};
use edf_sim::spec::Task as SimTask;
use serde::{Deserialize, Serialize};

/// The file name of the run's description.
pub const RUN_INFO: &str = "run.json";

/// Pick or place: which step of a task a model serves. The workspace's one pick/place kind,
/// `edf-data`'s [`StepKind`](edf_data::StepKind) (also `edf_model::Task`), serialized `"pick"` /
/// `"place"`; [`StepKind::ALL`](edf_data::StepKind::ALL) lists both in execution order.
pub use edf_data::StepKind as Stage;

/// Which of the three models of a stage (docs/METHOD.md §2.8–2.9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// The low-resolution score model (large diffusion times).
    Low,
    /// The high-resolution score model (small diffusion times).
    High,
    /// The energy critic that ranks the final samples.
    Critic,
}

impl Role {
    /// All roles, in training order.
    pub const ALL: [Role; 3] = [Role::Low, Role::High, Role::Critic];

    /// `low`, `high` or `critic`.
    pub fn name(self) -> &'static str {
        match self {
            Role::Low => "low",
            Role::High => "high",
            Role::Critic => "critic",
        }
    }

    /// The resolution of a score model (`None` for the critic).
    pub fn resolution(self) -> Option<Resolution> {
        match self {
            Role::Low => Some(Resolution::Low),
            Role::High => Some(Resolution::High),
            Role::Critic => None,
        }
    }
}

/// One model of a task: a stage and a role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ModelId {
    /// Pick or place.
    pub stage: Stage,
    /// Low, high or critic.
    pub role: Role,
}

impl ModelId {
    /// The six models of a task, in training order.
    pub fn all() -> Vec<ModelId> {
        Stage::ALL
            .iter()
            .flat_map(|&stage| Role::ALL.iter().map(move |&role| ModelId { stage, role }))
            .collect()
    }

    /// `pick-low`, …, `place-critic`: the model's directory name.
    pub fn name(self) -> String {
        format!("{}-{}", self.stage.name(), self.role.name())
    }
}

impl fmt::Display for ModelId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

/// The `cpu` or `reference` model preset, as a command-line value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PresetName {
    /// [`Preset::Cpu`].
    Cpu,
    /// [`Preset::Reference`].
    Reference,
}

impl PresetName {
    /// The model crate's preset.
    pub fn preset(self) -> Preset {
        match self {
            PresetName::Cpu => Preset::Cpu,
            PresetName::Reference => Preset::Reference,
        }
    }

    /// `cpu` or `reference`.
    pub fn name(self) -> &'static str {
        match self {
            PresetName::Cpu => "cpu",
            PresetName::Reference => "reference",
        }
    }
}

impl FromStr for PresetName {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(PresetName::Cpu),
            "reference" => Ok(PresetName::Reference),
            other => bail!("unknown preset {other:?} (expected `cpu` or `reference`)"),
        }
    }
}

/// Which models a run trains: the six EDF models, or the two of the SE(3)-DiF baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// Diffusion-EDFs: per stage a low- and a high-resolution score model and a critic.
    #[default]
    Edf,
    /// The SE(3)-DiffusionFields baseline (`edf-se3dif`): one model per stage.
    Se3dif,
}

impl ModelKind {
    /// `edf` or `se3dif`.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Edf => "edf",
            ModelKind::Se3dif => "se3dif",
        }
    }

    /// Whether this is [`ModelKind::Edf`] (the kind `run.json` leaves unwritten).
    pub fn is_edf(&self) -> bool {
        *self == ModelKind::Edf
    }
}

/// What a run is: written once as `run.json` when the run starts, checked on every resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// The benchmark task (`mug-on-hanger`, …).
    pub task: SimTask,
    /// The model preset.
    pub preset: PresetName,
    /// The run's seed (every model's training seed derives from it).
    pub seed: u64,
    /// Demonstrations (episodes of the demo split) in the dataset.
    pub demos: u64,
    /// Optimizer steps of each pick score model (and of each place score model in runs
    /// written before `place_steps` existed).
    pub score_steps: u64,
    /// Optimizer steps of each place score model; absent in runs written before this field
    /// existed, which trained them `score_steps` ([`RunInfo::steps_of`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_steps: Option<u64>,
    /// Width multiplier of the place score models over the preset's widths
    /// ([`edf_model::ModelConfig::preset_widened`]); absent means 1, as in every run written
    /// before this field existed ([`RunInfo::width_of`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_width: Option<usize>,
    /// Scale augmentation `[lo, hi]` of the place score models' training
    /// ([`edf_model::TrainConfig::scale_augment`]); absent: none, as in every run written
    /// before this field existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_scale_augment: Option<[f64; 2]>,
    /// Decay of the moving average of the parameters that every model of the run keeps and
    /// runs on ([`edf_model::TrainConfig::ema_decay`]); absent: none, as in every run written
    /// before this field existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema: Option<f64>,
    /// Optimizer steps of each critic.
    pub critic_steps: u64,
    /// Width and height (pixels) of every simulated camera, for the demonstrations and for
    /// the observations at evaluation (the clouds' density must match).
    #[serde(default = "default_camera")]
    pub camera: [usize; 2],
    /// Adam learning rate of every model (runs written before this field existed used the
    /// reference's 3e-4).
    #[serde(default = "reference_lr")]
    pub lr: f64,
    /// Diffusion origins (noisy poses) per time interval in each score model's training step
    /// (runs written before this field existed used the reference's 10).
    #[serde(default = "reference_origins")]
    pub origins: usize,
    /// Diffusion origins per time interval in each place score model's step; absent in runs
    /// written before this field existed, whose place models took `origins`
    /// ([`RunInfo::origins_of`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_origins: Option<usize>,
    /// The models of the run (absent in EDF runs, which every run before this field was).
    /// In an SE(3)-DiF run `score_steps` and `place_steps` are the pick and place models'
    /// steps, `critic_steps` is 0, `lr` the feature net's and energy head's Adam rate (the
    /// encoders' is half of it) and `origins` the noisy poses per step.
    #[serde(default, skip_serializing_if = "ModelKind::is_edf")]
    pub model: ModelKind,
    /// SE(3)-DiF runs: whether the models see only the target object's points (the
    /// manipulated object for the pick, the placement target for the place); absent in EDF
    /// runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmentation: Option<bool>,
}

impl RunInfo {
    /// Optimizer steps of the score model of `stage`: `score_steps` for the pick,
    /// `place_steps` (else `score_steps`) for the place.
    pub fn steps_of(&self, stage: Stage) -> u64 {
        match stage {
            Stage::Pick => self.score_steps,
            Stage::Place => self.place_steps.unwrap_or(self.score_steps),
        }
    }

    /// Diffusion origins per time interval of the score models of `stage`: `origins` for the
    /// pick, `place_origins` (else `origins`) for the place.
    pub fn origins_of(&self, stage: Stage) -> usize {
        match stage {
            Stage::Pick => self.origins,
            Stage::Place => self.place_origins.unwrap_or(self.origins),
        }
    }

    /// Width multiplier of the score models of `stage`: 1 for the pick, `place_width` (else
    /// 1) for the place. The critics keep the preset's widths.
    pub fn width_of(&self, stage: Stage) -> usize {
        match stage {
            Stage::Pick => 1,
            Stage::Place => self.place_width.unwrap_or(1),
        }
    }
}

/// The reference's diffusion origins per time interval, 10 (docs/METHOD.md §2.4, §5).
pub fn reference_origins() -> usize {
    10
}

/// The reference's Adam learning rate, 3e-4 (docs/METHOD.md §5).
pub fn reference_lr() -> f64 {
    edf_model::AdamConfig::default().lr
}

/// The cameras' default resolution, 320 × 240 (`edf_sim::camera::RenderConfig::default`).
pub fn default_camera() -> [usize; 2] {
    [320, 240]
}

/// The largest camera side, in pixels.
pub const MAX_CAMERA_SIDE: usize = 2048;
/// The most pixels per camera (1280 × 1024): the nine ceiling cameras of a render then hold
/// about 12 million points.
pub const MAX_CAMERA_PIXELS: usize = 1280 * 1024;

/// Checks a camera resolution: each side 8 to [`MAX_CAMERA_SIDE`] pixels, at most
/// [`MAX_CAMERA_PIXELS`] pixels.
///
/// # Errors
/// A resolution outside the limits, with the limits.
pub fn check_camera([w, h]: [usize; 2]) -> Result<()> {
    if !(8..=MAX_CAMERA_SIDE).contains(&w) || !(8..=MAX_CAMERA_SIDE).contains(&h) {
        bail!("camera resolution {w}x{h}: each side must be 8 to {MAX_CAMERA_SIDE} pixels");
    }
    if w * h > MAX_CAMERA_PIXELS {
        bail!(
            "camera resolution {w}x{h}: {} pixels per camera, at most {MAX_CAMERA_PIXELS} \
             (1280x1024) are allowed",
            w * h
        );
    }
    Ok(())
}

impl RunInfo {
    /// The demonstration configuration of this run: `edf_sim`'s defaults (physics filter,
    /// perfect depth) at the run's camera resolution.
    pub fn demo_config(&self) -> edf_sim::demo::DemoConfig {
        let mut cfg = edf_sim::demo::DemoConfig::default();
        [cfg.scene.width, cfg.scene.height] = self.camera;
        [cfg.grasp.width, cfg.grasp.height] = self.camera;
        cfg
    }
}

/// A run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run directory at `root` (nothing is created).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The directory itself.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `RUN/run.json`.
    pub fn info_path(&self) -> PathBuf {
        self.root.join(RUN_INFO)
    }

    /// `RUN/dataset/demos.mcap`.
    pub fn dataset_path(&self) -> PathBuf {
        self.root.join("dataset").join("demos.mcap")
    }

    /// `RUN/models/<stage>-<role>/`.
    pub fn model_dir(&self, id: ModelId) -> PathBuf {
        self.root.join("models").join(id.name())
    }

    /// `RUN/models/<stage>-se3dif/`: the SE(3)-DiF model of `stage`.
    pub fn se3dif_dir(&self, stage: Stage) -> PathBuf {
        self.root
            .join("models")
            .join(format!("{}-se3dif", stage.name()))
    }

    /// `RUN/eval/`.
    pub fn eval_dir(&self) -> PathBuf {
        self.root.join("eval")
    }

    /// Reads `run.json`.
    ///
    /// # Errors
    /// When the file is missing or is not a run description; the message names the file.
    pub fn read_info(&self) -> Result<RunInfo> {
        let p = self.info_path();
        let text = std::fs::read_to_string(&p).with_context(|| {
            format!(
                "{} not found: {} is not a run directory (create one with `cargo xtask train`)",
                p.display(),
                self.root.display()
            )
        })?;
        let info: RunInfo = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a valid run description", p.display()))?;
        check_camera(info.camera).with_context(|| format!("{}: field camera", p.display()))?;
        Ok(info)
    }

    /// Writes `run.json` atomically (creating the directory).
    ///
    /// # Errors
    /// On I/O failure, naming the file.
    pub fn write_info(&self, info: &RunInfo) -> Result<()> {
        std::fs::create_dir_all(&self.root)
            .with_context(|| format!("creating {}", self.root.display()))?;
        let json = serde_json::to_vec_pretty(info)?;
        Ok(write_file(&self.info_path(), &json)?)
    }

    /// Creates `run.json` with `info` unless the run has one already (creating the directory);
    /// returns whether this call created it. Of several processes starting the same run at
    /// once (`edf train --only` per model, the Ray driver), exactly one creates the file and
    /// the others read the winner's description and compare it with theirs
    /// (`edf_data::atomic::create_file`).
    ///
    /// # Errors
    /// On I/O failure, naming the file.
    pub fn create_info(&self, info: &RunInfo) -> Result<bool> {
        std::fs::create_dir_all(&self.root)
            .with_context(|| format!("creating {}", self.root.display()))?;
        let json = serde_json::to_vec_pretty(info)?;
        Ok(edf_data::atomic::create_file(&self.info_path(), &json)?)
    }
}

pub use edf_data::protect::{protected_ancestor, refuse_protected, resolve_path};

/// The lock file of a model directory, held while a process trains that model.
pub const TRAIN_LOCK: &str = "train.lock";

/// An exclusive lock on a model directory (`train.lock`, released when dropped or when the
/// process dies), so two processes never train, checkpoint and prune one model at once.
#[derive(Debug)]
pub struct ModelLock {
    _file: std::fs::File,
}

impl ModelLock {
    /// Takes the lock of `dir` (creating the directory), recording this process's id in it.
    ///
    /// # Errors
    /// When another process holds it (the message names that process's id), or on I/O failure.
    pub fn acquire(dir: &Path) -> Result<Self> {
        let file = pid_lock(dir, TRAIN_LOCK, |path, holder| {
            format!(
                "{} is locked: {} is training this model in the same directory; wait for it to \
                 finish (or stop it), or train other models with --only",
                path.display(),
                if holder.is_empty() {
                    "another process".to_owned()
                } else {
                    format!("process {holder}")
                }
            )
        })?;
        Ok(Self { _file: file })
    }
}

/// Takes an exclusive lock on `dir/name` (creating the directory; released when the returned
/// file is dropped or the process dies) and records this process's id in it. When another
/// process holds it, the error is `busy(path, holder's recorded id)`.
///
/// # Errors
/// When the lock is held, or on I/O failure (naming the file).
pub fn pid_lock(
    dir: &Path,
    name: &str,
    busy: impl FnOnce(&Path, &str) -> String,
) -> Result<std::fs::File> {
    use std::io::Write;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(name);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            bail!("{}", busy(&path, holder.trim()));
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("locking {}", path.display()));
        }
    }
    file.set_len(0)
        .and_then(|()| write!(file, "{}", std::process::id()))
        .and_then(|()| file.flush())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn six_models_with_distinct_directories() {
        let ids = ModelId::all();
        assert_eq!(ids.len(), 6);
        let run = RunDir::new("/r");
        let mut dirs: Vec<_> = ids.iter().map(|&i| run.model_dir(i)).collect();
        dirs.sort();
        dirs.dedup();
        assert_eq!(dirs.len(), 6);
        assert_eq!(ids[0].name(), "pick-low");
        assert_eq!(ids[5].name(), "place-critic");
    }

    #[test]
    fn run_info_round_trips_and_missing_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path().join("run"));
        let err = run.read_info().unwrap_err().to_string();
        assert!(
            err.contains("run.json") && err.contains("cargo xtask train"),
            "{err}"
        );
        let info = RunInfo {
            task: SimTask::MugOnHanger,
            preset: PresetName::Cpu,
            seed: 3,
            demos: 10,
            score_steps: 100,
            place_steps: Some(200),
            place_width: None,
            place_scale_augment: None,
            ema: None,
            critic_steps: 50,
            camera: [64, 48],
            lr: 1e-3,
            origins: 40,
            place_origins: Some(100),
            model: Default::default(),
            segmentation: None,
        };
        run.write_info(&info).unwrap();
        assert_eq!(run.read_info().unwrap(), info);
        assert!("gpu".parse::<PresetName>().is_err());
    }

    #[test]
    fn fixtures_are_protected_through_symbolic_links() {
        let dir = tempfile::tempdir().unwrap();
        let ws = dir.path().join("ws");
        std::fs::create_dir_all(ws.join("fixtures/checkpoints/shipped")).unwrap();
        std::fs::create_dir_all(ws.join("runs")).unwrap();
        std::os::unix::fs::symlink(ws.join("fixtures/checkpoints"), dir.path().join("link"))
            .unwrap();
        for bad in [
            ws.join("fixtures"),
            ws.join("fixtures/checkpoints/shipped"),
            ws.join("fixtures/new/deeper"),
            ws.join("runs/../fixtures/x"),
            dir.path().join("link/shipped"),
            dir.path().join("link/not-yet/there"),
        ] {
            let err = refuse_protected("--out", &bad).unwrap_err().to_string();
            assert!(err.contains("--out") && err.contains("fixtures"), "{err}");
        }
        for fine in [
            ws.join("runs/a"),
            dir.path().join("fixtures-not"),
            ws.clone(),
        ] {
            refuse_protected("--out", &fine).unwrap();
        }
    }

    #[test]
    fn a_model_directory_has_one_trainer_at_a_time() {
        let dir = tempfile::tempdir().unwrap();
        let m = dir.path().join("models/pick-low");
        let held = ModelLock::acquire(&m).unwrap();
        let err = ModelLock::acquire(&m).unwrap_err().to_string();
        assert!(
            err.contains("train.lock") && err.contains(&format!("process {}", std::process::id())),
            "{err}"
        );
        drop(held);
        ModelLock::acquire(&m).expect("free again once the holder is gone");
    }
}
