//! Damped least-squares inverse kinematics of the TCP, with seeded restarts.
//!
//! One iteration: the body error `e = log(tcp(q)⁻¹ · target)` (rotation rows scaled by
//! [`IkConfig::rotation_weight`] metres per radian), the step
//! `dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e` on the weighted body Jacobian, each joint's step capped at
//! [`IkConfig::max_step`], and `q + dq` clamped into the joint limits. It starts from the seed;
//! when that does not converge it restarts from configurations drawn uniformly within the
//! limits by a ChaCha8 stream of [`IkConfig::seed`], so the answer depends on the inputs and the
//! seed only.

use edf_lie::Se3;
use nalgebra::{DVector, Matrix6, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::arm::Arm;
use crate::error::{Result, arg};

/// Settings of [`solve_ik`].
#[derive(Debug, Clone)]
pub struct IkConfig {
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Damping λ (in the weighted error's units, metres).
    pub damping: f64,
    /// Metres per radian of rotation error in the weighted error.
    pub rotation_weight: f64,
    /// Converged when the TCP position error is below this (m) ...
    pub position_tolerance: f64,
    /// ... and the rotation error below this (rad).
    pub rotation_tolerance: f64,
    /// The largest change of one joint in one iteration (rad).
    pub max_step: f64,
    /// Random restarts after the seeded attempt.
    pub restarts: usize,
    /// Seed of the restarts' stream.
    pub seed: u64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            max_iterations: 150,
            damping: 0.01,
            rotation_weight: 0.2,
            position_tolerance: 1e-4,
            rotation_tolerance: 1e-3,
            max_step: 0.3,
            restarts: 24,
            seed: 0,
        }
    }
}

/// A converged IK answer.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Joint values, within the limits.
    pub q: Vec<f64>,
    /// TCP position error (m).
    pub position_error: f64,
    /// TCP rotation error (rad).
    pub rotation_error: f64,
    /// The attempt that converged: 0 is the seed, `k` the `k`-th restart.
    pub attempt: usize,
}

/// The gap `a⁻¹ b` between two poses as `(rotation angle, translation distance)`.
pub fn pose_gap(a: &Se3, b: &Se3) -> (f64, f64) {
    let d = a.inverse() * *b;
    (d.rotation().angle(), d.translation().norm())
}

/// One damped least-squares descent from `q` toward `target`; returns the last configuration.
pub fn descend(arm: &Arm, target: &Se3, q: &mut [f64], cfg: &IkConfig) -> (f64, f64) {
    let w = cfg.rotation_weight;
    for _ in 0..cfg.max_iterations {
        let k = arm.kinematics(q);
        let gap = k.tcp.inverse() * *target;
        let xi = gap.log();
        let (rot, pos) = (xi.omega.norm(), gap.translation().norm());
        if pos < cfg.position_tolerance && rot < cfg.rotation_tolerance {
            return (rot, pos);
        }
        let mut e = Vector6::zeros();
        e.fixed_rows_mut::<3>(0).copy_from(&(xi.omega * w));
        e.fixed_rows_mut::<3>(3).copy_from(&xi.nu);
        let mut jac = arm.tcp_jacobian(&k);
        for c in 0..jac.ncols() {
            for r in 0..3 {
                jac[(r, c)] *= w;
            }
        }
        let a: Matrix6<f64> = &jac * jac.transpose() + Matrix6::identity() * cfg.damping.powi(2);
        let Some(ch) = a.cholesky() else { break };
        let y = ch.solve(&e);
        let dq: DVector<f64> = jac.transpose() * y;
        let big = dq.amax();
        let scale = if big > cfg.max_step {
            cfg.max_step / big
        } else {
            1.0
        };
        for (v, d) in q.iter_mut().zip(dq.iter()) {
            *v += d * scale;
        }
        arm.clamp(q);
    }
    pose_gap(&arm.tcp(q), target)
}

/// Solves for a configuration whose TCP is at `target`, starting at `seed_q`; `None` when no
/// attempt converges (the target is out of reach within the joint limits, or too close to a
/// singularity for the attempts allowed).
pub fn solve_ik(
    arm: &Arm,
    target: &Se3,
    seed_q: &[f64],
    cfg: &IkConfig,
) -> Result<Option<IkSolution>> {
    arm.check_configuration(seed_q, "seed_q")?;
    if !(cfg.damping > 0.0 && cfg.rotation_weight > 0.0 && cfg.max_step > 0.0) {
        return Err(arg(
            "IkConfig",
            "damping, rotation_weight and max_step must be positive",
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    for attempt in 0..=cfg.restarts {
        let mut q: Vec<f64> = if attempt == 0 {
            let mut q = seed_q.to_vec();
            arm.clamp(&mut q);
            q
        } else {
            arm.joints
                .iter()
                .map(|j| rng.random_range(j.lower..j.upper))
                .collect()
        };
        let (rot, pos) = descend(arm, target, &mut q, cfg);
        if pos < cfg.position_tolerance && rot < cfg.rotation_tolerance {
            return Ok(Some(IkSolution {
                q,
                position_error: pos,
                rotation_error: rot,
                attempt,
            }));
        }
    }
    Ok(None)
}
