//! Vector-neuron layers (Deng et al., 2021), the SO(3)-equivariant building blocks of the
//! encoder.
//!
//! A vector feature with `C` channels is a tensor `(…, 3, C)`: the xyz axis second to last, the
//! channels last. A rotation `R` acts on the xyz axis, `V ↦ R V`. Every layer here commutes
//! with that action:
//!
//! - [`VnLinear`]: `V ↦ V Wᵀ` mixes channels only (no bias), so `(R V) Wᵀ = R (V Wᵀ)`.
//! - [`vn_leaky_relu`]: with a learned direction `D = V Uᵀ` per channel, keep `V` where
//!   `⟨V, D⟩ ≥ 0`, otherwise remove its component along `D`:
//!   `V − ⟨V, D⟩/(‖D‖² + ε) D`; then mix with the identity by the negative slope `s`:
//!   `s V + (1 − s) · that`. Inner products and norms are rotation invariant, so the map is
//!   equivariant.

use candle_core::{CpuStorage, CustomOp3, D, Layout, Shape, Tensor, bail};
use candle_nn::{Init, VarBuilder};

/// `ε` of the direction normalization (the reference's `EPS`).
pub const VN_EPS: f64 = 1e-6;

/// PyTorch's default `nn.Linear` initialization, `U(−1/√fan_in, 1/√fan_in)`.
pub(crate) fn torch_linear_init(fan_in: usize) -> Init {
    let b = 1.0 / (fan_in as f64).sqrt();
    Init::Uniform { lo: -b, up: b }
}

/// Applies a `(c_out, c_in)` weight to the last axis of `x`: `x Wᵀ`.
pub(crate) fn apply_last(x: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
    let dims = x.dims().to_vec();
    let c_in = *dims.last().expect("rank ≥ 1");
    let rows: usize = dims[..dims.len() - 1].iter().product();
    let y = x.reshape((rows, c_in))?.matmul(&w.t()?)?;
    let mut out = dims;
    *out.last_mut().expect("rank ≥ 1") = w.dim(0)?;
    y.reshape(out)
}

/// A channel-mixing linear map without bias (`VNLinear`); parameter `weight` `(c_out, c_in)`.
#[derive(Clone, Debug)]
pub struct VnLinear {
    weight: Tensor,
}

impl VnLinear {
    /// A layer initialized like `nn.Linear(c_in, c_out, bias=False)`.
    pub fn new(c_in: usize, c_out: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let weight = vb.get_with_hints((c_out, c_in), "weight", torch_linear_init(c_in))?;
        Ok(Self { weight })
    }

    /// A zero-initialized layer (the second layer of a ResNet block in the reference).
    pub fn zeros(c_in: usize, c_out: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let weight = vb.get_with_hints((c_out, c_in), "weight", Init::Const(0.0))?;
        Ok(Self { weight })
    }

    /// `V Wᵀ` on `(…, 3, c_in)`.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        apply_last(x, &self.weight)
    }
}

/// The vector-neuron leaky ReLU of `p` with directions `d` (same shape `(…, 3, C)`).
pub fn vn_leaky_relu(p: &Tensor, d: &Tensor, slope: f64) -> candle_core::Result<Tensor> {
    let vdim = p.rank() - 2;
    let dot = (p * d)?.sum_keepdim(vdim)?;
    let dn = (d.sqr()?.sum_keepdim(vdim)? + VN_EPS)?;
    let proj = (p - d.broadcast_mul(&dot.div(&dn)?)?)?;
    let keep = dot.ge(0.0)?.broadcast_as(p.shape())?;
    let inner = keep.where_cond(p, &proj)?;
    if slope == 0.0 {
        Ok(inner)
    } else {
        (p * slope)? + (inner * (1.0 - slope))?
    }
}

/// `VNLeakyReLU`: directions from the input itself; parameter `map_to_dir.weight`.
#[derive(Clone, Debug)]
pub struct VnLeakyRelu {
    map_to_dir: VnLinear,
    slope: f64,
}

impl VnLeakyRelu {
    /// A layer on `channels` channels with negative slope `slope`.
    pub fn new(channels: usize, slope: f64, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            map_to_dir: VnLinear::new(channels, channels, vb.pp("map_to_dir"))?,
            slope,
        })
    }

    /// Applies the layer.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let d = self.map_to_dir.forward(x)?;
        vn_leaky_relu(x, &d, self.slope)
    }
}

/// `VNLinearLeakyReLU` without batch norm: `p = V W_fᵀ`, `d = V W_dᵀ`, then the leaky ReLU of
/// `p` along `d`; parameters `map_to_feat.weight`, `map_to_dir.weight`.
#[derive(Clone, Debug)]
pub struct VnLinearLeakyRelu {
    map_to_feat: VnLinear,
    map_to_dir: VnLinear,
    slope: f64,
}

