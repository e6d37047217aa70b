//! Scalar edge and time encodings: the Gaussian radial basis with finite cutoff, sinusoidal
//! embeddings, the radial MLP that turns them into per-edge tensor-product weights, and the time
//! embedding (docs/METHOD.md §3.3–3.4).

use candle_core::{D, DType, Result, Tensor, bail};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

use super::inference::{fast_path, from_vec, param, to_vec};
use super::kernels::Real;
use super::kernels::mlp::{MlpSpec, fused_mlp};
use super::kernels::rbf::{RbfSpec, fused_rbf};
#[cfg(target_arch = "x86_64")]
use super::kernels::{has_avx2, rows_times_w};
use super::linear::ScalarLinear;
use std::sync::Arc;

/// Configuration of [`GaussianRadialBasis`].
#[derive(Debug, Clone, PartialEq)]
pub struct RadialBasisConfig {
    /// Number of basis functions `K`.
    pub num_basis: usize,
    /// Cutoff radius `c` (same unit as the distances).
    pub cutoff: f64,
    /// Offset `o` subtracted before normalizing; `None` means `0.01·c` (keeps weights of
    /// near-zero-length edges small, where harmonics gradients blow up).
    pub offset: Option<f64>,
    /// Also taper the top of the range (0.8 → 1.0 of the normalized distance). The reference
    /// calls this flag `infinite`; without it only the bottom of the range is tapered.
    pub upper_cutoff: bool,
}

/// Diffusion-EDFs' `GaussianRadialBasisLayerFiniteCutoff`: with `x = (d − o)/(c − o)`,
/// `φ_k(d) = √K · 4σ(θ_k) · exp(−½((x − μ_k)/s_k)²) · taper(x)`, where `s_k = softplus(ρ_k) + 1e-5`.
/// Parameters (shape `(1, K)`): `mean` (init linspace inside (0, 1)), `std_logit` (init so
/// `s = 2/K`), `weight_logit` (init so `4σ = 1`). The taper is `1 − p((1 − x − 0.8)/0.2)` at the
/// bottom and, with `upper_cutoff`, `1 − p((x − 0.8)/0.2)` at the top, `p(s) = 4s³ − 3s⁴` on
/// `[0, 1]` (clamped).
#[derive(Debug, Clone)]
pub struct GaussianRadialBasis {
    cfg: RadialBasisConfig,
    spec: Arc<RbfSpec>,
    mean: Tensor,
    std_logit: Tensor,
    weight_logit: Tensor,
}

fn soft_step(y: &Tensor) -> Result<Tensor> {
    let s = y.clamp(0.0, 1.0)?;
    let s3 = s.powf(3.0)?;
    (s3.clone() * 4.0)? - (s3 * s)? * 3.0
}

/// `1 − p((x − thr)/(1 − thr))`: 1 below `thr`, 0 above 1.
fn soft_cutoff(x: &Tensor, thr: f64) -> Result<Tensor> {
    soft_step(&((x - thr)? / (1.0 - thr))?)?.affine(-1.0, 1.0)
}

impl GaussianRadialBasis {
    /// Builds the layer under `vb`.
    pub fn new(cfg: RadialBasisConfig, vb: VarBuilder) -> Result<Self> {
        let k = cfg.num_basis;
        if k == 0 || !cfg.cutoff.is_finite() || cfg.cutoff <= 0.0 {
            bail!("GaussianRadialBasis: need num_basis > 0 and cutoff > 0, got {cfg:?}");
        }
        // Means start on a linspace inside (0, 1); a loaded checkpoint keeps its values.
        let fresh = !vb.contains_tensor("mean");
        let mean = vb.get_with_hints((1, k), "mean", Init::Const(0.0))?;
        if fresh {
            let v: Vec<f64> = (1..=k).map(|i| i as f64 / (k + 1) as f64).collect();
            let init = Tensor::from_vec(v, (1, k), vb.device())?.to_dtype(vb.dtype())?;
            // The parameter shares storage with its Var: write the initial values in place.
            mean.slice_set(&init, 0, 0)?;
        }
        let std0 = 2.0 / k as f64;
        let std_logit =
            vb.get_with_hints((1, k), "std_logit", Init::Const((std0.exp() - 1.0).ln()))?;
        let weight_logit =
            vb.get_with_hints((1, k), "weight_logit", Init::Const(-(3.0f64).ln()))?;
        Ok(Self {
            spec: Arc::new(RbfSpec {
                k,
                cutoff: cfg.cutoff,
                offset: cfg.offset.unwrap_or(0.01 * cfg.cutoff),
                upper: cfg.upper_cutoff,
            }),
            cfg,
            mean,
            std_logit,
            weight_logit,
        })
    }

