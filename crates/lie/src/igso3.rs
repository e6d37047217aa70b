//! The isotropic Gaussian on SO(3), IGSO(3)(ε).
//!
//! Density with respect to the **normalized** Haar measure, as a function of the rotation angle
//! `ω ∈ [0, π]` (docs/METHOD.md §2.3):
//!
//! ```text
//! f(ω; ε) = Σ_{l ≥ 0} (2l+1) e^{−l(l+1)ε} sin((l+½)ω) / sin(ω/2)
//! ```
//!
//! The angle marginal is `p(ω) = f(ω)(1 − cos ω)/π`. IGSO(3)(ε) is Brownian motion on SO(3)
//! run for time `2ε`; for small ε the rotation vector is approximately `N(0, 2ε I₃)`.
//!
//! Numerics. The l-series cancels catastrophically when `f ≪ 1`, so for `ε < 0.25` we use the
//! exact Poisson-summed form
//!
//! ```text
//! f = √π/(2ε^{3/2}) e^{ε/4} / sin(ω/2) · Σ_k (−1)^k u_k e^{−u_k²/(4ε)},   u_k = ω + 2πk,
//! ```
//!
//! with `|k| ≤ 1` (the neglected terms are below 1e-34 relative), evaluated in log space so that
//! `log f` stays finite where `f` underflows; near `ω = 0` its closed-form limit is used. For
//! `ε ≥ 0.25` the l-series converges in at most 14 terms without cancellation and is used as is.
//! Sampling is by exact inverse-CDF: a cumulative table of Gauss–Legendre cell integrals locates
//! the cell, then Newton's method on the exact in-cell integral solves `F(ω) = u`, so there is
//! no discretization bias (the reference's 1000-point cumsum table runs about 4 standard errors
//! low).

use std::f64::consts::PI;

use nalgebra::Vector3;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{LieError, positive};
use crate::so3::So3;

/// ε at and above which the l-series is used instead of the Poisson form.
const SERIES_EPS: f64 = 0.25;
/// Largest l the series branch can need (at ε = 0.25, lmax = 13).
const MAX_SERIES_L: usize = 15;
/// Largest Poisson index `|k|`: for ε < 0.25 the |k| = 2 terms are below e^{−2π²/ε} < 1e-34
/// relative to the k ∈ {0, −1} terms.
const POISSON_K: i32 = 1;
/// Below `SMALL_OMEGA · √ε` the small-angle closed forms are used (Poisson branch).
const SMALL_OMEGA: f64 = 0.1;
/// Cells of the sampler's cumulative table.
const CDF_CELLS: usize = 256;
/// The sampler's table ends at `min(π, TAIL_SIGMAS · √ε)`; the mass beyond is below 1e-40.
const TAIL_SIGMAS: f64 = 20.0;

/// Gauss–Legendre nodes and weights on [−1, 1], 8 points.
const GL_X: [f64; 8] = [
    -0.960_289_856_497_536_3,
    -0.796_666_477_413_626_7,
    -0.525_532_409_916_329,
    -0.183_434_642_495_649_8,
    0.183_434_642_495_649_8,
    0.525_532_409_916_329,
    0.796_666_477_413_626_7,
    0.960_289_856_497_536_3,
];
const GL_W: [f64; 8] = [
    0.101_228_536_290_376_26,
    0.222_381_034_453_374_47,
    0.313_706_645_877_887_3,
    0.362_683_783_378_362,
    0.362_683_783_378_362,
    0.313_706_645_877_887_3,
    0.222_381_034_453_374_47,
    0.101_228_536_290_376_26,
];

/// `½ cot(ω/2) − 1/ω` by its Taylor series (used for `ω < 0.05`).
fn half_cot_minus_inv(omega: f64) -> f64 {
    let w2 = omega * omega;
    -omega * (1.0 / 12.0 + w2 * (1.0 / 720.0 + w2 * (1.0 / 30240.0 + w2 / 2_419_200.0)))
}

