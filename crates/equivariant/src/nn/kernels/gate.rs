//! Fused Gate (e3nn's `Gate` with SiLU scalars and sigmoid gates) over the whole mul-major
//! feature tensor, with a hand-written backward pass.
//!
//! Input row `[s (n_s), g (n_g), z (gated blocks)]`, output row `[c₁ silu(s), c₂ σ(g_k) z_k]`
//! where `z_k` is the `k`-th gated irrep copy (`2l + 1` components). Backward:
//! `∂s = ∂y_s c₁ σ(s)(1 + s(1 − σ(s)))`, `∂z_k = ∂y_k c₂ σ(g_k)`,
//! `∂g_k = c₂ σ(g_k)(1 − σ(g_k)) ⟨∂y_k, z_k⟩`. Parallel over rows.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;
use std::sync::Arc;

use super::common::{Real, cpu_slice, dispatch, float_dtype_of, rows_of};

/// The structure of a Gate.
#[derive(Debug, Clone)]
pub(crate) struct GateSpec {
    /// Number of activated scalars.
    pub n_scalars: usize,
    /// Number of gates (= number of gated irrep copies).
    pub n_gates: usize,
    /// Irrep dimension of each gated copy, in order.
    pub gated_dims: Vec<usize>,
    /// Normalization of the SiLU.
    pub c_silu: f64,
    /// Normalization of the sigmoid.
    pub c_sigmoid: f64,
}

impl GateSpec {
    fn dim_gated(&self) -> usize {
        self.gated_dims.iter().sum()
    }

    fn dim_in(&self) -> usize {
        self.n_scalars + self.n_gates + self.dim_gated()
    }

    fn dim_out(&self) -> usize {
        self.n_scalars + self.dim_gated()
    }

    fn forward<T: Real>(&self, x: &[T]) -> Vec<T> {
        let (di, dout) = (self.dim_in(), self.dim_out());
        let n = x.len().checked_div(di).unwrap_or(0);
        let mut out = vec![T::zero(); n * dout];
        if dout == 0 {
            return out;
        }
        let (c1, c2) = (T::from_f64(self.c_silu), T::from_f64(self.c_sigmoid));
        let ns = self.n_scalars;
        out.par_chunks_mut(dout)
            .zip(x.par_chunks(di))
            .for_each(|(y, xr)| {
                for i in 0..ns {
                    let s = xr[i];
                    y[i] = c1 * s / (T::one() + (T::zero() - s).exp());
                }
                let (mut xo, mut yo) = (ns + self.n_gates, ns);
                for (k, &d) in self.gated_dims.iter().enumerate() {
                    let g = c2 / (T::one() + (T::zero() - xr[ns + k]).exp());
                    for m in 0..d {
                        y[yo + m] = g * xr[xo + m];
                    }
                    xo += d;
                    yo += d;
                }
            });
        out
    }

    fn backward<T: Real>(&self, x: &[T], gy: &[T]) -> Vec<T> {
        let (di, dout) = (self.dim_in(), self.dim_out());
        let n = x.len().checked_div(di).unwrap_or(0);
        let mut out = vec![T::zero(); n * di];
        if dout == 0 || di == 0 {
            return out;
        }
        let (c1, c2) = (T::from_f64(self.c_silu), T::from_f64(self.c_sigmoid));
        let ns = self.n_scalars;
        out.par_chunks_mut(di)
            .zip(x.par_chunks(di).zip(gy.par_chunks(dout)))
            .for_each(|(dx, (xr, gr))| {
                for i in 0..ns {
                    let s = xr[i];
                    let sg = T::one() / (T::one() + (T::zero() - s).exp());
                    dx[i] = gr[i] * c1 * sg * (T::one() + s * (T::one() - sg));
                }
                let (mut xo, mut yo) = (ns + self.n_gates, ns);
                for (k, &d) in self.gated_dims.iter().enumerate() {
                    let sg = T::one() / (T::one() + (T::zero() - xr[ns + k]).exp());
                    let g = c2 * sg;
                    let mut dot = T::zero();
                    for m in 0..d {
                        dot += gr[yo + m] * xr[xo + m];
                        dx[xo + m] = gr[yo + m] * g;
                    }
                    dx[ns + k] = g * (T::one() - sg) * dot;
                    xo += d;
                    yo += d;
                }
            });
        out
    }
}

/// Applies the fused gate to `x` `(N, dim_in)`. Differentiable (first order). CPU only.
pub(crate) fn fused_gate(spec: &Arc<GateSpec>, x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(FusedGate { spec: spec.clone() })
}

struct FusedGate {
    spec: Arc<GateSpec>,
}

const NAME: &str = "fused-gate";

impl CustomOp1 for FusedGate {
    fn name(&self) -> &'static str {
        NAME
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = rows_of(NAME, "x", l, self.spec.dim_in())?;
        let dt = float_dtype_of(NAME, &[s])?;
        let out = dispatch!(dt, T, self.spec.forward(cpu_slice::<T>(NAME, "x", s, l)?));
        Ok((out, Shape::from((n, self.spec.dim_out()))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        let g = g.contiguous()?;
        Ok(Some(x.apply_op2_no_bwd(
            &g,
            &FusedGateBackward {
                spec: self.spec.clone(),
            },
        )?))
    }
}

struct FusedGateBackward {
    spec: Arc<GateSpec>,
}

impl CustomOp2 for FusedGateBackward {
    fn name(&self) -> &'static str {
        "fused-gate-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let n = rows_of(name, "x", l1, self.spec.dim_in())?;
        if rows_of(name, "grad", l2, self.spec.dim_out())? != n {
            bail!("{name}: input and gradient rows differ");
        }
        let dt = float_dtype_of(name, &[s1, s2])?;
        let out = dispatch!(
            dt,
            T,
            self.spec.backward(
                cpu_slice::<T>(name, "x", s1, l1)?,
                cpu_slice::<T>(name, "grad", s2, l2)?,
            )
        );
        Ok((out, Shape::from((n, self.spec.dim_in()))))
    }
}