    /// Output width `K`.
    pub fn dim(&self) -> usize {
        self.cfg.num_basis
    }

    /// Encodes distances `(E,)` into `(E, K)`: one fused custom op with a hand-written backward
    /// on the CPU (`kernels::rbf`), composed candle ops elsewhere.
    pub fn forward(&self, dist: &Tensor) -> Result<Tensor> {
        if dist.device().is_cpu()
            && dist.rank() == 1
            && matches!(dist.dtype(), DType::F32 | DType::F64)
        {
            let p = Tensor::cat(
                &[
                    param(&self.mean).flatten_all()?,
                    param(&self.std_logit).flatten_all()?,
                    param(&self.weight_logit).flatten_all()?,
                ],
                0,
            )?;
            return fused_rbf(&self.spec, dist, &p);
        }
        self.forward_composed(dist)
    }

    /// [`GaussianRadialBasis::forward`] composed from candle ops (any device; the reference for
    /// the fused kernel's tests).
    pub fn forward_composed(&self, dist: &Tensor) -> Result<Tensor> {
        let c = self.cfg.cutoff;
        let o = self.cfg.offset.unwrap_or(0.01 * c);
        let x = ((dist - o)? / (c - o))?.unsqueeze(1)?; // (E, 1)
        let std = (softplus(&param(&self.std_logit))? + 1e-5)?;
        let z = x.broadcast_sub(&param(&self.mean))?.broadcast_div(&std)?;
        let g = (z.sqr()? * -0.5)?.exp()?;
        let w = (candle_nn::ops::sigmoid(&param(&self.weight_logit))? * 4.0)?;
        let mut y = g.broadcast_mul(&w)?;
        let lower = soft_cutoff(&x.affine(-1.0, 1.0)?, 0.8)?;
        y = y.broadcast_mul(&lower)?;
        if self.cfg.upper_cutoff {
            y = y.broadcast_mul(&soft_cutoff(&x, 0.8)?)?;
        }
        y * (self.cfg.num_basis as f64).sqrt()
    }
}

/// `softplus(x) = log(1 + eˣ)`, computed stably as `max(x, 0) + log(1 + e^{−|x|})`.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    let relu = x.relu()?;
    let t = x.abs()?.neg()?.exp()?;
    relu + (t + 1.0)?.log()?
}

/// Sinusoidal embedding (`SinusoidalPositionEmbeddings(dim, max_val, n)`): with
/// `x' = x/max_val · n` and `f_k = n^{−k/(dim/2 − 1)}`, `emb = [sin(x' f), cos(x' f)]`.
#[derive(Debug, Clone, PartialEq)]
pub struct SinusoidalEmbedding {
    dim: usize,
    max_val: f64,
    n: f64,
}

impl SinusoidalEmbedding {
    /// `dim` must be even and at least 4.
    pub fn new(dim: usize, max_val: f64, n: f64) -> Result<Self> {
        if !dim.is_multiple_of(2)
            || dim < 4
            || max_val.is_nan()
            || max_val <= 0.0
            || n.is_nan()
            || n <= 1.0
        {
            bail!(
                "SinusoidalEmbedding: need even dim >= 4, max_val > 0, n > 1; got {dim}, {max_val}, {n}"
            );
        }
        Ok(Self { dim, max_val, n })
    }

    /// Output width.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Embeds `(E,)` into `(E, dim)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let half = self.dim / 2;
        let step = self.n.ln() / (half - 1) as f64;
        let f: Vec<f64> = (0..half).map(|k| (-(k as f64) * step).exp()).collect();
        let f = Tensor::from_vec(f, (1, half), x.device())?.to_dtype(x.dtype())?;
        let a = (x * (self.n / self.max_val))?
            .unsqueeze(1)?
            .broadcast_mul(&f)?;
        Tensor::cat(&[a.sin()?, a.cos()?], D::Minus1)
    }
}

/// Rows per register block of the f32 AVX2 radial MLP (at most 6, the widest block
/// `rows_times_w` keeps 16 channels of).
#[cfg(target_arch = "x86_64")]
const MLP_BLOCK_ROWS: usize = 6;

