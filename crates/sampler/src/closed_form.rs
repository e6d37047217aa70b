//! Closed-form score fields for testing the sampler without a network.
//!
//! [`DiffusedMixture`] is the exactly diffused marginal of a mixture of poses,
//!
//! ```text
//! p_t(g) = Σ_k w_k B_t(μ_k⁻¹ g)
//! ```
//!
//! with `B_t` the SE(3) kernel of `edf-lie` (diffused on the right, about the end-effector
//! origin: `g = μ_k · δ`, `δ ~ B_t`). Its body-frame score is the softmax-weighted sum of the
//! components' scores: the right derivative of `B_t(μ⁻¹ g exp(ξ))` is the kernel's body score
//! at `μ⁻¹ g` ([`edf_lie::KernelAt::score`]), and the weights
//! `r_k = w_k B_t(μ_k⁻¹ g) / p_t(g)` are formed in log space.
//!
//! A component may also carry an extra Gaussian translation spread `diag(s²)` in the **world**
//! frame (its clean translation is `N(m, diag(s²))`, its rotation fixed at `R_m`). Because the
//! kernel's translation noise `R_m p_δ` is isotropic and independent of `R_δ`, the diffused
//! component is still closed form and factorizes:
//! `N(p; m, diag(s² + σ_t²)) · IGSO(3)(R_mᵀ R; ε_t)`, with body score
//! `(IGSO(3) score(R_mᵀ R), Rᵀ(−(p − m) ⊘ (s² + σ_t²)))`. With `s = 0` it is the kernel itself.

use edf_lie::{KernelAt, LieError, Se3, Se3Kernel, Twist};
use nalgebra::Vector3;
use rayon::prelude::*;
use thiserror::Error;

use crate::field::{EnergyField, FieldError, ScoreField};

/// Batches at least this large are evaluated in parallel.
const PARALLEL_MIN_POSES: usize = 64;

/// An invalid mixture.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MixtureError {
    /// No components.
    #[error("a mixture needs at least one component")]
    Empty,
    /// A weight that is not finite and positive.
    #[error("components[{index}].weight = {value} is invalid: expected a finite number > 0")]
    InvalidWeight {
        /// Component index.
        index: usize,
        /// The weight.
        value: f64,
    },
    /// A translation standard deviation that is not finite and non-negative.
    #[error(
        "components[{index}].translation_std[{axis}] = {value} is invalid: expected a finite \
         number ≥ 0"
    )]
    InvalidStd {
        /// Component index.
        index: usize,
        /// Axis.
        axis: usize,
        /// The value.
        value: f64,
    },
}

/// One mixture component: a weight, a mean pose and an optional extra translation spread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Component {
    /// Unnormalized weight `> 0`.
    pub weight: f64,
    /// The mean pose `μ_k`.
    pub mean: Se3,
    /// Extra world-frame translation standard deviation per axis (`0` = a pure kernel mode).
    pub translation_std: Vector3<f64>,
}

impl Component {
    /// A pure kernel mode at `mean`.
    pub fn new(weight: f64, mean: Se3) -> Self {
        Self {
            weight,
            mean,
            translation_std: Vector3::zeros(),
        }
    }

    /// The same component with an extra world-frame translation spread.
    pub fn with_translation_std(self, std: Vector3<f64>) -> Self {
        Self {
            translation_std: std,
            ..self
        }
    }

    fn is_isotropic_kernel(&self) -> bool {
        self.translation_std == Vector3::zeros()
    }

    /// `log p_k(g)` and the body score of the diffused component.
    fn log_density_and_score(&self, g: &Se3, kt: &KernelAt) -> (f64, Twist) {
        if self.is_isotropic_kernel() {
            let delta = self.mean.inverse() * *g;
            (kt.log_density(&delta), kt.score(&delta))
        } else {
            anisotropic_log_density_and_score(self, g, kt)
        }
    }
}

/// The general (anisotropic) form; equal to the kernel's for `translation_std = 0`.
fn anisotropic_log_density_and_score(c: &Component, g: &Se3, kt: &KernelAt) -> (f64, Twist) {
    let s2 = kt.sigma() * kt.sigma();
    let var = c.translation_std.map(|s| s * s + s2);
    let d = g.translation() - c.mean.translation();
    let log_gauss: f64 = (0..3)
        .map(|i| -0.5 * d[i] * d[i] / var[i] - 0.5 * (2.0 * std::f64::consts::PI * var[i]).ln())
        .sum();
    let rel = c.mean.rotation().inverse() * *g.rotation();
    let log_rot = kt.igso3().log_density_at(&rel);
    let grad_world = -d.component_div(&var);
    let nu = g.rotation().inverse().rotate(&grad_world);
    (log_gauss + log_rot, Twist::new(kt.igso3().score(&rel), nu))
}

