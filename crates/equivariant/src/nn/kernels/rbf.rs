//! Fused Gaussian radial basis with finite cutoff (Diffusion-EDFs'
//! `GaussianRadialBasisLayerFiniteCutoff`, [`crate::nn::GaussianRadialBasis`]) with a
//! hand-written backward pass.
//!
//! With `x = (d − o)/(c − o)`, `s_k = softplus(ρ_k) + 10⁻⁵`, `w_k = 4σ(λ_k)`,
//! `z_k = (x − μ_k)/s_k`: `y_k = √K · w_k · exp(−z_k²/2) · L(x) · U(x)`, where
//! `L(x) = 1 − p((0.2 − x)/0.2)`, `U(x) = 1 − p((x − 0.8)/0.2)` (or 1 without the upper taper)
//! and `p(u) = 4u³ − 3u⁴` on `[0, 1]` (clamped). Parameters travel as one flat vector
//! `[μ (K), ρ (K), λ (K)]`. Backward: `∂μ_k = Σ g y z/s`, `∂ρ_k = Σ g y z²/s · σ(ρ)`,
//! `∂λ_k = Σ g y/w · 4σ(λ)(1 − σ(λ))`, `∂d = Σ_k g_k (−y_k z_k/s_k + y_k (L'U + LU')/(LU))
//! /(c − o)` (the taper's derivative computed without dividing by it).
//! Forward parallel over blocks of edges; the parameter gradient sums a fixed number of edge
//! chunks in a fixed order (bitwise reproducible, independent of the thread count).

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;
use std::sync::Arc;

use super::common::{
    Real, cpu_slice, dispatch, expect_dims, expect_len, float_dtype_of, split_grads,
};

/// The constants of a radial basis.
#[derive(Debug, Clone)]
pub(crate) struct RbfSpec {
    /// Number of basis functions `K`.
    pub k: usize,
    /// Cutoff `c`.
    pub cutoff: f64,
    /// Offset `o`.
    pub offset: f64,
    /// Whether the top of the range is tapered too.
    pub upper: bool,
}

const P_CHUNKS: usize = 16;
const FWD_ROWS: usize = 64;

/// `p(u)` and `p'(u)` with `u` clamped to `[0, 1]`.
#[inline(always)]
fn step<T: Real>(u: T) -> (T, T) {
    let (zero, one) = (T::zero(), T::one());
    if u <= zero {
        (zero, zero)
    } else if u >= one {
        (one, zero)
    } else {
        let u2 = u * u;
        let u3 = u2 * u;
        (
            T::from_f64(4.0) * u3 - T::from_f64(3.0) * (u3 * u),
            T::from_f64(12.0) * (u2 - u3),
        )
    }
}

/// Per-basis constants: `(μ, s, w, σ(ρ), 4σ(λ)(1 − σ(λ)))`.
fn constants<T: Real>(p: &[T], k: usize) -> Vec<[T; 5]> {
    (0..k)
        .map(|i| {
            let (mu, rho, lam) = (p[i], p[k + i], p[2 * k + i]);
            let zero = T::zero();
            let rp = if rho > zero { rho } else { zero };
            let ar = if rho > zero { rho } else { zero - rho };
            let s = rp + (T::one() + (zero - ar).exp()).ln() + T::from_f64(1e-5);
            let sr = T::one() / (T::one() + (zero - rho).exp());
            let sl = T::one() / (T::one() + (zero - lam).exp());
            let w = T::from_f64(4.0) * sl;
            [mu, s, w, sr, w * (T::one() - sl)]
        })
        .collect()
}

impl RbfSpec {
    /// `(x, L·U, (L·U)')` of a distance.
    #[inline(always)]
    fn taper<T: Real>(&self, d: T) -> (T, T, T) {
        let x = (d - T::from_f64(self.offset)) / T::from_f64(self.cutoff - self.offset);
        let five = T::from_f64(5.0);
        let (pl, dpl) = step((T::from_f64(0.2) - x) * five);
        let (l, dl) = (T::one() - pl, five * dpl);
        if self.upper {
            let (pu, dpu) = step((x - T::from_f64(0.8)) * five);
            let (u, du) = (T::one() - pu, T::zero() - five * dpu);
            (x, l * u, dl * u + l * du)
        } else {
            (x, l, dl)
        }
    }

    fn forward<T: Real>(&self, d: &[T], p: &[T]) -> Vec<T> {
        let k = self.k;
        let c = constants(p, k);
        let sq = T::from_f64((k as f64).sqrt());
        let half = T::from_f64(0.5);
        let mut out = vec![T::zero(); d.len() * k];
        if k == 0 {
            return out;
        }
        out.par_chunks_mut(k * FWD_ROWS)
            .zip(d.par_chunks(FWD_ROWS))
            .for_each(|(ys, ds)| {
                for (y, &dd) in ys.chunks_exact_mut(k).zip(ds) {
                    let (x, t, _) = self.taper(dd);
                    let f = t * sq;
                    for (yk, ck) in y.iter_mut().zip(&c) {
                        let z = (x - ck[0]) / ck[1];
                        *yk = (T::zero() - half * z * z).exp() * ck[2] * f;
                    }
                }
            });
        out
    }

