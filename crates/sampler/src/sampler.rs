//! The annealed Langevin sampler of Supp. Eq. 77 as the reference runs it, and the cascade.

use std::time::{Duration, Instant};

use edf_lie::{Se3, Se3Kernel, So3, Twist};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use crate::config::{Piece, SamplerConfig};
use crate::error::{ConfigError, SampleError};
use crate::field::ScoreField;

/// Batches at least this large are updated in parallel (rayon); smaller ones sequentially,
/// where the thread hand-off would cost more than the update. Results do not depend on it.
const PARALLEL_MIN_SAMPLES: usize = 64;

/// The step coefficients of one Langevin step at diffusion time `t`:
/// `α_ω = A² t^{k1} Δτ`, `α_ν = L² t^{k1} Δτ`, `Temp = T_base t^{k2}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCoefficients {
    /// Angular step size `α_ω` (rad²).
    pub alpha_omega: f64,
    /// Linear step size `α_ν` (length²).
    pub alpha_nu: f64,
    /// The temperature `Temp`.
    pub temperature: f64,
}

impl StepCoefficients {
    /// The coefficients of a step of `piece` at time `t` for a field with kernel scales `kernel`.
    pub fn new(kernel: &Se3Kernel, piece: &Piece, t: f64, k1: f64, k2: f64) -> Self {
        let a = kernel.ang_mult();
        let l = kernel.lin_mult();
        let tk1 = t.powf(k1) * piece.dtau;
        Self {
            alpha_omega: a * a * tk1,
            alpha_nu: l * l * tk1,
            temperature: piece.temperature * t.powf(k2),
        }
    }

    /// Whether the step draws noise (`Temp > 0`).
    pub fn is_noisy(&self) -> bool {
        self.temperature > 0.0
    }

    /// The body-frame displacement `Δω = (α_ω/2) s_ω + √(Temp α_ω) z_ω`,
    /// `Δν = (α_ν/2) s_ν + √(Temp α_ν) z_ν` for a physical score `s` and standard normal
    /// `z_ω`, `z_ν`.
    pub fn displacement(
        &self,
        score: &Twist,
        z_omega: &Vector3<f64>,
        z_nu: &Vector3<f64>,
    ) -> Twist {
        Twist::new(
            score.omega * (0.5 * self.alpha_omega)
                + z_omega * (self.temperature * self.alpha_omega).sqrt(),
            score.nu * (0.5 * self.alpha_nu) + z_nu * (self.temperature * self.alpha_nu).sqrt(),
        )
    }
}

/// The reference's first-order quaternion–translation update by a body-frame displacement
/// `ξ = (Δω, Δν)`:
///
/// ```text
/// q ← normalize(q + ½ q ⊗ (0, Δω)),   p ← p + R(q_old) Δν
/// ```
///
/// The translation uses the rotation **before** the update, as `ScoreModelBase.sample` does
/// (`dx = quaternion_apply(q, lin_disp)` with the old `q`). It agrees with `g · exp(ξ)` to
/// first order (docs/METHOD.md §2.1, §11.15). `½ q ⊗ (0, Δω)` is orthogonal to `q` in R⁴, so
/// `|q + dq| ≥ 1` and the normalization is always well defined.
pub fn first_order_update(pose: &Se3, displacement: &Twist) -> Se3 {
    let q = pose.rotation().unit_quaternion().quaternion();
    let dq = (q * Quaternion::from_imag(displacement.omega)) * 0.5;
    let dp = pose.rotation().rotate(&displacement.nu);
    let rotation = So3::from_unit_quaternion(UnitQuaternion::new_normalize(q + dq));
    Se3::new(rotation, pose.translation() + dp)
}

/// One frame of a recorded trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Number of Langevin steps applied so far (0 = the initial poses).
    pub step: usize,
    /// Stage of the step that produced the frame (0 for the initial poses).
    pub stage: usize,
    /// Diffusion time of the step that produced the frame (`None` for the initial poses).
    pub t: Option<f64>,
    /// The poses of every sample.
    pub poses: Vec<Se3>,
}

/// The poses every `every` steps, plus the initial and the final poses.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// The recording interval in steps.
    pub every: usize,
    /// The frames in step order.
    pub frames: Vec<Frame>,
}

/// Wall-clock accounting of a run (not part of the results; never asserted in tests).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SampleStats {
    /// Langevin steps run.
    pub steps: usize,
    /// Time spent inside [`ScoreField::score`].
    pub score_time: Duration,
    /// Time of the whole run.
    pub total_time: Duration,
}

impl SampleStats {
    /// The sampler's own share of the run, `(total − score)/total` (0 for an empty run).
    pub fn overhead_share(&self) -> f64 {
        let total = self.total_time.as_secs_f64();
        if total > 0.0 {
            (total - self.score_time.as_secs_f64()).max(0.0) / total
        } else {
            0.0
        }
    }
}

/// The result of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    /// The final poses, in sample order.
    pub poses: Vec<Se3>,
    /// The recorded trajectory, if the configuration asked for one.
    pub trajectory: Option<Trajectory>,
    /// Timing.
    pub stats: SampleStats,
}

/// A validated [`SamplerConfig`], ready to run.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampler {
    config: SamplerConfig,
}

