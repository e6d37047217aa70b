//! Tensor-product layers on the fused kernel: Equiformer's depthwise tensor product (`uvu`) and
//! e3nn's fully connected tensor product (`uvw`), each with shared weights or per-edge weights.

use candle_core::{Result, Tensor, bail};
use candle_nn::{Init, VarBuilder};
use std::sync::Arc;

use super::inference::param;
use super::kernels::{EdgeIndex, FusedTp, KernelPath, fused_tensor_product};
use crate::irreps::{Irrep, Irreps};
use crate::tp::{TensorProductPlan, TpNormalization};

/// The irreps of `a ⊗ b`: degrees `|l1 − l2| ..= l1 + l2`, parity `p1·p2`.
pub(crate) fn irrep_product(a: Irrep, b: Irrep) -> impl Iterator<Item = Irrep> {
    let p = a.p() * b.p();
    (a.l().abs_diff(b.l())..=a.l() + b.l()).map(move |l| Irrep::new(l, p))
}

/// Whether `o ∈ a ⊗ b` (triangle rule and parity).
pub(crate) fn couples(a: Irrep, b: Irrep, o: Irrep) -> bool {
    irrep_product(a, b).any(|x| x == o)
}

/// Compiles a list of paths between irreps into a [`FusedTp`], with the Clebsch–Gordan tensors of
/// [`crate::cg::wigner_3j`].
pub fn compile_plan(
    irreps1: &Irreps,
    irreps2: &Irreps,
    irreps_out: &Irreps,
    paths: &[KernelPath],
) -> Result<FusedTp> {
    let ls = |ir: &Irreps| -> Vec<(usize, usize)> {
        ir.iter().map(|b| (b.mul, b.ir.l() as usize)).collect()
    };
    for (n, p) in paths.iter().enumerate() {
        let (a, b, o) = (
            irreps1.blocks()[p.i1].ir,
            irreps2.blocks()[p.i2].ir,
            irreps_out.blocks()[p.i_out].ir,
        );
        if !couples(a, b, o) {
            bail!("compile_plan: path {n}: {o} is not in {a} ⊗ {b}");
        }
    }
    FusedTp::new(
        &ls(irreps1),
        &ls(irreps2),
        &ls(irreps_out),
        paths,
        |l1, l2, l3| {
            crate::cg::wigner_3j(l1 as u32, l2 as u32, l3 as u32)
                .map(|c| c.data.clone())
                .unwrap_or_default()
        },
    )
    .map_err(|e| candle_core::Error::Msg(format!("compile_plan: {e}")))
}

/// Where the weights of a tensor-product layer come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TpWeights {
    /// One learned weight vector (parameter `weight`, init `N(0,1)`) shared by all edges.
    Shared,
    /// One weight row per edge, given to `forward` (e.g. from a radial MLP).
    PerEdge,
}

/// Equiformer's `DepthwiseTensorProduct`: for every input block `(mul, ir_in)` and every edge
/// attribute block `ir_e`, one `uvu` path to each `ir_out ∈ ir_in ⊗ ir_e` that appears in
/// `irreps_target` or is `0e`, keeping `mul`. The output irreps are those blocks sorted even
/// first (not simplified). The plan is [`crate::tp::TensorProductPlan::depthwise`] with e3nn's
/// default normalization (`component`/`element`: `√((2l_out+1)/mul_e)`), output permuted, then
/// compiled by [`FusedTp::from_plan`].
#[derive(Debug, Clone)]
pub struct DepthwiseTp {
    plan: Arc<FusedTp>,
    irreps_out: Irreps,
    weight: Option<Tensor>,
}

impl DepthwiseTp {
    /// Builds the layer (a `weight` parameter under `vb` when `weights` is `Shared`).
    pub fn new(
        irreps_in: &Irreps,
        irreps_edge: &Irreps,
        irreps_target: &Irreps,
        weights: TpWeights,
        vb: VarBuilder,
    ) -> Result<Self> {
        let scalar = Irrep::new(0, 1);
        let raw = TensorProductPlan::depthwise(
            irreps_in,
            irreps_edge,
            |ir| irreps_target.contains(ir) || ir == scalar,
            TpNormalization::default(),
        );
        let sorted = raw.irreps_out().sort_even_first();
        let plan = raw.permute_output(&sorted.p);
        let plan = FusedTp::from_plan(&plan)
            .map_err(|e| candle_core::Error::Msg(format!("DepthwiseTp: {e}")))?;
        let weight = match weights {
            TpWeights::Shared => Some(vb.get_with_hints(
                plan.weight_numel(),
                "weight",
                Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            )?),
            TpWeights::PerEdge => None,
        };
        Ok(Self {
            plan: Arc::new(plan),
            irreps_out: sorted.irreps,
            weight,
        })
    }