    /// `[∂d (E), ∂p (3K)]`.
    fn backward<T: Real>(&self, d: &[T], p: &[T], g: &[T]) -> Vec<T> {
        let k = self.k;
        let e = d.len();
        let c = constants(p, k);
        let sq = T::from_f64((k as f64).sqrt());
        let half = T::from_f64(0.5);
        let inv_range = T::one() / T::from_f64(self.cutoff - self.offset);
        let mut out = vec![T::zero(); e + 3 * k];
        if e == 0 || k == 0 {
            return out;
        }
        let (dd_all, dp_out) = out.split_at_mut(e);
        let chunk = e.div_ceil(P_CHUNKS).max(1);
        let parts: Vec<Vec<T>> = dd_all
            .par_chunks_mut(chunk)
            .zip(d.par_chunks(chunk).zip(g.par_chunks(chunk * k)))
            .map(|(ddc, (dc, gc))| {
                let mut dp = vec![T::zero(); 3 * k];
                for ((o, &dist), gr) in ddc.iter_mut().zip(dc).zip(gc.chunks_exact(k)) {
                    let (x, t, dt) = self.taper(dist);
                    let mut dx = T::zero();
                    for i in 0..k {
                        let ck = &c[i];
                        let z = (x - ck[0]) / ck[1];
                        let gauss = (T::zero() - half * z * z).exp();
                        let gw = gr[i] * gauss * ck[2] * sq; // g · ∂y/∂(L·U)
                        let gy = gw * t; // g · y
                        let zs = z / ck[1];
                        dp[i] += gy * zs;
                        dp[k + i] += gy * zs * z * ck[3];
                        dp[2 * k + i] += gr[i] * gauss * t * sq * ck[4];
                        dx += gw * dt - gy * zs;
                    }
                    *o = dx * inv_range;
                }
                dp
            })
            .collect();
        for part in &parts {
            for (a, &b) in dp_out.iter_mut().zip(part) {
                *a += b;
            }
        }
        out
    }
}

/// The fused basis of distances `d` `(E,)` with flat parameters `p` `(3K,)`; returns `(E, K)`.
/// Differentiable (first order) in both. CPU only.
pub(crate) fn fused_rbf(spec: &Arc<RbfSpec>, d: &Tensor, p: &Tensor) -> Result<Tensor> {
    d.contiguous()?
        .apply_op2(&p.contiguous()?, FusedRbf { spec: spec.clone() })
}

struct FusedRbf {
    spec: Arc<RbfSpec>,
}

const NAME: &str = "fused-rbf";

/// Checks the distances `(E,)` and parameters `(3K,)`; returns `E`.
fn check(spec: &RbfSpec, ld: &Layout, lp: &Layout) -> Result<usize> {
    let [e] = ld.dims() else {
        bail!("{NAME}: distances must be 1-d, got {:?}", ld.dims());
    };
    expect_len(NAME, "p", lp, 3 * spec.k)?;
    Ok(*e)
}

impl CustomOp2 for FusedRbf {
    fn name(&self) -> &'static str {
        NAME
    }

    fn cpu_fwd(
        &self,
        sd: &CpuStorage,
        ld: &Layout,
        sp: &CpuStorage,
        lp: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let e = check(&self.spec, ld, lp)?;
        let dt = float_dtype_of(NAME, &[sd, sp])?;
        let out = dispatch!(
            dt,
            T,
            self.spec.forward(
                cpu_slice::<T>(NAME, "d", sd, ld)?,
                cpu_slice::<T>(NAME, "p", sp, lp)?,
            )
        );
        Ok((out, Shape::from((e, self.spec.k))))
    }

    fn bwd(
        &self,
        d: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let both = d.apply_op3_no_bwd(
            p,
            &g,
            &FusedRbfBackward {
                spec: self.spec.clone(),
            },
        )?;
        let [dd, dp] = split_grads(&both, [d.shape(), p.shape()])?;
        Ok((Some(dd), Some(dp)))
    }
}

struct FusedRbfBackward {
    spec: Arc<RbfSpec>,
}

impl CustomOp3 for FusedRbfBackward {
    fn name(&self) -> &'static str {
        "fused-rbf-backward"
    }

    fn cpu_fwd(
        &self,
        sd: &CpuStorage,
        ld: &Layout,
        sp: &CpuStorage,
        lp: &Layout,
        sg: &CpuStorage,
        lg: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let e = check(&self.spec, ld, lp)?;
        expect_dims(name, "g", lg, e, self.spec.k)?;
        let dt = float_dtype_of(name, &[sd, sp, sg])?;
        let out = dispatch!(
            dt,
            T,
            self.spec.backward(
                cpu_slice::<T>(NAME, "d", sd, ld)?,
                cpu_slice::<T>(NAME, "p", sp, lp)?,
                cpu_slice::<T>(NAME, "g", sg, lg)?,
            )
        );
        Ok((out, Shape::from(e + 3 * self.spec.k)))
    }
}
