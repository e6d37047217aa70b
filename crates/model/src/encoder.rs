//! The multiscale equivariant point-cloud encoder (docs/METHOD.md §3.3, down path and midstream of
//! `unet_feature_extractor.py`).
//!
//! Scale `n`: farthest point sampling keeps `⌈pool_ratio[n]·N⌉` of the current points; one
//! Equiformer block pools the old features onto the kept points over the bipartite radius graph
//! (old → new within `r_n`, self edges removed, destination features = the kept points' old
//! features), then `n_layers[n] − 1` blocks run on the radius graph of the kept points. After the
//! coarsest scale, `n_layers_midstream` blocks run on its graph followed by the skip
//! `(f + f_down)/√3`. With `up_path` (the U-Net), scales are then revisited coarsest first: an
//! unpooling block carries the features from scale `n + 1` to scale `n` over the swapped pooling
//! edges (destination features = scale `n`'s down-path features), `n_layers[n] − 1` blocks run
//! over the swapped radius edges, and the skip `(f + f_down)/√3` closes the level. Reversed edges
//! get their harmonics recomputed from the reversed vectors, which is the reference's sign flip
//! of odd `l` (`ParityInversionSh`). Every scale is finally projected (layer norm + linear) to
//! `irreps_out` when its embedding irreps differ, giving one featured point set per scale.
//!
//! **Differences from the reference:** the block is the tensor-field Equiformer block with its
//! pre-norms applied (the reference's U-Net block discards them, §11 item 10); dropout applies
//! only inside a training step's `with_dropout` scope ([`crate::train`]); the number of up-path graph blocks per scale (`n_layers[n] − 1`) and the absence of
//! extra graph blocks at the coarsest level on the way up follow docs/METHOD.md §3.3 as read here, not
//! the reference source.

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarBuilder;
use edf_equivariant::Irreps;
use edf_equivariant::nn::kernels::EdgeIndex;
use edf_equivariant::nn::{
    EdgeGraph, EquiformerBlock, EquiformerBlockConfig, EquivariantLayerNorm, EquivariantLinear,
    GaussianRadialBasis, RadialBasisConfig, edge_geometry,
};
use edf_equivariant::pointcloud::{
    Edges, farthest_point_sampling, fps_count, radius_bipartite, radius_graph,
};
use rand::Rng;

use crate::config::EncoderConfig;
use crate::error::ModelError;
use crate::preprocess::Cloud;

/// Points with irreps features: `(N, dim)` features for `N` positions (internal units).
#[derive(Debug, Clone)]
pub struct FeaturedPoints {
    /// Positions.
    pub positions: Vec<[f64; 3]>,
    /// Features `(N, dim)`.
    pub features: Tensor,
}

pub(crate) fn parse_irreps(field: &str, s: &str) -> std::result::Result<Irreps, ModelError> {
    s.parse().map_err(|e| ModelError::Config {
        field: field.into(),
        expected: format!("an irreps string ({e})"),
    })
}

/// Positions as an `(N, 3)` tensor of `dtype`.
pub(crate) fn positions_tensor(p: &[[f64; 3]], dtype: DType, dev: &Device) -> Result<Tensor> {
    let flat: Vec<f64> = p.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (p.len(), 3), dev)?.to_dtype(dtype)
}

pub(crate) fn edge_index(edges: &Edges, n_src: usize, n_dst: usize) -> Result<EdgeIndex> {
    EdgeIndex::new(edges, n_src, n_dst).map_err(|e| candle_core::Error::Msg(e.to_string()))
}

fn pc(e: edf_equivariant::pointcloud::PointCloudError) -> candle_core::Error {
    candle_core::Error::Msg(e.to_string())
}

/// The edge-scalar irreps of all graphs: spherical harmonics `1x0e+1x1e+…` up to `lmax`, with
/// even labels as in the reference (only proper rotations act, so parity labels only select the
/// tensor-product paths).
pub(crate) fn sh_irreps(lmax: usize) -> Irreps {
    let s: Vec<String> = (0..=lmax).map(|l| format!("1x{l}e")).collect();
    s.join("+").parse().expect("valid harmonics irreps")
}

struct Scale {
    rbf: GaussianRadialBasis,
    pool: EquiformerBlock,
    blocks: Vec<EquiformerBlock>,
    /// Up path: the unpooling block from scale `n + 1` into this one (none at the coarsest).
    unpool: Option<EquiformerBlock>,
    /// Up path: graph blocks after unpooling.
    up_blocks: Vec<EquiformerBlock>,
    radius: f64,
    ratio: f64,
}

/// What the down path keeps of scale `n` for the up path.
struct DownScale {
    /// Points of the previous (finer) level and the pooling edges from them to this level.
    prev_pos: Vec<[f64; 3]>,
    pool_edges: Edges,
    pos: Vec<[f64; 3]>,
    graph_edges: Edges,
    features: Tensor,
}

fn swapped(e: &Edges) -> Edges {
    Edges {
        src: e.dst.clone(),
        dst: e.src.clone(),
    }
}

