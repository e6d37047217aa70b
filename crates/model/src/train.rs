//! Denoising score-matching training (docs/METHOD.md §2.4–2.5, §2.8, §5).
//!
//! One optimizer step uses one demonstration (`n_batches: 1`). For every time interval
//! `[t_max, t_min]` of the [`TrainConfig`], one `t ~ U[t_min, t_max]` is drawn, and
//! `n_origins` diffusion origins `x_ref` are drawn among the grasp points in contact with the
//! scene at the demonstrated pose `g0` (with several demonstrated poses, each sample's `g0` is
//! drawn uniformly among them, so the data distribution is their uniform mixture; weights = number of scene points within the contact
//! radius of the grasp point, scene moved into the end-effector frame by `g0⁻¹`; without
//! replacement as the reference's `torch.multinomial`). Each origin gives one noisy pose
//! `g = g0·Tr(x)·δ·Tr(−x)`, `δ ~ B_t`, and its target score carried to the end-effector origin
//! (`edf_lie::KernelSampler::diffuse`). The loss is
//!
//! ```text
//! L = mean_samples( ‖A√t s*_ω − ŝ_ω‖² + ‖L√t s*_ν − ŝ_ν‖² )
//! ```
//!
//! reported split into its angular and linear parts. Adam follows `torch.optim.Adam` with
//! coupled L2 weight decay and AMSGrad.
//!
//! **Fallback (documented):** when fewer grasp points than `n_origins` touch the scene, the
//! remaining origins are drawn again from the touching points with replacement (the reference
//! would raise inside `multinomial`). When none touches, [`TrainError::NoContact`] names the
//! demonstration.
//!
//! **Determinism and resume:** every random choice of step `k` comes from
//! `ChaCha8Rng::seed_from_u64(seed)` on stream `k` (the demonstration order of epoch `e` from
//! stream `2⁶³ + e`), so a run resumed from the checkpoint of step `k` (parameters, Adam moments
//! and the step counter) reproduces the uninterrupted run exactly.
//!
//! **Critic:** a [`crate::ModelKind::Critic`] model is trained with the same loss on its exact
//! autodiff score `−∂E` ([`crate::EdfModel::energy_scores`]); the loss's parameter gradient,
//! a mixed second derivative that candle's first-order autodiff does not give, is a central
//! difference of step `fd_step` along one direction per sample
//! ([`crate::EdfModel::critic_loss_terms`]).
//!
//! **Dropout:** optimizer steps run the encoders and the score head's forward passes inside an
//! [`edf_equivariant::nn::dropout::with_dropout`] scope at [`TrainConfig::alpha_drop`] and
//! [`TrainConfig::proj_drop`] (the reference's 0.1 and 0.1 in [`TrainConfig::reference`]); the
//! masks are seeded by the seed and the step on a stream of their own, so resuming reproduces
//! them. [`Trainer::evaluate`] runs without dropout. A critic drops only in its encoders: its
//! exact-score pass and its gradient pass must evaluate the same energy.
//!
//! **Not applied:** the colour/position augmentations of the real-robot configs (the
//! simulated data have none, as the reference's sim configs).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use edf_data::DemoStep;
use edf_equivariant::nn::SeededVarMap;
use edf_equivariant::nn::dropout::{Dropout, with_dropout};
use edf_equivariant::pointcloud::radius_bipartite;
use edf_lie::{Se3, Twist};
use nalgebra::Vector3;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{AdamConfig, ModelConfig, TrainConfig};
use crate::error::{ModelError, TrainError};
use crate::model::EdfModel;
use crate::preprocess::{Cloud, RawCloud};

/// One training demonstration step, preprocessed into internal units.
#[derive(Debug, Clone)]
pub struct TrainingExample {
    /// Name used in error messages (e.g. `mug_on_hanger/train/3/pick`).
    pub name: String,
    /// Scene cloud (world frame).
    pub scene: Cloud,
    /// Grasp cloud (end-effector frame).
    pub grasp: Cloud,
    /// The demonstrated end-effector poses (internal units): one, or several when the
    /// demonstrator gave several valid modes. Training draws each sample's target uniformly
    /// among them.
    pub targets: Vec<Se3>,
    /// The scene and grasp clouds before the voxel filter, which scale augmentation
    /// ([`TrainConfig::scale_augment`]) preprocesses again at each step's scale;
    /// [`TrainingExample::from_step_rescalable`] keeps them; [`TrainingExample::from_step`]
    /// and an example built from preprocessed clouds have none (and cannot train with scale
    /// augmentation).
    pub raw: Option<std::sync::Arc<RawClouds>>,
}

