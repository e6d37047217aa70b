//! The noise schedule, the projected SE(3) denoising loss and the clipped SDF loss.
//!
//! # Noise
//!
//! The variance-exploding schedule of the reference, `σ(t)² = (b^{2t} − 1)/(2 ln b)` with
//! `b = 0.5`: the marginal variance of `dx = b^t dW`, so `dσ²/dt = b^{2t}` and `σ(0) = 0`
//! (`σ(1) ≈ 0.7355` internal units, about 9.2 cm at scale 8).
//!
//! # Projected denoising loss
//!
//! A demonstrated pose `H = (R, t)`, `τ ~ U(t_min, 1)`, `z ~ N(0, I₆)`, and the perturbed pose
//! `H̃ = (R exp([σ z_ω]×), t + σ z_ν)` ([`perturb`]). The model's score `∂E/∂δ` at `H̃`
//! ([`crate::Se3DifModel::energy_and_score_internal`]) is regressed onto `z/σ` in L1:
//! `L = mean |∂E/∂δ(H̃, τ) − z/σ|` (times 1/10 as in the reference). The target is exact for
//! the Gaussian in exponential coordinates, `E* = ‖log(H⁻¹ H̃)‖²/(2σ²)`: with
//! `ε = log(H⁻¹H̃) = σz`, `∂ε/∂δ = J_r⁻¹(ε)` for the rotation part, and
//! `J_r⁻ᵀ(ε) ε = J_l⁻¹(ε) ε = ε`, so `∂E*/∂δ = ε/σ² = z/σ`.
//!
//! # SDF loss
//!
//! `L_sdf = mean |clip(ŝ) − clip(s)|` with `clip(v) = min(max(v, −10), 0.6)` (internal
//! units), as the reference's `SDFLoss`.

use candle_core::Tensor;
use edf_lie::So3;
use nalgebra::{Matrix3, Vector3};

use crate::error::Result;

/// `σ(t) = sqrt((b^{2t} − 1)/(2 ln b))`.
pub fn sigma(t: f64, base: f64) -> f64 {
    ((base.powf(2.0 * t) - 1.0) / (2.0 * base.ln())).sqrt()
}

/// The perturbed pose `(R exp([σ z_ω]×), t + σ z_ν)`; `z` rotation first.
pub fn perturb(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    z: &[f64; 6],
    sigma: f64,
) -> (Matrix3<f64>, Vector3<f64>) {
    let w = Vector3::new(z[0], z[1], z[2]) * sigma;
    let nu = Vector3::new(z[3], z[4], z[5]) * sigma;
    (r * So3::exp(&w).matrix(), t + nu)
}

/// The denoising target `z/σ`.
pub fn denoising_target(z: &[f64; 6], sigma: f64) -> [f64; 6] {
    z.map(|v| v / sigma)
}

/// `mean |scores − targets|` over all entries (both `(B, 6)`).
pub fn denoising_l1(scores: &Tensor, targets: &Tensor) -> Result<Tensor> {
    Ok((scores - targets)?.abs()?.mean_all()?)
}

/// Lower clip of the SDF loss (the reference's `−10`).
pub const SDF_LOWER_CLIP: f64 = -10.0;

/// `mean |clip(pred) − clip(target)|`, `clip = clamp(−10, upper)`.
pub fn sdf_l1(pred: &Tensor, target: &Tensor, upper: f64) -> Result<Tensor> {
    let p = pred.clamp(SDF_LOWER_CLIP, upper)?;
    let t = target.clamp(SDF_LOWER_CLIP, upper)?;
    Ok((p - t)?.abs()?.mean_all()?)
}
