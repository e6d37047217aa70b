//! Fused scalar MLP (Equiformer's `RadialProfile`: `Linear → LayerNorm → SiLU` per hidden layer,
//! a last `Linear` without bias plus an `offset`) on `(N, in)` rows, with a hand-written backward
//! pass.
//!
//! The parameters travel as one flat vector, per hidden layer `W (out, in)` row-major, `b`,
//! LayerNorm `γ`, `β`, then the last `W (out, in)` and the offset. Per row, with `a₀ = x`:
//! `h = W a + b`, `ẑ = (h − mean h)/√(var h + ε)`, `z = γ ẑ + β`, `a = silu(z)`; `y = W a_L + o`.
//! Backward (recomputing the row's activations, so nothing but the input is kept):
//! `∂z = ∂a σ(z)(1 + z(1 − σ(z)))`, `∂γ += ∂z ẑ`, `∂β += ∂z`, `u = ∂z γ`,
//! `∂h = (u − mean u − ẑ mean(u ẑ))/√(var h + ε)`, `∂W += ∂h aᵀ`, `∂b += ∂h`, `∂a_prev = Wᵀ ∂h`.
//!
//! Rows are independent: the forward runs parallel over blocks of rows; the backward over a fixed
//! number of row chunks (independent of the thread count) whose parameter gradients are summed
//! in a fixed order, so results are bitwise reproducible.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use std::sync::Arc;

use super::common::{
    Real, cpu_slice, dispatch, expect_dims, expect_len, float_dtype_of, has_avx2, rows_of,
    split_grads,
};

/// The widths of a fused MLP: `[in, hidden…, out]` (at least two entries).
#[derive(Debug, Clone)]
pub(crate) struct MlpSpec {
    /// Layer widths.
    pub dims: Vec<usize>,
    /// LayerNorm ε.
    pub eps: f64,
}

/// Number of row chunks of the parameter gradient (fixed, so the summation order is too).
const P_CHUNKS: usize = 16;
/// Rows per parallel work item of the forward pass.
const FWD_ROWS: usize = 32;

impl MlpSpec {
    fn d_in(&self) -> usize {
        self.dims[0]
    }

    fn d_out(&self) -> usize {
        *self.dims.last().expect("at least two widths")
    }

    fn n_hidden(&self) -> usize {
        self.dims.len() - 2
    }

    /// Offsets of `(W, b, γ, β)` of hidden layer `l`.
    fn hidden_offsets(&self, l: usize) -> (usize, usize, usize, usize) {
        let mut off = 0;
        for k in 0..l {
            let (i, o) = (self.dims[k], self.dims[k + 1]);
            off += o * i + 3 * o;
        }
        let (i, o) = (self.dims[l], self.dims[l + 1]);
        (off, off + o * i, off + o * i + o, off + o * i + 2 * o)
    }

    /// Offsets of the last `W` and of the offset vector.
    fn last_offsets(&self) -> (usize, usize) {
        let (w, _, _, _) = self.hidden_offsets(self.n_hidden());
        let (i, o) = (self.dims[self.dims.len() - 2], self.d_out());
        (w, w + o * i)
    }

    /// Length of the flat parameter vector.
    pub fn n_params(&self) -> usize {
        self.last_offsets().1 + self.d_out()
    }

    fn width(&self) -> usize {
        self.dims.iter().copied().max().unwrap_or(0)
    }