/// A demonstration step's clouds before the voxel filter (metres).
#[derive(Debug, Clone, PartialEq)]
pub struct RawClouds {
    /// The scene cloud (world frame), after the preset's crop.
    pub scene: RawCloud,
    /// The grasp cloud (end-effector frame).
    pub grasp: RawCloud,
}

impl TrainingExample {
    /// Preprocesses a demonstration step with the model's [`crate::PreprocessConfig`], keeping
    /// all of its target poses (and not its raw clouds).
    pub fn from_step(name: &str, step: &DemoStep, cfg: &ModelConfig) -> Result<Self, ModelError> {
        Self::build(name, step, cfg, false)
    }

    /// [`TrainingExample::from_step`], also keeping the raw clouds that scale augmentation
    /// ([`TrainConfig::scale_augment`]) preprocesses again at every step.
    pub fn from_step_rescalable(
        name: &str,
        step: &DemoStep,
        cfg: &ModelConfig,
    ) -> Result<Self, ModelError> {
        Self::build(name, step, cfg, true)
    }

    fn build(
        name: &str,
        step: &DemoStep,
        cfg: &ModelConfig,
        keep_raw: bool,
    ) -> Result<Self, ModelError> {
        let raw = RawClouds {
            scene: RawCloud::scene(step.scene_cloud(), &cfg.preprocess),
            grasp: RawCloud::grasp(step.grasp_cloud()),
        };
        let (scene, grasp, raw) = if keep_raw {
            let scene = raw.scene.preprocess(1.0, &cfg.preprocess)?;
            let grasp = raw.grasp.preprocess(1.0, &cfg.preprocess)?;
            (scene, grasp, Some(std::sync::Arc::new(raw)))
        } else {
            let scene = raw.scene.into_cloud(&cfg.preprocess)?;
            let grasp = raw.grasp.into_cloud(&cfg.preprocess)?;
            (scene, grasp, None)
        };
        let targets = step
            .target_poses()
            .iter()
            .map(|p| {
                let g = Se3::from_isometry(p);
                Se3::new(
                    *g.rotation(),
                    g.translation() * cfg.preprocess.unit_per_metre,
                )
            })
            .collect();
        Ok(Self {
            name: name.into(),
            scene,
            grasp,
            targets,
            raw,
        })
    }

    /// This demonstration `scale` times the size: its raw clouds scaled about their frames'
    /// origins and preprocessed again with `cfg`, its target translations scaled (rotations
    /// kept), so every target still maps the grasp cloud onto the scene as before.
    ///
    /// # Errors
    /// [`TrainError::Config`] for an example without raw clouds; a preprocessing error.
    pub fn scaled(
        &self,
        scale: f64,
        cfg: &crate::PreprocessConfig,
    ) -> Result<TrainingExample, TrainError> {
        let raw = self.raw.as_ref().ok_or_else(|| TrainError::Config {
            field: "scale_augment".into(),
            expected: format!(
                "examples that keep their raw clouds (TrainingExample::from_step_rescalable); {} \
                 has none",
                self.name
            ),
        })?;
        Ok(Self {
            name: self.name.clone(),
            scene: raw.scene.preprocess(scale, cfg)?,
            grasp: raw.grasp.preprocess(scale, cfg)?,
            targets: self
                .targets
                .iter()
                .map(|g| Se3::new(*g.rotation(), g.translation() * scale))
                .collect(),
            raw: None,
        })
    }
}

