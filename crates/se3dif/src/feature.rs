//! The DeepSDF-style feature network `ψ(x, t, z)` and the energy head, with a hand-written
//! reverse pass for the gradient of the energy with respect to the query points.
//!
//! # Feature network
//!
//! With `e_x = SiLU(W_x x + b_x)`, `e_t = SiLU(W_t γ(t) + b_t)` and the Gaussian-Fourier
//! features `γ(t) = [sin 2πtω, cos 2πtω]` (fixed `ω ~ N(0, 30²)`), the input is
//! `h₀ = [z, e_x + e_t, x]` (width `D₀`). Hidden layers `l = 0 … L−1`:
//! `h_{l+1} = ReLU(W_l ĥ_l + b_l)` (then dropout), where `ĥ_l = [h_l, h₀]` at `l = latent_in`
//! (the layer before it outputs `H − D₀`) and `ĥ_l = h_l` otherwise. Hidden weights are weight
//! normalized, `W = g · V/‖V‖_row`. The output `ψ = tanh(W_L h_L + b_L)` has `out_dim`
//! channels; channel 0 is the SDF.
//!
//! # Energy head
//!
//! `E = w₂ · ReLU(LN(W₁ [ψ(x₁), …, ψ(x_Q)] + b₁)) + b₂`.
//!
//! # Why a hand-written reverse pass
//!
//! The denoising loss needs `∂E/∂x_j` as a differentiable function of the parameters (the
//! reference uses `autograd.grad(..., create_graph=True)`). candle detaches the gradients its
//! `backward` returns, so [`FeatureNet::backward_points`] and [`EnergyHead::backward_input`]
//! write the reverse pass of these two networks out in ordinary tensor ops: their result is
//! the exact gradient (tests compare it with candle's own backward) and candle can
//! differentiate it with respect to the parameters.

use candle_core::{D, DType, Tensor};
use candle_nn::{Init, VarBuilder};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::config::FeatureNetConfig;
use crate::vn::torch_linear_init;

/// `y = x Wᵀ + b` with PyTorch's default initialization, optionally weight normalized.
#[derive(Clone, Debug)]
struct Dense {
    v: Tensor,
    /// Row gains of the weight norm (`None`: `v` is the weight).
    g: Option<Tensor>,
    b: Tensor,
}

impl Dense {
    fn new(
        c_in: usize,
        c_out: usize,
        weight_norm: bool,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        let init = torch_linear_init(c_in);
        let (v, g) = if weight_norm {
            // PyTorch sets g = ‖v‖ at initialization; the expected row norm of
            // U(−1/√n, 1/√n)ⁿ is 1/√3, which we use so that init stays name-seeded.
            let v = vb.get_with_hints((c_out, c_in), "weight_v", init)?;
            let g = vb.get_with_hints((c_out, 1), "weight_g", Init::Const(1.0 / 3f64.sqrt()))?;
            (v, Some(g))
        } else {
            (vb.get_with_hints((c_out, c_in), "weight", init)?, None)
        };
        let b = vb.get_with_hints(c_out, "bias", init)?;
        Ok(Self { v, g, b })
    }

    /// The effective weight `(c_out, c_in)`.
    fn weight(&self) -> candle_core::Result<Tensor> {
        match &self.g {
            None => Ok(self.v.clone()),
            Some(g) => {
                let norm = self.v.sqr()?.sum_keepdim(1)?.sqrt()?;
                self.v.broadcast_mul(&g.div(&norm)?)
            }
        }
    }

    fn forward_with(&self, x: &Tensor, w: &Tensor) -> candle_core::Result<Tensor> {
        x.matmul(&w.t()?)?.broadcast_add(&self.b)
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_with(x, &self.weight()?)
    }
}

/// The logistic function `1/(1 + e^{−a})`.
fn sigmoid(a: &Tensor) -> candle_core::Result<Tensor> {
    (a.neg()?.exp()? + 1.0)?.recip()
}

/// `d SiLU(a)/da = σ(a)(1 + a(1 − σ(a)))`.
fn silu_grad(a: &Tensor) -> candle_core::Result<Tensor> {
    let s = sigmoid(a)?;
    let one_minus = s.affine(-1.0, 1.0)?;
    s.mul(&(a.mul(&one_minus)? + 1.0)?)
}

/// Bernoulli keep-masks scaled by `1/(1 − p)` (inverted dropout), shape `(rows, cols)`.
fn dropout_mask(
    rng: &mut ChaCha8Rng,
    p: f64,
    rows: usize,
    cols: usize,
    like: &Tensor,
) -> candle_core::Result<Tensor> {
    let keep = 1.0 / (1.0 - p);
    let v: Vec<f64> = (0..rows * cols)
        .map(|_| if rng.random::<f64>() < p { 0.0 } else { keep })
        .collect();
    Tensor::from_vec(v, (rows, cols), like.device())?.to_dtype(like.dtype())
}

/// What the reverse pass of [`FeatureNet`] needs from the forward pass.
pub(crate) struct FeatureTrace {
    a_x: Tensor,
    weights: Vec<Tensor>,
    /// `∂h_{l+1}/∂a_l` per hidden layer: the ReLU mask times the dropout mask.
    masks: Vec<Tensor>,
    /// The network output `ψ`.
    pub out: Tensor,
}