/// The multiscale encoder (see the [module docs](self)).
pub struct MultiscaleEncoder {
    embed: EquivariantLinear,
    scales: Vec<Scale>,
    mid: Vec<EquiformerBlock>,
    proj: Vec<Option<(EquivariantLayerNorm, EquivariantLinear)>>,
    irreps_out: Irreps,
    lmax: usize,
    max_neighbors: usize,
    dtype: DType,
    device: Device,
}

impl MultiscaleEncoder {
    /// Builds the encoder under `vb` (parameters `embed`, `down.{n}.pool`, `down.{n}.layers.{k}`,
    /// `down.{n}.rbf`, `mid.{k}`, `proj.{n}.{norm,lin}`). `cfg` must have been validated.
    pub fn new(
        cfg: &EncoderConfig,
        lmax: usize,
        vb: VarBuilder,
    ) -> std::result::Result<Self, ModelError> {
        let sh = sh_irreps(lmax);
        let input = parse_irreps("encoder.irreps_input", &cfg.irreps_input)?;
        let out = parse_irreps("encoder.irreps_out", &cfg.irreps_out)?;
        let embs = cfg
            .irreps_emb
            .iter()
            .enumerate()
            .map(|(n, s)| parse_irreps(&format!("encoder.irreps_emb[{n}]"), s))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let embed = EquivariantLinear::new(&input, &embs[0], true, vb.pp("embed"))?;
        let radii = cfg.radii();
        let mut scales = Vec::new();
        let mut prev = embs[0].clone();
        for (n, emb) in embs.iter().enumerate() {
            let vs = vb.pp("down").pp(n);
            let fc = cfg.fc_neurons[n].clone();
            let rbf = GaussianRadialBasis::new(
                RadialBasisConfig {
                    num_basis: fc[0],
                    cutoff: 0.99 * radii[n],
                    offset: None,
                    upper_cutoff: true,
                },
                vs.pp("rbf"),
            )?;
            let block = |src: &Irreps, vb: VarBuilder| {
                EquiformerBlock::new(
                    &EquiformerBlockConfig {
                        irreps_src: src.clone(),
                        irreps_dst: Some(src.clone()),
                        irreps_edge: sh.clone(),
                        irreps_emb: emb.clone(),
                        irreps_out: emb.clone(),
                        fc_neurons: fc.clone(),
                        num_heads: cfg.num_heads,
                        mlp_mid_mul: cfg.mlp_mid_mul,
                    },
                    vb,
                )
            };
            let pool = block(&prev, vs.pp("pool"))?;
            let blocks = (1..cfg.n_layers[n])
                .map(|k| block(emb, vs.pp("layers").pp(k - 1)))
                .collect::<Result<Vec<_>>>()?;
            let coarsest = n + 1 == embs.len();
            let (unpool, up_blocks) = if cfg.up_path && !coarsest {
                let vu = vb.pp("up").pp(n);
                let unpool = EquiformerBlock::new(
                    &EquiformerBlockConfig {
                        irreps_src: embs[n + 1].clone(),
                        irreps_dst: Some(emb.clone()),
                        irreps_edge: sh.clone(),
                        irreps_emb: emb.clone(),
                        irreps_out: emb.clone(),
                        fc_neurons: cfg.fc_neurons[n + 1].clone(),
                        num_heads: cfg.num_heads,
                        mlp_mid_mul: cfg.mlp_mid_mul,
                    },
                    vu.pp("unpool"),
                )?;
                let ups = (1..cfg.n_layers[n])
                    .map(|k| block(emb, vu.pp("layers").pp(k - 1)))
                    .collect::<Result<Vec<_>>>()?;
                (Some(unpool), ups)
            } else {
                (None, Vec::new())
            };
            scales.push(Scale {
                rbf,
                pool,
                blocks,
                unpool,
                up_blocks,
                radius: radii[n],
                ratio: cfg.pool_ratio[n],
            });
            prev = emb.clone();
        }
        let last = embs.last().expect("at least one scale");
        let fc_last = cfg.fc_neurons.last().expect("one per scale").clone();
        let mid = (0..cfg.n_layers_midstream)
            .map(|k| {
                EquiformerBlock::new(
                    &EquiformerBlockConfig {
                        irreps_src: last.clone(),
                        irreps_dst: Some(last.clone()),
                        irreps_edge: sh.clone(),
                        irreps_emb: last.clone(),
                        irreps_out: last.clone(),
                        fc_neurons: fc_last.clone(),
                        num_heads: cfg.num_heads,
                        mlp_mid_mul: cfg.mlp_mid_mul,
                    },
                    vb.pp("mid").pp(k),
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let proj = embs
            .iter()
            .enumerate()
            .map(|(n, e)| {
                if *e == out {
                    Ok(None)
                } else {
                    let v = vb.pp("proj").pp(n);
                    Ok(Some((
                        EquivariantLayerNorm::new(e, v.pp("norm"))?,
                        EquivariantLinear::new(e, &out, true, v.pp("lin"))?,
                    )))
                }
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            embed,
            scales,
            mid,
            proj,
            irreps_out: out,
            lmax,
            max_neighbors: cfg.max_neighbors,
            dtype: vb.dtype(),
            device: vb.device().clone(),
        })
    }

    /// Output irreps of every scale.
    pub fn irreps_out(&self) -> &Irreps {
        &self.irreps_out
    }

    /// Number of scales.
    pub fn n_scales(&self) -> usize {
        self.scales.len()
    }

    fn graph(
        &self,
        rbf: &GaussianRadialBasis,
        src: &[[f64; 3]],
        dst: &[[f64; 3]],
        edges: &Edges,
    ) -> Result<EdgeGraph> {
        let index = edge_index(edges, src.len(), dst.len())?;
        let ps = positions_tensor(src, self.dtype, &self.device)?;
        let pd = positions_tensor(dst, self.dtype, &self.device)?;
        let (len, sh) = edge_geometry(&ps, &pd, &index, self.lmax)?;
        let scalars = rbf.forward(&len)?;
        Ok(EdgeGraph {
            index,
            attr: sh,
            scalars,
            logit_bias: None,
            post_weight: None,
        })
    }

    /// Encodes `cloud` (colours are the `3x0e` input); FPS start points come from `rng`.
    /// Returns one featured point set per scale, finest first.
    pub fn forward(&self, cloud: &Cloud, rng: &mut impl Rng) -> Result<Vec<FeaturedPoints>> {
        let colors = positions_tensor(cloud.colors(), self.dtype, &self.device)?;
        let mut f = self.embed.forward(&colors)?;
        let mut pos = cloud.positions().to_vec();
        let mut down: Vec<DownScale> = Vec::new();
        for s in &self.scales {
            let m = fps_count(pos.len(), s.ratio);
            let idx = farthest_point_sampling(&pos, m, rng).map_err(pc)?;
            let new_pos: Vec<[f64; 3]> = idx.iter().map(|&i| pos[i as usize]).collect();
            let mut e =
                radius_bipartite(&pos, &new_pos, s.radius, Some(self.max_neighbors)).map_err(pc)?;
            let keep: Vec<bool> = e
                .src
                .iter()
                .zip(&e.dst)
                .map(|(&a, &b)| idx[b as usize] != a)
                .collect();
            let mut k = keep.iter();
            e.src.retain(|_| *k.next().expect("flag per edge"));
            let mut k = keep.iter();
            e.dst.retain(|_| *k.next().expect("flag per edge"));
            let g = self.graph(&s.rbf, &pos, &new_pos, &e)?;
            let sel = Tensor::from_vec(idx.clone(), idx.len(), &self.device)?;
            let f_dst = f.index_select(&sel, 0)?;
            f = s.pool.forward(&f, Some(&f_dst), &g)?;
            let ge = radius_graph(&new_pos, s.radius, Some(self.max_neighbors)).map_err(pc)?;
            if !s.blocks.is_empty() {
                let g = self.graph(&s.rbf, &new_pos, &new_pos, &ge)?;
                for b in &s.blocks {
                    f = b.forward(&f, Some(&f), &g)?;
                }
            }
            down.push(DownScale {
                prev_pos: std::mem::replace(&mut pos, new_pos.clone()),
                pool_edges: e,
                pos: new_pos,
                graph_edges: ge,
                features: f.clone(),
            });
        }
        let n_s = down.len();
        let mut outs: Vec<Tensor> = down.iter().map(|d| d.features.clone()).collect();
        if !self.mid.is_empty() {
            let s = &self.scales[n_s - 1];
            let d = &down[n_s - 1];
            let g = self.graph(&s.rbf, &d.pos, &d.pos, &d.graph_edges)?;
            for b in &self.mid {
                f = b.forward(&f, Some(&f), &g)?;
            }
            f = ((&f + &d.features)? / 3f64.sqrt())?;
            outs[n_s - 1] = f.clone();
        }
        // Up path, coarsest first: unpool n+1 → n over the swapped pooling edges (the edge
        // vectors reverse, so their odd-l harmonics flip sign), graph blocks over the swapped
        // radius edges, then the skip (f + f_down)/√3.
        for n in (0..n_s.saturating_sub(1)).rev() {
            let s = &self.scales[n];
            let Some(unpool) = &s.unpool else { break };
            let coarse = &down[n + 1];
            let fine = &down[n];
            let g = self.graph(
                &self.scales[n + 1].rbf,
                &coarse.pos,
                &coarse.prev_pos,
                &swapped(&coarse.pool_edges),
            )?;
            f = unpool.forward(&f, Some(&fine.features), &g)?;
            if !s.up_blocks.is_empty() {
                let g = self.graph(&s.rbf, &fine.pos, &fine.pos, &swapped(&fine.graph_edges))?;
                for b in &s.up_blocks {
                    f = b.forward(&f, Some(&f), &g)?;
                }
            }
            f = ((&f + &fine.features)? / 3f64.sqrt())?;
            outs[n] = f.clone();
        }
        down.into_iter()
            .zip(outs)
            .zip(&self.proj)
            .map(|((d, f), p)| {
                let features = match p {
                    Some((norm, lin)) => lin.forward(&norm.forward(&f)?)?,
                    None => f,
                };
                Ok(FeaturedPoints {
                    positions: d.pos,
                    features,
                })
            })
            .collect()
    }
}