/// For every grasp point, the number of scene points within `radius` at the pose `g0`.
pub fn contact_counts(scene: &Cloud, grasp: &Cloud, g0: &Se3, radius: f64) -> Vec<usize> {
    let inv = g0.inverse();
    let local: Vec<[f64; 3]> = scene
        .positions()
        .iter()
        .map(|p| {
            let v = inv.transform_point(&Vector3::from(*p));
            [v.x, v.y, v.z]
        })
        .collect();
    let mut counts = vec![0; grasp.len()];
    if let Ok(e) = radius_bipartite(&local, grasp.positions(), radius, None) {
        for &d in &e.dst {
            counts[d as usize] += 1;
        }
    }
    counts
}

/// Draws `n` diffusion origins among the grasp points with weights `counts` (see the
/// [module docs](self) for the without-replacement rule and its fallback).
pub fn sample_origins(
    ex: &TrainingExample,
    counts: &[usize],
    n: usize,
    radius: f64,
    rng: &mut impl Rng,
) -> Result<Vec<Vector3<f64>>, TrainError> {
    let mut pool: Vec<(usize, f64)> = counts
        .iter()
        .enumerate()
        .filter(|(_, c)| **c > 0)
        .map(|(i, c)| (i, *c as f64))
        .collect();
    if pool.is_empty() {
        return Err(TrainError::NoContact {
            demo: ex.name.clone(),
            radius,
        });
    }
    let all = pool.clone();
    let draw = |pool: &[(usize, f64)], rng: &mut dyn rand::RngCore| {
        let total: f64 = pool.iter().map(|p| p.1).sum();
        let mut u = rng.random::<f64>() * total;
        for (k, p) in pool.iter().enumerate() {
            if u < p.1 {
                return k;
            }
            u -= p.1;
        }
        pool.len() - 1
    };
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let k = if pool.is_empty() {
            draw(&all, rng)
        } else {
            draw(&pool, rng)
        };
        let i = if pool.is_empty() {
            all[k].0
        } else {
            pool.remove(k).0
        };
        out.push(Vector3::from(ex.grasp.positions()[i]));
    }
    Ok(out)
}

/// How many of `n` samples go to each of `k` target poses: all to the only one, else each
/// sample's target drawn uniformly (so the demonstrated modes are a uniform mixture). Returns
/// `(target index, count)` for the targets drawn at least once, in index order.
fn target_draws(k: usize, n: usize, rng: &mut impl Rng) -> Vec<(usize, usize)> {
    if k == 1 {
        return vec![(0, n)];
    }
    let mut per = vec![0; k];
    for _ in 0..n {
        per[rng.random_range(0..k)] += 1;
    }
    per.into_iter()
        .enumerate()
        .filter(|(_, c)| *c > 0)
        .collect()
}

/// Adds the target pose's index to a missing-contact error of a multi-target example.
fn name_target(e: TrainError, ex: &TrainingExample, j: usize) -> TrainError {
    match e {
        TrainError::NoContact { demo, radius } if ex.targets.len() > 1 => TrainError::NoContact {
            demo: format!("{demo} (target pose {j})"),
            radius,
        },
        e => e,
    }
}

/// A progress event.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum TrainEvent {
    /// An optimizer step finished.
    Step {
        /// The step (0-based).
        step: u64,
        /// Index of the training example used (a seeded permutation per epoch).
        example: usize,
        /// Total loss.
        loss: f64,
        /// Angular part `mean ‖A√t s*_ω − ŝ_ω‖²`.
        angular: f64,
        /// Linear part `mean ‖L√t s*_ν − ŝ_ν‖²`.
        linear: f64,
        /// Steps per second since the run started.
        steps_per_second: f64,
    },
    /// A checkpoint was written.
    Checkpoint {
        /// Steps completed.
        step: u64,
        /// The manifest file.
        path: String,
    },
}

/// The losses of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLoss {
    /// Total loss.
    pub loss: f64,
    /// Angular part.
    pub angular: f64,
    /// Linear part.
    pub linear: f64,
}

/// `torch.optim.Adam` with coupled L2 weight decay and optional AMSGrad, over named variables
/// (updated in name order).
struct Adam {
    cfg: AdamConfig,
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    vmax: Vec<Tensor>,
    t: u64,
}