    /// Output irreps.
    pub fn irreps_out(&self) -> &Irreps {
        &self.irreps_out
    }

    /// Weights per edge (the radial MLP's output width).
    pub fn weight_numel(&self) -> usize {
        self.plan.weight_numel()
    }

    /// The compiled plan.
    pub fn plan(&self) -> &Arc<FusedTp> {
        &self.plan
    }

    /// `out[i] = Σ_{e: src→i} TP(x[src(e)], attr[e]; w[e])` over `index` (use a gather-only index
    /// to keep one output row per edge). `weights` must be given exactly when the layer was built
    /// with [`TpWeights::PerEdge`].
    pub fn forward(
        &self,
        x: &Tensor,
        attr: &Tensor,
        weights: Option<&Tensor>,
        index: &EdgeIndex,
    ) -> Result<Tensor> {
        let w = param(pick_weights(&self.weight, weights, "DepthwiseTp")?);
        fused_tensor_product(x, attr, &w, &self.plan, index)
    }
}

fn pick_weights<'a>(
    own: &'a Option<Tensor>,
    given: Option<&'a Tensor>,
    layer: &str,
) -> Result<&'a Tensor> {
    match (own, given) {
        (Some(w), None) => Ok(w),
        (None, Some(w)) => Ok(w),
        (Some(_), Some(_)) => bail!("{layer}: built with shared weights, got per-edge weights"),
        (None, None) => bail!("{layer}: built for per-edge weights, none given"),
    }
}

/// e3nn's `FullyConnectedTensorProduct`: one `uvw` path for every `(i1, i2, i_out)` with
/// `ir_out ∈ ir1 ⊗ ir2` (loops nested i1 → i2 → i_out), path weight
/// `√((2l_out+1) / Σ_{paths into i_out} mul1·mul2)`: the plan of
/// [`crate::tp::TensorProductPlan::fully_connected`], compiled by [`FusedTp::from_plan`].
#[derive(Debug, Clone)]
pub struct FullyConnectedTp {
    plan: Arc<FusedTp>,
    irreps_out: Irreps,
    weight: Option<Tensor>,
}

impl FullyConnectedTp {
    /// Builds the layer (a `weight` parameter under `vb` when `weights` is `Shared`).
    pub fn new(
        irreps1: &Irreps,
        irreps2: &Irreps,
        irreps_out: &Irreps,
        weights: TpWeights,
        vb: VarBuilder,
    ) -> Result<Self> {
        let plan = TensorProductPlan::fully_connected(
            irreps1,
            irreps2,
            irreps_out,
            TpNormalization::default(),
        );
        let plan = FusedTp::from_plan(&plan)
            .map_err(|e| candle_core::Error::Msg(format!("FullyConnectedTp: {e}")))?;
        let weight = match weights {
            TpWeights::Shared => Some(vb.get_with_hints(
                plan.weight_numel(),
                "weight",
                Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            )?),
            TpWeights::PerEdge => None,
        };
        Ok(Self {
            plan: Arc::new(plan),
            irreps_out: irreps_out.clone(),
            weight,
        })
    }

    /// Output irreps.
    pub fn irreps_out(&self) -> &Irreps {
        &self.irreps_out
    }

    /// Number of weights (per edge, or shared).
    pub fn weight_numel(&self) -> usize {
        self.plan.weight_numel()
    }

    /// The compiled plan.
    pub fn plan(&self) -> &Arc<FusedTp> {
        &self.plan
    }

    /// As [`DepthwiseTp::forward`].
    pub fn forward(
        &self,
        x: &Tensor,
        attr: &Tensor,
        weights: Option<&Tensor>,
        index: &EdgeIndex,
    ) -> Result<Tensor> {
        let w = param(pick_weights(&self.weight, weights, "FullyConnectedTp")?);
        fused_tensor_product(x, attr, &w, &self.plan, index)
    }
}
