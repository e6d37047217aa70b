//! The learned grasp energy as a cost term: one trait for every model that scores TCP poses.
//!
//! Lower energy is a better grasp. The trajectory optimizer needs the energy at the final TCP
//! pose and its gradient in the body tangent `(ω, ν)` (`E(g · exp(ξ)) ≈ E(g) + ⟨∇E, ξ⟩`). A
//! model with its own gradient (an autodiff energy network) overrides
//! [`GraspEnergy::energy_and_gradient`]; the default takes central differences in one batched
//! call of [`GraspEnergy::energies`] (13 poses), which suits models that score poses in batches
//! (the Diffusion-EDFs critic).

use edf_lie::{Se3, Twist};
use nalgebra::Vector3;

use crate::error::{MotionError, Result};

/// Finite-difference steps of the default gradient: rotation (rad) and translation (m).
pub const GRADIENT_STEPS: (f64, f64) = (1e-3, 5e-4);

/// A model that scores TCP poses (lower is better).
pub trait GraspEnergy {
    /// The energies of `poses`, one each.
    fn energies(&self, poses: &[Se3]) -> Result<Vec<f64>>;

    /// The energy at `pose` and its body-frame gradient `(ω, ν)`.
    fn energy_and_gradient(&self, pose: &Se3) -> Result<(f64, Twist)> {
        let (hr, ht) = GRADIENT_STEPS;
        let mut poses = Vec::with_capacity(13);
        poses.push(*pose);
        for k in 0..6 {
            for s in [1.0, -1.0] {
                let mut v = [0.0; 6];
                v[k] = s * if k < 3 { hr } else { ht };
                let xi = Twist::new(
                    Vector3::new(v[0], v[1], v[2]),
                    Vector3::new(v[3], v[4], v[5]),
                );
                poses.push(*pose * Se3::exp(&xi));
            }
        }
        let e = self.energies(&poses)?;
        if e.len() != poses.len() {
            return Err(MotionError::Energy(format!(
                "{} energies for {} poses",
                e.len(),
                poses.len()
            )));
        }
        if let Some(i) = e.iter().position(|v| !v.is_finite()) {
            return Err(MotionError::Energy(format!("energy {i} is {}", e[i])));
        }
        let mut g = [0.0; 6];
        for k in 0..6 {
            let h = if k < 3 { hr } else { ht };
            g[k] = (e[1 + 2 * k] - e[2 + 2 * k]) / (2.0 * h);
        }
        Ok((
            e[0],
            Twist::new(
                Vector3::new(g[0], g[1], g[2]),
                Vector3::new(g[3], g[4], g[5]),
            ),
        ))
    }
}

/// A closed-form energy: the soft minimum of weighted squared distances to a set of grasp poses,
/// `E(g) = −τ log Σ_k exp(−d²(g, g_k) / τ)` with
/// `d² = |p − p_k|² / s_t² + |log(R_kᵀ R)|² / s_r²`.
///
/// It stands for a known grasp set (an annotated object, a test) and has an exact gradient.
#[derive(Debug, Clone)]
pub struct PoseSetEnergy {
    /// The grasp poses.
    pub poses: Vec<Se3>,
    /// Translation scale `s_t` (m).
    pub translation_scale: f64,
    /// Rotation scale `s_r` (rad).
    pub rotation_scale: f64,
    /// Temperature `τ` of the soft minimum.
    pub temperature: f64,
}

impl PoseSetEnergy {
    fn terms(&self, g: &Se3) -> Vec<(f64, Vector3<f64>, Vector3<f64>)> {
        self.poses
            .iter()
            .map(|k| {
                let dp = g.translation() - k.translation();
                let phi = (k.rotation().inverse() * *g.rotation()).log();
                let d2 = dp.norm_squared() / self.translation_scale.powi(2)
                    + phi.norm_squared() / self.rotation_scale.powi(2);
                // ∂d²/∂ω = 2 φ / s_r² (J_r⁻¹(φ)ᵀ φ = φ); ∂d²/∂ν = 2 Rᵀ dp / s_t².
                let gw = phi * (2.0 / self.rotation_scale.powi(2));
                let gv =
                    g.rotation().inverse().rotate(&dp) * (2.0 / self.translation_scale.powi(2));
                (d2, gw, gv)
            })
            .collect()
    }

    fn soft_min(&self, d2: impl Iterator<Item = f64> + Clone) -> (f64, Vec<f64>) {
        let tau = self.temperature;
        let m = d2.clone().fold(f64::INFINITY, f64::min);
        let w: Vec<f64> = d2.map(|d| (-(d - m) / tau).exp()).collect();
        let s: f64 = w.iter().sum();
        (m - tau * s.ln(), w.into_iter().map(|x| x / s).collect())
    }
}

impl GraspEnergy for PoseSetEnergy {
    fn energies(&self, poses: &[Se3]) -> Result<Vec<f64>> {
        if self.poses.is_empty() {
            return Err(MotionError::Energy("PoseSetEnergy has no poses".into()));
        }
        Ok(poses
            .iter()
            .map(|g| self.soft_min(self.terms(g).into_iter().map(|t| t.0)).0)
            .collect())
    }

    fn energy_and_gradient(&self, pose: &Se3) -> Result<(f64, Twist)> {
        if self.poses.is_empty() {
            return Err(MotionError::Energy("PoseSetEnergy has no poses".into()));
        }
        let t = self.terms(pose);
        let (e, w) = self.soft_min(t.iter().map(|x| x.0));
        let mut gw = Vector3::zeros();
        let mut gv = Vector3::zeros();
        for ((_, a, b), wk) in t.iter().zip(&w) {
            gw += a * *wk;
            gv += b * *wk;
        }
        Ok((e, Twist::new(gw, gv)))
    }
}
