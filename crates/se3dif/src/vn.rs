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

use candle_core::{D, Tensor};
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
