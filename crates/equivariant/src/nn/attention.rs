//! Equiformer's graph attention ("MLP attention", docs/METHOD.md §3.2), its feed-forward block and the
//! tensor-field variant of the Equiformer block (`gnn_block.EquiformerBlock`).

use candle_core::{DType, Result, Tensor, bail};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

use super::activation::{Gate, smooth_leaky_relu};
use super::dropout::{alpha_dropout, proj_dropout};
use super::inference::{fast_path, from_vec, param, to_vec, with_slice};
use super::kernels::attn::{alpha_logits, gather_add, head_aggregate, head_select, head_sums};
use super::kernels::{EdgeIndex, Real, segment_softmax};
use super::linear::EquivariantLinear;
use super::norm::EquivariantLayerNorm;
use super::radial::RadialMlp;
use super::tp::{DepthwiseTp, TpWeights};
use crate::irreps::{Irrep, Irreps, MulIrrep};
use std::sync::Arc;

/// Whether the fused CPU kernels apply to `x` (CPU, f32 or f64).
fn cpu_float(x: &Tensor) -> bool {
    x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64)
}

/// The edges a block works on, with their per-edge inputs.
#[derive(Debug, Clone)]
pub struct EdgeGraph {
    /// Source → destination edges.
    pub index: EdgeIndex,
    /// Edge attributes (spherical harmonics of `x_dst − x_src`), `(E, dim_sh)`.
    pub attr: Tensor,
    /// Edge scalars (radial basis, time embedding …), `(E, F)`: the radial MLP's input.
    pub scalars: Tensor,
    /// Optional additive attention-logit term per edge `(E,)` (e.g. `log` of a soft cutoff).
    pub logit_bias: Option<Tensor>,
    /// Optional multiplicative weight per edge `(E,)` applied after the softmax.
    pub post_weight: Option<Tensor>,
}

/// Edge lengths `(E,)` and spherical harmonics `(E, (lmax+1)²)` of the edge vectors
/// `x_dst − x_src` for positions `(n_src, 3)` and `(n_dst, 3)`; differentiable in the positions.
pub fn edge_geometry(
    pos_src: &Tensor,
    pos_dst: &Tensor,
    index: &EdgeIndex,
    lmax: usize,
) -> Result<(Tensor, Tensor)> {
    let e = index.n_edges();
    let dev = pos_src.device();
    let s = Tensor::from_slice(index.src(), e, dev)?;
    let d = Tensor::from_slice(index.dst(), e, dev)?;
    let v = (pos_dst.index_select(&d, 0)? - pos_src.index_select(&s, 0)?)?;
    let len = v.sqr()?.sum(1)?.sqrt()?;
    let sh = super::kernels::edge_spherical_harmonics(&v, lmax)?;
    Ok((len, sh))
}

/// The irreps a [`Gate`] needs in front of it to produce `out`: `(scalars, gates, gated)`, with
/// one `0e` gate per irrep copy of `l > 0`.
pub fn gate_irreps(out: &Irreps) -> (Irreps, Irreps, Irreps) {
    let scalars = Irreps::new(out.iter().filter(|b| b.ir.l() == 0).copied().collect());
    let gated = Irreps::new(out.iter().filter(|b| b.ir.l() > 0).copied().collect());
    let gates = Irreps::new(
        gated
            .iter()
            .map(|b| MulIrrep::new(b.mul, Irrep::new(0, 1)))
            .collect(),
    );
    (scalars, gates, gated)
}

fn simplify_sorted(ir: &Irreps) -> Irreps {
    ir.sort_even_first().irreps.simplify()
}

/// Configuration of [`GraphAttention`].
#[derive(Debug, Clone)]
pub struct GraphAttentionConfig {
    /// Irreps of the per-edge message (input).
    pub irreps_in: Irreps,
    /// Irreps of the edge attributes (harmonics).
    pub irreps_edge: Irreps,
    /// Output irreps.
    pub irreps_out: Irreps,
    /// Mid irreps (after the first DTP and gate); `None` means `irreps_in`.
    pub irreps_mid: Option<Irreps>,
    /// Radial MLP widths before its last layer, starting with the edge-scalar width.
    pub fc_neurons: Vec<usize>,
    /// Number of heads; every multiplicity of the (sorted, simplified) mid irreps must divide.
    pub num_heads: usize,
}