/// The time-and-latent conditioned feature network. Parameter names: `time_embed.fourier.freq`
/// (fixed), `time_embed.linear.{weight,bias}`, `x_embed.{weight,bias}`,
/// `lin{l}.{weight_v,weight_g,bias}` (hidden) and `lin{L}.{weight,bias}` (output).
#[derive(Clone, Debug)]
pub struct FeatureNet {
    cfg: FeatureNetConfig,
    latent_dim: usize,
    freq: Tensor,
    time_linear: Dense,
    x_embed: Dense,
    lins: Vec<Dense>,
}

impl FeatureNet {
    /// Builds (or loads) the network for a latent of `latent_dim` numbers.
    pub fn new(
        cfg: &FeatureNetConfig,
        latent_dim: usize,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        let e = cfg.embed_dim;
        let d0 = latent_dim + e + 3;
        let h = cfg.hidden;
        let freq = vb.pp("time_embed").pp("fourier").get_with_hints(
            (1, e / 2),
            "freq",
            Init::Randn {
                mean: 0.0,
                stdev: cfg.fourier_scale,
            },
        )?;
        let time_linear = Dense::new(e, e, false, vb.pp("time_embed").pp("linear"))?;
        let x_embed = Dense::new(3, e, false, vb.pp("x_embed"))?;
        let mut lins = Vec::with_capacity(cfg.layers + 1);
        for l in 0..=cfg.layers {
            let c_in = if l == 0 { d0 } else { h };
            let c_out = if l + 1 == cfg.latent_in {
                h - d0
            } else if l == cfg.layers {
                cfg.out_dim
            } else {
                h
            };
            let wn = cfg.weight_norm && l < cfg.layers;
            lins.push(Dense::new(c_in, c_out, wn, vb.pp(format!("lin{l}")))?);
        }
        Ok(Self {
            cfg: cfg.clone(),
            latent_dim,
            freq,
            time_linear,
            x_embed,
            lins,
        })
    }

    /// The time embedding `e_t = SiLU(W_t γ(t) + b_t)`, `(B) → (B, embed_dim)`.
    pub fn time_embedding(&self, t: &Tensor) -> candle_core::Result<Tensor> {
        let proj = t
            .unsqueeze(1)?
            .broadcast_mul(&self.freq)?
            .affine(2.0 * std::f64::consts::PI, 0.0)?;
        let g = Tensor::cat(&[&proj.sin()?, &proj.cos()?], D::Minus1)?;
        self.time_linear.forward(&g)?.silu()
    }

    /// The forward pass on `M` rows: points `x (M, 3)`, time embeddings `e_t (M, E)` and
    /// latents `z (M, latent_dim)`. `dropout`: the generator of the training-time masks, or
    /// `None` (evaluation).
    pub(crate) fn forward_trace(
        &self,
        x: &Tensor,
        e_t: &Tensor,
        z: &Tensor,
        mut dropout: Option<&mut ChaCha8Rng>,
    ) -> candle_core::Result<FeatureTrace> {
        let m = x.dim(0)?;
        let z = match dropout.as_deref_mut() {
            Some(rng) if self.cfg.latent_dropout > 0.0 => {
                let mask = dropout_mask(rng, self.cfg.latent_dropout, m, self.latent_dim, z)?;
                z.broadcast_mul(&mask)?
            }
            _ => z.clone(),
        };
        let wx = self.x_embed.weight()?;
        let a_x = self.x_embed.forward_with(x, &wx)?;
        let xyz = (a_x.silu()? + e_t)?;
        let x0 = Tensor::cat(&[&z, &xyz, x], 1)?;
        let mut h = x0.clone();
        let mut weights = Vec::with_capacity(self.lins.len());
        let mut masks = Vec::with_capacity(self.cfg.layers);
        let mut out = None;
        for (l, lin) in self.lins.iter().enumerate() {
            if l == self.cfg.latent_in {
                h = Tensor::cat(&[&h, &x0], 1)?;
            }
            let w = lin.weight()?;
            let a = lin.forward_with(&h, &w)?;
            weights.push(w);
            if l < self.cfg.layers {
                let mut mask = a.gt(0.0)?.to_dtype(a.dtype())?;
                if let Some(rng) = dropout.as_deref_mut()
                    && self.cfg.dropout > 0.0
                {
                    let cols = a.dim(1)?;
                    mask = mask.mul(&dropout_mask(rng, self.cfg.dropout, m, cols, &a)?)?;
                }
                h = a.mul(&mask)?;
                masks.push(mask);
            } else {
                out = Some(a.tanh()?);
            }
        }
        weights.insert(0, wx);
        Ok(FeatureTrace {
            a_x,
            weights,
            masks,
            out: out.expect("the output layer ran"),
        })
    }

