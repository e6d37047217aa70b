//! The score-field and energy-field traits the sampler is generic over.
//!
//! # Units contract
//!
//! Poses are in the caller's length unit (metres in this workspace). A [`ScoreField`] returns the
//! **physical** body-frame score of the diffused density at diffusion time `t`,
//!
//! ```text
//! s(g) = ∂_ξ log p_t(g · exp(ξ)) |_{ξ=0},   ξ = (ω, ν)  (rotation first)
//! ```
//!
//! with `s_ω` in 1/rad and `s_ν` in 1/(length unit of the poses), and reports the scale
//! constants `(L, A)` of the kernel it was trained with through [`ScoreField::kernel`], with
//! `L` in that same length unit (0.15 m for the reference's 15 cm). The network of
//! Diffusion-EDFs outputs a dimensionless `ŝ = (A√t s_ω, L√t s_ν)`; the model converts it with
//! [`edf_lie::Se3Kernel::to_physical`] before writing it here. If the network runs in another
//! unit (the reference works in centimetres), the implementation converts poses in and scores
//! out (`s_ν[m⁻¹] = 100 · s_ν[cm⁻¹]`, `L[m] = L[cm]/100`); the sampler's update is
//! unit-covariant, so a consistent choice gives the same poses up to the unit change (and
//! rounding).

use edf_lie::{Se3, Se3Kernel, Twist};

/// The error a field implementation may return: any error, boxed, so that the model crate can
/// keep its own error enum without the sampler knowing it.
pub type FieldError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A batched body-frame score field `(poses, t) → ∇ log p_t`, physical units (see the
/// [module docs](self)).
///
/// `score` takes `&mut self` so an implementation may keep scratch buffers between calls. It
/// must write every entry of `out` (`out.len() == poses.len()`), must not depend on anything
/// but its arguments and its fixed state (for example the encoded scene), and should use its
/// own parallelism over the batch if it wants any.
pub trait ScoreField {
    /// The diffusion kernel's scale constants the field was trained with (`L` in the poses'
    /// length unit, `A` dimensionless). The sampler's step sizes are `α_ω = A² t^{k1} Δτ` and
    /// `α_ν = L² t^{k1} Δτ`.
    fn kernel(&self) -> Se3Kernel;

    /// Writes the physical body-frame score at every pose of `poses` at diffusion time `t > 0`
    /// into `out` (same length as `poses`).
    fn score(&mut self, poses: &[Se3], t: f64, out: &mut [Twist]) -> Result<(), FieldError>;
}

/// A batched energy critic `E(g)` (lower is better), used to rank final samples.
///
/// The reference critic is trained at one fixed `t` and evaluated with its time encodings
/// switched off (docs/METHOD.md §2.9), so the trait takes no diffusion time; an implementation that
/// needs one fixes it at construction.
pub trait EnergyField {
    /// Writes `E(g)` for every pose of `poses` into `out` (same length as `poses`).
    fn energy(&mut self, poses: &[Se3], out: &mut [f64]) -> Result<(), FieldError>;
}

impl<F: ScoreField + ?Sized> ScoreField for &mut F {
    fn kernel(&self) -> Se3Kernel {
        (**self).kernel()
    }
    fn score(&mut self, poses: &[Se3], t: f64, out: &mut [Twist]) -> Result<(), FieldError> {
        (**self).score(poses, t, out)
    }
}

impl<F: EnergyField + ?Sized> EnergyField for &mut F {
    fn energy(&mut self, poses: &[Se3], out: &mut [f64]) -> Result<(), FieldError> {
        (**self).energy(poses, out)
    }
}