/// Equiformer's MLP graph attention for edges `j → i` with per-edge messages `m`:
///
/// 1. `h = DTP(m, Y; W = MLP(edge scalars))` (depthwise, per-edge weights),
/// 2. logits: `Linear(h → k·H × 0e)`, SmoothLeakyReLU(0.2), per-head dot with `alpha_dot`,
///    plus the optional per-edge logit bias; `α = softmax over the incoming edges of i`
///    (per head, fused segment softmax), times the optional post weight,
/// 3. values: `Gate(Linear(h))`, then `Linear(DTP(·, Y; shared W))` to the attention irreps,
/// 4. `out_i = Proj(Σ_e α_e,head · value_e)` (heads own contiguous channel ranges of every block).
///
/// Training-time dropout as in the reference, only inside a
/// [`with_dropout`](super::dropout::with_dropout) scope (the identity otherwise and in
/// [`no_grad`](super::no_grad)): alpha dropout on `α` after the softmax and the post weight
/// (per edge and head), and equivariant dropout (per node and irrep copy) on the output of
/// `proj`; see [`dropout`](super::dropout).
/// Parameter paths follow the reference: `sep_act.dtp_rad`, `sep_act.lin`, `sep_alpha`,
/// `sep_value.dtp`, `sep_value.lin`, `alpha_dot`, `proj`.
#[derive(Debug, Clone)]
pub struct GraphAttention {
    dtp: DepthwiseTp,
    rad: RadialMlp,
    lin: EquivariantLinear,
    gate: Gate,
    alpha: EquivariantLinear,
    alpha_dot: Tensor,
    value_dtp: DepthwiseTp,
    value_lin: EquivariantLinear,
    proj: EquivariantLinear,
    num_heads: usize,
    alpha_per_head: usize,
    /// Head of every column of the attention irreps.
    head_of_col: Tensor,
    /// The same, on the host.
    head_cols: Vec<u32>,
    /// The same, shared with the fused aggregation.
    head_cols_shared: Arc<Vec<u32>>,
    irreps_out: Irreps,
}

