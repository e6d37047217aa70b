//! The multiscale tensor field (docs/METHOD.md §3.4, `MultiscaleTensorField`): irreps features at
//! arbitrary query points from the featured points of every encoder scale.
//!
//! For scale `n`, every query connects to the scale's points within `r_cluster[n]` (bipartite
//! radius search, nearest `max_neighbors`), or to all of them when the radius is `None`. Edge
//! scalars are a per-scale length encoding (Gaussian radial basis on `[0, r_n]`, or a sinusoidal
//! encoding with `max_val = infinite_length_max` for infinite scales), concatenated with a
//! per-scale time embedding when the field is time-conditioned, then `Linear(F→F)` + SiLU per
//! scale. The edges of all scales feed **one** Equiformer block whose queries carry no features.
//! Continuity: `log c(d)`, `c(d) = 1 − s((d − 0.8r)/(0.2r))`, `s(x) = 4x³ − 3x⁴` on `[0, 1]`,
//! clamped at `1e-12`, is added to the attention logits of finite scales, and the `l > 0`
//! harmonics are multiplied by `s((d − 0.2 r_min)/(0.8 r_min))` (`r_min = r_mincut_nonscalar_sh`)
//! so they vanish smoothly at zero distance.

use candle_core::{D, DType, Device, Result, Tensor};
use candle_nn::VarBuilder;
use edf_equivariant::Irreps;
use edf_equivariant::nn::inference::param;
use edf_equivariant::nn::kernels::EdgeIndex;
use edf_equivariant::nn::{
    EdgeGraph, EquiformerBlock, EquiformerBlockConfig, GaussianRadialBasis, RadialBasisConfig,
    ScalarLinear, SinusoidalEmbedding, TimeEmbedding, edge_geometry,
};
use edf_equivariant::pointcloud::{Edges, RadiusIndex, complete_bipartite};
use std::sync::{Arc, OnceLock};

use crate::config::FieldConfig;
use crate::encoder::{FeaturedPoints, parse_irreps, positions_tensor, sh_irreps};
use crate::error::ModelError;

enum LengthEncoding {
    Gaussian(GaussianRadialBasis),
    Sinusoidal(SinusoidalEmbedding),
}

struct FieldScale {
    length: LengthEncoding,
    time: Option<TimeEmbedding>,
    lin: ScalarLinear,
    radius: Option<f64>,
}

/// The source side of a field: the featured points of all scales, concatenated.
#[derive(Debug, Clone)]
pub struct FieldSources {
    scales: Vec<Vec<[f64; 3]>>,
    offsets: Vec<usize>,
    positions: Tensor,
    features: Tensor,
    point_weights: Option<Tensor>,
    /// Per scale, the radius index of the first field radius it was searched with (a field
    /// evaluated at many query sets, as in sampling, searches the same sources each time).
    indices: Arc<[OnceLock<RadiusIndex>]>,
}

impl FieldSources {
    /// Concatenates the scales (finest first).
    pub fn new(scales: &[FeaturedPoints]) -> Result<Self> {
        let mut offsets = Vec::with_capacity(scales.len());
        let mut all = Vec::new();
        for s in scales {
            offsets.push(all.len());
            all.extend_from_slice(&s.positions);
        }
        let f0 = &scales[0].features;
        let positions = positions_tensor(&all, f0.dtype(), f0.device())?;
        let feats: Vec<Tensor> = scales.iter().map(|s| s.features.clone()).collect();
        Ok(Self {
            scales: scales.iter().map(|s| s.positions.clone()).collect(),
            offsets,
            positions,
            features: Tensor::cat(&feats, 0)?,
            point_weights: None,
            indices: (0..scales.len()).map(|_| OnceLock::new()).collect(),
        })
    }

