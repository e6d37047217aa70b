//! The VN-ResNet-PointNet encoder (the reference's `VNN_ResnetPointnet`), SO(3)-equivariant.
//!
//! Input: a cloud `{x_i}` in internal units, already centred (the encoder is not translation
//! invariant: its graph features contain `x_i`). Steps:
//!
//! 1. kNN graph (`k` nearest, the point itself included). Per edge `(i, j)` three vectors,
//!    `[x_j − x_i, x_i, x_j × x_i]` (`get_graph_feature_cross`).
//! 2. `conv_pos` (VN linear + VN ReLU, `3 → conv_channels`), mean over the `k` edges.
//! 3. `fc_pos` (`→ 2·hidden`), then `blocks` VN ResNet blocks `2·hidden → hidden`, each but
//!    the first fed `[V, mean_points(V)]`.
//! 4. Mean over points, VN ReLU, `fc_c` (`hidden → latent_channels`).
//!
//! Output: `latent_channels` vectors, flattened channel-major (`index = 3·c + axis`) as the
//! reference's `reshape(B, -1)` of `(B, C, 3)`. Rotating the input by `R` rotates every latent
//! vector by `R` (the cross product of rotated vectors is the rotated cross product).

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;

use crate::config::EncoderConfig;
use crate::error::{Result, Se3DifError};
use crate::vn::{VnLeakyRelu, VnLinear, VnLinearLeakyRelu, VnResnetBlock, cat_pooled};

/// Indices of the `k` nearest neighbours of every point (itself included, ties broken by
/// index), `N·k` entries row-major. `k` is capped at `N`.
pub fn knn(points: &[[f64; 3]], k: usize) -> Vec<usize> {
    let n = points.len();
    let k = k.min(n);
    let mut out = Vec::with_capacity(n * k);
    let mut d: Vec<(f64, usize)> = Vec::with_capacity(n);
    for p in points {
        d.clear();
        d.extend(points.iter().enumerate().map(|(j, q)| {
            let dx = q[0] - p[0];
            let dy = q[1] - p[1];
            let dz = q[2] - p[2];
            (dx * dx + dy * dy + dz * dz, j)
        }));
        let cmp = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if k < n {
            d.select_nth_unstable_by(k - 1, cmp);
        }
        let head = &mut d[..k];
        head.sort_by(cmp);
        out.extend(head.iter().map(|e| e.1));
    }
    out
}

/// The per-edge graph features `(N·k, 3, 3)`: axis 1 xyz, axis 2 the channels
/// `[x_j − x_i, x_i, x_j × x_i]`.
pub fn graph_features(points: &[[f64; 3]], k: usize, dtype: DType, dev: &Device) -> Result<Tensor> {
    let n = points.len();
    let idx = knn(points, k);
    let k = k.min(n);
    let mut v = Vec::with_capacity(n * k * 9);
    for i in 0..n {
        let x = points[i];
        for m in 0..k {
            let y = points[idx[i * k + m]];
            let c = [
                y[1] * x[2] - y[2] * x[1],
                y[2] * x[0] - y[0] * x[2],
                y[0] * x[1] - y[1] * x[0],
            ];
            for a in 0..3 {
                v.push(y[a] - x[a]);
                v.push(x[a]);
                v.push(c[a]);
            }
        }
    }
    Ok(Tensor::from_vec(v, (n * k, 3, 3), dev)?.to_dtype(dtype)?)
}

/// The encoder. Parameter names: `conv_pos.*`, `fc_pos.weight`, `block_{i}.*`, `actvn_c.*`,
/// `fc_c.weight`.
#[derive(Clone, Debug)]
pub struct VnPointNet {
    cfg: EncoderConfig,
    conv_pos: VnLinearLeakyRelu,
    fc_pos: VnLinear,
    blocks: Vec<VnResnetBlock>,
    actvn_c: VnLeakyRelu,
    fc_c: VnLinear,
}

impl VnPointNet {
    /// Builds (or loads) the encoder under `vb`.
    pub fn new(cfg: &EncoderConfig, vb: VarBuilder) -> Result<Self> {
        let h = cfg.hidden;
        let blocks = (0..cfg.blocks)
            .map(|i| VnResnetBlock::new(2 * h, h, vb.pp(format!("block_{i}"))))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self {
            cfg: cfg.clone(),
            conv_pos: VnLinearLeakyRelu::new(3, cfg.conv_channels, 0.0, vb.pp("conv_pos"))?,
            fc_pos: VnLinear::new(cfg.conv_channels, 2 * h, vb.pp("fc_pos"))?,
            blocks,
            actvn_c: VnLeakyRelu::new(h, 0.0, vb.pp("actvn_c"))?,
            fc_c: VnLinear::new(h, cfg.latent_channels, vb.pp("fc_c"))?,
        })
    }

    /// The latent vectors `(latent_channels, 3)` of a centred cloud in internal units.
    pub fn forward_vectors(
        &self,
        points: &[[f64; 3]],
        dtype: DType,
        dev: &Device,
    ) -> Result<Tensor> {
        if points.is_empty() {
            return Err(Se3DifError::Input("the encoder got an empty cloud".into()));
        }
        if points.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Se3DifError::Input(
                "the cloud has a non-finite coordinate".into(),
            ));
        }
        let n = points.len();
        let k = self.cfg.k.min(n);
        let feat = graph_features(points, k, dtype, dev)?;
        let net = self.conv_pos.forward_edges_mean(&feat, k)?;
        let mut net = self.fc_pos.forward(&net)?;
        for (i, b) in self.blocks.iter().enumerate() {
            if i > 0 {
                net = cat_pooled(&net, 0)?;
            }
            net = b.forward(&net)?;
        }
        let pooled = net.mean(0)?; // (3, hidden)
        let c = self.fc_c.forward(&self.actvn_c.forward(&pooled)?)?; // (3, latent_channels)
        Ok(c.t()?.contiguous()?)
    }

    /// The flattened latent `(1, 3·latent_channels)`.
    pub fn forward(&self, points: &[[f64; 3]], dtype: DType, dev: &Device) -> Result<Tensor> {
        Ok(self
            .forward_vectors(points, dtype, dev)?
            .flatten_all()?
            .unsqueeze(0)?)
    }
}