    /// One row forward. `acts` holds, per hidden layer, `[ẑ (o), z (o), a (o)]` and the row's
    /// `1/σ`; `y` the output.
    #[inline(always)]
    fn row_forward<T: Real>(
        &self,
        p: &[T],
        pt: &[T],
        x: &[T],
        acts: &mut [T],
        inv: &mut [T],
        y: Option<&mut [T]>,
    ) {
        let eps = T::from_f64(self.eps);
        let mut a_off: Option<usize> = None;
        let mut base = 0;
        for l in 0..self.n_hidden() {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let (wo, bo, go, be) = self.hidden_offsets(l);
            let (prev, cur) = acts.split_at_mut(base);
            let a: &[T] = match a_off {
                None => x,
                Some(off) => &prev[off..off + i],
            };
            let (zh, rest) = cur.split_at_mut(o);
            let (z, rest) = rest.split_at_mut(o);
            let act = &mut rest[..o];
            let inv_o = T::one() / T::from_f64(o as f64);
            zh.copy_from_slice(&p[bo..bo + o]);
            for (j, &aj) in a.iter().enumerate() {
                for (h, &w) in zh.iter_mut().zip(&pt[wo + j * o..wo + (j + 1) * o]) {
                    *h += aj * w;
                }
            }
            let mut mean = T::zero();
            for &h in zh.iter() {
                mean += h;
            }
            mean *= inv_o;
            let mut var = T::zero();
            for v in zh.iter_mut() {
                *v -= mean;
                var += *v * *v;
            }
            let r = T::one() / (var * inv_o + eps).sqrt();
            inv[l] = r;
            for k in 0..o {
                zh[k] *= r;
                let zz = zh[k] * p[go + k] + p[be + k];
                z[k] = zz;
                act[k] = zz / (T::one() + (T::zero() - zz).exp());
            }
            a_off = Some(base + 2 * o);
            base += 3 * o;
        }
        let Some(y) = y else { return };
        let i = self.dims[self.dims.len() - 2];
        let (wo, oo) = self.last_offsets();
        let a: &[T] = match a_off {
            None => x,
            Some(off) => &acts[off..off + i],
        };
        let o = y.len();
        y.copy_from_slice(&p[oo..oo + o]);
        for (j, &aj) in a.iter().enumerate().take(i) {
            for (yk, &w) in y.iter_mut().zip(&pt[wo + j * o..wo + (j + 1) * o]) {
                *yk += aj * w;
            }
        }
    }

    /// The parameters with every weight matrix transposed to `(in, out)` (same offsets), for the
    /// forward's sweeps over contiguous output vectors.
    fn transposed<T: Real>(&self, p: &[T]) -> Vec<T> {
        let mut pt = p.to_vec();
        for l in 0..self.dims.len() - 1 {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let wo = if l < self.n_hidden() {
                self.hidden_offsets(l).0
            } else {
                self.last_offsets().0
            };
            for k in 0..o {
                for j in 0..i {
                    pt[wo + j * o + k] = p[wo + k * i + j];
                }
            }
        }
        pt
    }

    fn acts_len(&self) -> usize {
        (1..self.dims.len() - 1).map(|l| 3 * self.dims[l]).sum()
    }

    /// Multiply-adds of one row through the linear layers.
    fn macs_per_row(&self) -> u64 {
        self.dims.windows(2).map(|w| (w[0] * w[1]) as u64).sum()
    }

    fn forward<T: Real>(&self, x: &[T], p: &[T]) -> Vec<T> {
        let (di, dout) = (self.d_in(), self.d_out());
        let n = x.len().checked_div(di).unwrap_or(0);
        super::flops::add(2 * n as u64 * self.macs_per_row());
        let mut out = vec![T::zero(); n * dout];
        if n == 0 || dout == 0 {
            return out;
        }
        let avx2 = has_avx2();
        let pt = self.transposed(p);
        out.par_chunks_mut(dout * FWD_ROWS)
            .zip(x.par_chunks(di * FWD_ROWS))
            .for_each_init(
                || {
                    (
                        vec![T::zero(); self.acts_len()],
                        vec![T::zero(); self.n_hidden()],
                    )
                },
                |(acts, inv), (y, xr)| {
                    if avx2 {
                        #[cfg(target_arch = "x86_64")]
                        // SAFETY: AVX2 and FMA were detected at run time.
                        unsafe {
                            fwd_rows_avx2(self, p, &pt, xr, y, acts, inv)
                        };
                        #[cfg(not(target_arch = "x86_64"))]
                        fwd_rows(self, p, &pt, xr, y, acts, inv);
                    } else {
                        fwd_rows(self, p, &pt, xr, y, acts, inv);
                    }
                },
            );
        out
    }