impl GraphAttention {
    /// Builds the layer under `vb`.
    pub fn new(cfg: &GraphAttentionConfig, vb: VarBuilder) -> Result<Self> {
        let h = cfg.num_heads;
        if h == 0 {
            bail!("GraphAttention: num_heads must be positive");
        }
        let mid = cfg
            .irreps_mid
            .clone()
            .unwrap_or_else(|| cfg.irreps_in.clone());
        let attn = simplify_sorted(&mid);
        if let Some(b) = attn.iter().find(|b| b.mul % h != 0) {
            bail!("GraphAttention: multiplicity of {b} in {attn} is not divisible by {h} heads");
        }
        let scalar = Irrep::new(0, 1);
        let mul_alpha = attn.count(scalar);
        if mul_alpha == 0 {
            bail!("GraphAttention: mid irreps {attn} have no 0e channels for the attention logits");
        }
        let sa = vb.pp("sep_act");
        let dtp = DepthwiseTp::new(
            &cfg.irreps_in,
            &cfg.irreps_edge,
            &mid,
            TpWeights::PerEdge,
            sa.pp("dtp"),
        )?;
        let mut ch = cfg.fc_neurons.clone();
        ch.push(dtp.weight_numel());
        let rad = RadialMlp::new(&ch, sa.pp("dtp_rad"))?;
        let (s, g, gd) = gate_irreps(&mid);
        let gate = Gate::new(&s, &g, &gd)?;
        let lin = EquivariantLinear::new(dtp.irreps_out(), &gate.irreps_in(), true, sa.pp("lin"))?;
        let alpha = EquivariantLinear::new(
            dtp.irreps_out(),
            &Irreps::new(vec![MulIrrep::new(mul_alpha, scalar)]),
            true,
            vb.pp("sep_alpha"),
        )?;
        let k = mul_alpha / h;
        let bound = (6.0 / ((h * k + k) as f64)).sqrt();
        let alpha_dot = vb.get_with_hints(
            (1, h, k),
            "alpha_dot",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let sv = vb.pp("sep_value");
        let gate_out = gate.irreps_out();
        let value_dtp = DepthwiseTp::new(
            &gate_out,
            &cfg.irreps_edge,
            &attn,
            TpWeights::Shared,
            sv.pp("dtp"),
        )?;
        let value_lin = EquivariantLinear::new(value_dtp.irreps_out(), &attn, true, sv.pp("lin"))?;
        let proj = EquivariantLinear::new(&attn, &cfg.irreps_out, true, vb.pp("proj"))?;
        let mut head_of_col = Vec::with_capacity(attn.dim());
        for b in attn.iter() {
            let per = b.mul / h;
            for u in 0..b.mul {
                for _ in 0..b.ir.dim() {
                    head_of_col.push((u / per) as u32);
                }
            }
        }
        let n = head_of_col.len();
        let head_cols = head_of_col.clone();
        let head_cols_shared = Arc::new(head_of_col.clone());
        let head_of_col = Tensor::from_vec(head_of_col, n, vb.device())?;
        Ok(Self {
            dtp,
            rad,
            lin,
            gate,
            alpha,
            alpha_dot,
            value_dtp,
            value_lin,
            proj,
            num_heads: h,
            alpha_per_head: k,
            head_of_col,
            head_cols,
            head_cols_shared,
            irreps_out: cfg.irreps_out.clone(),
        })
    }

    /// Output irreps.
    pub fn irreps_out(&self) -> &Irreps {
        &self.irreps_out
    }

    /// Attention with per-edge messages `msg` `(E, dim_in)`, or with node messages gathered
    /// through `msg_index` (a gather-only index: `src` = node, `dst` = edge id), which fuses the
    /// gather into the first tensor product. Returns `(n_dst, dim_out)`.
    pub fn forward(
        &self,
        msg: &Tensor,
        msg_index: &EdgeIndex,
        graph: &EdgeGraph,
    ) -> Result<Tensor> {
        let e = graph.index.n_edges();
        let n_dst = graph.index.n_dst();
        let identity = EdgeIndex::identity(e);
        let w = self.rad.forward(&graph.scalars)?;
        let h = self.dtp.forward(msg, &graph.attr, Some(&w), msg_index)?;
        // Logits.
        let la = self.alpha.forward(&h)?;
        let mut logits = if cpu_float(&la) {
            alpha_logits(&la, &param(&self.alpha_dot), self.num_heads, 0.2)?
        } else {
            let la = la.reshape((e, self.num_heads, self.alpha_per_head))?;
            let la = smooth_leaky_relu(&la, 0.2)?;
            la.broadcast_mul(&param(&self.alpha_dot))?.sum(2)? // (E, H)
        };
        if let Some(b) = &graph.logit_bias {
            logits = logits.broadcast_add(&b.unsqueeze(1)?)?;
        }
        let mut a = segment_softmax(&logits, &graph.index)?;
        if let Some(pw) = &graph.post_weight {
            a = a.broadcast_mul(&pw.unsqueeze(1)?)?;
        }
        // The reference's `alpha_dropout` (the identity outside a `with_dropout` scope).
        let a = alpha_dropout(&a)?;
        // Values.
        let v = self.gate.forward(&self.lin.forward(&h)?)?;
        let v = self.value_dtp.forward(&v, &graph.attr, None, &identity)?;
        if fast_path(&v) && self.value_lin.fused_applies(&v) {
            let agg = match v.dtype() {
                DType::F64 => self.aggregate_then_value_lin::<f64>(&v, &a, &graph.index)?,
                _ => self.aggregate_then_value_lin::<f32>(&v, &a, &graph.index)?,
            };
            return proj_dropout(&self.proj.forward(&agg)?, &self.irreps_out);
        }
        if cpu_float(&v) && self.value_lin.fused_applies(&v) {
            // `value_lin` is linear, so it runs after the per-head sums (on `n_dst·H` rows
            // instead of `E`): `Σ_e α[e,h(c)] (W u_e + b)_c = (W U_{i,h(c)})_c + b_c S_{i,h(c)}`.
            let h = self.num_heads;
            let u = head_sums(&v, &a, &graph.index)?;
            let y = self.value_lin.forward_no_bias(&u)?;
            let mut agg = head_select(&y, &self.head_cols_shared, h)?;
            if let Some(bc) = self.value_lin.bias_columns_tensor()? {
                let ones = Tensor::ones((e, 1), a.dtype(), a.device())?;
                let s = head_sums(&ones, &a, &graph.index)?.reshape((n_dst, h))?;
                let s_cols = s.index_select(&self.head_of_col, 1)?;
                agg = (agg + s_cols.broadcast_mul(&bc)?)?;
            }
            return proj_dropout(&self.proj.forward(&agg)?, &self.irreps_out);
        }
        let v = self.value_lin.forward(&v)?;
        if cpu_float(&v) {
            let agg = head_aggregate(&v, &a, &self.head_cols_shared, &graph.index)?;
            return proj_dropout(&self.proj.forward(&agg)?, &self.irreps_out);
        }
        // Weighted scatter-sum to destinations.
        let a_cols = a.index_select(&self.head_of_col, 1)?; // (E, dim_attn)
        let weighted = (v * a_cols)?;
        let dst = Tensor::from_slice(graph.index.dst(), e, weighted.device())?;
        let agg = Tensor::zeros(
            (n_dst, weighted.dim(1)?),
            weighted.dtype(),
            weighted.device(),
        )?
        .index_add(&dst, &weighted, 0)?;
        // The reference's `proj_drop` (the identity outside a `with_dropout` scope).
        proj_dropout(&self.proj.forward(&agg)?, &self.irreps_out)
    }

    /// Inference path of the value aggregation: `value_lin` is linear, so
    /// `Σ_e α[e,h(c)] (W u_e + b)_c = (W U_{i,h(c)})_c + b_c S_{i,h(c)}` with the per-head sums
    /// `U_{i,h} = Σ_{e→i} α[e,h] u_e` and `S_{i,h} = Σ_{e→i} α[e,h]`; the map then runs on
    /// `n_dst·H` rows instead of `E`. `u` `(E, dim)` are the value tensor-product outputs, `a`
    /// `(E, H)` the attention weights. Returns the aggregate `(n_dst, dim_attn)`.
    fn aggregate_then_value_lin<T: Real>(
        &self,
        u: &Tensor,
        a: &Tensor,
        index: &EdgeIndex,
    ) -> Result<Tensor> {
        let (e, du) = u.dims2()?;
        let h = self.num_heads;
        let n_dst = index.n_dst();
        let al = to_vec::<T>(a)?;
        if al.len() != e * h {
            bail!(
                "GraphAttention: {} attention weights for {e} edges × {h} heads",
                al.len()
            );
        }
        let csr = &index.inner.by_dst;
        let mut sums = vec![T::zero(); n_dst * h * du];
        let mut norm = vec![T::zero(); n_dst * h];
        // The value outputs are read in place (no copy of the `(E, dim)` tensor).
        with_slice::<T, _>(u, |us| {
            sums.par_chunks_mut((h * du).max(1))
                .zip(norm.par_chunks_mut(h.max(1)))
                .enumerate()
                .for_each(|(i, (acc, s))| {
                    for &ed in csr.row(i) {
                        let ed = ed as usize;
                        let ur = &us[ed * du..(ed + 1) * du];
                        for k in 0..h {
                            let w = al[ed * h + k];
                            s[k] += w;
                            for (o, &x) in acc[k * du..(k + 1) * du].iter_mut().zip(ur) {
                                *o += w * x;
                            }
                        }
                    }
                });
        })?;
        let y = self
            .value_lin
            .forward_no_bias(&from_vec(sums, (n_dst * h, du))?)?;
        let ys = to_vec::<T>(&y)?;
        let dv = self.head_cols.len();
        let bias = self.value_lin.bias_columns::<T>()?;
        let mut agg = vec![T::zero(); n_dst * dv];
        agg.par_chunks_mut(dv.max(1))
            .enumerate()
            .for_each(|(i, row)| {
                for (c, o) in row.iter_mut().enumerate() {
                    let k = self.head_cols[c] as usize;
                    let mut v = ys[(i * h + k) * dv + c];
                    if let Some(b) = &bias {
                        v += b[c] * norm[i * h + k];
                    }
                    *o = v;
                }
            });
        from_vec(agg, (n_dst, dv))
    }
}

/// Equiformer's feed-forward network: `Linear(in → gate input of mid)`, `Gate`,
/// `Linear(mid → out)` (the reference's FCTPs with the constant `1x0e` attribute are exactly these
/// equivariant linear maps). Parameters `fctp_1`, `fctp_2`. Inside a
/// [`with_dropout`](super::dropout::with_dropout) scope the output of `fctp_2` gets the
/// reference's `proj_drop` (equivariant dropout per node and irrep copy); the identity otherwise.
#[derive(Debug, Clone)]
pub struct FeedForward {
    lin1: EquivariantLinear,
    gate: Gate,
    lin2: EquivariantLinear,
    irreps_out: Irreps,
}

impl FeedForward {
    /// Builds the block under `vb`.
    pub fn new(
        irreps_in: &Irreps,
        irreps_mid: &Irreps,
        irreps_out: &Irreps,
        vb: VarBuilder,
    ) -> Result<Self> {
        let (s, g, gd) = gate_irreps(irreps_mid);
        let gate = Gate::new(&s, &g, &gd)?;
        let lin1 = EquivariantLinear::new(irreps_in, &gate.irreps_in(), true, vb.pp("fctp_1"))?;
        let lin2 = EquivariantLinear::new(&gate.irreps_out(), irreps_out, true, vb.pp("fctp_2"))?;
        Ok(Self {
            lin1,
            gate,
            lin2,
            irreps_out: irreps_out.clone(),
        })
    }

