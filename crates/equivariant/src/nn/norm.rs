//! Equivariant layer normalization (Equiformer's `EquivariantLayerNormV2`, docs/METHOD.md §3.1).

use candle_core::{D, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use std::sync::Arc;

use crate::irreps::Irreps;
use crate::nn::inference::param;
use crate::nn::kernels::norm::{NormBlock, NormSpec, fused_layer_norm};

/// Per node and per irreps block `(mul, l)`: `0e` blocks are centred over their channels; then
/// the block is divided by `√(mean_u mean_m x[u,m]² + ε)` (component normalization, ε = 1e-5),
/// multiplied by a per-channel weight (`affine_weight`, one per irrep copy, init 1) and, for `0e`,
/// shifted by `affine_bias` (init 0). Both parameter vectors concatenate the blocks in order.
#[derive(Debug, Clone)]
pub struct EquivariantLayerNorm {
    irreps: Irreps,
    weight: Tensor,
    bias: Option<Tensor>,
    eps: f64,
    spec: Arc<NormSpec>,
}

impl EquivariantLayerNorm {
    /// Builds the layer under `vb`.
    pub fn new(irreps: &Irreps, vb: VarBuilder) -> Result<Self> {
        let n_w: usize = irreps.iter().map(|b| b.mul).sum();
        let n_b: usize = irreps
            .iter()
            .filter(|b| b.ir.l() == 0 && b.ir.p() == 1)
            .map(|b| b.mul)
            .sum();
        let weight = vb.get_with_hints(n_w, "affine_weight", Init::Const(1.0))?;
        let bias = if n_b > 0 {
            Some(vb.get_with_hints(n_b, "affine_bias", Init::Const(0.0))?)
        } else {
            None
        };
        let eps = 1e-5;
        let (mut off, mut iw, mut ib) = (0, 0, 0);
        let mut blocks = Vec::new();
        for b in irreps.iter() {
            let d = b.ir.dim();
            if b.mul > 0 {
                let scalar = b.ir.l() == 0 && b.ir.p() == 1;
                blocks.push(NormBlock {
                    off,
                    mul: b.mul,
                    d,
                    w_off: iw,
                    b_off: scalar.then_some(ib),
                });
                iw += b.mul;
                if scalar {
                    ib += b.mul;
                }
            }
            off += b.mul * d;
        }
        let spec = Arc::new(NormSpec {
            dim: irreps.dim(),
            blocks,
            n_weight: n_w,
            n_bias: n_b,
            eps,
        });
        Ok(Self {
            irreps: irreps.clone(),
            weight,
            bias,
            eps,
            spec,
        })
    }

    /// Normalizes `(N, dim)`: one fused custom op (forward and backward) on the CPU; on other
    /// devices the same map composed from candle ops ([`EquivariantLayerNorm::forward_composed`]).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if !x.device().is_cpu() || self.spec.blocks.is_empty() {
            return self.forward_composed(x);
        }
        let b = self.bias.as_ref().map(param);
        fused_layer_norm(&self.spec, x, &param(&self.weight), b.as_ref())
    }

    /// The same map as [`EquivariantLayerNorm::forward`], composed from candle ops (per-block
    /// narrow, reductions and concatenation): the reference the fused kernel is tested against,
    /// and the path on non-CPU devices.
    pub fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        let n = x.dim(0)?;
        let mut parts = Vec::new();
        let (mut off, mut iw, mut ib) = (0, 0, 0);
        for b in self.irreps.iter() {
            let d = b.ir.dim();
            if b.mul == 0 {
                continue;
            }
            let mut f = x.narrow(1, off, b.mul * d)?.reshape((n, b.mul, d))?;
            off += b.mul * d;
            let scalar = b.ir.l() == 0 && b.ir.p() == 1;
            if scalar {
                f = f.broadcast_sub(&f.mean_keepdim(1)?)?;
            }
            let norm = f.sqr()?.mean_keepdim(2)?.mean_keepdim(1)?; // (N, 1, 1)
            let inv = (norm + self.eps)?.powf(-0.5)?;
            let w = self.weight.narrow(0, iw, b.mul)?.reshape((1, b.mul, 1))?;
            iw += b.mul;
            let mut y = f.broadcast_mul(&inv)?.broadcast_mul(&w)?;
            if scalar && let Some(bias) = &self.bias {
                y = y.broadcast_add(&bias.narrow(0, ib, b.mul)?.reshape((1, b.mul, 1))?)?;
                ib += b.mul;
            }
            parts.push(y.reshape((n, b.mul * d))?);
        }
        if parts.is_empty() {
            return Ok(x.clone());
        }
        Tensor::cat(&parts, D::Minus1)
    }
}