    /// One row backward: accumulates the parameter gradient into `dp` and writes `∂x` into `dx`.
    #[inline(always)]
    fn row_backward<T: Real>(
        &self,
        p: &[T],
        pt: &[T],
        x: &[T],
        gy: &[T],
        dx: &mut [T],
        dp: &mut [T],
        s: &mut Scratch<T>,
    ) {
        let r = s.rows;
        let Scratch {
            acts,
            inv,
            ga,
            gb,
            blk_a,
            blk_g,
            ..
        } = s;
        self.row_forward(p, pt, x, acts, inv, None);
        let nh = self.n_hidden();
        let i_last = self.dims[self.dims.len() - 2];
        let (wo, oo) = self.last_offsets();
        // Start of layer l's block in `acts`.
        let base_of = |l: usize| -> usize { (1..=l).map(|k| 3 * self.dims[k]).sum() };
        {
            let a: &[T] = if nh == 0 {
                x
            } else {
                let b = base_of(nh - 1);
                &acts[b + 2 * i_last..b + 3 * i_last]
            };
            let ga = &mut ga[..i_last];
            ga.fill(T::zero());
            let dout = gy.len();
            blk_a[nh][r * i_last..(r + 1) * i_last].copy_from_slice(a);
            blk_g[nh][r * dout..(r + 1) * dout].copy_from_slice(gy);
            for (k, &g) in gy.iter().enumerate() {
                dp[oo + k] += g;
                let w = &p[wo + k * i_last..wo + (k + 1) * i_last];
                for j in 0..i_last {
                    ga[j] += g * w[j];
                }
            }
        }
        for l in (0..nh).rev() {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let (w_o, b_o, g_o, _) = self.hidden_offsets(l);
            let b = base_of(l);
            let zh = &acts[b..b + o];
            let z = &acts[b + o..b + 2 * o];
            // ∂z into gb, then u = ∂z γ and the LayerNorm backward.
            let inv_o = T::one() / T::from_f64(o as f64);
            let mut mu = T::zero();
            let mut muz = T::zero();
            for k in 0..o {
                let zz = z[k];
                let sg = T::one() / (T::one() + (T::zero() - zz).exp());
                let gz = ga[k] * sg * (T::one() + zz * (T::one() - sg));
                let gam = p[g_o + k];
                dp[g_o + k] += gz * zh[k];
                dp[g_o + o + k] += gz;
                let u = gz * gam;
                gb[k] = u;
                mu += u;
                muz += u * zh[k];
            }
            mu *= inv_o;
            muz *= inv_o;
            let rs = inv[l];
            for k in 0..o {
                gb[k] = (gb[k] - mu - zh[k] * muz) * rs;
            }
            let a: &[T] = if l == 0 {
                x
            } else {
                let bp = base_of(l - 1);
                &acts[bp + 2 * i..bp + 3 * i]
            };
            let ga = &mut ga[..i];
            ga.fill(T::zero());
            blk_a[l][r * i..(r + 1) * i].copy_from_slice(a);
            blk_g[l][r * o..(r + 1) * o].copy_from_slice(&gb[..o]);
            for k in 0..o {
                let g = gb[k];
                dp[b_o + k] += g;
                let w = &p[w_o + k * i..w_o + (k + 1) * i];
                for j in 0..i {
                    ga[j] += g * w[j];
                }
            }
        }
        dx.copy_from_slice(&ga[..self.d_in()]);
        s.rows += 1;
        if s.rows == BLOCK {
            self.flush(dp, s);
        }
    }

