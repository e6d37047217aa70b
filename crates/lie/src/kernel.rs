//! The SE(3) Brownian diffusion kernel of Diffusion-EDFs and its denoising targets.
//!
//! `B_t(g) = N(p; 0, σ_t² I) · IGSO(3)(R; ε_t)` with `σ_t = L√t` and `ε_t = A² t / 2`
//! (docs/METHOD.md §2.2). `L` (`lin_mult`) is in the poses' length unit and `A` (`ang_mult`) is
//! dimensionless; the reference uses `L = 15 cm`, `A = 2.5`.
//!
//! A noisy pose is drawn about a diffusion origin `x` given in end-effector coordinates
//! (docs/METHOD.md §2.4): `g = g0 · Tr(x) · δ · Tr(−x)` with `δ ~ B_t`. The score of `B_t` at `δ` is
//! body-frame at the frame `x`; carried to the end-effector origin it becomes
//! `s_ω = s_ω^δ + x × s_ν^δ`, `s_ν = s_ν^δ` (docs/METHOD.md §2.5).

use nalgebra::Vector3;
use rand::Rng;
use rand_distr::StandardNormal;

use crate::error::{LieError, finite, positive};
use crate::igso3::{Igso3, Igso3Sampler};
use crate::se3::{Se3, Twist};

/// The reference `lin_mult`, 15 cm, expressed in centimetres (the reference model's unit).
pub const REFERENCE_LIN_MULT_CM: f64 = 15.0;
/// The reference `ang_mult`.
pub const REFERENCE_ANG_MULT: f64 = 2.5;

/// The kernel's scale constants; [`Se3Kernel::at`] fixes a diffusion time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Se3Kernel {
    lin_mult: f64,
    ang_mult: f64,
}

impl Se3Kernel {
    /// A kernel with translation scale `L = lin_mult > 0` and rotation scale `A = ang_mult > 0`.
    pub fn new(lin_mult: f64, ang_mult: f64) -> Result<Self, LieError> {
        Ok(Self {
            lin_mult: positive("lin_mult", lin_mult)?,
            ang_mult: positive("ang_mult", ang_mult)?,
        })
    }

    /// `L`, the translation scale.
    pub fn lin_mult(&self) -> f64 {
        self.lin_mult
    }

    /// `A`, the rotation scale.
    pub fn ang_mult(&self) -> f64 {
        self.ang_mult
    }

    /// `σ_t = L √t`.
    pub fn sigma(&self, t: f64) -> Result<f64, LieError> {
        Ok(self.lin_mult * positive("diffusion time t", t)?.sqrt())
    }

    /// `ε_t = A² t / 2`.
    pub fn eps(&self, t: f64) -> Result<f64, LieError> {
        Ok(self.ang_mult * self.ang_mult * positive("diffusion time t", t)? * 0.5)
    }

    /// The kernel at diffusion time `t > 0`.
    pub fn at(&self, t: f64) -> Result<KernelAt, LieError> {
        let sigma = self.sigma(t)?;
        let igso3 = Igso3::new(self.eps(t)?)?;
        Ok(KernelAt {
            kernel: *self,
            t,
            sigma,
            igso3,
        })
    }

    /// The network's dimensionless target for a physical score: `(A√t s_ω, L√t s_ν)`
    /// (docs/METHOD.md §2.5).
    pub fn to_dimensionless(&self, t: f64, score: &Twist) -> Result<Twist, LieError> {
        let st = positive("diffusion time t", t)?.sqrt();
        Ok(Twist::new(
            score.omega * (self.ang_mult * st),
            score.nu * (self.lin_mult * st),
        ))
    }

    /// The physical score for a dimensionless network output: `(ŝ_ω/(A√t), ŝ_ν/(L√t))`.
    pub fn to_physical(&self, t: f64, output: &Twist) -> Result<Twist, LieError> {
        let st = positive("diffusion time t", t)?.sqrt();
        Ok(Twist::new(
            output.omega / (self.ang_mult * st),
            output.nu / (self.lin_mult * st),
        ))
    }
}

/// [`Se3Kernel`] at a fixed diffusion time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KernelAt {
    kernel: Se3Kernel,
    t: f64,
    sigma: f64,
    igso3: Igso3,
}

