//! Fused equivariant layer norm (Equiformer's `EquivariantLayerNormV2`) over the whole mul-major
//! feature tensor, with a hand-written backward pass.
//!
//! Per row and block `(mul, d)`: `f = x` (minus its channel mean for `0e` blocks),
//! `r = (mean_{u,m} f² + ε)^{−1/2}`, `y[u,m] = f[u,m] r w[u] (+ b[u] for 0e)`. Backward, with
//! `a = ∂y · w`: `∂f = r a − r³ ⟨a, f⟩ f / (mul d)`, `∂x = ∂f` (minus its channel mean for
//! `0e`), `∂w[u] = r Σ_m ∂y[u,m] f[u,m]`, `∂b = ∂y`. Parallel over rows; the parameter
//! gradients sum a fixed number of row chunks in a fixed order (bitwise reproducible).

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;
use std::sync::Arc;

use super::common::{
    Real, WeightBias, WeightBiasOp, check_weight_bias, cpu_slice, dispatch, float_dtype_of,
    split_grads,
};

/// One block of the norm.
#[derive(Debug, Clone)]
pub(crate) struct NormBlock {
    /// Column offset.
    pub off: usize,
    /// Multiplicity.
    pub mul: usize,
    /// Irrep dimension.
    pub d: usize,
    /// Offset in the weight vector.
    pub w_off: usize,
    /// Offset in the bias vector, for `0e` blocks (which are also centred).
    pub b_off: Option<usize>,
}

/// The structure of an equivariant layer norm.
#[derive(Debug, Clone)]
pub(crate) struct NormSpec {
    /// Feature dimension.
    pub dim: usize,
    /// The blocks with `mul > 0`.
    pub blocks: Vec<NormBlock>,
    /// Number of weights.
    pub n_weight: usize,
    /// Number of biases.
    pub n_bias: usize,
    /// ε.
    pub eps: f64,
}

/// Number of row chunks of the parameter gradients.
const P_CHUNKS: usize = 16;

impl NormSpec {
    fn max_block(&self) -> usize {
        self.blocks.iter().map(|b| b.mul * b.d).max().unwrap_or(0)
    }

    /// Centres (for `0e`) block `b` of row `xr` into `f`; returns `r`.
    fn centre<T: Real>(&self, b: &NormBlock, xr: &[T], f: &mut [T]) -> T {
        let len = b.mul * b.d;
        f[..len].copy_from_slice(&xr[b.off..b.off + len]);
        if b.b_off.is_some() {
            let mut mean = T::zero();
            for &v in &f[..len] {
                mean += v;
            }
            mean /= T::from_f64(len as f64);
            for v in &mut f[..len] {
                *v -= mean;
            }
        }
        let mut ss = T::zero();
        for &v in &f[..len] {
            ss += v * v;
        }
        let norm = ss / T::from_f64(len as f64) + T::from_f64(self.eps);
        T::one() / norm.sqrt()
    }

    fn forward<T: Real>(&self, x: &[T], w: &[T], bias: Option<&[T]>) -> Vec<T> {
        let mut out = x.to_vec();
        if self.dim == 0 {
            return out;
        }
        let fl = self.max_block();
        out.par_chunks_mut(self.dim)
            .zip(x.par_chunks(self.dim))
            .for_each_init(
                || vec![T::zero(); fl],
                |f, (y, xr)| {
                    for b in &self.blocks {
                        let r = self.centre(b, xr, f);
                        for u in 0..b.mul {
                            let s = r * w[b.w_off + u];
                            let sh = match (b.b_off, bias) {
                                (Some(o), Some(bb)) => bb[o + u],
                                _ => T::zero(),
                            };
                            for m in 0..b.d {
                                y[b.off + u * b.d + m] = f[u * b.d + m] * s + sh;
                            }
                        }
                    }
                },
            );
        out
    }