    /// The reverse pass: `∂(Σ g_out ⊙ ψ)/∂x`, `(M, 3)`, in differentiable tensor ops.
    pub(crate) fn backward_points(
        &self,
        tr: &FeatureTrace,
        g_out: &Tensor,
    ) -> candle_core::Result<Tensor> {
        let d0 = self.latent_dim + self.cfg.embed_dim + 3;
        let h = self.cfg.hidden;
        // 1 − ψ² is the derivative of the output tanh.
        let mut g_a = g_out.mul(&tr.out.sqr()?.affine(-1.0, 1.0)?)?;
        let mut g_x0: Option<Tensor> = None;
        let add = |acc: Option<Tensor>, t: Tensor| -> candle_core::Result<Option<Tensor>> {
            Ok(Some(match acc {
                None => t,
                Some(a) => (a + t)?,
            }))
        };
        for l in (0..self.lins.len()).rev() {
            let g_in = g_a.matmul(&tr.weights[l + 1])?;
            let g_prev = if l == self.cfg.latent_in {
                g_x0 = add(g_x0, g_in.narrow(1, h - d0, d0)?)?;
                g_in.narrow(1, 0, h - d0)?
            } else {
                g_in
            };
            if l == 0 {
                g_x0 = add(g_x0, g_prev)?;
                break;
            }
            g_a = g_prev.mul(&tr.masks[l - 1])?;
        }
        let g_x0 = g_x0.expect("layer 0 ran");
        let e = self.cfg.embed_dim;
        let g_xyz = g_x0.narrow(1, self.latent_dim, e)?;
        let g_direct = g_x0.narrow(1, self.latent_dim + e, 3)?;
        let g_embed = g_xyz.mul(&silu_grad(&tr.a_x)?)?.matmul(&tr.weights[0])?;
        g_direct + g_embed
    }

    /// The forward pass only, `(M, out_dim)`.
    pub fn forward(
        &self,
        x: &Tensor,
        e_t: &Tensor,
        z: &Tensor,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> candle_core::Result<Tensor> {
        Ok(self.forward_trace(x, e_t, z, dropout)?.out)
    }

    /// The data type of the parameters.
    pub fn dtype(&self) -> DType {
        self.freq.dtype()
    }
}

/// What the reverse pass of [`EnergyHead`] needs.
pub(crate) struct HeadTrace {
    normalized: Tensor,
    inv_std: Tensor,
    relu_mask: Tensor,
    w1: Tensor,
}

/// The energy head. Parameter names: `lin0.{weight,bias}`, `norm.{weight,bias}`,
/// `lin1.{weight,bias}`.
#[derive(Clone, Debug)]
pub struct EnergyHead {
    lin0: Dense,
    norm_w: Tensor,
    norm_b: Tensor,
    lin1: Dense,
}

/// LayerNorm's `ε` (PyTorch's default).
pub const LAYER_NORM_EPS: f64 = 1e-5;

impl EnergyHead {
    /// A head on `input` numbers with `hidden` units.
    pub fn new(input: usize, hidden: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            lin0: Dense::new(input, hidden, false, vb.pp("lin0"))?,
            norm_w: vb
                .pp("norm")
                .get_with_hints(hidden, "weight", Init::Const(1.0))?,
            norm_b: vb
                .pp("norm")
                .get_with_hints(hidden, "bias", Init::Const(0.0))?,
            lin1: Dense::new(hidden, 1, false, vb.pp("lin1"))?,
        })
    }

    /// Energies `(B)` of flattened features `u (B, input)`.
    pub(crate) fn forward_trace(&self, u: &Tensor) -> candle_core::Result<(Tensor, HeadTrace)> {
        let a = self.lin0.forward(u)?;
        let mu = a.mean_keepdim(1)?;
        let xc = a.broadcast_sub(&mu)?;
        let var = xc.sqr()?.mean_keepdim(1)?;
        let inv_std = (var + LAYER_NORM_EPS)?.sqrt()?.recip()?;
        let normalized = xc.broadcast_mul(&inv_std)?;
        let y = normalized
            .broadcast_mul(&self.norm_w)?
            .broadcast_add(&self.norm_b)?;
        let relu_mask = y.gt(0.0)?.to_dtype(y.dtype())?;
        let r = y.mul(&relu_mask)?;
        let w1 = self.lin1.weight()?;
        let e = self.lin1.forward_with(&r, &w1)?.squeeze(1)?;
        Ok((
            e,
            HeadTrace {
                normalized,
                inv_std,
                relu_mask,
                w1,
            },
        ))
    }

    /// `∂(Σ_b E_b)/∂u`, `(B, input)`, in differentiable tensor ops.
    pub(crate) fn backward_input(&self, tr: &HeadTrace) -> candle_core::Result<Tensor> {
        let g_y = tr.relu_mask.broadcast_mul(&tr.w1)?;
        let g_n = g_y.broadcast_mul(&self.norm_w)?;
        let m1 = g_n.mean_keepdim(1)?;
        let m2 = g_n.mul(&tr.normalized)?.mean_keepdim(1)?;
        let g_a = g_n
            .broadcast_sub(&m1)?
            .sub(&tr.normalized.broadcast_mul(&m2)?)?
            .broadcast_mul(&tr.inv_std)?;
        g_a.matmul(&self.lin0.weight()?)
    }
}