/// Equiformer's `RadialProfile(ch)`: `Linear → LayerNorm → SiLU` for each hidden width, then a
/// last `Linear` without bias plus an `offset` vector. Parameters: `net.{2i}.weight/bias`
/// (linears), `net.{2i+1}.weight/bias` (layer norms; numbering follows the reference's
/// `Sequential` where SiLU takes an index too: linear `3i`, norm `3i+1`), `offset`.
#[derive(Debug, Clone)]
pub struct RadialMlp {
    layers: Vec<(ScalarLinear, ScalarLayerNorm)>,
    last: ScalarLinear,
    offset: Tensor,
    spec: Arc<MlpSpec>,
}

impl RadialMlp {
    /// `channels = [in, hidden…, out]` (at least two entries).
    pub fn new(channels: &[usize], vb: VarBuilder) -> Result<Self> {
        if channels.len() < 2 {
            bail!("RadialMlp: need at least [in, out], got {channels:?}");
        }
        let net = vb.pp("net");
        let mut layers = Vec::new();
        let mut idx = 0;
        for w in channels.windows(2).take(channels.len() - 2) {
            let lin = ScalarLinear::new(w[0], w[1], true, net.pp(idx))?;
            let ln = ScalarLayerNorm::new(w[1], net.pp(idx + 1))?;
            layers.push((lin, ln));
            idx += 3;
        }
        let (a, b) = (channels[channels.len() - 2], channels[channels.len() - 1]);
        let last = ScalarLinear::new(a, b, false, net.pp(idx))?;
        let k = 1.0 / (a as f64).sqrt();
        let offset = vb.get_with_hints(b, "offset", Init::Uniform { lo: -k, up: k })?;
        Ok(Self {
            layers,
            last,
            offset,
            spec: Arc::new(MlpSpec {
                dims: channels.to_vec(),
                eps: 1e-5,
            }),
        })
    }