impl KernelAt {
    /// The diffusion time.
    pub fn t(&self) -> f64 {
        self.t
    }

    /// The translation standard deviation `σ_t`.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// The rotation part IGSO(3)(ε_t).
    pub fn igso3(&self) -> &Igso3 {
        &self.igso3
    }

    /// The scale constants.
    pub fn kernel(&self) -> &Se3Kernel {
        &self.kernel
    }

    /// `log B_t(δ)`, with respect to Lebesgue measure on translations times the normalized
    /// Haar measure on rotations.
    pub fn log_density(&self, delta: &Se3) -> f64 {
        let p = delta.translation();
        let s2 = self.sigma * self.sigma;
        -0.5 * p.norm_squared() / s2 - 1.5 * (2.0 * std::f64::consts::PI * s2).ln()
            + self.igso3.log_density_at(delta.rotation())
    }

    /// The body-frame score of `B_t` at `δ = (R_δ, p_δ)`:
    /// `(IGSO(3) score(R_δ), R_δᵀ(−p_δ/σ_t²))`, i.e. `∂_ξ log B_t(δ·exp(ξ))` at `ξ = 0`.
    pub fn score(&self, delta: &Se3) -> Twist {
        let r = delta.rotation();
        let nu = r
            .inverse()
            .rotate(&(-delta.translation() / (self.sigma * self.sigma)));
        Twist::new(self.igso3.score(r), nu)
    }

    /// A sampler for `δ ~ B_t` (builds the IGSO(3) table once).
    pub fn sampler(&self) -> KernelSampler {
        KernelSampler {
            sigma: self.sigma,
            rotation: self.igso3.sampler(),
        }
    }

    /// The target score at the end-effector origin for the increment `δ` applied about the
    /// origin `x`: `s_ω = s_ω^δ + x × s_ν^δ`, `s_ν = s_ν^δ`.
    pub fn target_score(&self, delta: &Se3, origin: &Vector3<f64>) -> Twist {
        carry_score_to_origin(&self.score(delta), origin)
    }
}

/// Draws increments `δ ~ B_t`.
#[derive(Debug, Clone)]
pub struct KernelSampler {
    sigma: f64,
    rotation: Igso3Sampler,
}

impl KernelSampler {
    /// Draws `δ = (R_δ, p_δ)` with `p_δ ~ N(0, σ_t² I)` and `R_δ ~ IGSO(3)(ε_t)`.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Se3 {
        let rot = self.rotation.sample(rng);
        let p = Vector3::new(
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
            rng.sample::<f64, _>(StandardNormal),
        ) * self.sigma;
        Se3::new(rot, p)
    }

    /// Draws a noisy pose about `origin` (end-effector coordinates) of the clean pose `g0`,
    /// and returns it with its denoising target score at the end-effector origin.
    pub fn diffuse<R: Rng + ?Sized>(
        &self,
        kernel: &KernelAt,
        g0: &Se3,
        origin: &Vector3<f64>,
        rng: &mut R,
    ) -> Result<(Se3, Twist), LieError> {
        finite("diffusion origin", origin.as_slice())?;
        let delta = self.sample(rng);
        Ok((
            perturb_about(g0, origin, &delta),
            kernel.target_score(&delta, origin),
        ))
    }
}

/// `g0 · Tr(x) · δ · Tr(−x)`: the increment `δ` applied about the point `x` (end-effector
/// coordinates). Its translation increment is `p_δ + x − R_δ x`.
pub fn perturb_about(g0: &Se3, origin: &Vector3<f64>, delta: &Se3) -> Se3 {
    let conj = Se3::new(
        *delta.rotation(),
        delta.translation() + origin - delta.rotation().rotate(origin),
    );
    g0 * &conj
}

/// Carries a body-frame score (a wrench) from a frame translated by `x` to the origin:
/// `s_ω = s_ω^x + x × s_ν^x`, `s_ν = s_ν^x` (the inverse-transpose adjoint of `Tr(−x)`).
pub fn carry_score_to_origin(score_at_x: &Twist, origin: &Vector3<f64>) -> Twist {
    Twist::new(
        score_at_x.omega + origin.cross(&score_at_x.nu),
        score_at_x.nu,
    )
}