/// The exactly diffused marginal of a mixture of poses (see the [module docs](self)).
#[derive(Debug, Clone, PartialEq)]
pub struct DiffusedMixture {
    kernel: Se3Kernel,
    components: Vec<Component>,
    log_weights: Vec<f64>,
}

impl DiffusedMixture {
    /// A mixture diffused with `kernel`; weights are normalized.
    pub fn new(kernel: Se3Kernel, components: Vec<Component>) -> Result<Self, MixtureError> {
        if components.is_empty() {
            return Err(MixtureError::Empty);
        }
        for (index, c) in components.iter().enumerate() {
            if !(c.weight.is_finite() && c.weight > 0.0) {
                return Err(MixtureError::InvalidWeight {
                    index,
                    value: c.weight,
                });
            }
            for axis in 0..3 {
                let value = c.translation_std[axis];
                if !(value.is_finite() && value >= 0.0) {
                    return Err(MixtureError::InvalidStd { index, axis, value });
                }
            }
        }
        let total: f64 = components.iter().map(|c| c.weight).sum();
        let log_weights = components.iter().map(|c| (c.weight / total).ln()).collect();
        Ok(Self {
            kernel,
            components,
            log_weights,
        })
    }

    /// The components.
    pub fn components(&self) -> &[Component] {
        &self.components
    }

    /// The normalized weights.
    pub fn weights(&self) -> Vec<f64> {
        self.log_weights.iter().map(|l| l.exp()).collect()
    }

    /// `log p_t(g)` (Lebesgue on translations × normalized Haar on rotations).
    pub fn log_density(&self, g: &Se3, t: f64) -> Result<f64, LieError> {
        let kt = self.kernel.at(t)?;
        Ok(self.evaluate(g, &kt).0)
    }

    /// The body-frame score `∂_ξ log p_t(g exp ξ)` at `ξ = 0`.
    pub fn score(&self, g: &Se3, t: f64) -> Result<Twist, LieError> {
        let kt = self.kernel.at(t)?;
        Ok(self.evaluate(g, &kt).1)
    }

    /// The posterior component probabilities `r_k(g) = w_k p_k(g) / p_t(g)`.
    pub fn responsibilities(&self, g: &Se3, t: f64) -> Result<Vec<f64>, LieError> {
        let kt = self.kernel.at(t)?;
        let logs: Vec<f64> = self
            .components
            .iter()
            .zip(&self.log_weights)
            .map(|(c, lw)| lw + c.log_density_and_score(g, &kt).0)
            .collect();
        let (_, r) = softmax(&logs);
        Ok(r)
    }

    /// An energy critic `E(g) = −log p_t(g)` at the fixed time `t`.
    pub fn energy_at(&self, t: f64) -> Result<MixtureEnergy<'_>, LieError> {
        Ok(MixtureEnergy {
            mixture: self,
            kernel_at: self.kernel.at(t)?,
        })
    }

    fn evaluate(&self, g: &Se3, kt: &KernelAt) -> (f64, Twist) {
        let mut logs = Vec::with_capacity(self.components.len());
        let mut scores = Vec::with_capacity(self.components.len());
        for (c, lw) in self.components.iter().zip(&self.log_weights) {
            let (l, s) = c.log_density_and_score(g, kt);
            logs.push(lw + l);
            scores.push(s);
        }
        let (log_p, r) = softmax(&logs);
        let score = r
            .iter()
            .zip(&scores)
            .fold(Twist::zero(), |acc, (rk, s)| acc + s.scale(*rk));
        (log_p, score)
    }
}

/// `(log Σ exp l_k, softmax(l))`.
fn softmax(logs: &[f64]) -> (f64, Vec<f64>) {
    let m = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = logs.iter().map(|l| (l - m).exp()).collect();
    let sum: f64 = e.iter().sum();
    (m + sum.ln(), e.into_iter().map(|x| x / sum).collect())
}

impl ScoreField for DiffusedMixture {
    fn kernel(&self) -> Se3Kernel {
        self.kernel
    }

    fn score(&mut self, poses: &[Se3], t: f64, out: &mut [Twist]) -> Result<(), FieldError> {
        let kt = self.kernel.at(t)?;
        let this = &*self;
        if poses.len() >= PARALLEL_MIN_POSES {
            out.par_iter_mut()
                .zip(poses.par_iter())
                .with_min_len(PARALLEL_MIN_POSES / 2)
                .for_each(|(o, g)| *o = this.evaluate(g, &kt).1);
        } else {
            for (o, g) in out.iter_mut().zip(poses) {
                *o = this.evaluate(g, &kt).1;
            }
        }
        Ok(())
    }
}