    /// Maps `(E, in)` to `(E, out)`. In inference mode ([`crate::nn::inference::no_grad`]) on
    /// the CPU, one forward-only loop over rows; otherwise on the CPU one fused custom op with a
    /// hand-written backward (`kernels::mlp`), and composed candle ops on other devices.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if fast_path(x) && x.rank() == 2 {
            return match x.dtype() {
                DType::F64 => self.forward_rows::<f64>(x),
                #[cfg(target_arch = "x86_64")]
                DType::F32 if has_avx2() => self.forward_blocks_avx2(x),
                _ => self.forward_rows::<f32>(x),
            };
        }
        if x.device().is_cpu() && x.rank() == 2 && matches!(x.dtype(), DType::F32 | DType::F64) {
            return fused_mlp(&self.spec, x, &self.packed_params()?);
        }
        self.forward_composed(x)
    }

    /// The parameters as one flat vector in the fused kernel's order (differentiable).
    fn packed_params(&self) -> Result<Tensor> {
        let mut parts = Vec::with_capacity(4 * self.layers.len() + 2);
        for (lin, ln) in &self.layers {
            parts.push(param(&lin.weight).flatten_all()?);
            match &lin.bias {
                Some(b) => parts.push(param(b)),
                None => bail!("RadialMlp: hidden layers have biases"),
            }
            parts.push(param(&ln.weight));
            parts.push(param(&ln.bias));
        }
        parts.push(param(&self.last.weight).flatten_all()?);
        parts.push(param(&self.offset));
        Tensor::cat(&parts, 0)
    }

    /// [`RadialMlp::forward`] composed from candle ops (any device; the reference for the fused
    /// kernel's tests).
    pub fn forward_composed(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (lin, ln) in &self.layers {
            h = candle_nn::ops::silu(&ln.forward(&lin.forward(&h)?)?)?;
        }
        self.last.forward(&h)?.broadcast_add(&param(&self.offset))
    }

    /// [`RadialMlp::forward_rows`] in f32 on blocks of [`MLP_BLOCK_ROWS`] rows with AVX2/FMA:
    /// each layer is one register-blocked product of the block's rows with the transposed
    /// weight (padded to a multiple of 8 output columns), so a weight vector loaded once serves
    /// every row of the block. The same map as the row loop, summed in another order (f32
    /// rounding apart).
    #[cfg(target_arch = "x86_64")]
    fn forward_blocks_avx2(&self, x: &Tensor) -> Result<Tensor> {
        let (n, d_in) = x.dims2()?;
        let xs = to_vec::<f32>(x)?;
        // (in, out8) weight with zero columns beyond `out`, and a bias of length out8.
        let transposed =
            |w: &Tensor, bias: Option<Vec<f32>>| -> Result<(Vec<f32>, Vec<f32>, usize)> {
                let (m, k) = w.dims2()?;
                let ws = to_vec::<f32>(w)?;
                let m8 = m.div_ceil(8) * 8;
                let mut wt = vec![0f32; k * m8];
                for o in 0..m {
                    for u in 0..k {
                        wt[u * m8 + o] = ws[o * k + u];
                    }
                }
                let mut b = bias.unwrap_or_else(|| vec![0f32; m]);
                b.resize(m8, 0.0);
                Ok((wt, b, m))
            };
        let mut hidden = Vec::with_capacity(self.layers.len());
        for (lin, ln) in &self.layers {
            let b = match &lin.bias {
                Some(b) => Some(to_vec::<f32>(b)?),
                None => None,
            };
            let (wt, b, m) = transposed(&lin.weight, b)?;
            hidden.push((
                wt,
                b,
                m,
                to_vec::<f32>(&ln.weight)?,
                to_vec::<f32>(&ln.bias)?,
            ));
        }
        let (w_last, off, d_out) =
            transposed(&self.last.weight, Some(to_vec::<f32>(&self.offset)?))?;
        let mut out = vec![0f32; n * d_out];
        if n == 0 || d_out == 0 {
            return from_vec(out, (n, d_out));
        }
        let width = hidden
            .iter()
            .map(|h| h.1.len())
            .chain([off.len(), d_in])
            .max()
            .unwrap_or(0);
        let r = MLP_BLOCK_ROWS;
        let eps = 1e-5f32;
        out.par_chunks_mut(r * d_out)
            .zip(xs.par_chunks(r * d_in.max(1)))
            .for_each_init(
                || (vec![0f32; r * width], vec![0f32; r * width]),
                |(a, o), (y, xr)| {
                    let rows = y.len() / d_out;
                    let mut k = d_in;
                    a[..rows * d_in].copy_from_slice(&xr[..rows * d_in]);
                    for (wt, bias, m, lw, lb) in &hidden {
                        let m8 = bias.len();
                        for row in o[..rows * m8].chunks_exact_mut(m8) {
                            row.copy_from_slice(bias);
                        }
                        // SAFETY: AVX2/FMA were detected by the caller; the slices hold
                        // rows·k, k·m8 and rows·m8 values (rows ≤ MLP_BLOCK_ROWS ≤ 7).
                        unsafe {
                            rows_times_w(&a[..rows * k], rows, k, wt, m8, &mut o[..rows * m8])
                        };
                        let inv_m = 1.0 / *m as f32;
                        for i in 0..rows {
                            let h = &mut o[i * m8..i * m8 + m];
                            let mean = h.iter().sum::<f32>() * inv_m;
                            let mut var = 0f32;
                            for v in h.iter_mut() {
                                *v -= mean;
                                var += *v * *v;
                            }
                            let inv = 1.0 / (var * inv_m + eps).sqrt();
                            for (j, &v) in h.iter().enumerate() {
                                let z = v * inv * lw[j] + lb[j];
                                a[i * m + j] = z / (1.0 + (-z).exp());
                            }
                        }
                        k = *m;
                    }
                    let m8 = off.len();
                    for row in o[..rows * m8].chunks_exact_mut(m8) {
                        row.copy_from_slice(&off);
                    }
                    // SAFETY: as above.
                    unsafe {
                        rows_times_w(&a[..rows * k], rows, k, &w_last, m8, &mut o[..rows * m8])
                    };
                    for i in 0..rows {
                        y[i * d_out..(i + 1) * d_out].copy_from_slice(&o[i * m8..i * m8 + d_out]);
                    }
                },
            );
        from_vec(out, (n, d_out))
    }

    /// The same map row by row (forward only): `Linear → LayerNorm → SiLU` per hidden layer,
    /// the last linear and the offset, with every row's activations in two scratch rows.
    fn forward_rows<T: Real>(&self, x: &Tensor) -> Result<Tensor> {
        let (n, d_in) = x.dims2()?;
        let xs = to_vec::<T>(x)?;
        // (weight (out, in), bias, LN weight, LN bias) per hidden layer.
        let mut hidden = Vec::with_capacity(self.layers.len());
        for (lin, ln) in &self.layers {
            let b = match &lin.bias {
                Some(b) => to_vec::<T>(b)?,
                None => vec![T::zero(); lin.weight.dim(0)?],
            };
            hidden.push((
                to_vec::<T>(&lin.weight)?,
                b,
                to_vec::<T>(&ln.weight)?,
                to_vec::<T>(&ln.bias)?,
            ));
        }
        let w_last = to_vec::<T>(&self.last.weight)?;
        let off = to_vec::<T>(&self.offset)?;
        let d_out = off.len();
        let width = hidden
            .iter()
            .map(|h| h.1.len())
            .max()
            .unwrap_or(0)
            .max(d_in);
        let mut out = vec![T::zero(); n * d_out];
        if n == 0 || d_out == 0 {
            return from_vec(out, (n, d_out));
        }
        let eps = T::from_f64(1e-5);
        out.par_chunks_mut(d_out)
            .zip(xs.par_chunks(d_in.max(1)))
            .for_each_init(
                || (vec![T::zero(); width], vec![T::zero(); width]),
                |(a, b), (y, xr)| {
                    a[..d_in].copy_from_slice(xr);
                    let mut k = d_in;
                    for (w, bias, lw, lb) in &hidden {
                        let m = bias.len();
                        for o in 0..m {
                            b[o] = bias[o] + dot(&w[o * k..(o + 1) * k], &a[..k]);
                        }
                        let inv_m = T::one() / T::from_f64(m as f64);
                        let mut mean = T::zero();
                        for &v in &b[..m] {
                            mean += v;
                        }
                        mean *= inv_m;
                        let mut var = T::zero();
                        for v in &mut b[..m] {
                            *v -= mean;
                            var += *v * *v;
                        }
                        let inv = T::one() / (var * inv_m + eps).sqrt();
                        for o in 0..m {
                            let z = b[o] * inv * lw[o] + lb[o];
                            a[o] = z / (T::one() + (T::zero() - z).exp());
                        }
                        k = m;
                    }
                    for (o, yo) in y.iter_mut().enumerate() {
                        *yo = dot(&w_last[o * k..(o + 1) * k], &a[..k]) + off[o];
                    }
                },
            );
        from_vec(out, (n, d_out))
    }
}

