//! The multiscale equivariant point-cloud encoder (method.md §3.3, down path and midstream of
//! `unet_feature_extractor.py`).
//!
//! Scale `n`: farthest point sampling keeps `⌈pool_ratio[n]·N⌉` of the current points; one
//! Equiformer block pools the old features onto the kept points over the bipartite radius graph
//! (old → new within `r_n`, self edges removed, destination features = the kept points' old
//! features), then `n_layers[n] − 1` blocks run on the radius graph of the kept points. After the
//! coarsest scale, `n_layers_midstream` blocks run on its graph followed by the skip
//! `(f + f_down)/√3`. Every scale is projected (layer norm + linear) to `irreps_out` when its
//! embedding irreps differ, giving one featured point set per scale.
//!
//! **Not implemented yet:** the U-Net's up path (coarse-to-fine blocks reusing the swapped
//! down-path edges with parity-flipped harmonics and `1/√3` skips). Each scale's output is its
//! down-path feature (the coarsest one after the midstream), so fine scales see no coarse
//! context. The block is the tensor-field Equiformer block with its pre-norms applied; the
//! reference's U-Net block discards them (§11 item 10).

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
    radius: f64,
    ratio: f64,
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
            scales.push(Scale {
                rbf,
                pool,
                blocks,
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
        let mut outs: Vec<(Vec<[f64; 3]>, Tensor)> = Vec::new();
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
            let sel: Vec<u32> = idx.clone();
            let sel = Tensor::from_vec(sel, idx.len(), &self.device)?;
            let f_dst = f.index_select(&sel, 0)?;
            f = s.pool.forward(&f, Some(&f_dst), &g)?;
            pos = new_pos;
            if !s.blocks.is_empty() {
                let e = radius_graph(&pos, s.radius, Some(self.max_neighbors)).map_err(pc)?;
                let g = self.graph(&s.rbf, &pos, &pos, &e)?;
                for b in &s.blocks {
                    f = b.forward(&f, Some(&f), &g)?;
                }
            }
            outs.push((pos.clone(), f.clone()));
        }
        if !self.mid.is_empty() {
            let s = self.scales.last().expect("at least one scale");
            let e = radius_graph(&pos, s.radius, Some(self.max_neighbors)).map_err(pc)?;
            let g = self.graph(&s.rbf, &pos, &pos, &e)?;
            let f_down = f.clone();
            for b in &self.mid {
                f = b.forward(&f, Some(&f), &g)?;
            }
            let f = ((f + f_down)? / 3f64.sqrt())?;
            outs.last_mut().expect("at least one scale").1 = f;
        }
        outs.into_iter()
            .zip(&self.proj)
            .map(|((positions, f), p)| {
                let features = match p {
                    Some((norm, lin)) => lin.forward(&norm.forward(&f)?)?,
                    None => f,
                };
                Ok(FeaturedPoints {
                    positions,
                    features,
                })
            })
            .collect()
    }
}