impl Sampler {
    /// Validates `config`.
    pub fn new(config: SamplerConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self { config })
    }

    /// The configuration.
    pub fn config(&self) -> &SamplerConfig {
        &self.config
    }

    /// Draws `n` samples: initial poses from the configured policy, then every stage in turn
    /// with its own field (`fields[i]` runs `config.stages[i]`), each continuing from the last
    /// poses of the one before.
    ///
    /// Randomness: 32 bytes are drawn from `rng` once; sample `i` then uses its own ChaCha8
    /// stream (that key, stream `i`) for its initial draw and all its noise, so the result is
    /// a function of `rng`'s state alone, whatever the thread count.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        fields: &mut [&mut dyn ScoreField],
        n: usize,
        rng: &mut R,
    ) -> Result<Samples, SampleError> {
        if n == 0 {
            return Err(SampleError::NoSamples);
        }
        let mut streams = sample_streams(n, rng);
        let initial = streams
            .iter_mut()
            .map(|r| self.config.initial.draw(r))
            .collect();
        self.run(fields, initial, streams)
    }

    /// Like [`Sampler::sample`] but starting from caller-given poses (the initial-pose policy of
    /// the configuration is ignored); one sample per pose.
    pub fn sample_from<R: Rng + ?Sized>(
        &self,
        fields: &mut [&mut dyn ScoreField],
        initial: Vec<Se3>,
        rng: &mut R,
    ) -> Result<Samples, SampleError> {
        if initial.is_empty() {
            return Err(SampleError::NoSamples);
        }
        if let Some(index) = initial
            .iter()
            .position(|g| !g.to_vec7().iter().all(|v| v.is_finite()))
        {
            return Err(SampleError::NonFiniteInitialPose { index });
        }
        let streams = sample_streams(initial.len(), rng);
        self.run(fields, initial, streams)
    }

    fn run(
        &self,
        fields: &mut [&mut dyn ScoreField],
        mut poses: Vec<Se3>,
        mut streams: Vec<ChaCha8Rng>,
    ) -> Result<Samples, SampleError> {
        let start = Instant::now();
        let cfg = &self.config;
        if fields.len() != cfg.stages.len() {
            return Err(SampleError::StageCount {
                stages: cfg.stages.len(),
                fields: fields.len(),
            });
        }
        let n = poses.len();
        let mut scores = vec![Twist::zero(); n];
        let mut stats = SampleStats::default();
        let mut trajectory = cfg.record_every.map(|every| Trajectory {
            every,
            frames: vec![Frame {
                step: 0,
                stage: 0,
                t: None,
                poses: poses.clone(),
            }],
        });
        let mut step = 0;
        for (s, (stage, field)) in cfg.stages.iter().zip(fields.iter_mut()).enumerate() {
            let kernel = field.kernel();
            for piece in &stage.pieces {
                for i in 0..piece.steps {
                    let t = piece.time(i);
                    let coeffs = StepCoefficients::new(&kernel, piece, t, cfg.k1, cfg.k2);
                    let call = Instant::now();
                    field
                        .score(&poses, t, &mut scores)
                        .map_err(|source| SampleError::Field {
                            stage: s,
                            stage_name: stage.name.clone(),
                            step,
                            t,
                            source,
                        })?;
                    stats.score_time += call.elapsed();
                    if let Some(sample) = scores.iter().position(|sc| !is_finite_twist(sc)) {
                        return Err(SampleError::NonFiniteScore {
                            stage: s,
                            stage_name: stage.name.clone(),
                            step,
                            t,
                            sample,
                        });
                    }
                    update_all(&mut poses, &scores, &mut streams, &coeffs);
                    step += 1;
                    if let Some(traj) = trajectory.as_mut()
                        && step % traj.every == 0
                    {
                        traj.frames.push(Frame {
                            step,
                            stage: s,
                            t: Some(t),
                            poses: poses.clone(),
                        });
                    }
                }
            }
        }
        if let Some(traj) = trajectory.as_mut()
            && traj.frames.last().is_some_and(|f| f.step != step)
        {
            let last_stage = cfg.stages.len() - 1;
            let last_t = cfg.stages[last_stage]
                .pieces
                .last()
                .map(|p| p.time(p.steps - 1));
            traj.frames.push(Frame {
                step,
                stage: last_stage,
                t: last_t,
                poses: poses.clone(),
            });
        }
        stats.steps = step;
        stats.total_time = start.elapsed();
        Ok(Samples {
            poses,
            trajectory,
            stats,
        })
    }
}

/// One independent ChaCha8 stream per sample, all keyed by 32 bytes drawn from `rng`.
fn sample_streams<R: Rng + ?Sized>(n: usize, rng: &mut R) -> Vec<ChaCha8Rng> {
    let mut key = [0u8; 32];
    rng.fill_bytes(&mut key);
    (0..n)
        .map(|i| {
            let mut r = ChaCha8Rng::from_seed(key);
            r.set_stream(i as u64);
            r
        })
        .collect()
}

fn is_finite_twist(t: &Twist) -> bool {
    t.omega.iter().chain(t.nu.iter()).all(|v| v.is_finite())
}

fn gaussian3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

fn update_one(pose: &mut Se3, score: &Twist, rng: &mut ChaCha8Rng, coeffs: &StepCoefficients) {
    let (z_omega, z_nu) = if coeffs.is_noisy() {
        let zw = gaussian3(rng);
        (zw, gaussian3(rng))
    } else {
        (Vector3::zeros(), Vector3::zeros())
    };
    *pose = first_order_update(pose, &coeffs.displacement(score, &z_omega, &z_nu));
}

fn update_all(
    poses: &mut [Se3],
    scores: &[Twist],
    streams: &mut [ChaCha8Rng],
    coeffs: &StepCoefficients,
) {
    if poses.len() >= PARALLEL_MIN_SAMPLES {
        poses
            .par_iter_mut()
            .zip(scores.par_iter())
            .zip(streams.par_iter_mut())
            .with_min_len(PARALLEL_MIN_SAMPLES / 2)
            .for_each(|((pose, score), rng)| update_one(pose, score, rng, coeffs));
    } else {
        for ((pose, score), rng) in poses.iter_mut().zip(scores).zip(streams.iter_mut()) {
            update_one(pose, score, rng, coeffs);
        }
    }
}
