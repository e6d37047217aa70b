//! Joint SDF and denoising training with Adam, and the SO(3) augmentation of its inputs.
//!
//! One [`TrainingExample`] per step (the reference batches two objects of ACRONYM; we have one
//! scene per demonstration). A step:
//!
//! 1. subsamples the scene to `cloud_points`, centres it on its centroid, rotates it by a
//!    Haar-random `R_a` (when `augment_rotation`) and scales it by `s`
//!    ([`prepare_example`]); the demonstrated poses and the SDF samples go through the same
//!    map, the grasp cloud (place) only through the scale;
//! 2. encodes the cloud(s);
//! 3. draws `poses_per_step` noisy poses (`τ ~ U(t_min, 1)`, `z ~ N(0, I₆)`, a uniformly chosen
//!    demonstrated pose each) and evaluates [`crate::loss::denoising_l1`] on the model's score;
//! 4. evaluates [`crate::loss::sdf_l1`] on `sdf_points_per_step` SDF samples at `τ ~ U(0, 1)`;
//! 5. steps three Adam optimizers on `score_loss_scale · L_score + sdf_loss_weight · L_sdf`:
//!    encoder(s) at `lr_encoder`, feature net at `lr_feature`, head at `lr_head` (the
//!    reference's three parameter groups; its learning-rate schedules are defined but never
//!    applied, so the rates are constant).
//!
//! Dropout masks come from a ChaCha8 stream seeded by one draw of the step's generator, so a
//! step is deterministic by seed.
//!
//! **Resumable runs.** [`Trainer::step_at`] draws step `k`'s example and randomness from the
//! run's seed and `k` alone ([`step_rng`], [`example_index`]), and [`Trainer::state`] /
//! [`Trainer::restore`] carry the optimizer moments, so a run stopped after any step and
//! resumed from its checkpoint ([`crate::checkpoint::save_training`]) takes the steps of an
//! uninterrupted one.

use std::collections::HashMap;

use candle_core::{DType, Tensor};
use edf_lie::{Se3, So3};
use nalgebra::{Matrix3, Vector3};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::TrainConfig;
use crate::error::{Result, Se3DifError};
use crate::loss::{denoising_l1, denoising_target, perturb, sdf_l1, sigma};
use crate::model::{Frame, Se3DifModel, pose_tensors};
use crate::optim::{Adam, AdamParams};
use crate::params::{ParamStore, standard_normal};

/// One demonstration, in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainingExample {
    /// The scene cloud, world frame (with segmentation: only the target object's points, see
    /// [`crate::segment`]).
    pub scene: Vec<[f32; 3]>,
    /// Place only: the grasp cloud, gripper (TCP) frame.
    pub grasp: Option<Vec<[f32; 3]>>,
    /// The demonstrated end-effector poses, world frame.
    pub targets: Vec<Se3>,
    /// SDF sample points, world frame.
    pub sdf_points: Vec<[f32; 3]>,
    /// Signed distances at `sdf_points` (metres, positive outside).
    pub sdf_values: Vec<f32>,
}

impl TrainingExample {
    /// Checks sizes and finiteness.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Se3DifError::Input(m));
        if self.scene.is_empty() {
            return bad("empty scene cloud".into());
        }
        if self.targets.is_empty() {
            return bad("no demonstrated pose".into());
        }
        if self.sdf_points.len() != self.sdf_values.len() {
            return bad(format!(
                "{} SDF points but {} values",
                self.sdf_points.len(),
                self.sdf_values.len()
            ));
        }
        let finite = self
            .scene
            .iter()
            .chain(&self.sdf_points)
            .chain(self.grasp.iter().flatten())
            .flatten()
            .chain(&self.sdf_values)
            .all(|v| v.is_finite());
        if !finite {
            return bad("non-finite coordinate or SDF value".into());
        }
        if matches!(&self.grasp, Some(g) if g.is_empty()) {
            return bad("empty grasp cloud".into());
        }
        Ok(())
    }
}

