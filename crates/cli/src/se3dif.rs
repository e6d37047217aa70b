//! The SE(3)-DiffusionFields baseline (`edf-se3dif`) in the benchmark's pipelines:
//! `edf train --model se3dif` and its policy in `edf eval`.
//!
//! **Training.** On the run's demonstration dataset (the one `edf train` generates for the
//! EDF models), one model per stage, `RUN/models/{pick,place}-se3dif/`. Each demonstration
//! step is one [`TrainingExample`] ([`examples`]):
//!
//! - `scene`: the step's scene cloud; with segmentation only the points labelled with the
//!   target object (the clouds' labels are the scene's object indices): the manipulated
//!   object for the pick, the placement target for the place;
//! - `grasp` (place): the step's grasp cloud, TCP frame;
//! - `targets`: the demonstrated TCP poses;
//! - `sdf_points`, `sdf_values`: [`SDF_SAMPLES`] samples of the exact signed distance of the
//!   simulator's collision geometry ([`edf_sim::sdf::ObjectSdf`]), half uniform in the
//!   object's bounds grown by [`SDF_MARGIN_M`], half near its surface: for the pick the
//!   manipulated object where the episode's spec puts it, for the place the same object
//!   carried to the demonstrated place pose (`place_tcp · pick_tcp⁻¹ · object pose`: the
//!   planned grasp; the demonstration's place observation uses the grasp the physics filter
//!   measured, a few millimetres from it).
//!
//! The models train one after the other with `edf_se3dif::Trainer::step_at`, whose step `k`
//! draws its example and its randomness from the model's seed and `k` alone; a training
//! checkpoint (`edf_se3dif::checkpoint::save_training`: parameters, Adam moments, step count,
//! one atomically written tensor file) every `--checkpoint-every` steps and at the end. An
//! interrupted run resumes from the last checkpoint and takes the steps an uninterrupted run
//! takes, so its models are the same. A progress bar per model; `metrics.jsonl` (one line per
//! step) and `loss.png` beside the checkpoint.
//!
//! **Evaluation** ([`Se3DifPolicy`]): per stage, the scene cloud of the observation
//! (segmented as in training) and for the place the grasp cloud, each subsampled to the
//! training's `cloud_points`, are encoded; annealed Langevin sampling draws `--pick-samples` /
//! `--place-samples` poses and the lowest-energy one is executed. There is no critic, no
//! collision check and no push-out (`edf_se3dif` has none).

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use candle_core::DType;
use edf_data::{Dataset, PointCloud};
use edf_lie::Se3;
use edf_se3dif::checkpoint;
use edf_se3dif::segment::select_by_label;
use edf_se3dif::train::StepMetrics;
use edf_se3dif::{Se3DifConfig, Se3DifModel, TrainConfig, Trainer, TrainingExample};
use edf_sim::scene::Scene;
use edf_sim::sdf::ObjectSdf;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::plot::loss_curves;
use crate::progress::{say, say_trained};
use crate::run::{PresetName, RunDir, RunInfo, Stage};
use edf_data::atomic::write_file;

/// Signed-distance samples per demonstration step.
pub const SDF_SAMPLES: usize = 2000;
/// How far (m) beyond the object's bounds the SDF samples reach.
pub const SDF_MARGIN_M: f64 = 0.06;
/// Standard deviation (m) of the near-surface SDF samples about the surface.
pub const SDF_SURFACE_STD_M: f64 = 0.005;

/// The training dtype of the models.
pub const DTYPE: DType = DType::F32;

/// Steps per model when `--steps` / `--place-steps` are not given: 2010, the EDF reference's
/// simulation schedule (10 demonstrations × 201 epochs, one demonstration per step as here),
/// for both presets; not tuned for SE(3)-DiF (docs/SE3DIF.md, "Training and evaluating it").
pub const DEFAULT_STEPS: u64 = 2010;

/// Adam rate of the feature net and the energy head when `--lr` is not given (the reference's
/// 1e-3; the encoders train at half the rate, as the reference's 5e-4).
pub fn default_lr() -> f64 {
    TrainConfig::paper().lr_feature
}

/// Noisy poses per step when `--origins` is not given: the preset's (`cpu` 64, `paper` 200).
pub fn default_poses(preset: PresetName) -> usize {
    train_preset(preset).poses_per_step
}