/// `log(ω / sin(ω/2))`, accurate at `ω = 0` (where it is `ln 2`).
fn log_omega_over_sin_half(omega: f64) -> f64 {
    if omega < 1e-3 {
        let w2 = omega * omega;
        std::f64::consts::LN_2 + w2 / 24.0 + w2 * w2 / 2880.0
    } else {
        (omega / (0.5 * omega).sin()).ln()
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Repr {
    /// Poisson form; `log_c = log(√π / (2 ε^{3/2})) + ε/4`.
    Poisson { log_c: f64 },
    /// l-series with weights `(2l+1) e^{−l(l+1)ε}` for `l ≤ lmax`.
    Series {
        lmax: usize,
        weights: [f64; MAX_SERIES_L + 1],
    },
}

/// IGSO(3)(ε): density, its derivative, the angle marginal and the score.
///
/// Construction is cheap (no tables); use [`Igso3::sampler`] to draw samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Igso3 {
    eps: f64,
    repr: Repr,
}

impl Igso3 {
    /// IGSO(3) with concentration parameter `ε > 0` (accurate over `[1e-4, 10]` and beyond).
    pub fn new(eps: f64) -> Result<Self, LieError> {
        let eps = positive("IGSO(3) eps", eps)?;
        let repr = if eps < SERIES_EPS {
            Repr::Poisson {
                log_c: 0.5 * PI.ln() - std::f64::consts::LN_2 - 1.5 * eps.ln() + 0.25 * eps,
            }
        } else {
            // Smallest lmax with (lmax+1)(lmax+2) ε > 46: the first neglected term is < e^{-46}.
            let mut lmax = 1;
            while ((lmax + 1) * (lmax + 2)) as f64 * eps <= 46.0 {
                lmax += 1;
            }
            let mut weights = [0.0; MAX_SERIES_L + 1];
            for (l, w) in weights.iter_mut().enumerate().take(lmax + 1) {
                let lf = l as f64;
                *w = (2.0 * lf + 1.0) * (-lf * (lf + 1.0) * eps).exp();
            }
            Repr::Series { lmax, weights }
        };
        Ok(Self { eps, repr })
    }

    /// The concentration parameter ε.
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// `Σ_k (−1)^k u_k e^{−(u_k² − ω²)/(4ε)}` and the same sum with `(1 − u_k²/(2ε))` in place
    /// of `u_k` (so `S = e^{−ω²/4ε}·first`, `S' = e^{−ω²/4ε}·second`).
    fn poisson_sums(&self, omega: f64) -> (f64, f64) {
        let inv4e = 0.25 / self.eps;
        let (mut s, mut ds) = (0.0, 0.0);
        for k in -POISSON_K..=POISSON_K {
            let kf = f64::from(k);
            let u = omega + 2.0 * PI * kf;
            // u² − ω² = 4πk(ω + πk)
            let e = (-(4.0 * PI * kf * (omega + PI * kf)) * inv4e).exp();
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
            s += sign * u * e;
            ds += sign * (1.0 - u * u * 2.0 * inv4e) * e;
        }
        (s, ds)
    }

    /// Series sums `(f, f', f'/ω)` for the l-series branch.
    fn series_sums(&self, omega: f64, lmax: usize) -> (f64, f64, f64) {
        // χ_l = 1 + 2 Σ_{m ≤ l} cos(mω),  χ_l' = −2 Σ_{m ≤ l} m sin(mω).
        let (mut f, mut df, mut df_over) = (0.0, 0.0, 0.0);
        let (mut chi, mut dchi, mut dchi_over) = (1.0, 0.0, 0.0);
        for l in 0..=lmax {
            if l > 0 {
                let m = l as f64;
                let x = m * omega;
                chi += 2.0 * x.cos();
                dchi -= 2.0 * m * x.sin();
                let sinc = if x.abs() < 1e-4 {
                    1.0 - x * x / 6.0
                } else {
                    x.sin() / x
                };
                dchi_over -= 2.0 * m * m * sinc;
            }
            let lf = l as f64;
            let w = (2.0 * lf + 1.0) * (-lf * (lf + 1.0) * self.eps).exp();
            f += w * chi;
            df += w * dchi;
            df_over += w * dchi_over;
        }
        (f, df, df_over)
    }

    /// `log f(ω; ε)` for `ω ∈ [0, π]`; finite even where `f` underflows.
    pub fn log_density(&self, omega: f64) -> f64 {
        let omega = omega.abs().min(PI);
        match self.repr {
            Repr::Poisson { log_c } => {
                let base = log_c + log_omega_over_sin_half(omega) - omega * omega * 0.25 / self.eps;
                if omega < SMALL_OMEGA * self.eps.sqrt() {
                    // The k ≠ 0 terms are below 1e-17 relative here.
                    base
                } else {
                    let (s, _) = self.poisson_sums(omega);
                    base + (s / omega).ln()
                }
            }
            Repr::Series { lmax, .. } => self.series_sums(omega, lmax).0.ln(),
        }
    }

    /// `f(ω; ε)`, the density with respect to the normalized Haar measure.
    pub fn density(&self, omega: f64) -> f64 {
        self.log_density(omega).exp()
    }

    /// `d/dω log f(ω; ε)`.
    pub fn dlog_density(&self, omega: f64) -> f64 {
        let omega = omega.abs().min(PI);
        omega * self.dlog_density_over_omega(omega)
    }

    /// `(d/dω log f)/ω`, finite at `ω = 0` (where it is the curvature of `log f`).
    pub fn dlog_density_over_omega(&self, omega: f64) -> f64 {
        let omega = omega.abs().min(PI);
        match self.repr {
            Repr::Poisson { .. } => {
                if omega < SMALL_OMEGA * self.eps.sqrt() {
                    -0.5 / self.eps - half_cot_minus_inv_over(omega)
                } else {
                    let (s, ds) = self.poisson_sums(omega);
                    (ds / s - 0.5 / (0.5 * omega).tan()) / omega
                }
            }
            Repr::Series { lmax, .. } => {
                let (f, _, df_over) = self.series_sums(omega, lmax);
                df_over / f
            }
        }
    }

    /// The angle marginal `p(ω) = f(ω)(1 − cos ω)/π` on `[0, π]`.
    ///
    /// Evaluated without logarithms: `p = (2/π) sin(ω/2) Σ_l w_l sin((l+½)ω)` (series, by the
    /// sine recurrence) or `p = (2C/π) sin(ω/2) Σ_k (−1)^k u_k e^{−u_k²/(4ε)}` (Poisson).
    pub fn angle_pdf(&self, omega: f64) -> f64 {
        let omega = omega.abs();
        if omega > PI {
            return 0.0;
        }
        let half_sin = (0.5 * omega).sin();
        match self.repr {
            Repr::Poisson { log_c } => {
                let inv4e = 0.25 / self.eps;
                let mut s = 0.0;
                for k in -POISSON_K..=POISSON_K {
                    let u = omega + 2.0 * PI * f64::from(k);
                    let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
                    s += sign * u * (log_c - u * u * inv4e).exp();
                }
                2.0 / PI * half_sin * s
            }
            Repr::Series { lmax, weights } => {
                // s_l = sin((l+½)ω): s_{l+1} = 2 cos ω s_l − s_{l−1}, s_{−1} = −s_0.
                let two_cos = 2.0 * omega.cos();
                let (mut prev, mut cur) = (-half_sin, half_sin);
                let mut sum = 0.0;
                for w in weights.iter().take(lmax + 1) {
                    sum += w * cur;
                    let next = two_cos * cur - prev;
                    prev = cur;
                    cur = next;
                }
                2.0 / PI * half_sin * sum
            }
        }
    }

    /// The angle CDF `P(angle ≤ ω)`, by Gauss–Legendre quadrature of the marginal.
    pub fn angle_cdf(&self, omega: f64) -> f64 {
        let omega = omega.clamp(0.0, PI);
        let hi = self.table_end();
        let h = hi / CDF_CELLS as f64;
        let top = omega.min(hi);
        let full = (top / h).floor() as usize;
        let mut sum = 0.0;
        for i in 0..full.min(CDF_CELLS) {
            sum += self.integrate(i as f64 * h, (i + 1) as f64 * h);
        }
        if full < CDF_CELLS {
            sum += self.integrate(full as f64 * h, top);
        }
        sum.min(1.0)
    }

    /// The exact mean rotation angle `E[ω]`, by quadrature.
    pub fn mean_angle(&self) -> f64 {
        let hi = self.table_end();
        let h = hi / CDF_CELLS as f64;
        (0..CDF_CELLS)
            .map(|i| gauss_legendre(i as f64 * h, (i + 1) as f64 * h, |w| w * self.angle_pdf(w)))
            .sum()
    }

    fn table_end(&self) -> f64 {
        (TAIL_SIGMAS * self.eps.sqrt()).min(PI)
    }

    fn integrate(&self, a: f64, b: f64) -> f64 {
        gauss_legendre(a, b, |w| self.angle_pdf(w))
    }

    /// `log f` at a rotation (identity-centred).
    pub fn log_density_at(&self, r: &So3) -> f64 {
        self.log_density(r.angle())
    }

    /// The score of the identity-centred density at `R`: `d/dω log f(ω) · n̂`, with `n̂` the
    /// rotation axis of `R`.
    ///
    /// Because `f` is a class function, the left and right Lie derivatives coincide:
    /// `∂_h log f(R exp(h eᵢ)) = ∂_h log f(exp(h eᵢ) R)`. It points back towards the identity.
    pub fn score(&self, r: &So3) -> Vector3<f64> {
        let phi = r.log();
        phi * self.dlog_density_over_omega(phi.norm())
    }

    /// Right (body-frame) score of the density centred at `R0`, `p(R) = f(angle(R0ᵀ R))`:
    /// `∂_h log p(R exp(h eᵢ))`.
    pub fn score_right_centered(&self, r0: &So3, r: &So3) -> Vector3<f64> {
        self.score(&(r0.inverse() * *r))
    }

    /// Left (space-frame) score of the density centred at `R0`: `∂_h log p(exp(h eᵢ) R)`,
    /// equal to `R · score_right`.
    pub fn score_left_centered(&self, r0: &So3, r: &So3) -> Vector3<f64> {
        r.rotate(&self.score_right_centered(r0, r))
    }

    /// An exact inverse-CDF sampler (builds a small cumulative table, about 2600 density
    /// evaluations).
    pub fn sampler(&self) -> Igso3Sampler {
        let hi = self.table_end();
        let h = hi / CDF_CELLS as f64;
        let mut cum = Vec::with_capacity(CDF_CELLS + 1);
        let mut nodes = Vec::with_capacity(2 * CDF_CELLS + 1);
        cum.push(0.0);
        let mut sum = 0.0;
        for i in 0..CDF_CELLS {
            let a = i as f64 * h;
            sum += self.integrate(a, a + h);
            cum.push(sum);
            nodes.push(self.angle_pdf(a));
            nodes.push(self.angle_pdf(a + 0.5 * h));
        }
        nodes.push(self.angle_pdf(hi));
        Igso3Sampler {
            dist: *self,
            h,
            cum,
            nodes,
        }
    }
}

/// `(½ cot(ω/2) − 1/ω)/ω`, finite at 0.
fn half_cot_minus_inv_over(omega: f64) -> f64 {
    if omega == 0.0 {
        -1.0 / 12.0
    } else {
        half_cot_minus_inv(omega) / omega
    }
}

/// 8-point Gauss–Legendre quadrature of `g` on `[a, b]`.
fn gauss_legendre(a: f64, b: f64, g: impl Fn(f64) -> f64) -> f64 {
    let mid = 0.5 * (a + b);
    let half = 0.5 * (b - a);
    let mut s = 0.0;
    for (x, w) in GL_X.iter().zip(GL_W.iter()) {
        s += w * g(mid + half * x);
    }
    s * half
}

/// Draws rotations from IGSO(3)(ε) by exact inverse-CDF sampling of the angle and a uniform
/// axis.
#[derive(Debug, Clone)]
pub struct Igso3Sampler {
    dist: Igso3,
    /// Cell width.
    h: f64,
    /// `cum[i]` = mass of `[0, i·h]`.
    cum: Vec<f64>,
    /// The density at every cell's start and midpoint, and at the end.
    nodes: Vec<f64>,
}

impl Igso3Sampler {
    /// The distribution being sampled.
    pub fn distribution(&self) -> &Igso3 {
        &self.dist
    }

    /// Draws a rotation angle in `[0, π]`.
    ///
    /// A uniform `u` is located in the cumulative table; within the cell, the quadratic
    /// interpolant of the density gives a starting point, and Newton's method on the exact
    /// (Gauss–Legendre) in-cell integral polishes it to machine precision.
    pub fn sample_angle<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let total = *self.cum.last().expect("table is non-empty");
        let target = rng.random::<f64>() * total;
        // Cell i with cum[i] <= target < cum[i + 1].
        let i = self
            .cum
            .partition_point(|&c| c <= target)
            .saturating_sub(1)
            .min(CDF_CELLS - 1);
        let a = i as f64 * self.h;
        let want = target - self.cum[i];
        let cell = self.cum[i + 1] - self.cum[i];
        if cell <= 0.0 {
            return a;
        }
        // Quadratic interpolant q(s) = p0 + b s + c s² on s ∈ [0, 1]; Q(s) = h ∫_0^s q.
        let (p0, pm, p1) = (
            self.nodes[2 * i],
            self.nodes[2 * i + 1],
            self.nodes[2 * i + 2],
        );
        let b = -3.0 * p0 + 4.0 * pm - p1;
        let c = 2.0 * p0 - 4.0 * pm + 2.0 * p1;
        let mut s = (want / cell).clamp(0.0, 1.0);
        for _ in 0..8 {
            let q = self.h * (s * (p0 + s * (0.5 * b + s * c / 3.0)));
            let dq = self.h * (p0 + s * (b + s * c));
            if dq <= 0.0 {
                break;
            }
            let next = (s - (q - want) / dq).clamp(0.0, 1.0);
            let done = (next - s).abs() < 1e-12;
            s = next;
            if done {
                break;
            }
        }
        // Newton on the exact F(ω) = ∫_a^ω p, bracketed in [lo, hi].
        let (mut lo, mut hi) = (a, a + self.h);
        let mut w = a + self.h * s;
        for _ in 0..60 {
            let f = gauss_legendre(a, w, |x| self.dist.angle_pdf(x)) - want;
            if f > 0.0 {
                hi = w;
            } else {
                lo = w;
            }
            let p = self.dist.angle_pdf(w);
            let mut next = if p > 0.0 { w - f / p } else { f64::NAN };
            if !(next >= lo && next <= hi) {
                next = 0.5 * (lo + hi);
            }
            if (next - w).abs() <= 1e-14 * self.h.max(w) {
                return next;
            }
            w = next;
        }
        w
    }

    /// Draws a rotation: the sampled angle about a uniformly random axis.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> So3 {
        let angle = self.sample_angle(rng);
        let axis = loop {
            let v = Vector3::new(
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
                rng.sample::<f64, _>(StandardNormal),
            );
            let n = v.norm();
            if n > 1e-9 {
                break v / n;
            }
        };
        So3::exp(&(axis * angle))
    }
}