#[inline(always)]
fn dot<T: Real>(x: &[T], y: &[T]) -> T {
    let mut acc = [T::zero(); 4];
    let mut xc = x.chunks_exact(4);
    let mut yc = y.chunks_exact(4);
    for (a, b) in (&mut xc).zip(&mut yc) {
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut s = (acc[0] + acc[2]) + (acc[1] + acc[3]);
    for (&a, &b) in xc.remainder().iter().zip(yc.remainder()) {
        s += a * b;
    }
    s
}

/// PyTorch's `LayerNorm` over the last dimension (ε = 1e-5), composed of differentiable tensor
/// ops (candle's fused layer norm has no backward pass and no f64 kernel). Parameters `weight`
/// (init 1) and `bias` (init 0).
#[derive(Debug, Clone)]
pub struct ScalarLayerNorm {
    weight: Tensor,
    bias: Tensor,
}

impl ScalarLayerNorm {
    /// Builds the layer under `vb`.
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
        })
    }

    /// Normalizes `(N, dim)` rows.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let c = x.broadcast_sub(&x.mean_keepdim(D::Minus1)?)?;
        let var = c.sqr()?.mean_keepdim(D::Minus1)?;
        c.broadcast_div(&(var + 1e-5)?.sqrt()?)?
            .broadcast_mul(&param(&self.weight))?
            .broadcast_add(&param(&self.bias))
    }
}

/// The score head's time embedding: [`SinusoidalEmbedding`] of `t`, then an MLP with SiLU
/// between layers (`time_emb_mlp`, e.g. `[256, 128, 64]`). Parameters `mlp.{i}.weight/bias`.
#[derive(Debug, Clone)]
pub struct TimeEmbedding {
    sin: SinusoidalEmbedding,
    mlp: Vec<ScalarLinear>,
}

impl TimeEmbedding {
    /// `widths[0]` is the sinusoidal dimension; `max_time` scales `t` (docs/METHOD.md §3.4: n = 1e4).
    pub fn new(widths: &[usize], max_time: f64, vb: VarBuilder) -> Result<Self> {
        if widths.len() < 2 {
            bail!("TimeEmbedding: need at least [sin_dim, out], got {widths:?}");
        }
        let sin = SinusoidalEmbedding::new(widths[0], max_time, 1e4)?;
        let mlp = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| ScalarLinear::new(w[0], w[1], true, vb.pp("mlp").pp(i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { sin, mlp })
    }

    /// Embeds times `(B,)` into `(B, out)`.
    pub fn forward(&self, t: &Tensor) -> Result<Tensor> {
        let mut h = self.sin.forward(t)?;
        for (i, l) in self.mlp.iter().enumerate() {
            h = l.forward(&h)?;
            if i + 1 < self.mlp.len() {
                h = candle_nn::ops::silu(&h)?;
            }
        }
        Ok(h)
    }
}
