//! The SE(3)-DiF baseline's policy (`edf eval` on a run of `edf train --model se3dif`):
//! loading its pick and place models and sampling poses through the episode runner.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use edf_sampler::RankedPose;
use edf_se3dif::checkpoint;
use edf_se3dif::{Conditioning, LangevinConfig, LangevinSampler, Se3DifModel};
use edf_sim::eval::{Decision, Policy as SimPolicy, PolicyError};
use edf_sim::observe::Observation;
use rand::Rng;
use rand::seq::index::sample as sample_indices;
use rand_chacha::ChaCha8Rng;

use super::policies::Decided;
use super::policy::StageSample;
use crate::run::{RunDir, RunInfo, Stage};
use crate::se3dif::{DTYPE, configs, positions, scene_points};

/// The two trained models of an SE(3)-DiF run and how the policy samples with them.
pub struct Se3DifModels {
    /// The pick model.
    pub pick: Se3DifModel,
    /// The place model.
    pub place: Se3DifModel,
    /// Segment the scene clouds to the target object (the run's setting).
    pub segmentation: bool,
    /// Scene points encoded per stage (the training's `cloud_points`).
    pub cloud_points: usize,
    /// The Langevin sampler.
    pub sampler: LangevinSampler,
    /// Pick samples per step.
    pub pick_samples: usize,
    /// Place samples per step.
    pub place_samples: usize,
}

impl Se3DifModels {
    /// Loads the run's two models, checked against the configurations its description
    /// implies and complete (every step of the run taken).
    ///
    /// # Errors
    /// A missing, corrupt, unfinished or incompatible checkpoint, naming the directory.
    pub fn load(
        run: &RunDir,
        info: &RunInfo,
        langevin: LangevinConfig,
        pick_samples: usize,
        place_samples: usize,
    ) -> Result<Self> {
        let load = |stage: Stage| -> Result<Se3DifModel> {
            let dir = run.se3dif_dir(stage);
            let (cfg, _) = configs(info, stage);
            let what = || {
                format!(
                    "loading the {}-se3dif model of {} ({} preset, task {})",
                    stage.name(),
                    run.root().display(),
                    info.preset.name(),
                    info.task
                )
            };
            let (model, _) = checkpoint::load(&dir, DTYPE).with_context(what)?;
            if *model.config() != cfg {
                bail!(
                    "{}: the model's configuration is not the one the run's {} preset implies",
                    dir.display(),
                    info.preset.name()
                );
            }
            let done = checkpoint::steps_of(&dir).with_context(what)?;
            if done < info.steps_of(stage) {
                bail!(
                    "{}: the model has {done} of its {} steps; finish training first (run the \
                     same `edf train` again)",
                    dir.display(),
                    info.steps_of(stage)
                );
            }
            Ok(model)
        };
        Ok(Self {
            pick: load(Stage::Pick)?,
            place: load(Stage::Place)?,
            segmentation: info.segmentation.unwrap_or(false),
            cloud_points: configs(info, Stage::Pick).1.cloud_points,
            sampler: LangevinSampler::new(langevin)
                .map_err(|e| anyhow::anyhow!("the SE(3)-DiF sampler: {e}"))?,
            pick_samples,
            place_samples,
        })
    }