    /// Applies the block to `(N, dim_in)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self
            .lin2
            .forward(&self.gate.forward(&self.lin1.forward(x)?)?)?;
        proj_dropout(&y, &self.irreps_out)
    }
}

/// Configuration of [`EquiformerBlock`].
#[derive(Debug, Clone)]
pub struct EquiformerBlockConfig {
    /// Source feature irreps.
    pub irreps_src: Irreps,
    /// Destination feature irreps (`None`: destinations carry no features, e.g. query points).
    pub irreps_dst: Option<Irreps>,
    /// Edge attribute irreps.
    pub irreps_edge: Irreps,
    /// Embedding irreps (messages and the attention's mid irreps).
    pub irreps_emb: Irreps,
    /// Output irreps.
    pub irreps_out: Irreps,
    /// Radial MLP widths (starting with the edge-scalar width).
    pub fc_neurons: Vec<usize>,
    /// Attention heads.
    pub num_heads: usize,
    /// Multiplier of the feed-forward mid irreps (`irreps_mlp_mid: 3`).
    pub mlp_mid_mul: usize,
}

/// The tensor-field Equiformer block (`gnn_block.EquiformerBlock`): pre-LN on source (and
/// destination) features, `msg = Lin_src(LN f_src)[src] (+ Lin_dst(LN f_dst)[dst])`,
/// `emb = GA(msg) (+ skip_1(f_dst))`, `out = FFN(LN(emb)) + skip_2(emb)`; skips are identities
/// when the irreps agree, equivariant linear maps otherwise.
#[derive(Debug, Clone)]
pub struct EquiformerBlock {
    norm_src: EquivariantLayerNorm,
    norm_dst: Option<EquivariantLayerNorm>,
    lin_src: EquivariantLinear,
    lin_dst: Option<EquivariantLinear>,
    ga: GraphAttention,
    skip_1: Option<Option<EquivariantLinear>>,
    norm_2: EquivariantLayerNorm,
    ffn: FeedForward,
    skip_2: Option<EquivariantLinear>,
}