fn train_preset(preset: PresetName) -> TrainConfig {
    match preset {
        PresetName::Cpu => TrainConfig::cpu(),
        PresetName::Reference => TrainConfig::paper(),
    }
}

/// The model and training configurations of the `stage` model of an SE(3)-DiF run: the
/// `cpu` preset is `Se3DifConfig::cpu` / `TrainConfig::cpu`, `reference` the paper's; the
/// run's `lr` for the feature net and head, half of it for the encoders; `origins` noisy poses
/// per step.
pub fn configs(info: &RunInfo, stage: Stage) -> (Se3DifConfig, TrainConfig) {
    let place = stage == Stage::Place;
    let m = match info.preset {
        PresetName::Cpu => Se3DifConfig::cpu(place),
        PresetName::Reference => Se3DifConfig::paper(place),
    };
    let mut t = train_preset(info.preset);
    t.lr_feature = info.lr;
    t.lr_head = info.lr;
    t.lr_encoder = info.lr / 2.0;
    t.poses_per_step = info.origins;
    (m, t)
}

/// The training seed of the `stage` model: the run's seed mixed with the model's name
/// (FNV-1a, as the EDF models' seeds).
pub fn model_seed(seed: u64, stage: Stage) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for b in format!("{}-se3dif", stage.name()).bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

pub(crate) fn positions(c: &PointCloud) -> Vec<[f32; 3]> {
    c.points().iter().map(|p| [p.x, p.y, p.z]).collect()
}

/// The positions of `cloud`, only those labelled `label` when `segment` is set.
///
/// # Errors
/// A cloud without labels, or no point with the label.
pub fn scene_points(cloud: &PointCloud, segment: bool, label: usize) -> Result<Vec<[f32; 3]>> {
    let pts = positions(cloud);
    if !segment {
        return Ok(pts);
    }
    let labels = cloud
        .labels()
        .context("segmentation: the scene cloud carries no labels")?;
    let labels: Vec<u32> = (0..cloud.len())
        .map(|i| labels.get(i).unwrap_or(u32::MAX))
        .collect();
    let label = u32::try_from(label).context("segmentation: object index out of range")?;
    Ok(select_by_label(&pts, &labels, &[label])?)
}

/// The training examples of `stage` from the run's dataset (see the module docs).
///
/// # Errors
/// A demonstration whose episode or step cannot be rebuilt, an object without a distance
/// field, or (with segmentation) a cloud without the target's points; the message names the
/// demonstration.
pub fn examples(ds: &Dataset, info: &RunInfo, stage: Stage) -> Result<Vec<TrainingExample>> {
    let segment = info.segmentation.unwrap_or(false);
    let mut rng = ChaCha8Rng::seed_from_u64(model_seed(info.seed, stage) ^ 0x5DF);
    ds.demos
        .iter()
        .enumerate()
        .map(|(n, d)| {
            let m = &d.meta;
            let k: usize = m
                .extra
                .get("step")
                .map_or(Ok(0), |s| s.parse())
                .with_context(|| format!("demonstration {n}: field extra.step"))?;
            let what = format!("demonstration {n} (episode {}, step {k})", m.episode);
            let id = EpisodeId::try_new(info.task, Scenario::Default, Split::Demo, m.episode)
                .with_context(|| what.clone())?;
            let spec = EpisodeSpec::generate(id).with_context(|| what.clone())?;
            let ts = *spec
                .steps
                .get(k)
                .with_context(|| format!("{what}: the episode has {} steps", spec.steps.len()))?;
            let scene = Scene::build(&spec);
            let object = &scene.objects[ts.object];
            let step = d.step(stage);
            let targets: Vec<Se3> = step.target_poses().iter().map(Se3::from_isometry).collect();
            let (label, grasp, sdf) = match stage {
                Stage::Pick => (ts.object, None, ObjectSdf::of_object(object)),
                Stage::Place => {
                    let pick = d.pick.target_poses().first().context("no pick pose")?;
                    let place = step.target_poses().first().context("no place pose")?;
                    let at = place * pick.inverse() * object.pose;
                    let grasp = positions(step.grasp_cloud());
                    (ts.target, Some(grasp), ObjectSdf::of_object_at(object, &at))
                }
            };
            let sdf = sdf.with_context(|| format!("{what}: the SDF of {}", object.name))?;
            let samples = sdf.sample(SDF_SAMPLES, SDF_MARGIN_M, SDF_SURFACE_STD_M, &mut rng);
            let scene_pts = scene_points(step.scene_cloud(), segment, label)
                .with_context(|| format!("{what}: the scene cloud"))?;
            Ok(TrainingExample {
                scene: scene_pts,
                grasp,
                targets,
                sdf_points: samples
                    .iter()
                    .map(|(p, _)| [p.x as f32, p.y as f32, p.z as f32])
                    .collect(),
                sdf_values: samples.iter().map(|(_, v)| *v as f32).collect(),
            })
        })
        .collect()
}