impl VnLinearLeakyRelu {
    /// A layer `c_in → c_out`.
    pub fn new(c_in: usize, c_out: usize, slope: f64, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            map_to_feat: VnLinear::new(c_in, c_out, vb.pp("map_to_feat"))?,
            map_to_dir: VnLinear::new(c_in, c_out, vb.pp("map_to_dir"))?,
            slope,
        })
    }

    /// Applies the layer.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let p = self.map_to_feat.forward(x)?;
        let d = self.map_to_dir.forward(x)?;
        vn_leaky_relu(&p, &d, self.slope)
    }

    /// The layer on constant edge features `(N·k, 3, c_in)` (edges grouped by node), averaged
    /// over each node's `k` edges: `(N, 3, c_out)`, the same map as
    /// `forward(x).reshape((N, k, 3, c_out)).mean(1)` in one fused CPU pass (the encoder's
    /// first layer, whose `N·k·3·c_out` intermediate would otherwise dominate a training step).
    /// Gradients flow to the weights only: the input is data, not a parameter.
    pub fn forward_edges_mean(&self, edges: &Tensor, k: usize) -> candle_core::Result<Tensor> {
        let op = EdgeMean {
            k,
            slope: self.slope,
        };
        edges.contiguous()?.apply_op3(
            &self.map_to_feat.weight.contiguous()?,
            &self.map_to_dir.weight.contiguous()?,
            op,
        )
    }
}

/// The fused VN linear + leaky ReLU + mean over edges of [`VnLinearLeakyRelu::forward_edges_mean`].
#[derive(Clone, Copy, Debug)]
struct EdgeMean {
    k: usize,
    slope: f64,
}

/// A contiguous CPU storage as `f64`s.
fn host_f64(s: &CpuStorage, l: &Layout) -> candle_core::Result<Vec<f64>> {
    let Some((a, b)) = l.contiguous_offsets() else {
        bail!("edge layer: non-contiguous input");
    };
    Ok(match s {
        CpuStorage::F32(v) => v[a..b].iter().map(|&x| f64::from(x)).collect(),
        CpuStorage::F64(v) => v[a..b].to_vec(),
        _ => bail!("edge layer: only f32 and f64"),
    })
}

impl EdgeMean {
    /// `(p, d)` of edge features `f` (3 × c_in, xyz-major) for channel `ch`.
    fn pd(f: &[f64], wf: &[f64], wd: &[f64], ch: usize, c_in: usize) -> ([f64; 3], [f64; 3]) {
        let mut p = [0.0; 3];
        let mut d = [0.0; 3];
        for a in 0..3 {
            for m in 0..c_in {
                p[a] += wf[ch * c_in + m] * f[a * c_in + m];
                d[a] += wd[ch * c_in + m] * f[a * c_in + m];
            }
        }
        (p, d)
    }

    fn dims(&self, le: &Layout, lw: &Layout) -> candle_core::Result<(usize, usize, usize, usize)> {
        let (e, three, c_in) = le.shape().dims3()?;
        let (c_out, c_in2) = lw.shape().dims2()?;
        if three != 3 || c_in != c_in2 || self.k == 0 || e % self.k != 0 {
            bail!(
                "edge layer: bad shapes {:?} {:?} (k = {})",
                le.shape(),
                lw.shape(),
                self.k
            );
        }
        Ok((e / self.k, c_in, c_out, e))
    }
}