fn skip(from: &Irreps, to: &Irreps, vb: VarBuilder) -> Result<Option<EquivariantLinear>> {
    if from == to {
        Ok(None)
    } else {
        Ok(Some(EquivariantLinear::new(from, to, true, vb)?))
    }
}

fn apply_skip(s: &Option<EquivariantLinear>, x: &Tensor) -> Result<Tensor> {
    match s {
        Some(l) => l.forward(x),
        None => Ok(x.clone()),
    }
}

impl EquiformerBlock {
    /// Builds the block under `vb`.
    pub fn new(cfg: &EquiformerBlockConfig, vb: VarBuilder) -> Result<Self> {
        let emb = &cfg.irreps_emb;
        let norm_src = EquivariantLayerNorm::new(&cfg.irreps_src, vb.pp("norm_1_src"))?;
        let lin_src = EquivariantLinear::new(&cfg.irreps_src, emb, true, vb.pp("linear_src"))?;
        let (norm_dst, lin_dst, skip_1) = match &cfg.irreps_dst {
            Some(d) => (
                Some(EquivariantLayerNorm::new(d, vb.pp("norm_1_dst"))?),
                Some(EquivariantLinear::new(d, emb, false, vb.pp("linear_dst"))?),
                Some(skip(d, emb, vb.pp("skip_1"))?),
            ),
            None => (None, None, None),
        };
        let ga = GraphAttention::new(
            &GraphAttentionConfig {
                irreps_in: emb.clone(),
                irreps_edge: cfg.irreps_edge.clone(),
                irreps_out: emb.clone(),
                irreps_mid: None,
                fc_neurons: cfg.fc_neurons.clone(),
                num_heads: cfg.num_heads,
            },
            vb.pp("ga"),
        )?;
        let norm_2 = EquivariantLayerNorm::new(emb, vb.pp("norm_2"))?;
        let mid = Irreps::new(
            emb.iter()
                .map(|b| MulIrrep::new(b.mul * cfg.mlp_mid_mul, b.ir))
                .collect(),
        );
        let ffn = FeedForward::new(emb, &mid, &cfg.irreps_out, vb.pp("ffn"))?;
        let skip_2 = skip(emb, &cfg.irreps_out, vb.pp("skip_2"))?;
        Ok(Self {
            norm_src,
            norm_dst,
            lin_src,
            lin_dst,
            ga,
            skip_1,
            norm_2,
            ffn,
            skip_2,
        })
    }