    /// Samples the poses of `stage` for the observation: the chosen (lowest-energy) pose
    /// and every sample ranked by energy.
    ///
    /// # Errors
    /// A render, segmentation (no target point), the model or the sampler failing; the
    /// message names the stage.
    pub fn sample(
        &self,
        stage: Stage,
        obs: &Observation<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<StageSample> {
        let what = stage.name();
        let scene = obs.scene_cloud().map_err(|e| anyhow::anyhow!("{e}"))?;
        let grasp = match stage {
            Stage::Pick => None,
            Stage::Place => Some(positions(
                obs.grasp_cloud().map_err(|e| anyhow::anyhow!("{e}"))?,
            )),
        };
        let t1 = Instant::now();
        let ts = obs.task_step();
        let (model, n, label) = match stage {
            Stage::Pick => (&self.pick, self.pick_samples, ts.object),
            Stage::Place => (&self.place, self.place_samples, ts.target),
        };
        let cond = self.encode(stage, scene, grasp, label, rng)?;
        let encode_time = t1.elapsed();
        let t2 = Instant::now();
        let out = self
            .sampler
            .sample(model, &cond, n, rng)
            .with_context(|| format!("{what}: sampling {n} poses"))?;
        let sample_time = t2.elapsed();
        let best = out
            .first()
            .with_context(|| format!("{what}: no sample"))?
            .0
            .to_isometry();
        let kept = out
            .iter()
            .enumerate()
            .map(|(index, (pose, energy))| RankedPose {
                pose: *pose,
                energy: *energy,
                index,
            })
            .collect();
        Ok(StageSample {
            poses: out.iter().map(|(p, _)| *p).collect(),
            kept,
            collisions: Vec::new(),
            chosen: 0,
            best,
            pushed: None,
            trajectory: None,
            encode_time,
            sample_time,
            rank_time: Duration::ZERO,
            arm: None,
        })
    }

    /// Encodes one stage's observation as the sampler sees it: the scene cloud segmented to
    /// the stage's object (`label`: the picked object, or the place target; the run's
    /// segmentation setting) and `cloud_points` of it drawn from `rng`, and for the place the
    /// grasp cloud's positions, drawn the same way.
    ///
    /// # Errors
    /// Segmentation that leaves no point, or the model failing; the message names the stage.
    pub fn encode(
        &self,
        stage: Stage,
        scene: &edf_data::PointCloud,
        grasp: Option<Vec<[f32; 3]>>,
        label: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Conditioning> {
        let what = stage.name();
        let model = match stage {
            Stage::Pick => &self.pick,
            Stage::Place => &self.place,
        };
        let pts = scene_points(scene, self.segmentation, label)
            .with_context(|| format!("{what}: the scene cloud"))?;
        let pts = subsample(pts, self.cloud_points, rng);
        let grasp = grasp.map(|g| subsample(g, self.cloud_points, rng));
        model
            .encode(&pts, grasp.as_deref())
            .with_context(|| format!("{what}: encoding the observation"))
    }
}

/// At most `n` of `pts`, drawn without replacement (all, in order, when there are fewer).
fn subsample(pts: Vec<[f32; 3]>, n: usize, rng: &mut impl Rng) -> Vec<[f32; 3]> {
    if pts.len() <= n {
        return pts;
    }
    sample_indices(rng, pts.len(), n)
        .into_iter()
        .map(|i| pts[i])
        .collect()
}

/// The SE(3)-DiF policy of one episode, drawing from the episode's stream.
pub struct Se3DifPolicy<'m> {
    /// The models.
    pub models: &'m Se3DifModels,
    /// The episode's stream (pick, then place, of every step in turn).
    pub rng: ChaCha8Rng,
}

impl Se3DifPolicy<'_> {
    fn decide(
        &mut self,
        stage: Stage,
        obs: &Observation<'_>,
    ) -> Result<Decision<Decided>, PolicyError> {
        let sample = self
            .models
            .sample(stage, obs, &mut self.rng)
            .map_err(|e| PolicyError::failed(format!("{e:#}")))?;
        Ok(Decision::new(sample.best, Decided { sample }))
    }
}

impl SimPolicy for Se3DifPolicy<'_> {
    type Record = Decided;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.decide(Stage::Pick, obs)
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.decide(Stage::Place, obs)
    }
}

/// The sampler configuration of `edf eval` for SE(3)-DiF: the reference's 70 annealed and 50
/// noise-free steps, or `langevin_steps` of each.
pub fn langevin_config(langevin_steps: Option<usize>) -> LangevinConfig {
    let mut c = LangevinConfig::default();
    if let Some(n) = langevin_steps {
        c.annealed_steps = n;
        c.final_steps = n;
    }
    c
}