    /// Adds the weight gradients `∂W_l += Gᵀ A` of the rows staged in `s` to `dp` (per output
    /// `k`, the gradient row in registers over the block's rows) and empties the block.
    #[inline(always)]
    fn flush<T: Real>(&self, dp: &mut [T], s: &mut Scratch<T>) {
        let nr = s.rows;
        for l in 0..self.dims.len() - 1 {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let wo = if l < self.n_hidden() {
                self.hidden_offsets(l).0
            } else {
                self.last_offsets().0
            };
            let (a, g) = (&s.blk_a[l], &s.blk_g[l]);
            for k in 0..o {
                let dw = &mut dp[wo + k * i..wo + (k + 1) * i];
                let mut j0 = 0;
                while j0 + 8 <= i {
                    let mut acc: [T; 8] = dw[j0..j0 + 8].try_into().expect("8 lanes");
                    for r in 0..nr {
                        let gv = g[r * o + k];
                        let ar: &[T; 8] = a[r * i + j0..r * i + j0 + 8].try_into().expect("8");
                        for q in 0..8 {
                            acc[q] += gv * ar[q];
                        }
                    }
                    dw[j0..j0 + 8].copy_from_slice(&acc);
                    j0 += 8;
                }
                for j in j0..i {
                    let mut acc = dw[j];
                    for r in 0..nr {
                        acc += g[r * o + k] * a[r * i + j];
                    }
                    dw[j] = acc;
                }
            }
        }
        s.rows = 0;
    }

    /// `[∂x (N·in), ∂p (n_params)]` from `x`, `p` and `∂y`.
    fn backward<T: Real>(&self, x: &[T], p: &[T], gy: &[T]) -> Vec<T> {
        let (di, dout) = (self.d_in(), self.d_out());
        let n = x.len().checked_div(di).unwrap_or(0);
        // The input and the weight gradients, each one pass of the layers' multiply-adds.
        super::flops::add(4 * n as u64 * self.macs_per_row());
        let np = self.n_params();
        let mut out = vec![T::zero(); n * di + np];
        if n == 0 {
            return out;
        }
        let (dx_all, dp_out) = out.split_at_mut(n * di);
        let chunk = n.div_ceil(P_CHUNKS).max(1);
        let avx2 = has_avx2();
        let pt = self.transposed(p);
        let partials: Vec<Vec<T>> = dx_all
            .par_chunks_mut(chunk * di)
            .zip(x.par_chunks(chunk * di).zip(gy.par_chunks(chunk * dout)))
            .map(|(dx, (xc, gc))| {
                let mut dp = vec![T::zero(); np];
                let mut s = Scratch {
                    acts: vec![T::zero(); self.acts_len()],
                    inv: vec![T::zero(); self.n_hidden()],
                    ga: vec![T::zero(); self.width()],
                    gb: vec![T::zero(); self.width()],
                    blk_a: self.dims[..self.dims.len() - 1]
                        .iter()
                        .map(|&i| vec![T::zero(); BLOCK * i])
                        .collect(),
                    blk_g: self.dims[1..]
                        .iter()
                        .map(|&o| vec![T::zero(); BLOCK * o])
                        .collect(),
                    rows: 0,
                };
                if avx2 {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: AVX2 and FMA were detected at run time.
                    unsafe {
                        bwd_rows_avx2(self, p, &pt, xc, gc, dx, &mut dp, &mut s)
                    };
                    #[cfg(not(target_arch = "x86_64"))]
                    bwd_rows(self, p, &pt, xc, gc, dx, &mut dp, &mut s);
                } else {
                    bwd_rows(self, p, &pt, xc, gc, dx, &mut dp, &mut s);
                }
                dp
            })
            .collect();
        for part in &partials {
            for (a, &c) in dp_out.iter_mut().zip(part) {
                *a += c;
            }
        }
        out
    }
}

struct Scratch<T> {
    acts: Vec<T>,
    inv: Vec<T>,
    ga: Vec<T>,
    gb: Vec<T>,
    /// Per linear layer, the inputs of the staged rows `(BLOCK, in)`.
    blk_a: Vec<Vec<T>>,
    /// Per linear layer, the output gradients of the staged rows `(BLOCK, out)`.
    blk_g: Vec<Vec<T>>,
    /// Rows staged.
    rows: usize,
}

/// Rows staged before their weight gradients are added up.
const BLOCK: usize = 32;