    /// The edges from scale `n`'s points to `queries` within `radius` (at most `cap` nearest
    /// per query): `radius_bipartite` over an index of the scale built once per radius.
    fn radius_edges(
        &self,
        n: usize,
        queries: &[[f64; 3]],
        radius: f64,
        cap: usize,
    ) -> std::result::Result<Edges, edf_equivariant::pointcloud::PointCloudError> {
        let pts = &self.scales[n];
        let index = match self.indices[n].get() {
            Some(ix) => ix,
            None => {
                let ix = RadiusIndex::new(pts, radius)?;
                self.indices[n].get_or_init(|| ix)
            }
        };
        if index.radius() == radius {
            index.bipartite(queries, Some(cap))
        } else {
            // The scale was indexed at another radius first (another field on these sources).
            RadiusIndex::new(pts, radius)?.bipartite(queries, Some(cap))
        }
    }

    /// The same sources with per-point weights `(ΣN,)` that multiply every edge's attention
    /// weight after the softmax (the reference's `use_src_point_attn`).
    pub fn with_point_weights(mut self, weights: Tensor) -> Result<Self> {
        let n = self.positions.dim(0)?;
        if weights.dims() != [n] {
            candle_core::bail!(
                "field sources: point weights of shape {:?} for {n} points",
                weights.dims()
            );
        }
        self.point_weights = Some(weights);
        Ok(self)
    }

    /// The per-point attention weights, if any.
    pub fn point_weights(&self) -> Option<&Tensor> {
        self.point_weights.as_ref()
    }

    /// Number of points per scale.
    pub fn counts(&self) -> Vec<usize> {
        self.scales.iter().map(Vec::len).collect()
    }

    /// The concatenated features `(ΣN, dim)`.
    pub fn features(&self) -> &Tensor {
        &self.features
    }

    /// The same sources with the features detached from the encoder's graph.
    pub(crate) fn detached(&self) -> Self {
        Self {
            features: self.features.detach(),
            point_weights: self.point_weights.as_ref().map(Tensor::detach),
            ..self.clone()
        }
    }
}

/// The multiscale tensor field (see the [module docs](self)).
pub struct TensorField {
    scales: Vec<FieldScale>,
    block: EquiformerBlock,
    r_mincut: f64,
    lmax: usize,
    max_neighbors: usize,
    irreps_out: Irreps,
    dtype: DType,
    device: Device,
}

/// `s(x) = 4x³ − 3x⁴` on `[0, 1]` (clamped).
fn soft_step(x: &Tensor) -> Result<Tensor> {
    let s = x.clamp(0.0, 1.0)?;
    let s3 = s.powf(3.0)?;
    (s3.clone() * 4.0)? - (s3 * s)? * 3.0
}