    /// `src` `(n_src, dim_src)`, `dst` `(n_dst, dim_dst)` when the block has destination
    /// features; returns `(n_dst, dim_out)`.
    pub fn forward(&self, src: &Tensor, dst: Option<&Tensor>, graph: &EdgeGraph) -> Result<Tensor> {
        let e = graph.index.n_edges();
        let src_emb = self.lin_src.forward(&self.norm_src.forward(src)?)?;
        let eids: Vec<u32> = (0..e as u32).collect();
        let gather_src =
            EdgeIndex::from_parts(graph.index.src().to_vec(), eids, graph.index.n_src(), e)
                .map_err(|err| candle_core::Error::Msg(err.to_string()))?;
        let mut emb = match (dst, &self.lin_dst, &self.norm_dst) {
            (Some(d), Some(lin), Some(norm)) if cpu_float(src) => {
                let dst_emb = lin.forward(&norm.forward(d)?)?;
                let msg = gather_add(&src_emb, &dst_emb, &graph.index)?;
                self.ga.forward(&msg, &EdgeIndex::identity(e), graph)?
            }
            (Some(d), Some(lin), Some(norm)) => {
                let src_idx = Tensor::from_slice(graph.index.src(), e, src.device())?;
                let dst_idx = Tensor::from_slice(graph.index.dst(), e, src.device())?;
                let dst_emb = lin.forward(&norm.forward(d)?)?;
                let msg =
                    (src_emb.index_select(&src_idx, 0)? + dst_emb.index_select(&dst_idx, 0)?)?;
                self.ga.forward(&msg, &EdgeIndex::identity(e), graph)?
            }
            (None, None, None) => self.ga.forward(&src_emb, &gather_src, graph)?,
            _ => bail!(
                "EquiformerBlock: destination features given/missing inconsistently with the config"
            ),
        };
        if let (Some(d), Some(s)) = (dst, &self.skip_1) {
            emb = (emb + apply_skip(s, d)?)?;
        }
        let out = self.ffn.forward(&self.norm_2.forward(&emb)?)?;
        out + apply_skip(&self.skip_2, &emb)?
    }
}