    /// `[∂x (N·dim), ∂w, ∂b]` concatenated.
    fn backward<T: Real>(&self, x: &[T], w: &[T], g: &[T]) -> Vec<T> {
        let n = x.len().checked_div(self.dim).unwrap_or(0);
        let np = self.n_weight + self.n_bias;
        let mut out = vec![T::zero(); n * self.dim + np];
        if n == 0 {
            return out;
        }
        let (dx_all, dp) = out.split_at_mut(n * self.dim);
        let per = n.div_ceil(P_CHUNKS);
        let fl = self.max_block();
        let partials: Vec<Vec<T>> = dx_all
            .par_chunks_mut(per * self.dim)
            .enumerate()
            .map(|(c, dxc)| {
                let mut acc = vec![T::zero(); np];
                let mut f = vec![T::zero(); fl];
                let mut a = vec![T::zero(); fl];
                for (i, dx) in dxc.chunks_mut(self.dim).enumerate() {
                    let r0 = (c * per + i) * self.dim;
                    let xr = &x[r0..r0 + self.dim];
                    let gr = &g[r0..r0 + self.dim];
                    for b in &self.blocks {
                        let len = b.mul * b.d;
                        let r = self.centre(b, xr, &mut f);
                        let mut af = T::zero();
                        for u in 0..b.mul {
                            let wu = w[b.w_off + u];
                            let mut gf = T::zero();
                            for m in 0..b.d {
                                let k = u * b.d + m;
                                let gy = gr[b.off + k];
                                gf += gy * f[k];
                                a[k] = gy * wu;
                                af += a[k] * f[k];
                            }
                            acc[b.w_off + u] += gf * r;
                            if let Some(o) = b.b_off {
                                acc[self.n_weight + o + u] += gr[b.off + u];
                            }
                        }
                        let c3 = r * r * r * af / T::from_f64(len as f64);
                        let mut mean = T::zero();
                        for k in 0..len {
                            a[k] = r * a[k] - c3 * f[k];
                            mean += a[k];
                        }
                        mean = if b.b_off.is_some() {
                            mean / T::from_f64(len as f64)
                        } else {
                            T::zero()
                        };
                        for k in 0..len {
                            dx[b.off + k] = a[k] - mean;
                        }
                    }
                }
                acc
            })
            .collect();
        for part in &partials {
            for (o, &v) in dp.iter_mut().zip(part) {
                *o += v;
            }
        }
        out
    }
}

/// Applies the fused norm to `x` `(N, dim)` with `weight` `(n_weight,)` and `bias` `(n_bias,)`
/// (present exactly when the irreps have `0e` blocks). Differentiable (first order). CPU only.
pub(crate) fn fused_layer_norm(
    spec: &Arc<NormSpec>,
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
) -> Result<Tensor> {
    WeightBias(FusedNorm { spec: spec.clone() }).apply(x, weight, bias)
}

struct FusedNorm {
    spec: Arc<NormSpec>,
}

impl WeightBiasOp for FusedNorm {
    const NAME: &'static str = "fused-layer-norm";

    fn fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        b: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let sp = &self.spec;
        let lb = b.map(|(_, l)| (l, sp.n_bias));
        check_weight_bias(Self::NAME, lx, sp.dim, lw, sp.n_weight, lb)?;
        let dt = float_dtype_of(Self::NAME, &[sx, sw])?;
        let out = dispatch!(dt, T, {
            let bias = match b {
                Some((s, l)) => Some(cpu_slice::<T>(Self::NAME, "bias", s, l)?),
                None => None,
            };
            sp.forward(
                cpu_slice::<T>(Self::NAME, "x", sx, lx)?,
                cpu_slice::<T>(Self::NAME, "weight", sw, lw)?,
                bias,
            )
        });
        Ok((out, lx.shape().clone()))
    }

    fn grads(&self, x: &Tensor, w: &Tensor, g: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let g = g.contiguous()?;
        let all = x.apply_op3_no_bwd(
            w,
            &g,
            &FusedNormBackward {
                spec: self.spec.clone(),
            },
        )?;
        let [dx, dw, db] = split_grads(
            &all,
            [
                x.shape(),
                &Shape::from(self.spec.n_weight),
                &Shape::from(self.spec.n_bias),
            ],
        )?;
        Ok((dx, dw, db))
    }
}

/// Backward of [`FusedNorm`] from `(x, weight, ∂y)`: `[∂x, ∂w, ∂b]` flat.
struct FusedNormBackward {
    spec: Arc<NormSpec>,
}

impl CustomOp3 for FusedNormBackward {
    fn name(&self) -> &'static str {
        "fused-layer-norm-backward"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sg: &CpuStorage,
        lg: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let sp = &self.spec;
        check_weight_bias(name, lx, sp.dim, lw, sp.n_weight, None)?;
        if lg.dims() != lx.dims() {
            bail!("{name}: gradient shape {:?} != {:?}", lg.dims(), lx.dims());
        }
        let dt = float_dtype_of(name, &[sx, sw, sg])?;
        let out = dispatch!(
            dt,
            T,
            sp.backward(
                cpu_slice::<T>(name, "x", sx, lx)?,
                cpu_slice::<T>(name, "weight", sw, lw)?,
                cpu_slice::<T>(name, "grad", sg, lg)?,
            )
        );
        let len = lx.shape().elem_count() + self.spec.n_weight + self.spec.n_bias;
        Ok((out, Shape::from(len)))
    }
}