#[inline(always)]
fn fwd_rows<T: Real>(
    spec: &MlpSpec,
    p: &[T],
    pt: &[T],
    x: &[T],
    y: &mut [T],
    acts: &mut [T],
    inv: &mut [T],
) {
    for (xr, yr) in x
        .chunks_exact(spec.d_in())
        .zip(y.chunks_exact_mut(spec.d_out()))
    {
        spec.row_forward(p, pt, xr, acts, inv, Some(yr));
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fwd_rows_avx2<T: Real>(
    spec: &MlpSpec,
    p: &[T],
    pt: &[T],
    x: &[T],
    y: &mut [T],
    acts: &mut [T],
    inv: &mut [T],
) {
    fwd_rows(spec, p, pt, x, y, acts, inv)
}

#[inline(always)]
fn bwd_rows<T: Real>(
    spec: &MlpSpec,
    p: &[T],
    pt: &[T],
    x: &[T],
    gy: &[T],
    dx: &mut [T],
    dp: &mut [T],
    s: &mut Scratch<T>,
) {
    for ((xr, gr), dr) in x
        .chunks_exact(spec.d_in())
        .zip(gy.chunks_exact(spec.d_out()))
        .zip(dx.chunks_exact_mut(spec.d_in()))
    {
        spec.row_backward(p, pt, xr, gr, dr, dp, s);
    }
    spec.flush(dp, s);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn bwd_rows_avx2<T: Real>(
    spec: &MlpSpec,
    p: &[T],
    pt: &[T],
    x: &[T],
    gy: &[T],
    dx: &mut [T],
    dp: &mut [T],
    s: &mut Scratch<T>,
) {
    bwd_rows(spec, p, pt, x, gy, dx, dp, s)
}

/// Applies the fused MLP to `x` `(N, in)` with the flat parameters `params` `(n_params,)`.
/// Differentiable (first order) in both. CPU only.
pub(crate) fn fused_mlp(spec: &Arc<MlpSpec>, x: &Tensor, params: &Tensor) -> Result<Tensor> {
    x.contiguous()?
        .apply_op2(&params.contiguous()?, FusedMlp { spec: spec.clone() })
}

struct FusedMlp {
    spec: Arc<MlpSpec>,
}

const NAME: &str = "fused-mlp";

fn check(spec: &MlpSpec, lx: &Layout, lp: &Layout) -> Result<usize> {
    let n = rows_of(NAME, "x", lx, spec.d_in())?;
    expect_len(NAME, "params", lp, spec.n_params())?;
    Ok(n)
}

impl CustomOp2 for FusedMlp {
    fn name(&self) -> &'static str {
        NAME
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sp: &CpuStorage,
        lp: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let n = check(&self.spec, lx, lp)?;
        let dt = float_dtype_of(NAME, &[sx, sp])?;
        let out = dispatch!(
            dt,
            T,
            self.spec.forward(
                cpu_slice::<T>(NAME, "x", sx, lx)?,
                cpu_slice::<T>(NAME, "params", sp, lp)?,
            )
        );
        Ok((out, Shape::from((n, self.spec.d_out()))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        p: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let both = x.apply_op3_no_bwd(
            p,
            &g,
            &FusedMlpBackward {
                spec: self.spec.clone(),
            },
        )?;
        let [dx, dp] = split_grads(&both, [x.shape(), p.shape()])?;
        Ok((Some(dx), Some(dp)))
    }
}

/// Backward of [`FusedMlp`]: `[∂x, ∂p]` (flat) from `(x, p, ∂y)`.
struct FusedMlpBackward {
    spec: Arc<MlpSpec>,
}

impl CustomOp3 for FusedMlpBackward {
    fn name(&self) -> &'static str {
        "fused-mlp-backward"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sp: &CpuStorage,
        lp: &Layout,
        sg: &CpuStorage,
        lg: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let n = check(&self.spec, lx, lp)?;
        expect_dims(name, "grad", lg, n, self.spec.d_out())?;
        let dt = float_dtype_of(name, &[sx, sp, sg])?;
        let out = dispatch!(
            dt,
            T,
            self.spec.backward(
                cpu_slice::<T>(name, "x", sx, lx)?,
                cpu_slice::<T>(name, "params", sp, lp)?,
                cpu_slice::<T>(name, "grad", sg, lg)?,
            )
        );
        Ok((
            out,
            Shape::from(n * self.spec.d_in() + self.spec.n_params()),
        ))
    }
}