/// An example in the internal frame.
#[derive(Clone, Debug)]
pub struct PreparedExample {
    /// The frame it was mapped by.
    pub frame: Frame,
    /// The scene cloud, internal units.
    pub scene: Vec<[f64; 3]>,
    /// The grasp cloud, internal units (place).
    pub grasp: Option<Vec<[f64; 3]>>,
    /// Demonstrated poses, internal frame.
    pub targets: Vec<(Matrix3<f64>, Vector3<f64>)>,
    /// SDF points, internal units.
    pub sdf_points: Vec<[f64; 3]>,
    /// SDF values, internal units.
    pub sdf_values: Vec<f64>,
}

/// Up to `n` indices of `0..len`, drawn without replacement (all of them, in order, if
/// `len ≤ n`).
fn subset(len: usize, n: usize, rng: &mut impl Rng) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    rand::seq::index::sample(rng, len, n).into_vec()
}

/// Maps an example into the internal frame: scene (and grasp cloud) subsampled to
/// `cloud_points` (the centroid of the scene's subsample is the frame's centre), SDF samples
/// subsampled to `sdf_points`, and the
/// rotation `R_a` applied about the centroid when `rotation` is given.
pub fn prepare_example(
    ex: &TrainingExample,
    scale: f64,
    cloud_points: usize,
    sdf_points: usize,
    rotation: Option<Matrix3<f64>>,
    rng: &mut impl Rng,
) -> Result<PreparedExample> {
    ex.validate()?;
    let idx = subset(ex.scene.len(), cloud_points, rng);
    let scene_m: Vec<[f32; 3]> = idx.iter().map(|&i| ex.scene[i]).collect();
    let mut frame = Frame::centered_on(&scene_m, scale)?;
    if let Some(r) = rotation {
        frame.rotation = r;
    }
    let scene = scene_m.iter().map(|p| frame.point_in(p)).collect();
    let grasp = ex.grasp.as_ref().map(|g| {
        g.iter()
            .map(|p| {
                [
                    f64::from(p[0]) * scale,
                    f64::from(p[1]) * scale,
                    f64::from(p[2]) * scale,
                ]
            })
            .collect()
    });
    let targets = ex.targets.iter().map(|g| frame.pose_in(g)).collect();
    let sidx = subset(ex.sdf_points.len(), sdf_points, rng);
    // The grasp cloud (place) is subsampled to `cloud_points` as well (drawn last, and only
    // when it is larger, so the other draws do not depend on it).
    let grasp = grasp.map(|g: Vec<[f64; 3]>| {
        subset(g.len(), cloud_points, rng)
            .into_iter()
            .map(|i| g[i])
            .collect()
    });
    let sdf_points = sidx
        .iter()
        .map(|&i| frame.point_in(&ex.sdf_points[i]))
        .collect();
    let sdf_values = sidx
        .iter()
        .map(|&i| f64::from(ex.sdf_values[i]) * scale)
        .collect();
    Ok(PreparedExample {
        frame,
        scene,
        grasp,
        targets,
        sdf_points,
        sdf_values,
    })
}

/// The losses of one step (scalars).
#[derive(Clone, Debug)]
pub struct Losses {
    /// `score_loss_scale · L_score + sdf_loss_weight · L_sdf`.
    pub total: Tensor,
    /// `L_score` (unscaled).
    pub score: Tensor,
    /// `L_sdf` (unweighted; zero when the example has no SDF samples).
    pub sdf: Tensor,
}