impl CustomOp3 for EdgeMean {
    fn name(&self) -> &'static str {
        "se3dif-vn-edge-mean"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (n, c_in, c_out, e) = self.dims(l1, l2)?;
        if l3.shape() != l2.shape() {
            bail!("edge layer: weight shapes differ");
        }
        let feat = host_f64(s1, l1)?;
        let wf = host_f64(s2, l2)?;
        let wd = host_f64(s3, l3)?;
        let inv_k = 1.0 / self.k as f64;
        let s = self.slope;
        let mut out = vec![0.0f64; n * 3 * c_out];
        for edge in 0..e {
            let node = edge / self.k;
            let f = &feat[edge * 3 * c_in..(edge + 1) * 3 * c_in];
            for ch in 0..c_out {
                let (p, d) = Self::pd(f, &wf, &wd, ch, c_in);
                let dot = p[0] * d[0] + p[1] * d[1] + p[2] * d[2];
                let r = if dot >= 0.0 {
                    0.0
                } else {
                    dot / (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + VN_EPS)
                };
                for a in 0..3 {
                    let inner = p[a] - r * d[a];
                    out[(node * 3 + a) * c_out + ch] += (s * p[a] + (1.0 - s) * inner) * inv_k;
                }
            }
        }
        let storage = match s1 {
            CpuStorage::F32(_) => CpuStorage::F32(out.iter().map(|&v| v as f32).collect()),
            _ => CpuStorage::F64(out),
        };
        Ok((storage, Shape::from((n, 3, c_out))))
    }

    #[allow(clippy::type_complexity)]
    fn bwd(
        &self,
        edges: &Tensor,
        wf_t: &Tensor,
        wd_t: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let flat = |t: &Tensor| -> candle_core::Result<Vec<f64>> {
            t.to_dtype(candle_core::DType::F64)?
                .flatten_all()?
                .to_vec1::<f64>()
        };
        let (e, _, c_in) = edges.dims3()?;
        let (c_out, _) = wf_t.dims2()?;
        let feat = flat(edges)?;
        let wf = flat(wf_t)?;
        let wd = flat(wd_t)?;
        let g_out = flat(grad)?;
        let inv_k = 1.0 / self.k as f64;
        let s = self.slope;
        let mut gwf = vec![0.0f64; c_out * c_in];
        let mut gwd = vec![0.0f64; c_out * c_in];
        for edge in 0..e {
            let node = edge / self.k;
            let f = &feat[edge * 3 * c_in..(edge + 1) * 3 * c_in];
            for ch in 0..c_out {
                let (p, d) = Self::pd(f, &wf, &wd, ch, c_in);
                let g: [f64; 3] =
                    std::array::from_fn(|a| g_out[(node * 3 + a) * c_out + ch] * inv_k);
                let dot = p[0] * d[0] + p[1] * d[1] + p[2] * d[2];
                let (dp, dd) = if dot >= 0.0 {
                    (g, [0.0; 3])
                } else {
                    // inner = p − r d, r = (p·d)/q, q = ‖d‖² + ε.
                    let q = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + VN_EPS;
                    let r = dot / q;
                    let gd = g[0] * d[0] + g[1] * d[1] + g[2] * d[2];
                    let dp_in: [f64; 3] = std::array::from_fn(|a| g[a] - d[a] * gd / q);
                    let dd_in: [f64; 3] = std::array::from_fn(|b| {
                        -gd * p[b] / q - r * g[b] + 2.0 * r * gd * d[b] / q
                    });
                    (
                        std::array::from_fn(|a| s * g[a] + (1.0 - s) * dp_in[a]),
                        dd_in.map(|v| (1.0 - s) * v),
                    )
                };
                for m in 0..c_in {
                    let mut a_f = 0.0;
                    let mut a_d = 0.0;
                    for a in 0..3 {
                        a_f += dp[a] * f[a * c_in + m];
                        a_d += dd[a] * f[a * c_in + m];
                    }
                    gwf[ch * c_in + m] += a_f;
                    gwd[ch * c_in + m] += a_d;
                }
            }
        }
        let dt = wf_t.dtype();
        let dev = wf_t.device();
        let gwf = Tensor::from_vec(gwf, (c_out, c_in), dev)?.to_dtype(dt)?;
        let gwd = Tensor::from_vec(gwd, (c_out, c_in), dev)?.to_dtype(dt)?;
        Ok((None, Some(gwf), Some(gwd)))
    }
}

/// `VNResnetBlockFC(size_in, size_out)`: `x_s + fc_1(actvn_1(fc_0(actvn_0(x))))` with hidden
/// width `min(size_in, size_out)`, slopes 0.2, `fc_1` zero-initialized and a linear shortcut
/// when the sizes differ.
#[derive(Clone, Debug)]
pub struct VnResnetBlock {
    actvn_0: VnLeakyRelu,
    fc_0: VnLinear,
    actvn_1: VnLeakyRelu,
    fc_1: VnLinear,
    shortcut: Option<VnLinear>,
}

impl VnResnetBlock {
    /// A block `size_in → size_out`.
    pub fn new(size_in: usize, size_out: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let h = size_in.min(size_out);
        Ok(Self {
            actvn_0: VnLeakyRelu::new(size_in, 0.2, vb.pp("actvn_0"))?,
            fc_0: VnLinear::new(size_in, h, vb.pp("fc_0"))?,
            actvn_1: VnLeakyRelu::new(h, 0.2, vb.pp("actvn_1"))?,
            fc_1: VnLinear::zeros(h, size_out, vb.pp("fc_1"))?,
            shortcut: if size_in == size_out {
                None
            } else {
                Some(VnLinear::new(size_in, size_out, vb.pp("shortcut"))?)
            },
        })
    }

    /// Applies the block.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let net = self.fc_0.forward(&self.actvn_0.forward(x)?)?;
        let dx = self.fc_1.forward(&self.actvn_1.forward(&net)?)?;
        let xs = match &self.shortcut {
            Some(s) => s.forward(x)?,
            None => x.clone(),
        };
        xs + dx
    }
}

/// Mean over axis `axis` of `x`, broadcast back and concatenated on the channel axis:
/// `[V, mean(V)]` (the reference's pooled skip between blocks).
pub(crate) fn cat_pooled(x: &Tensor, axis: usize) -> candle_core::Result<Tensor> {
    let pooled = x.mean_keepdim(axis)?.broadcast_as(x.shape())?;
    Tensor::cat(&[x, &pooled], D::Minus1)
}