impl Distribution<So3> for Igso3Sampler {
    fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> So3 {
        Igso3Sampler::sample(self, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poisson(eps: f64) -> Igso3 {
        Igso3 {
            eps,
            repr: Repr::Poisson {
                log_c: 0.5 * PI.ln() - std::f64::consts::LN_2 - 1.5 * eps.ln() + 0.25 * eps,
            },
        }
    }

    /// Both branches agree where both are accurate (around the switch at ε = 0.25).
    #[test]
    fn poisson_and_series_agree_near_the_switch() {
        for eps in [0.2, 0.249, 0.25] {
            // The series constructor at ε' ≥ 0.25, re-targeted to ε (more terms than needed).
            let mut series = Igso3::new(0.25).unwrap();
            if let Repr::Series { lmax, weights } = &mut series.repr {
                for (l, w) in weights.iter_mut().enumerate().take(*lmax + 1) {
                    let lf = l as f64;
                    *w = (2.0 * lf + 1.0) * (-lf * (lf + 1.0) * eps).exp();
                }
            }
            series.eps = eps;
            let p = poisson(eps);
            for k in 0..=40 {
                let w = PI * k as f64 / 40.0;
                let (a, b) = (series.log_density(w), p.log_density(w));
                assert!((a - b).abs() < 1e-12, "eps {eps} omega {w}: {a} vs {b}");
                let (a, b) = (series.dlog_density(w), p.dlog_density(w));
                assert!(
                    (a - b).abs() < 1e-10 * a.abs().max(1.0),
                    "eps {eps} omega {w}"
                );
                let (a, b) = (series.angle_pdf(w), p.angle_pdf(w));
                assert!(
                    (a - b).abs() < 1e-12 * a.abs().max(1e-300),
                    "eps {eps} omega {w}"
                );
            }
        }
    }

    /// The marginal integrates to one over the documented range ε ∈ [1e-4, 10].
    #[test]
    fn normalized_from_1e4_to_10() {
        for eps in [1e-4, 3e-4, 1e-3, 0.01, 0.1, 0.249, 0.25, 1.0, 3.0, 10.0] {
            let d = Igso3::new(eps).unwrap();
            let total = d.angle_cdf(PI);
            assert!((total - 1.0).abs() < 1e-12, "eps {eps}: total mass {total}");
            assert!(d.log_density(PI).is_finite() && d.dlog_density(PI).abs() < 1e-6 / eps);
            assert!(d.dlog_density_over_omega(0.0).is_finite());
        }
    }
}