/// The training losses on a prepared example. `rng` draws the noise, times and dropout seed.
pub fn losses(
    model: &Se3DifModel,
    ex: &PreparedExample,
    cfg: &TrainConfig,
    rng: &mut impl Rng,
) -> Result<Losses> {
    let mcfg = model.config();
    let dtype = model.dtype();
    let dev = model.device().clone();
    let mut drop_rng = ChaCha8Rng::seed_from_u64(rng.random());
    let latent = model.encode_internal(&ex.scene, ex.grasp.as_deref())?;

    let b = cfg.poses_per_step;
    let mut poses = Vec::with_capacity(b);
    let mut times = Vec::with_capacity(b);
    let mut targets = Vec::with_capacity(6 * b);
    for _ in 0..b {
        let (r, t) = &ex.targets[rng.random_range(0..ex.targets.len())];
        let tau = mcfg.noise.t_min + (1.0 - mcfg.noise.t_min) * rng.random::<f64>();
        let s = sigma(tau, mcfg.noise.base);
        let z: [f64; 6] = std::array::from_fn(|_| standard_normal(rng));
        poses.push(perturb(r, t, &z, s));
        times.push(tau);
        targets.extend(denoising_target(&z, s));
    }
    let (rot, trans) = pose_tensors(&poses, dtype, &dev)?;
    let tt = Tensor::from_vec(times, b, &dev)?.to_dtype(dtype)?;
    let target = Tensor::from_vec(targets, (b, 6), &dev)?.to_dtype(dtype)?;
    let (_, score) =
        model.energy_and_score_internal(&latent, &rot, &trans, &tt, Some(&mut drop_rng))?;
    let score_loss = denoising_l1(&score, &target)?;

    let m = ex.sdf_points.len();
    let sdf_loss = if m == 0 {
        Tensor::zeros((), dtype, &dev)?
    } else {
        let x = Tensor::from_vec(
            ex.sdf_points.iter().flatten().copied().collect(),
            (m, 3),
            &dev,
        )?
        .to_dtype(dtype)?;
        let ts: Vec<f64> = (0..m).map(|_| rng.random::<f64>()).collect();
        let ts = Tensor::from_vec(ts, m, &dev)?.to_dtype(dtype)?;
        let y = Tensor::from_vec(ex.sdf_values.clone(), m, &dev)?.to_dtype(dtype)?;
        let pred = model.sdf_internal(&latent, &x, &ts, Some(&mut drop_rng))?;
        sdf_l1(&pred, &y, cfg.sdf_clip)?
    };
    let total = ((&score_loss * cfg.score_loss_scale)? + (&sdf_loss * cfg.sdf_loss_weight)?)?;
    Ok(Losses {
        total,
        score: score_loss,
        sdf: sdf_loss,
    })
}

/// Metrics of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepMetrics {
    /// The step index (from 0).
    pub step: u64,
    /// The total loss.
    pub loss: f64,
    /// The unscaled denoising loss.
    pub score_loss: f64,
    /// The SDF loss.
    pub sdf_loss: f64,
}

/// Adam over the model's three parameter groups.
pub struct Trainer {
    model: Se3DifModel,
    store: ParamStore,
    cfg: TrainConfig,
    optimizers: Vec<Adam>,
    step: u64,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("cfg", &self.cfg)
            .field("step", &self.step)
            .finish_non_exhaustive()
    }
}

/// The names of the optimizer groups, in [`Trainer`]'s order (the prefixes of their state in
/// a checkpoint: `adam.encoder.m.<parameter>`, …).
pub const OPTIMIZER_GROUPS: [&str; 3] = ["encoder", "feature", "energy_head"];

/// The prefix of the optimizer tensors in a training checkpoint.
pub const OPTIMIZER_PREFIX: &str = "adam.";

/// The random stream of step `k` of a run seeded `seed`: ChaCha8 seeded by `seed`, stream `k`.
pub fn step_rng(seed: u64, k: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(k);
    r
}

/// The example step `k` of a run over `n` examples trains on: epochs of `n` steps, each a
/// permutation of the examples drawn from `seed` and the epoch alone.
///
/// # Panics
/// When `n` is 0.
pub fn example_index(seed: u64, n: usize, k: u64) -> usize {
    assert!(n > 0, "example_index over no example");
    let epoch = k / n as u64;
    let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x5E3D_1F0E_9A7C_B421);
    r.set_stream(epoch);
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut r);
    order[(k % n as u64) as usize]
}

impl Trainer {
    /// A trainer of `model`, whose parameters live in `store`.
    pub fn new(model: Se3DifModel, store: ParamStore, cfg: TrainConfig) -> Result<Self> {
        cfg.validate()?;
        let mut enc = store.trainable_named("encoder.");
        enc.extend(store.trainable_named("grasp_encoder."));
        let groups = [
            (enc, cfg.lr_encoder),
            (store.trainable_named("feature."), cfg.lr_feature),
            (store.trainable_named("energy_head."), cfg.lr_head),
        ];
        let mut optimizers = Vec::new();
        for (vars, lr) in groups {
            if vars.is_empty() {
                return Err(Se3DifError::Config(
                    "a parameter group is empty: was the model built over this store?".into(),
                ));
            }
            optimizers.push(Adam::new(vars, AdamParams::new(lr))?);
        }
        Ok(Self {
            model,
            store,
            cfg,
            optimizers,
            step: 0,
        })
    }