/// One `metrics.jsonl` line of an SE(3)-DiF model.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
struct Metric {
    step: u64,
    example: usize,
    loss: f64,
    score_loss: f64,
    sdf_loss: f64,
    steps_per_second: f64,
}

fn metric_line(m: &Metric) -> Result<String> {
    let mut line = serde_json::to_string(m)?;
    line.push('\n');
    Ok(line)
}

/// The lines of the steps before `before` (a torn last line is dropped).
fn read_metrics(path: &Path, before: u64) -> Result<Vec<Metric>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let complete = text.rfind('\n').map_or("", |i| &text[..=i]);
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

fn plot(dir: &Path, name: &str, metrics: &[Metric]) -> Result<()> {
    let col = |f: fn(&Metric) -> f64| metrics.iter().map(f).collect::<Vec<_>>();
    loss_curves(
        dir,
        name,
        &metrics.iter().map(|m| m.step).collect::<Vec<_>>(),
        [
            ("total", col(|m| m.loss)),
            ("score", col(|m| m.score_loss)),
            ("sdf", col(|m| m.sdf_loss)),
        ],
    )
}

/// Trains (or resumes) the pick and the place model of the SE(3)-DiF run `run`.
///
/// # Errors
/// A checkpoint of another configuration, a failing step, or I/O; each message names the
/// directory.
pub fn train_all(
    run: &RunDir,
    info: &RunInfo,
    ds: &Dataset,
    checkpoint_every: u64,
    quiet: bool,
) -> Result<()> {
    let multi = MultiProgress::new();
    if quiet {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    for stage in Stage::ALL {
        train_stage(run, info, stage, ds, checkpoint_every, quiet, &multi)?;
    }
    Ok(())
}

fn train_stage(
    run: &RunDir,
    info: &RunInfo,
    stage: Stage,
    ds: &Dataset,
    every: u64,
    quiet: bool,
    multi: &MultiProgress,
) -> Result<()> {
    let name = format!("{}-se3dif", stage.name());
    let dir = run.se3dif_dir(stage);
    let _lock = crate::run::ModelLock::acquire(&dir)?;
    for p in edf_data::atomic::remove_orphaned_temp_files(&dir)? {
        say(
            multi,
            format!("{name}: removed {} (an interrupted write)", p.display()),
        );
    }
    let (mcfg, tcfg) = configs(info, stage);
    let seed = model_seed(info.seed, stage);
    let steps = info.steps_of(stage);
    let mut trainer = if dir.join(checkpoint::TENSORS_FILE).exists() {
        let t = checkpoint::load_training(&dir, DTYPE).with_context(|| {
            format!(
                "resuming {name} from {} (delete the directory to retrain it)",
                dir.display()
            )
        })?;
        if *t.model().config() != mcfg || *t.config() != tcfg {
            bail!(
                "{}: the checkpoint was trained with another configuration than this run's \
                 {name} model (another version, preset, --lr or --origins); delete the \
                 directory to retrain it",
                dir.display()
            );
        }
        t
    } else {
        let (model, store) = Se3DifModel::init(&mcfg, seed, DTYPE)?;
        Trainer::new(model, store, tcfg)?
    };
    let done = trainer.steps();
    if done >= steps {
        say(multi, format!("{name}: already trained ({done} steps)"));
        return Ok(());
    }
    let data = examples(ds, info, stage)?;
    let mpath = dir.join("metrics.jsonl");
    let mut metrics = read_metrics(&mpath, done)?;
    let mut text = String::new();
    for m in &metrics {
        text.push_str(&metric_line(m)?);
    }
    write_file(&mpath, text.as_bytes())?;
    let mut log = std::fs::OpenOptions::new()
        .append(true)
        .open(&mpath)
        .with_context(|| format!("opening {}", mpath.display()))?;
    let bar = if quiet {
        ProgressBar::hidden()
    } else {
        multi.add(ProgressBar::new(steps))
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:12} [{bar:30}] {pos}/{len} {msg} {elapsed} eta {eta}",
        )
        .expect("valid progress template")
        .progress_chars("=> "),
    );
    bar.set_prefix(name.clone());
    bar.set_position(done);
    let started = Instant::now();
    while trainer.steps() < steps {
        let t = Instant::now();
        let (m, example): (StepMetrics, usize) =
            trainer.step_at(&data, seed).with_context(|| {
                format!(
                    "training {name} (last good checkpoint in {})",
                    dir.display()
                )
            })?;
        let line = Metric {
            step: m.step,
            example,
            loss: m.loss,
            score_loss: m.score_loss,
            sdf_loss: m.sdf_loss,
            steps_per_second: 1.0 / t.elapsed().as_secs_f64().max(1e-9),
        };
        use std::io::Write;
        log.write_all(metric_line(&line)?.as_bytes())
            .with_context(|| format!("appending to {}", mpath.display()))?;
        metrics.push(line);
        let n = trainer.steps();
        bar.set_position(n);
        bar.set_message(format!("loss {:.4}", m.loss));
        if n == steps || n.is_multiple_of(every) {
            log.sync_data()
                .with_context(|| format!("syncing {}", mpath.display()))?;
            checkpoint::save_training(&dir, &trainer)
                .with_context(|| format!("writing the {name} checkpoint"))?;
            plot(&dir, &name, &metrics)?;
            if quiet {
                eprintln!("{name}: checkpoint at step {n}, loss {:.4}", m.loss);
            }
        }
    }
    bar.finish_and_clear();
    let losses: Vec<f64> = metrics.iter().map(|m| m.loss).collect();
    say_trained(multi, &name.to_string(), steps, started, &losses, &dir);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_seeds_differ_and_configs_follow_the_run() {
        assert_ne!(model_seed(0, Stage::Pick), model_seed(0, Stage::Place));
        assert_ne!(model_seed(0, Stage::Pick), model_seed(1, Stage::Pick));
        let info = RunInfo {
            task: edf_sim::spec::Task::MugOnHanger,
            preset: PresetName::Cpu,
            seed: 0,
            demos: 1,
            score_steps: 3,
            place_steps: Some(4),
            place_width: None,
            place_scale_augment: None,
            ema: None,
            critic_steps: 0,
            camera: [64, 48],
            lr: 2e-3,
            origins: 16,
            place_origins: None,
            model: crate::run::ModelKind::Se3dif,
            segmentation: Some(true),
        };
        let (m, t) = configs(&info, Stage::Place);
        assert!(m.place);
        assert_eq!(m, Se3DifConfig::cpu(true));
        assert_eq!((t.lr_feature, t.lr_head, t.lr_encoder), (2e-3, 2e-3, 1e-3));
        assert_eq!(t.poses_per_step, 16);
        assert!(!configs(&info, Stage::Pick).0.place);
        assert_eq!(default_poses(PresetName::Cpu), 64);
        assert_eq!(crate::eval::se3dif::langevin_config(Some(3)).final_steps, 3);
        assert_eq!(
            crate::eval::se3dif::langevin_config(None),
            edf_se3dif::LangevinConfig::default()
        );
    }

    #[test]
    fn segmentation_keeps_the_labelled_points() {
        let pts: Vec<nalgebra::Point3<f32>> = (0..6)
            .map(|i| nalgebra::Point3::new(i as f32, 0.0, 0.0))
            .collect();
        let cloud = PointCloud::try_new(
            pts,
            vec![[0.5; 3]; 6],
            Some(edf_data::Labels::U32(vec![0, 2, 2, 1, 2, 0])),
        )
        .unwrap();
        let seg = scene_points(&cloud, true, 2).unwrap();
        assert_eq!(seg, vec![[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [4.0, 0.0, 0.0]]);
        assert_eq!(scene_points(&cloud, false, 2).unwrap().len(), 6);
        assert!(scene_points(&cloud, true, 5).is_err());
    }
}