impl Adam {
    fn new(cfg: AdamConfig, vars: &SeededVarMap) -> candle_core::Result<Self> {
        let data = vars.varmap.data().lock().expect("varmap lock");
        let mut named: Vec<(String, Var)> =
            data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        drop(data);
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let m = named
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<candle_core::Result<_>>()?;
        let vv = named
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<candle_core::Result<_>>()?;
        let vmax = named
            .iter()
            .map(|(_, v)| zeros(v))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self {
            cfg,
            vars: named,
            m,
            v: vv,
            vmax,
            t: 0,
        })
    }

    /// Checks every gradient, then updates.
    fn step(
        &mut self,
        grads: &candle_core::backprop::GradStore,
        step: u64,
        lr: f64,
    ) -> Result<(), TrainError> {
        let mut gs = Vec::with_capacity(self.vars.len());
        for (name, var) in &self.vars {
            let g = grads.get(var.as_tensor()).cloned();
            if let Some(g) = &g {
                let s = g
                    .sqr()?
                    .sum_all()?
                    .to_dtype(DType::F64)?
                    .to_scalar::<f64>()?;
                if !s.is_finite() {
                    return Err(TrainError::NonFinite {
                        what: format!("gradient of {name}"),
                        step,
                    });
                }
            }
            gs.push(g);
        }
        self.t += 1;
        let c = &self.cfg;
        let bc1 = 1.0 - c.beta1.powi(self.t as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t as i32);
        for (k, g) in gs.into_iter().enumerate() {
            let Some(g) = g else { continue };
            // Detached: an expression of the variable itself would record its op, so every
            // moment would keep the previous step's moment (and its gradient) alive through
            // the op graph, and memory would grow with every step.
            let theta = self.vars[k].1.as_tensor().detach();
            let g = (g.detach() + (&theta * c.weight_decay)?)?;
            self.m[k] = ((&self.m[k] * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
            self.v[k] = ((&self.v[k] * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
            let second = if c.amsgrad {
                self.vmax[k] = self.vmax[k].maximum(&self.v[k])?;
                &self.vmax[k]
            } else {
                &self.v[k]
            };
            let denom = ((second.sqrt()? / bc2.sqrt())? + c.eps)?;
            let upd = ((&self.m[k] / denom)? * (lr / bc1))?;
            self.vars[k].1.set(&(theta - upd)?)?;
        }
        Ok(())
    }
}

/// The checkpoint manifest (`checkpoint.json`), written after its tensor file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointManifest {
    /// Steps completed.
    pub step: u64,
    /// The safetensors file (relative to the manifest's directory).
    pub tensors: String,
    /// The full model configuration.
    pub model: ModelConfig,
    /// The training configuration.
    pub train: TrainConfig,
}

/// The manifest's file name inside a checkpoint directory.
pub const MANIFEST: &str = "checkpoint.json";

/// A model with its optimizer and step counter.
pub struct Trainer {
    model: EdfModel,
    adam: Adam,
    /// The moving average of the parameters, in the optimizer's variable order
    /// ([`TrainConfig::ema_decay`]).
    ema: Option<Vec<Tensor>>,
    cfg: TrainConfig,
    step: u64,
    timing: StepTiming,
}

/// Where the wall time of the last [`Trainer::step`] went (seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTiming {
    /// The loss: encoders, fields and the DSM (or critic) loss terms.
    pub forward_s: f64,
    /// The backward pass (candle's autodiff through the fused kernels).
    pub backward_s: f64,
    /// The optimizer update.
    pub update_s: f64,
}

impl Trainer {
    /// A fresh model initialized from `train.seed`.
    pub fn new(model: &ModelConfig, train: TrainConfig) -> Result<Self, TrainError> {
        train.validate()?;
        let vars = SeededVarMap::new(train.seed);
        let m = EdfModel::new(model, vars.var_builder(DType::F32, &Device::Cpu))?;
        let adam = Adam::new(train.adam.clone(), &vars)?;
        let ema = match train.ema_decay {
            None => None,
            Some(_) => Some(
                adam.vars
                    .iter()
                    .map(|(_, v)| v.as_tensor().detach().copy())
                    .collect::<candle_core::Result<_>>()?,
            ),
        };
        Ok(Self {
            model: m,
            adam,
            ema,
            cfg: train,
            step: 0,
            timing: StepTiming::default(),
        })
    }

    /// The model.
    pub fn model(&self) -> &EdfModel {
        &self.model
    }

    /// Steps completed.
    pub fn steps_done(&self) -> u64 {
        self.step
    }

    /// The training configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The loss of step `step` on `ex` as a differentiable scalar (for the critic, a scalar
    /// whose parameter gradient is the loss's, see [`EdfModel::critic_loss_terms`]), with its
    /// exact parts.
    ///
    /// With `training`, the forward passes run inside an [`with_dropout`] scope at the
    /// configured rates (masks seeded by the seed and `step`); [`Trainer::evaluate`] passes
    /// `false` (inference semantics, as `model.eval()`).
    fn loss(
        &self,
        ex: &TrainingExample,
        step: u64,
        training: bool,
    ) -> Result<(Tensor, StepLoss), TrainError> {
        dsm_loss(&self.model, &self.cfg, ex, step, training)
    }

    /// The loss on `ex` with the random draws (times, origins, noise, FPS starts) of step
    /// `stream`, without updating anything: a fixed set of streams gives a fixed evaluation.
    pub fn evaluate(&self, ex: &TrainingExample, stream: u64) -> Result<StepLoss, TrainError> {
        Ok(self.loss(ex, stream, false)?.1)
    }

    /// One optimizer step on `ex`. A non-finite loss or gradient returns
    /// [`TrainError::NonFinite`] naming the step and leaves the parameters untouched.
    pub fn step(&mut self, ex: &TrainingExample) -> Result<StepLoss, TrainError> {
        let t0 = Instant::now();
        let (loss, parts) = self.loss(ex, self.step, true)?;
        let t1 = Instant::now();
        if !parts.loss.is_finite() {
            return Err(TrainError::NonFinite {
                what: "loss".into(),
                step: self.step,
            });
        }
        let grads = loss.backward()?;
        let t2 = Instant::now();
        let lr = self.cfg.adam.lr * self.cfg.lr_schedule.factor(self.step, self.cfg.steps);
        self.adam.step(&grads, self.step, lr)?;
        self.step += 1;
        self.update_average()?;
        self.timing = StepTiming {
            forward_s: (t1 - t0).as_secs_f64(),
            backward_s: (t2 - t1).as_secs_f64(),
            update_s: t2.elapsed().as_secs_f64(),
        };
        Ok(parts)
    }

    /// Moves the parameters' moving average towards the parameters (nothing without
    /// [`TrainConfig::ema_decay`]); `self.step` is the number of steps done.
    fn update_average(&mut self) -> candle_core::Result<()> {
        let (Some(ema), Some(decay)) = (self.ema.as_mut(), self.cfg.ema_decay) else {
            return Ok(());
        };
        let k = self.step as f64;
        let d = decay.min((1.0 + k) / (10.0 + k));
        for (avg, (_, var)) in ema.iter_mut().zip(&self.adam.vars) {
            *avg = ((&*avg * d)? + (var.as_tensor().detach() * (1.0 - d))?)?;
        }
        Ok(())
    }

    /// The parameters' moving average by variable path, when the configuration keeps one
    /// ([`TrainConfig::ema_decay`]): the weights a loaded checkpoint of this trainer runs on.
    pub fn averaged_parameters(&self) -> Option<BTreeMap<String, Tensor>> {
        let ema = self.ema.as_ref()?;
        Some(
            self.adam
                .vars
                .iter()
                .zip(ema)
                .map(|((name, _), t)| (name.clone(), t.clone()))
                .collect(),
        )
    }

    /// Where the last [`Trainer::step`]'s wall time went (zeros before the first).
    pub fn last_step_timing(&self) -> StepTiming {
        self.timing
    }

    /// The index of the training example [`Trainer::run`] uses at step `k` of `n` examples (a
    /// seeded permutation per epoch).
    pub fn example_index(&self, n: usize, k: u64) -> usize {
        let epoch = k / n as u64;
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed);
        rng.set_stream((1u64 << 63) + epoch);
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut rng);
        order[(k % n as u64) as usize]
    }

    /// Trains until `config().steps` steps are done, reporting every step through `on_event`.
    /// With `checkpoint_dir`, writes a checkpoint every `checkpoint_every` steps and at the end.
    pub fn run(
        &mut self,
        data: &[TrainingExample],
        checkpoint_dir: Option<&Path>,
        mut on_event: impl FnMut(&TrainEvent),
    ) -> Result<(), TrainError> {
        if data.is_empty() {
            return Err(TrainError::EmptyDataset);
        }
        let start = Instant::now();
        let first = self.step;
        while self.step < self.cfg.steps {
            let example = self.example_index(data.len(), self.step);
            let l = self.step(&data[example])?;
            let el = start.elapsed().as_secs_f64();
            on_event(&TrainEvent::Step {
                step: self.step - 1,
                example,
                loss: l.loss,
                angular: l.angular,
                linear: l.linear,
                steps_per_second: (self.step - first) as f64 / el.max(1e-9),
            });
            let periodic = self.cfg.checkpoint_every > 0
                && self.step.is_multiple_of(self.cfg.checkpoint_every);
            if let Some(dir) = checkpoint_dir
                && (periodic || self.step == self.cfg.steps)
            {
                let path = self.save_checkpoint(dir)?;
                on_event(&TrainEvent::Checkpoint {
                    step: self.step,
                    path: path.display().to_string(),
                });
            }
        }
        Ok(())
    }

    /// Writes parameters and Adam state (`model.*`, `adam.{m,v,vmax}.*`, `adam.t`), and the
    /// parameters' moving average (`ema.*`) when there is one, as safetensors, then the
    /// manifest with the full configs, both atomically; returns the manifest path.
    pub fn save_checkpoint(&self, dir: &Path) -> Result<PathBuf, TrainError> {
        let err = |path: &Path, problem: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            problem,
        };
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e.to_string()))?;
        let mut map: BTreeMap<String, Tensor> = BTreeMap::new();
        for (k, (name, var)) in self.adam.vars.iter().enumerate() {
            map.insert(format!("model.{name}"), var.as_tensor().clone());
            map.insert(format!("adam.m.{name}"), self.adam.m[k].clone());
            map.insert(format!("adam.v.{name}"), self.adam.v[k].clone());
            map.insert(format!("adam.vmax.{name}"), self.adam.vmax[k].clone());
            if let Some(ema) = &self.ema {
                map.insert(format!("ema.{name}"), ema[k].clone());
            }
        }
        map.insert(
            "adam.t".into(),
            Tensor::new(&[self.adam.t as i64], &Device::Cpu)?,
        );
        let file = format!("step_{:08}.safetensors", self.step);
        let tpath = dir.join(&file);
        let map: std::collections::HashMap<String, Tensor> = map.into_iter().collect();
        edf_data::atomic::write_via_path(&tpath, |tmp| candle_core::safetensors::save(&map, tmp))
            .map_err(|e| err(&tpath, e.to_string()))?;
        let manifest = CheckpointManifest {
            step: self.step,
            tensors: file,
            model: self.model.config().clone(),
            train: self.cfg.clone(),
        };
        let mpath = dir.join(MANIFEST);
        let json = serde_json::to_vec_pretty(&manifest).map_err(|e| err(&mpath, e.to_string()))?;
        edf_data::atomic::write_file(&mpath, &json).map_err(|e| err(&mpath, e.to_string()))?;
        Ok(mpath)
    }

    /// Rebuilds a trainer from the checkpoint in `dir` (its manifest names the tensors).
    pub fn resume(dir: &Path) -> Result<Self, TrainError> {
        let mpath = dir.join(MANIFEST);
        let err = |path: &Path, problem: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            problem,
        };
        let text = std::fs::read(&mpath).map_err(|e| err(&mpath, e.to_string()))?;
        let m: CheckpointManifest =
            serde_json::from_slice(&text).map_err(|e| err(&mpath, e.to_string()))?;
        let mut tr = Self::new(&m.model, m.train.clone())?;
        let tpath = dir.join(&m.tensors);
        let tensors = candle_core::safetensors::load(&tpath, &Device::Cpu)
            .map_err(|e| err(&tpath, e.to_string()))?;
        let get = |key: &str| {
            tensors
                .get(key)
                .cloned()
                .ok_or_else(|| err(&tpath, format!("missing tensor `{key}`")))
        };
        for k in 0..tr.adam.vars.len() {
            let name = tr.adam.vars[k].0.clone();
            let p = get(&format!("model.{name}"))?;
            tr.adam.vars[k]
                .1
                .set(&p)
                .map_err(|e| err(&tpath, format!("`model.{name}`: {e}")))?;
            tr.adam.m[k] = get(&format!("adam.m.{name}"))?;
            tr.adam.v[k] = get(&format!("adam.v.{name}"))?;
            tr.adam.vmax[k] = get(&format!("adam.vmax.{name}"))?;
            if let Some(ema) = tr.ema.as_mut() {
                ema[k] = get(&format!("ema.{name}"))?;
            }
        }
        let t = get("adam.t")?.to_vec1::<i64>()?;
        tr.adam.t = t[0] as u64;
        tr.step = m.step;
        Ok(tr)
    }
}

