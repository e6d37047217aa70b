//! The equivariant linear layer (e3nn's `o3.Linear`, Equiformer's `LinearRS`) and a plain
//! scalar linear layer with explicit initialization.

use candle_core::{D, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use std::sync::Arc;

use crate::irreps::{Irrep, Irreps};
use crate::nn::inference::{param, to_vec};
use crate::nn::kernels::Real;
use crate::nn::kernels::linear::{LinearPath, LinearPlan, fused_linear};

/// Equivariant linear map between irreps: one `(mul_in, mul_out)` weight matrix for every pair of
/// input and output blocks with the same irrep, scaled by `1/√fan_in` (fan-in = total input
/// multiplicity of that irrep), plus a bias on `0e` outputs.
///
/// Weight layout (parameter `weight`, flat): e3nn's, paths ordered input block outer, output
/// block inner, each `(mul_in, mul_out)` row-major; `bias` concatenates the `0e` output blocks.
/// Initialization: weights `N(0, 1)` (the `1/√fan_in` is in the forward pass, as e3nn), biases 0.
#[derive(Debug, Clone)]
pub struct EquivariantLinear {
    irreps_in: Irreps,
    irreps_out: Irreps,
    weight: Tensor,
    bias: Option<Tensor>,
    /// Per distinct irrep: (input blocks, output blocks, weight slices (offset, mul_in, mul_out)
    /// indexed [in][out]).
    groups: Vec<Group>,
    /// The same structure compiled for the fused kernel.
    plan: Arc<LinearPlan>,
}

#[derive(Debug, Clone)]
struct Group {
    ir: Irrep,
    ins: Vec<usize>,
    outs: Vec<usize>,
    /// `w[a][b]`: weight offset of the path from `ins[a]` to `outs[b]`.
    w: Vec<Vec<usize>>,
    fan_in: usize,
}

impl EquivariantLinear {
    /// Builds the layer under `vb` (parameters `weight` and, when the output has `0e` blocks and
    /// `bias` is true, `bias`).
    pub fn new(
        irreps_in: &Irreps,
        irreps_out: &Irreps,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let mut off = 0;
        let mut offsets = vec![vec![None; irreps_out.len()]; irreps_in.len()];
        for (i, bi) in irreps_in.iter().enumerate() {
            for (o, bo) in irreps_out.iter().enumerate() {
                if bi.ir == bo.ir && bi.mul > 0 && bo.mul > 0 {
                    offsets[i][o] = Some(off);
                    off += bi.mul * bo.mul;
                }
            }
        }
        let mut irs: Vec<Irrep> = irreps_out.iter().map(|b| b.ir).collect();
        irs.sort();
        irs.dedup();
        let mut groups = Vec::new();
        for ir in irs {
            let ins: Vec<usize> = (0..irreps_in.len())
                .filter(|&i| irreps_in.blocks()[i].ir == ir && irreps_in.blocks()[i].mul > 0)
                .collect();
            let outs: Vec<usize> = (0..irreps_out.len())
                .filter(|&o| irreps_out.blocks()[o].ir == ir && irreps_out.blocks()[o].mul > 0)
                .collect();
            if ins.is_empty() || outs.is_empty() {
                continue;
            }
            let w = ins
                .iter()
                .map(|&i| outs.iter().map(|&o| offsets[i][o].expect("path")).collect())
                .collect();
            let fan_in = ins.iter().map(|&i| irreps_in.blocks()[i].mul).sum();
            groups.push(Group {
                ir,
                ins,
                outs,
                w,
                fan_in,
            });
        }
        let weight = vb.get_with_hints(
            off,
            "weight",
            Init::Randn {
                mean: 0.0,
                stdev: 1.0,
            },
        )?;
        let n_bias: usize = irreps_out
            .iter()
            .filter(|b| b.ir.l() == 0 && b.ir.p() == 1)
            .map(|b| b.mul)
            .sum();
        let bias = if bias && n_bias > 0 {
            Some(vb.get_with_hints(n_bias, "bias", Init::Const(0.0))?)
        } else {
            None
        };
        let in_off = irreps_in.offsets();
        let out_off = irreps_out.offsets();
        let mut paths = Vec::new();
        for g in &groups {
            let scale = 1.0 / (g.fan_in as f64).sqrt();
            for (a, &i) in g.ins.iter().enumerate() {
                for (b, &o) in g.outs.iter().enumerate() {
                    paths.push(LinearPath {
                        in_off: in_off[i],
                        mul_in: irreps_in.blocks()[i].mul,
                        out_off: out_off[o],
                        mul_out: irreps_out.blocks()[o].mul,
                        d: g.ir.dim(),
                        w_off: g.w[a][b],
                        scale,
                    });
                }
            }
        }
        // Input block outer, output block inner: the order of the flat weight.
        paths.sort_by_key(|p| p.w_off);
        let mut bias_blocks = Vec::new();
        let mut bias_off = 0;
        if bias.is_some() {
            for (o, b) in irreps_out.iter().enumerate() {
                if b.ir.l() == 0 && b.ir.p() == 1 {
                    if b.mul > 0 {
                        bias_blocks.push((out_off[o], b.mul, bias_off));
                    }
                    bias_off += b.mul;
                }
            }
        }
        let plan = Arc::new(LinearPlan {
            dim_in: irreps_in.dim(),
            dim_out: irreps_out.dim(),
            n_weight: off,
            paths,
            bias: bias_blocks,
            n_bias: bias_off,
        });
        Ok(Self {
            irreps_in: irreps_in.clone(),
            irreps_out: irreps_out.clone(),
            weight,
            bias,
            groups,
            plan,
        })
    }

    /// Input irreps.
    pub fn irreps_in(&self) -> &Irreps {
        &self.irreps_in
    }

    /// Output irreps.
    pub fn irreps_out(&self) -> &Irreps {
        &self.irreps_out
    }

    /// Number of weights.
    pub fn weight_numel(&self) -> usize {
        self.weight.elem_count()
    }

    /// Applies the map to `x` of shape `(N, dim_in)`; returns `(N, dim_out)`. One fused custom
    /// op (forward and backward) on the whole feature tensor on the CPU; on other devices the
    /// same map composed from candle ops ([`EquivariantLinear::forward_composed`]).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        // Empty inputs or outputs (no rows to run over) take the composed path too.
        if !x.device().is_cpu() || self.plan.dim_in == 0 || self.plan.dim_out == 0 {
            return self.forward_composed(x);
        }
        let b = self.bias.as_ref().map(param);
        fused_linear(&self.plan, x, &param(&self.weight), b.as_ref())
    }

    /// The map without its bias (fused CPU kernel; inputs with rows and outputs only).
    pub(crate) fn forward_no_bias(&self, x: &Tensor) -> Result<Tensor> {
        fused_linear(&self.plan, x, &param(&self.weight), None)
    }

    /// The bias spread over the output columns (zero outside the `0e` blocks), or `None`.
    pub(crate) fn bias_columns<T: Real>(&self) -> Result<Option<Vec<T>>> {
        let Some(b) = &self.bias else {
            return Ok(None);
        };
        let b = to_vec::<T>(b)?;
        let mut cols = vec![T::zero(); self.plan.dim_out];
        for &(off, mul, boff) in &self.plan.bias {
            cols[off..off + mul].copy_from_slice(&b[boff..boff + mul]);
        }
        Ok(Some(cols))
    }

    /// The bias spread over the output columns as a `(1, dim_out)` tensor (zero outside the
    /// `0e` blocks; differentiable in the bias), or `None`.
    pub(crate) fn bias_columns_tensor(&self) -> Result<Option<Tensor>> {
        let Some(b) = &self.bias else {
            return Ok(None);
        };
        let b = param(b);
        let mut parts = Vec::new();
        let mut col = 0;
        for &(off, mul, boff) in &self.plan.bias {
            if off > col {
                parts.push(Tensor::zeros(off - col, b.dtype(), b.device())?);
            }
            parts.push(b.narrow(0, boff, mul)?);
            col = off + mul;
        }
        if self.plan.dim_out > col {
            parts.push(Tensor::zeros(
                self.plan.dim_out - col,
                b.dtype(),
                b.device(),
            )?);
        }
        Ok(Some(Tensor::cat(&parts, 0)?.unsqueeze(0)?))
    }

    /// Whether [`EquivariantLinear::forward_no_bias`] applies (a CPU input and a map with
    /// inputs and outputs).
    pub(crate) fn fused_applies(&self, x: &Tensor) -> bool {
        x.device().is_cpu() && self.plan.dim_in > 0 && self.plan.dim_out > 0
    }

    /// The same map as [`EquivariantLinear::forward`], composed from candle ops (per-irrep
    /// narrow, transpose, matmul and concatenation): the reference the fused kernel is tested
    /// against, and the path on non-CPU devices.
    pub fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        let n = x.dim(0)?;
        let in_off = self.irreps_in.offsets();
        let out_dim = self.irreps_out.dim();
        let mut out_blocks: Vec<Option<Tensor>> = vec![None; self.irreps_out.len()];
        for g in &self.groups {
            let d = g.ir.dim();
            // X: (N·d, Σ mul_in), columns in input-block order.
            let xs = g
                .ins
                .iter()
                .map(|&i| {
                    let mul = self.irreps_in.blocks()[i].mul;
                    let xb = x.narrow(1, in_off[i], mul * d)?;
                    if d == 1 {
                        Ok(xb)
                    } else {
                        xb.reshape((n, mul, d))?
                            .transpose(1, 2)?
                            .reshape((n * d, mul))
                    }
                })
                .collect::<Result<Vec<_>>>()?;
            let xg = Tensor::cat(&xs, 1)?;
            // W: (Σ mul_in, Σ mul_out), from the flat parameter.
            let rows = g
                .ins
                .iter()
                .enumerate()
                .map(|(a, &i)| {
                    let mi = self.irreps_in.blocks()[i].mul;
                    let cols = g
                        .outs
                        .iter()
                        .enumerate()
                        .map(|(b, &o)| {
                            let mo = self.irreps_out.blocks()[o].mul;
                            self.weight.narrow(0, g.w[a][b], mi * mo)?.reshape((mi, mo))
                        })
                        .collect::<Result<Vec<_>>>()?;
                    Tensor::cat(&cols, 1)
                })
                .collect::<Result<Vec<_>>>()?;
            let w = (Tensor::cat(&rows, 0)? * (1.0 / (g.fan_in as f64).sqrt()))?;
            let y = xg.matmul(&w)?; // (N·d, Σ mul_out)
            let mut col = 0;
            for &o in &g.outs {
                let mo = self.irreps_out.blocks()[o].mul;
                let yb = y.narrow(1, col, mo)?;
                col += mo;
                let yb = if d == 1 {
                    yb
                } else {
                    yb.reshape((n, d, mo))?
                        .transpose(1, 2)?
                        .reshape((n, mo * d))?
                };
                out_blocks[o] = Some(yb);
            }
        }
        let mut bias_off = 0;
        let mut parts = Vec::with_capacity(out_blocks.len());
        for (o, blk) in out_blocks.into_iter().enumerate() {
            let b = self.irreps_out.blocks()[o];
            let mut t = match blk {
                Some(t) => t,
                None => Tensor::zeros((n, b.dim()), x.dtype(), x.device())?,
            };
            if b.ir.l() == 0 && b.ir.p() == 1 {
                if let Some(bias) = &self.bias {
                    t = t.broadcast_add(&bias.narrow(0, bias_off, b.mul)?.unsqueeze(0)?)?;
                }
                bias_off += b.mul;
            }
            if b.dim() > 0 {
                parts.push(t);
            }
        }
        if parts.is_empty() {
            return Tensor::zeros((n, out_dim), x.dtype(), x.device());
        }
        Tensor::cat(&parts, D::Minus1)
    }
}

/// A dense layer on scalars, `y = x Wᵀ + b`, with PyTorch's default initialization
/// (`U(±1/√in)` for weight and bias) drawn through the var builder. Parameters `weight`
/// `(out, in)` and `bias` `(out,)`.
#[derive(Debug, Clone)]
pub struct ScalarLinear {
    pub(crate) weight: Tensor,
    pub(crate) bias: Option<Tensor>,
}

impl ScalarLinear {
    /// Builds the layer under `vb`.
    pub fn new(d_in: usize, d_out: usize, bias: bool, vb: VarBuilder) -> Result<Self> {
        let k = 1.0 / (d_in.max(1) as f64).sqrt();
        let u = Init::Uniform { lo: -k, up: k };
        let weight = vb.get_with_hints((d_out, d_in), "weight", u)?;
        let bias = if bias {
            Some(vb.get_with_hints(d_out, "bias", u)?)
        } else {
            None
        };
        Ok(Self { weight, bias })
    }

    /// The weight `(out, in)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Applies the layer to `(N, in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.matmul(&param(&self.weight).t()?)?;
        match &self.bias {
            Some(b) => y.broadcast_add(&param(b)),
            None => Ok(y),
        }
    }
}