impl TensorField {
    /// Builds the field under `vb` (parameters `scale.{n}.{rbf,time,lin}`, `block`), for source
    /// features of irreps `irreps_src`. `cfg` must have been validated.
    pub fn new(
        cfg: &FieldConfig,
        irreps_src: &Irreps,
        lmax: usize,
        vb: VarBuilder,
    ) -> std::result::Result<Self, ModelError> {
        let emb = parse_irreps("field.irreps_emb", &cfg.irreps_emb)?;
        let out = parse_irreps("field.irreps_out", &cfg.irreps_out)?;
        let t_dim = cfg
            .time
            .as_ref()
            .map_or(0, |t| *t.widths.last().expect("validated"));
        let f = cfg.length_emb_dim + t_dim;
        let mut scales = Vec::new();
        for (n, r) in cfg.r_cluster.iter().enumerate() {
            let vs = vb.pp("scale").pp(n);
            let length = match r {
                Some(r) => LengthEncoding::Gaussian(GaussianRadialBasis::new(
                    RadialBasisConfig {
                        num_basis: cfg.length_emb_dim,
                        cutoff: *r,
                        offset: None,
                        upper_cutoff: false,
                    },
                    vs.pp("rbf"),
                )?),
                None => LengthEncoding::Sinusoidal(SinusoidalEmbedding::new(
                    cfg.length_emb_dim,
                    cfg.infinite_length_max,
                    1000.0,
                )?),
            };
            let time = match &cfg.time {
                Some(t) => Some(TimeEmbedding::new(&t.widths, t.max_time, vs.pp("time"))?),
                None => None,
            };
            let lin = ScalarLinear::new(f, f, true, vs.pp("lin"))?;
            scales.push(FieldScale {
                length,
                time,
                lin,
                radius: *r,
            });
        }
        let mut fc = vec![f];
        fc.extend_from_slice(&cfg.fc_hidden);
        let block = EquiformerBlock::new(
            &EquiformerBlockConfig {
                irreps_src: irreps_src.clone(),
                irreps_dst: None,
                irreps_edge: sh_irreps(lmax),
                irreps_emb: emb,
                irreps_out: out.clone(),
                fc_neurons: fc,
                num_heads: cfg.num_heads,
                mlp_mid_mul: cfg.mlp_mid_mul,
            },
            vb.pp("block"),
        )?;
        Ok(Self {
            scales,
            block,
            r_mincut: cfg.r_mincut_nonscalar_sh,
            lmax,
            max_neighbors: cfg.max_neighbors,
            irreps_out: out,
            dtype: vb.dtype(),
            device: vb.device().clone(),
        })
    }

    /// Output irreps.
    pub fn irreps_out(&self) -> &Irreps {
        &self.irreps_out
    }

    /// Whether the field takes a diffusion time.
    pub fn is_time_conditioned(&self) -> bool {
        self.scales.iter().any(|s| s.time.is_some())
    }

