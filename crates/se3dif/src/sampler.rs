//! Annealed Langevin sampling on `R³ × SO(3)` (the reference's `Grasp_AnnealedLD`).
//!
//! Initial poses: Haar rotations and translations `N(0, init_translation_std²)` about the
//! scene centroid (internal units). Then `T` annealed steps `i = 0 … T−1` at phase
//! `τ_i = (T − i)/T + ε` with step `c_i = α σ(τ_i)²/σ(ε)²`, followed by `final_steps`
//! noise-free steps at `τ = ε` with step `final_step`; each step makes `inner_steps` updates
//!
//! `δ = −(c/2) ∂E/∂δ(H, τ) + √c · noise_std · n`,  `n ~ N(0, I₆)` (zero when noise-free),
//! `H ← (R exp([δ_ω]×), t + δ_ν)`,
//!
//! with the model's score at the current pose (rotation body-frame, translation world-frame,
//! see [`crate::model`]).

use candle_core::Tensor;
use edf_lie::{Se3, So3};
use nalgebra::{Matrix3, Vector3};
use rand::Rng;

use crate::config::LangevinConfig;
use crate::error::{Result, Se3DifError};
use crate::loss::sigma;
use crate::model::{Conditioning, Se3DifModel, pose_tensors, to_f64_vec};
use crate::params::standard_normal;

/// The sampler.
#[derive(Clone, Debug)]
pub struct LangevinSampler {
    cfg: LangevinConfig,
}

/// An internal pose.
pub type InternalPose = (Matrix3<f64>, Vector3<f64>);

impl LangevinSampler {
    /// A sampler with `cfg`.
    pub fn new(cfg: LangevinConfig) -> Result<Self> {
        if cfg.annealed_steps == 0 && cfg.final_steps == 0 {
            return Err(Se3DifError::Config("the sampler has no step".into()));
        }
        let positive =
            cfg.eps > 0.0 && cfg.alpha >= 0.0 && cfg.final_step >= 0.0 && cfg.noise_std >= 0.0;
        if cfg.inner_steps == 0 || !positive {
            return Err(Se3DifError::Config(
                "inner_steps > 0, eps > 0, alpha ≥ 0, final_step ≥ 0".into(),
            ));
        }
        Ok(Self { cfg })
    }

    /// The configuration.
    pub fn config(&self) -> &LangevinConfig {
        &self.cfg
    }

    /// The schedule: `(τ, c, noisy)` per step, annealed steps first.
    pub fn schedule(&self, base: f64) -> Vec<(f64, f64, bool)> {
        let c = &self.cfg;
        let sig_t = sigma(c.eps, base);
        let t_n = c.annealed_steps as f64;
        let mut out: Vec<_> = (0..c.annealed_steps)
            .map(|i| {
                let tau = (t_n - i as f64) / t_n + c.eps;
                let s = sigma(tau, base);
                (tau, c.alpha * s * s / (sig_t * sig_t), true)
            })
            .collect();
        out.extend((0..c.final_steps).map(|_| (c.eps, c.final_step, false)));
        out
    }

    /// Initial poses in the internal frame.
    pub fn initial_poses(&self, n: usize, rng: &mut impl Rng) -> Vec<InternalPose> {
        (0..n)
            .map(|_| {
                let r = So3::sample_uniform(rng).matrix();
                let t =
                    Vector3::from_fn(|_, _| standard_normal(rng)) * self.cfg.init_translation_std;
                (r, t)
            })
            .collect()
    }

    /// Runs the dynamics from `poses` (internal frame) under `latent`.
    pub fn run_internal(
        &self,
        model: &Se3DifModel,
        latent: &Tensor,
        mut poses: Vec<InternalPose>,
        rng: &mut impl Rng,
    ) -> Result<Vec<InternalPose>> {
        if poses.is_empty() {
            return Ok(poses);
        }
        let base = model.config().noise.base;
        let b = poses.len();
        for (tau, c, noisy) in self.schedule(base) {
            for _ in 0..self.cfg.inner_steps {
                let (rot, trans) = pose_tensors(&poses, model.dtype(), model.device())?;
                let tt = Tensor::full(tau, b, model.device())?.to_dtype(model.dtype())?;
                let (_, g) = model.energy_and_score_internal(latent, &rot, &trans, &tt, None)?;
                let g = g.to_dtype(candle_core::DType::F64)?.to_vec2::<f64>()?;
                let amp = if noisy {
                    c.sqrt() * self.cfg.noise_std
                } else {
                    0.0
                };
                for (pose, gi) in poses.iter_mut().zip(&g) {
                    let d: [f64; 6] = std::array::from_fn(|k| {
                        let n = if noisy { standard_normal(rng) } else { 0.0 };
                        -0.5 * c * gi[k] + amp * n
                    });
                    let w = Vector3::new(d[0], d[1], d[2]);
                    pose.0 *= So3::exp(&w).matrix();
                    pose.1 += Vector3::new(d[3], d[4], d[5]);
                }
            }
        }
        Ok(poses)
    }

    /// `n` poses (world frame, metres) and their energies at `τ = ε`, lowest energy first.
    pub fn sample(
        &self,
        model: &Se3DifModel,
        cond: &Conditioning,
        n: usize,
        rng: &mut impl Rng,
    ) -> Result<Vec<(Se3, f64)>> {
        let init = self.initial_poses(n, rng);
        let out = self.run_internal(model, &cond.latent, init, rng)?;
        if out.is_empty() {
            return Ok(Vec::new());
        }
        let (rot, trans) = pose_tensors(&out, model.dtype(), model.device())?;
        let tt = Tensor::full(self.cfg.eps, out.len(), model.device())?.to_dtype(model.dtype())?;
        let e = to_f64_vec(&model.energy_internal(&cond.latent, &rot, &trans, &tt, None)?)?;
        let mut res = out
            .iter()
            .zip(e)
            .map(|((r, t), e)| Ok((cond.frame.pose_out(&orthonormalize(r), t)?, e)))
            .collect::<Result<Vec<_>>>()?;
        res.sort_by(|a, b| a.1.total_cmp(&b.1));
        Ok(res)
    }
}

/// The nearest rotation (polar factor) of a matrix that drifted from SO(3) by rounding.
fn orthonormalize(r: &Matrix3<f64>) -> Matrix3<f64> {
    let q = nalgebra::UnitQuaternion::from_matrix(r);
    q.to_rotation_matrix().into_inner()
}