    /// The model.
    pub fn model(&self) -> &Se3DifModel {
        &self.model
    }

    /// The parameters.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The training configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The optimizer moments, named `adam.<group>.{m,v}.<parameter>` ([`OPTIMIZER_GROUPS`]).
    pub fn state(&self) -> Vec<(String, Tensor)> {
        self.optimizers
            .iter()
            .zip(OPTIMIZER_GROUPS)
            .flat_map(|(o, g)| o.state(&format!("{OPTIMIZER_PREFIX}{g}.")))
            .collect()
    }

    /// Restores the moments written by [`Trainer::state`] and the count of steps taken.
    ///
    /// # Errors
    /// A moment missing or of the wrong shape.
    pub fn restore(&mut self, tensors: &HashMap<String, Tensor>, steps: u64) -> Result<()> {
        for (o, g) in self.optimizers.iter_mut().zip(OPTIMIZER_GROUPS) {
            o.restore(&format!("{OPTIMIZER_PREFIX}{g}."), tensors, steps)?;
        }
        self.step = steps;
        Ok(())
    }

    /// The next step of a resumable run seeded `seed` over `examples`: step `k =`
    /// [`Trainer::steps`] trains on [`example_index`] with [`step_rng`]; returns the metrics
    /// and the example's index.
    pub fn step_at(
        &mut self,
        examples: &[TrainingExample],
        seed: u64,
    ) -> Result<(StepMetrics, usize)> {
        if examples.is_empty() {
            return Err(Se3DifError::Input("no training examples".into()));
        }
        let k = self.step;
        let i = example_index(seed, examples.len(), k);
        let m = self.step(&examples[i], &mut step_rng(seed, k))?;
        Ok((m, i))
    }

    /// One step on `ex`.
    pub fn step(&mut self, ex: &TrainingExample, rng: &mut impl Rng) -> Result<StepMetrics> {
        let rotation = self
            .cfg
            .augment_rotation
            .then(|| So3::sample_uniform(rng).matrix());
        let prepared = prepare_example(
            ex,
            self.model.config().coord_scale,
            self.cfg.cloud_points,
            self.cfg.sdf_points_per_step,
            rotation,
            rng,
        )?;
        let l = losses(&self.model, &prepared, &self.cfg, rng)?;
        let grads = l.total.backward()?;
        for opt in &mut self.optimizers {
            opt.step(&grads)?;
        }
        let scalar =
            |t: &Tensor| -> Result<f64> { Ok(t.to_dtype(DType::F64)?.to_scalar::<f64>()?) };
        let m = StepMetrics {
            step: self.step,
            loss: scalar(&l.total)?,
            score_loss: scalar(&l.score)?,
            sdf_loss: scalar(&l.sdf)?,
        };
        if !m.loss.is_finite() {
            return Err(Se3DifError::Input(format!(
                "the loss became non-finite at step {}",
                self.step
            )));
        }
        self.step += 1;
        Ok(m)
    }

    /// `steps` steps over `examples`, in epochs of a fresh random order each; `on_step` sees
    /// every step's metrics.
    pub fn fit(
        &mut self,
        examples: &[TrainingExample],
        steps: usize,
        rng: &mut impl Rng,
        mut on_step: impl FnMut(&StepMetrics),
    ) -> Result<Vec<StepMetrics>> {
        if examples.is_empty() {
            return Err(Se3DifError::Input("no training examples".into()));
        }
        let mut order: Vec<usize> = Vec::new();
        let mut out = Vec::with_capacity(steps);
        for _ in 0..steps {
            if order.is_empty() {
                order = (0..examples.len()).collect();
                order.shuffle(rng);
                order.reverse();
            }
            let i = order.pop().expect("refilled above");
            let m = self.step(&examples[i], rng)?;
            on_step(&m);
            out.push(m);
        }
        Ok(out)
    }
}
