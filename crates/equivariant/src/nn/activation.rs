//! Equivariant nonlinearities: the Gate (SiLU on scalars, sigmoid gates on `l > 0`) and the
//! smooth leaky ReLU of Equiformer's attention logits.

use candle_core::{D, Result, Tensor, bail};

use std::sync::Arc;

use crate::irreps::Irreps;
use crate::nn::kernels::gate::{GateSpec, fused_gate};

/// `1/√E[f(z)²]` for `z ~ N(0, 1)` (e3nn's `normalize2mom`), by the trapezoid rule on
/// `[-12, 12]` (exact to ~1e-12; e3nn estimates it by Monte Carlo, ~1e-3 off).
pub fn second_moment_normalizer(f: impl Fn(f64) -> f64) -> f64 {
    let n = 24_000;
    let h = 24.0 / n as f64;
    let mut s = 0.0;
    for i in 0..=n {
        let z = -12.0 + i as f64 * h;
        let w = if i == 0 || i == n { 0.5 } else { 1.0 };
        s += w * f(z).powi(2) * (-0.5 * z * z).exp();
    }
    let m2 = s * h / (2.0 * std::f64::consts::PI).sqrt();
    1.0 / m2.sqrt()
}

fn silu_f64(x: f64) -> f64 {
    x / (1.0 + (-x).exp())
}

fn sigmoid_f64(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Equiformer's `SmoothLeakyReLU(α) = ((1+α)/2) x + ((1−α)/2) x (2σ(x) − 1)`.
pub fn smooth_leaky_relu(x: &Tensor, alpha: f64) -> Result<Tensor> {
    let s = candle_nn::ops::sigmoid(x)?;
    let a = (x * ((1.0 + alpha) / 2.0))?;
    let b = (x * ((s * 2.0)? - 1.0)?)? * ((1.0 - alpha) / 2.0);
    a + b?
}

/// e3nn's `Gate`: input `scalars + gates + gated` (in that order), output
/// `act(scalars) + σ(gates) · gated`, each gate multiplying one irrep copy of `gated`.
/// Activations are SiLU and sigmoid, normalized to unit second moment as in e3nn.
#[derive(Debug, Clone)]
pub struct Gate {
    scalars: Irreps,
    gates: Irreps,
    gated: Irreps,
    c_silu: f64,
    c_sigmoid: f64,
    spec: Arc<GateSpec>,
}

impl Gate {
    /// A gate; `gates` must be scalar irreps whose total multiplicity equals the number of irrep
    /// copies in `gated`.
    pub fn new(scalars: &Irreps, gates: &Irreps, gated: &Irreps) -> Result<Self> {
        if scalars.iter().chain(gates.iter()).any(|b| b.ir.l() != 0) {
            bail!("Gate: scalars {scalars} and gates {gates} must be l = 0");
        }
        let n_gates: usize = gates.iter().map(|b| b.mul).sum();
        let n_gated: usize = gated.iter().map(|b| b.mul).sum();
        if n_gates != n_gated {
            bail!("Gate: {n_gates} gates for {n_gated} gated irreps ({gated})");
        }
        let (c_silu, c_sigmoid) = (
            second_moment_normalizer(silu_f64),
            second_moment_normalizer(sigmoid_f64),
        );
        let spec = Arc::new(GateSpec {
            n_scalars: scalars.dim(),
            n_gates,
            gated_dims: gated
                .iter()
                .flat_map(|b| std::iter::repeat_n(b.ir.dim(), b.mul))
                .collect(),
            c_silu,
            c_sigmoid,
        });
        Ok(Self {
            scalars: scalars.clone(),
            gates: gates.clone(),
            gated: gated.clone(),
            c_silu,
            c_sigmoid,
            spec,
        })
    }

    /// The irreps the gate expects: `scalars + gates + gated`.
    pub fn irreps_in(&self) -> Irreps {
        self.scalars.concat(&self.gates).concat(&self.gated)
    }

    /// The output irreps: `scalars + gated`.
    pub fn irreps_out(&self) -> Irreps {
        self.scalars.concat(&self.gated)
    }

    /// Applies the gate to `(N, dim_in)`: one fused custom op (forward and backward) on the
    /// CPU; on other devices the same map composed from candle ops
    /// ([`Gate::forward_composed`]).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        // An empty gate input (no rows to run over) takes the composed path too.
        if !x.device().is_cpu() || self.scalars.dim() + self.gates.dim() + self.gated.dim() == 0 {
            return self.forward_composed(x);
        }
        fused_gate(&self.spec, x)
    }

    /// The same map as [`Gate::forward`], composed from candle ops (per-block narrow,
    /// broadcast multiply and concatenation): the reference the fused kernel is tested against,
    /// and the path on non-CPU devices.
    pub fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        let n = x.dim(0)?;
        let (ds, dg) = (self.scalars.dim(), self.gates.dim());
        let mut parts = Vec::new();
        if ds > 0 {
            parts.push((candle_nn::ops::silu(&x.narrow(1, 0, ds)?)? * self.c_silu)?);
        }
        if self.gated.dim() > 0 {
            let g = (candle_nn::ops::sigmoid(&x.narrow(1, ds, dg)?)? * self.c_sigmoid)?;
            let mut off = ds + dg;
            let mut goff = 0;
            for b in self.gated.iter() {
                let d = b.ir.dim();
                let xb = x.narrow(1, off, b.mul * d)?.reshape((n, b.mul, d))?;
                let gb = g.narrow(1, goff, b.mul)?.unsqueeze(2)?;
                parts.push(xb.broadcast_mul(&gb)?.reshape((n, b.mul * d))?);
                off += b.mul * d;
                goff += b.mul;
            }
        }
        if parts.is_empty() {
            return Tensor::zeros((n, 0), x.dtype(), x.device());
        }
        Tensor::cat(&parts, D::Minus1)
    }
}