/// The U-Net / forward-only extractor variant of the Equiformer block (`block.EquiformerBlock`,
/// docs/METHOD.md §3.2): `msg = Lin_src(f_src)[src] + Lin_dst(f_dst)[dst]`,
/// `out = f_dst + GA(msg)`, then `out = out + FFN(LN(out))`; destination and output irreps are
/// the embedding irreps.
///
/// **Reference quirk reproduced:** the reference computes pre-norms of the source and destination
/// features and then throws them away (the linear maps receive the un-normalized features). The
/// norms' parameters (`norm_1_src`, `norm_1_dst`) are kept so its checkpoints load, and they are
/// not applied.
#[derive(Debug, Clone)]
pub struct UnetEquiformerBlock {
    _norm_src: EquivariantLayerNorm,
    _norm_dst: EquivariantLayerNorm,
    lin_src: EquivariantLinear,
    lin_dst: EquivariantLinear,
    ga: GraphAttention,
    norm_2: EquivariantLayerNorm,
    ffn: FeedForward,
}

impl UnetEquiformerBlock {
    /// Builds the block under `vb`; `cfg.irreps_dst` and `cfg.irreps_out` must equal
    /// `cfg.irreps_emb` when given.
    pub fn new(cfg: &EquiformerBlockConfig, vb: VarBuilder) -> Result<Self> {
        let emb = &cfg.irreps_emb;
        if cfg.irreps_dst.as_ref().is_some_and(|d| d != emb) || &cfg.irreps_out != emb {
            bail!("UnetEquiformerBlock: destination and output irreps must be {emb}");
        }
        let mid = Irreps::new(
            emb.iter()
                .map(|b| MulIrrep::new(b.mul * cfg.mlp_mid_mul, b.ir))
                .collect(),
        );
        Ok(Self {
            _norm_src: EquivariantLayerNorm::new(&cfg.irreps_src, vb.pp("norm_1_src"))?,
            _norm_dst: EquivariantLayerNorm::new(emb, vb.pp("norm_1_dst"))?,
            lin_src: EquivariantLinear::new(&cfg.irreps_src, emb, true, vb.pp("linear_src"))?,
            lin_dst: EquivariantLinear::new(emb, emb, false, vb.pp("linear_dst"))?,
            ga: GraphAttention::new(
                &GraphAttentionConfig {
                    irreps_in: emb.clone(),
                    irreps_edge: cfg.irreps_edge.clone(),
                    irreps_out: emb.clone(),
                    irreps_mid: None,
                    fc_neurons: cfg.fc_neurons.clone(),
                    num_heads: cfg.num_heads,
                },
                vb.pp("ga"),
            )?,
            norm_2: EquivariantLayerNorm::new(emb, vb.pp("norm_2"))?,
            ffn: FeedForward::new(emb, &mid, emb, vb.pp("ffn"))?,
        })
    }

    /// `src` `(n_src, dim_src)`, `dst` `(n_dst, dim_emb)`; returns `(n_dst, dim_emb)`.
    pub fn forward(&self, src: &Tensor, dst: &Tensor, graph: &EdgeGraph) -> Result<Tensor> {
        let e = graph.index.n_edges();
        let dev = src.device();
        let msg = if cpu_float(src) {
            gather_add(
                &self.lin_src.forward(src)?,
                &self.lin_dst.forward(dst)?,
                &graph.index,
            )?
        } else {
            let s = Tensor::from_slice(graph.index.src(), e, dev)?;
            let d = Tensor::from_slice(graph.index.dst(), e, dev)?;
            (self.lin_src.forward(src)?.index_select(&s, 0)?
                + self.lin_dst.forward(dst)?.index_select(&d, 0)?)?
        };
        let out = (dst + self.ga.forward(&msg, &EdgeIndex::identity(e), graph)?)?;
        &out + self.ffn.forward(&self.norm_2.forward(&out)?)?
    }
}