    /// The field at `queries` (internal units) at time `t` (ignored by time-independent fields,
    /// required by time-conditioned ones). `query_pos` is the same points as an `(M, 3)` tensor;
    /// gradients flow into it (and into the source features). Returns `(M, dim_out)`.
    pub fn forward(
        &self,
        src: &FieldSources,
        queries: &[[f64; 3]],
        query_pos: &Tensor,
        t: Option<f64>,
    ) -> Result<Tensor> {
        let m = queries.len();
        let mut all_src = Vec::new();
        let mut all_dst = Vec::new();
        // (scale, first edge, edge count) of every scale with edges, in edge order.
        let mut segments = Vec::with_capacity(self.scales.len());
        for (n, s) in self.scales.iter().enumerate() {
            let pts = &src.scales[n];
            let edges = match s.radius {
                Some(r) => src.radius_edges(n, queries, r, self.max_neighbors),
                None => complete_bipartite(pts.len(), m),
            }
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            if edges.is_empty() {
                continue;
            }
            segments.push((n, all_src.len(), edges.len()));
            let off = src.offsets[n] as u32;
            all_src.extend(edges.src.iter().map(|&i| i + off));
            all_dst.extend_from_slice(&edges.dst);
        }
        let dim_sh = (self.lmax + 1) * (self.lmax + 1);
        let n_src = src.positions.dim(0)?;
        if segments.is_empty() {
            // No query sees any source point: every query gets the block's output for zero
            // messages. The kernels need at least one edge, so a single edge with post-softmax
            // weight 0 stands in (its message is multiplied by 0).
            let f = self.scales[0].lin.weight().dim(0)?;
            let index = EdgeIndex::new(
                &Edges {
                    src: vec![0],
                    dst: vec![0],
                },
                n_src,
                m,
            )
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            let graph = EdgeGraph {
                index,
                attr: Tensor::zeros((1, dim_sh), self.dtype, &self.device)?,
                scalars: Tensor::zeros((1, f), self.dtype, &self.device)?,
                logit_bias: Some(Tensor::zeros(1, self.dtype, &self.device)?),
                post_weight: Some(Tensor::zeros(1, self.dtype, &self.device)?),
            };
            return self.block.forward(&param(&src.features), None, &graph);
        }
        // Only the sources some query sees enter the block: its source-side layers (pre-norm,
        // linear) act per node and the attention normalizes per destination, so dropping the
        // unseen sources changes nothing, and a few queries see a small part of the scene.
        let mut remap = vec![u32::MAX; n_src];
        let mut used: Vec<u32> = Vec::new();
        for &i in &all_src {
            let slot = &mut remap[i as usize];
            if *slot == u32::MAX {
                *slot = 0;
                used.push(i);
            }
        }
        used.sort_unstable();
        for (k, &i) in used.iter().enumerate() {
            remap[i as usize] = k as u32;
        }
        let features = param(&src.features);
        let post_weight = match &src.point_weights {
            Some(w) => {
                let idx = Tensor::from_slice(&all_src, all_src.len(), &self.device)?;
                Some(param(w).index_select(&idx, 0)?)
            }
            None => None,
        };
        let (positions, features) = if used.len() == n_src {
            (src.positions.clone(), features)
        } else {
            let idx = Tensor::from_slice(&used, used.len(), &self.device)?;
            all_src.iter_mut().for_each(|i| *i = remap[*i as usize]);
            (
                src.positions.index_select(&idx, 0)?,
                features.index_select(&idx, 0)?,
            )
        };
        let index = EdgeIndex::new(
            &Edges {
                src: all_src,
                dst: all_dst,
            },
            used.len(),
            m,
        )
        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        // One geometry pass over the edges of all scales (the sources are concatenated in
        // `src.positions` at the scales' offsets); every quantity below is per edge.
        let (len, sh) = edge_geometry(&positions, query_pos, &index, self.lmax)?;
        let e_all = index.n_edges();
        // l > 0 harmonics rise smoothly from 0.2 r_min to r_min.
        let rise = soft_step(&((&len - 0.2 * self.r_mincut)? / (0.8 * self.r_mincut))?)?;
        let ones = Tensor::ones((e_all, 1), self.dtype, &self.device)?;
        let mask = Tensor::cat(
            &[ones, rise.unsqueeze(1)?.broadcast_as((e_all, dim_sh - 1))?],
            1,
        )?;
        let attr = (sh * mask)?;
        let tt = match t {
            Some(t) => Some(Tensor::new(&[t], &self.device)?.to_dtype(self.dtype)?),
            None => None,
        };
        let mut scalars = Vec::with_capacity(segments.len());
        let mut biases = Vec::with_capacity(segments.len());
        for &(n, first, e) in &segments {
            let s = &self.scales[n];
            let len = len.narrow(0, first, e)?;
            let mut sc = match &s.length {
                LengthEncoding::Gaussian(g) => g.forward(&len)?,
                LengthEncoding::Sinusoidal(sn) => sn.forward(&len)?,
            };
            if let Some(te) = &s.time {
                let tt = tt.as_ref().ok_or_else(|| {
                    candle_core::Error::Msg("time-conditioned field evaluated without t".into())
                })?;
                let emb = te.forward(tt)?; // (1, T)
                let emb = emb.broadcast_as((e, emb.dim(1)?))?;
                sc = Tensor::cat(&[sc, emb], D::Minus1)?;
            }
            scalars.push(candle_nn::ops::silu(&s.lin.forward(&sc)?)?);
            biases.push(match s.radius {
                Some(r) => {
                    let c = soft_step(&((&len - 0.8 * r)? / (0.2 * r))?)?.affine(-1.0, 1.0)?;
                    c.clamp(1e-12, 1.0)?.log()?
                }
                None => Tensor::zeros(e, self.dtype, &self.device)?,
            });
        }
        let graph = EdgeGraph {
            index,
            attr,
            scalars: Tensor::cat(&scalars, 0)?,
            logit_bias: Some(Tensor::cat(&biases, 0)?),
            post_weight,
        };
        self.block.forward(&features, None, &graph)
    }
}