/// `E(g) = −log p_t(g)` of a [`DiffusedMixture`] at a fixed time.
#[derive(Debug, Clone, Copy)]
pub struct MixtureEnergy<'a> {
    mixture: &'a DiffusedMixture,
    kernel_at: KernelAt,
}

impl EnergyField for MixtureEnergy<'_> {
    fn energy(&mut self, poses: &[Se3], out: &mut [f64]) -> Result<(), FieldError> {
        for (o, g) in out.iter_mut().zip(poses) {
            *o = -self.mixture.evaluate(g, &self.kernel_at).0;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edf_lie::So3;
    use nalgebra::Unit;

    fn pose(axis: [f64; 3], angle: f64, p: [f64; 3]) -> Se3 {
        Se3::new(
            So3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle),
            Vector3::from(p),
        )
    }

    fn kernel() -> Se3Kernel {
        Se3Kernel::new(0.15, 2.5).unwrap()
    }

    #[test]
    fn anisotropic_form_reduces_to_the_kernel() {
        let kt = kernel().at(0.02).unwrap();
        let c = Component::new(1.0, pose([1.0, 2.0, -0.5], 0.7, [0.1, -0.2, 0.3]));
        for g in [
            pose([0.0, 1.0, 1.0], 0.4, [0.12, -0.15, 0.31]),
            pose([1.0, 0.0, 0.0], 3.0, [0.0, 0.0, 0.0]),
        ] {
            let (l1, s1) = c.log_density_and_score(&g, &kt);
            let (l2, s2) = anisotropic_log_density_and_score(&c, &g, &kt);
            assert!((l1 - l2).abs() < 1e-9, "{l1} vs {l2}");
            assert!((s1 - s2).to_rot_first().norm() < 1e-9 * (1.0 + s1.to_rot_first().norm()));
        }
    }

    /// The analytic body score against central differences of `log p_t(g exp(h e_i))`.
    #[test]
    fn score_matches_finite_differences() {
        let mix = DiffusedMixture::new(
            kernel(),
            vec![
                Component::new(0.3, pose([0.0, 0.0, 1.0], 0.5, [0.05, 0.0, 0.3])),
                Component::new(0.7, pose([1.0, 1.0, 0.0], 2.0, [-0.05, 0.02, 0.3])),
                Component::new(0.4, pose([0.0, 1.0, 0.0], 3.1, [0.0, 0.1, 0.25]))
                    .with_translation_std(Vector3::new(0.01, 0.03, 0.002)),
            ],
        )
        .unwrap();
        let h = 1e-6;
        for t in [0.5, 0.05, 0.005] {
            for g in [
                pose([0.3, -1.0, 0.2], 0.8, [0.0, 0.01, 0.29]),
                pose([1.0, 1.0, 0.1], 2.1, [-0.04, 0.03, 0.31]),
                pose([0.0, 1.0, 0.05], 3.05, [0.01, 0.09, 0.26]),
            ] {
                let s = mix.score(&g, t).unwrap().to_rot_first();
                for i in 0..6 {
                    let mut e = nalgebra::Vector6::zeros();
                    e[i] = h;
                    let gp = g * Se3::exp(&Twist::from_rot_first(&e));
                    let gm = g * Se3::exp(&Twist::from_rot_first(&-e));
                    let fd = (mix.log_density(&gp, t).unwrap() - mix.log_density(&gm, t).unwrap())
                        / (2.0 * h);
                    let tol = 1e-5 * (1.0 + s[i].abs());
                    assert!((fd - s[i]).abs() < tol, "t={t} i={i}: fd {fd} vs {}", s[i]);
                }
            }
        }
    }

    #[test]
    fn invalid_mixtures_are_rejected() {
        let g = Se3::identity();
        assert_eq!(
            DiffusedMixture::new(kernel(), vec![]),
            Err(MixtureError::Empty)
        );
        assert_eq!(
            DiffusedMixture::new(kernel(), vec![Component::new(0.0, g)]),
            Err(MixtureError::InvalidWeight {
                index: 0,
                value: 0.0
            })
        );
        let bad = Component::new(1.0, g).with_translation_std(Vector3::new(0.0, f64::NAN, 0.0));
        assert!(matches!(
            DiffusedMixture::new(kernel(), vec![Component::new(1.0, g), bad]),
            Err(MixtureError::InvalidStd {
                index: 1,
                axis: 1,
                ..
            })
        ));
    }
}