/// The denoising score-matching loss of `model` on `ex` with the random draws of step `stream`
/// under `cfg` (times, origins, noise), without dropout and without updating anything: what
/// [`Trainer::evaluate`] computes, for a model loaded without its optimizer (an exported
/// checkpoint), and with any time intervals (for example only the smallest times,
/// `edf diagnose recall`).
///
/// # Errors
/// [`TrainError`] for a bad configuration, a demonstration without targets or contact, or a
/// failing forward pass.
pub fn evaluate_loss(
    model: &EdfModel,
    cfg: &TrainConfig,
    ex: &TrainingExample,
    stream: u64,
) -> Result<StepLoss, TrainError> {
    cfg.validate()?;
    Ok(dsm_loss(model, cfg, ex, stream, false)?.1)
}

/// The loss of step `step` (see [`Trainer::loss`]).
fn dsm_loss(
    model: &EdfModel,
    cfg: &TrainConfig,
    ex: &TrainingExample,
    step: u64,
    training: bool,
) -> Result<(Tensor, StepLoss), TrainError> {
    let drop = if training {
        Dropout::new(cfg.alpha_drop, cfg.proj_drop)?
    } else {
        Dropout::new(0.0, 0.0)?
    };
    // The masks come from their own stream, so runs without dropout draw exactly as before.
    let mut drop_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    drop_rng.set_stream((1u64 << 62) + step);
    let (encoder_seed, field_seed): (u64, u64) = (drop_rng.random(), drop_rng.random());
    if ex.targets.is_empty() {
        return Err(TrainError::NoTarget {
            demo: ex.name.clone(),
        });
    }
    let mcfg = model.config();
    // The scale comes from a stream of its own, so runs without augmentation draw as before;
    // evaluations see the demonstration as it is.
    let scaled;
    let ex = match cfg.scale_augment {
        Some([lo, hi]) if training => {
            let mut scale_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
            scale_rng.set_stream((1u64 << 61) + step);
            let s = if hi > lo {
                scale_rng.random_range(lo.ln()..hi.ln()).exp()
            } else {
                lo
            };
            scaled = ex.scaled(s, &mcfg.preprocess)?;
            &scaled
        }
        _ => ex,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(step);
    let radius = cfg.contact_radius_m * mcfg.preprocess.unit_per_metre;
    let counts: Vec<Vec<usize>> = ex
        .targets
        .iter()
        .map(|g| contact_counts(&ex.scene, &ex.grasp, g, radius))
        .collect();
    let kernel = model.kernel();
    let (scene, grasp) = with_dropout(drop, encoder_seed, || {
        let scene = model.encode_scene(&ex.scene, &mut rng)?;
        let grasp = model.encode_grasp(&ex.grasp, &mut rng)?;
        Ok::<_, TrainError>((scene, grasp))
    })?;
    let mut ang_terms = Vec::new();
    let mut lin_terms = Vec::new();
    let mut residuals: Vec<[f64; 6]> = Vec::new();
    let mut critic_terms = Vec::new();
    for &[t_max, t_min] in &cfg.time_intervals {
        let t = cfg.time_sampling.draw(t_max, t_min, &mut rng);
        let at = kernel.at(t)?;
        let sampler = at.sampler();
        let mut poses = Vec::with_capacity(cfg.n_origins);
        let mut targets = Vec::with_capacity(cfg.n_origins);
        for (j, n) in target_draws(ex.targets.len(), cfg.n_origins, &mut rng) {
            let origins = sample_origins(ex, &counts[j], n, radius, &mut rng)
                .map_err(|e| name_target(e, ex, j))?;
            for x in &origins {
                let (g, s) = sampler.diffuse(&at, &ex.targets[j], x, &mut rng)?;
                let d: Twist = kernel.to_dimensionless(t, &s)?;
                poses.push(g);
                let d = d.to_rot_first();
                targets.push(std::array::from_fn::<f64, 6, _>(|k| d[k]));
            }
        }
        match mcfg.kind {
            crate::config::ModelKind::Score => {
                let seed = field_seed ^ ang_terms.len() as u64;
                let pred = with_dropout(drop, seed, || model.scores(&scene, &grasp, &poses, t))?;
                let flat: Vec<f64> = targets.iter().flatten().copied().collect();
                let target = Tensor::from_vec(flat, (poses.len(), 6), pred.device())?
                    .to_dtype(pred.dtype())?;
                let diff = (pred - target)?.sqr()?;
                ang_terms.push(diff.narrow(1, 0, 3)?.sum(1)?);
                lin_terms.push(diff.narrow(1, 3, 3)?.sum(1)?);
            }
            crate::config::ModelKind::Critic { fd_step } => {
                // No dropout in the energy passes: the residual pass and the gradient pass
                // must see the same function (the encoders above do drop).
                let (r, g) =
                    model.critic_loss_terms(&scene, &grasp, &poses, &targets, t, fd_step)?;
                residuals.extend(r);
                critic_terms.push(g);
            }
        }
    }
    let f =
        |x: &Tensor| -> Result<f64, TrainError> { Ok(x.to_dtype(DType::F64)?.to_scalar::<f64>()?) };
    if critic_terms.is_empty() {
        let ang = Tensor::cat(&ang_terms, 0)?.mean_all()?;
        let lin = Tensor::cat(&lin_terms, 0)?.mean_all()?;
        let loss = (&ang + &lin)?;
        let parts = StepLoss {
            loss: f(&loss)?,
            angular: f(&ang)?,
            linear: f(&lin)?,
        };
        return Ok((loss, parts));
    }
    let n = residuals.len() as f64;
    let sq = |r: &[f64]| r.iter().map(|x| x * x).sum::<f64>();
    let angular = residuals.iter().map(|r| sq(&r[..3])).sum::<f64>() / n;
    let linear = residuals.iter().map(|r| sq(&r[3..])).sum::<f64>() / n;
    let total = (Tensor::stack(&critic_terms, 0)?.sum_all()? / n)?;
    let parts = StepLoss {
        loss: angular + linear,
        angular,
        linear,
    };
    Ok((total, parts))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The moments are plain tensors: were they built on the variable's op graph, each would
    /// keep the previous step's alive and training memory would grow with every step.
    #[test]
    fn adam_moments_carry_no_op_graph() {
        let w = Var::from_vec(vec![0.5f32, -1.0, 2.0], 3, &Device::Cpu).unwrap();
        let zeros = || w.as_tensor().zeros_like().unwrap();
        let mut adam = Adam {
            cfg: AdamConfig {
                weight_decay: 0.01,
                ..AdamConfig::default()
            },
            vars: vec![("w".into(), w.clone())],
            m: vec![zeros()],
            v: vec![zeros()],
            vmax: vec![zeros()],
            t: 0,
        };
        for step in 0..3 {
            let loss = w.as_tensor().sqr().unwrap().sum_all().unwrap();
            let grads = loss.backward().unwrap();
            adam.step(&grads, step, 1e-2).unwrap();
            for t in [&adam.m[0], &adam.v[0], &adam.vmax[0]] {
                assert!(!t.track_op(), "step {step}: a moment records an op");
            }
        }
        // And the parameter moved against its gradient.
        let after = w.as_tensor().to_vec1::<f32>().unwrap();
        assert!(
            after[0] < 0.5 && after[1] > -1.0 && after[2] < 2.0,
            "{after:?}"
        );
    }
}
