//! Fused block-diagonal equivariant linear map (e3nn's `o3.Linear`) on the whole mul-major
//! feature tensor, with a hand-written backward pass.
//!
//! For every path `p` (input block `i` → output block `o` with the same irrep of dimension `d`):
//! `y[n, o, v, m] += s_p Σ_u x[n, i, u, m] W_p[u, v]` (`W_p` row-major `(mul_in, mul_out)` in the
//! flat weight vector, `s_p = 1/√fan_in`), plus a bias on `0e` output blocks.
//! Backward: `∂x[n,i,u,m] = s_p Σ_v ∂y[n,o,v,m] W_p[u,v]`,
//! `∂W_p[u,v] = s_p Σ_{n,m} x[n,i,u,m] ∂y[n,o,v,m]`, `∂b[v] = Σ_n ∂y[n,o,v]`.
//!
//! Rows are independent, so forward and input gradient run parallel over rows with one small
//! scratch buffer per worker; the weight gradient sums a fixed number of row chunks (independent
//! of the thread count) in a fixed order, so results are bitwise reproducible.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;
use std::sync::Arc;

use super::common::{
    Real, WeightBias, WeightBiasOp, check_weight_bias, cpu_slice, dispatch, float_dtype_of,
    has_avx2, rows_of, split_grads,
};

/// One weight path of the linear map.
#[derive(Debug, Clone)]
pub(crate) struct LinearPath {
    /// Column offset of the input block.
    pub in_off: usize,
    /// Input multiplicity.
    pub mul_in: usize,
    /// Column offset of the output block.
    pub out_off: usize,
    /// Output multiplicity.
    pub mul_out: usize,
    /// Irrep dimension `2l + 1`.
    pub d: usize,
    /// Offset of the `(mul_in, mul_out)` matrix in the flat weight.
    pub w_off: usize,
    /// `1/√fan_in`.
    pub scale: f64,
}

/// The compiled structure of an equivariant linear map.
#[derive(Debug, Clone)]
pub(crate) struct LinearPlan {
    /// Input feature dimension.
    pub dim_in: usize,
    /// Output feature dimension.
    pub dim_out: usize,
    /// Number of weights.
    pub n_weight: usize,
    /// The paths.
    pub paths: Vec<LinearPath>,
    /// `0e` output blocks that get a bias: (column offset, multiplicity, bias offset).
    pub bias: Vec<(usize, usize, usize)>,
    /// Number of biases.
    pub n_bias: usize,
}

/// Number of row chunks of the weight gradient (fixed, so the summation order is too).
const W_CHUNKS: usize = 16;

impl LinearPlan {
    /// Scratch a row needs: the largest `d · mul_out` of any path, scalar paths included (the
    /// forward's [`path_fwd_dyn`] uses it for every multiplicity without a fixed-size kernel).
    fn scratch_len(&self) -> usize {
        self.paths
            .iter()
            .map(|p| p.d * p.mul_out)
            .max()
            .unwrap_or(0)
    }

    /// The weights multiplied by their path scale.
    fn scaled<T: Real>(&self, w: &[T]) -> Vec<T> {
        let mut ws = w.to_vec();
        for p in &self.paths {
            let s = T::from_f64(p.scale);
            for v in &mut ws[p.w_off..p.w_off + p.mul_in * p.mul_out] {
                *v *= s;
            }
        }
        ws
    }

    /// Multiply-adds of one row of the map (each weight once per component).
    fn macs_per_row(&self) -> u64 {
        self.paths
            .iter()
            .map(|p| (p.mul_in * p.mul_out * p.d) as u64)
            .sum()
    }

    fn forward<T: Real>(&self, x: &[T], w: &[T], b: Option<&[T]>) -> Vec<T> {
        let n = x.len().checked_div(self.dim_in).unwrap_or(0);
        super::flops::add(2 * n as u64 * self.macs_per_row());
        let mut out = vec![T::zero(); n * self.dim_out];
        if self.dim_out == 0 || n == 0 {
            return out;
        }
        let ws = self.scaled(w);
        let sl = self.scratch_len();
        let avx = has_avx2();
        let rows = x.par_chunks(FWD_ROWS * self.dim_in.max(1));
        out.par_chunks_mut(FWD_ROWS * self.dim_out)
            .zip(rows)
            .for_each_init(
                || vec![T::zero(); sl],
                |s, (y, xr)| {
                    if avx {
                        #[cfg(target_arch = "x86_64")]
                        // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                        unsafe {
                            forward_rows_avx2(self, &ws, b, xr, y, s)
                        }
                    } else {
                        forward_rows(self, &ws, b, xr, y, s);
                    }
                },
            );
        out
    }

    /// One row of the forward map (`ws` already scaled, `y` zeroed).
    #[inline(always)]
    fn forward_row<T: Real>(&self, ws: &[T], b: Option<&[T]>, xr: &[T], y: &mut [T], s: &mut [T]) {
        let (di, dout) = (self.dim_in, self.dim_out);
        for p in &self.paths {
            match p.mul_out {
                2 => path_fwd_rows::<T, 2, 1>(p, ws, xr, di, y, dout),
                4 => path_fwd_rows::<T, 4, 1>(p, ws, xr, di, y, dout),
                8 => path_fwd_rows::<T, 8, 1>(p, ws, xr, di, y, dout),
                12 => path_fwd_rows::<T, 12, 1>(p, ws, xr, di, y, dout),
                16 => path_fwd_rows::<T, 16, 1>(p, ws, xr, di, y, dout),
                24 => path_fwd_rows::<T, 24, 1>(p, ws, xr, di, y, dout),
                28 => path_fwd_rows::<T, 28, 1>(p, ws, xr, di, y, dout),
                32 => path_fwd_rows::<T, 32, 1>(p, ws, xr, di, y, dout),
                _ => path_fwd_dyn(p, ws, xr, y, s),
            }
        }
        if let Some(b) = b {
            self.add_bias(b, y);
        }
    }

    /// Adds the biases of the `0e` output blocks to one output row.
    #[inline(always)]
    fn add_bias<T: Real>(&self, b: &[T], y: &mut [T]) {
        for &(off, mul, boff) in &self.bias {
            for v in 0..mul {
                y[off + v] += b[boff + v];
            }
        }
    }

    /// [`Self::forward_row`] for [`ROW_BLOCK`] consecutive rows (`xb`, `yb` zeroed): the
    /// fixed-width paths run the rows together ([`path_fwd_rows`]; two at a time when the
    /// accumulators of four would not fit the registers), the others row by row. Bitwise the
    /// same as four calls of `forward_row`.
    #[inline(always)]
    fn forward_block<T: Real>(
        &self,
        ws: &[T],
        b: Option<&[T]>,
        xb: &[T],
        yb: &mut [T],
        s: &mut [T],
    ) {
        let (di, dout) = (self.dim_in, self.dim_out);
        let half = 2 * di;
        let halfo = 2 * dout;
        for p in &self.paths {
            match p.mul_out {
                2 => path_fwd_rows::<T, 2, 4>(p, ws, xb, di, yb, dout),
                4 => path_fwd_rows::<T, 4, 4>(p, ws, xb, di, yb, dout),
                8 => path_fwd_rows::<T, 8, 4>(p, ws, xb, di, yb, dout),
                12 => path_fwd_rows::<T, 12, 4>(p, ws, xb, di, yb, dout),
                16 => path_fwd_rows::<T, 16, 4>(p, ws, xb, di, yb, dout),
                24 | 28 | 32 => {
                    let (x0, x1) = xb.split_at(half);
                    let (y0, y1) = yb.split_at_mut(halfo);
                    for (xh, yh) in [(x0, y0), (x1, y1)] {
                        match p.mul_out {
                            24 => path_fwd_rows::<T, 24, 2>(p, ws, xh, di, yh, dout),
                            28 => path_fwd_rows::<T, 28, 2>(p, ws, xh, di, yh, dout),
                            _ => path_fwd_rows::<T, 32, 2>(p, ws, xh, di, yh, dout),
                        }
                    }
                }
                _ => {
                    for (xr, yr) in xb.chunks_exact(di).zip(yb.chunks_exact_mut(dout)) {
                        path_fwd_dyn(p, ws, xr, yr, s);
                    }
                }
            }
        }
        if let Some(b) = b {
            for yr in yb.chunks_exact_mut(dout) {
                self.add_bias(b, yr);
            }
        }
    }

    fn backward_x<T: Real>(&self, g: &[T], w: &[T]) -> Vec<T> {
        // Counted by the transposed plan's forward below.
        let n = g.len().checked_div(self.dim_out).unwrap_or(0);
        if self.dim_in == 0 || n == 0 || self.dim_out == 0 {
            return vec![T::zero(); n * self.dim_in];
        }
        // `∂x[i,u,m] = s Σ_v ∂y[o,v,m] W[u,v]` is the forward map of the transposed plan
        // (every path `o → i` with the weights `Wᵀ (mul_out, mul_in)`, no bias): the forward's
        // register-blocked kernels, summed over `v` in order (as a plain dot product would).
        let mut wt = vec![T::zero(); w.len()];
        for p in &self.paths {
            let (mi, mo) = (p.mul_in, p.mul_out);
            for u in 0..mi {
                for v in 0..mo {
                    wt[p.w_off + v * mi + u] = w[p.w_off + u * mo + v];
                }
            }
        }
        self.transposed().forward(g, &wt, None)
    }

    /// The plan of `x ↦ Wᵀ x` (inputs and outputs swapped, no bias).
    fn transposed(&self) -> LinearPlan {
        LinearPlan {
            dim_in: self.dim_out,
            dim_out: self.dim_in,
            n_weight: self.n_weight,
            paths: self
                .paths
                .iter()
                .map(|p| LinearPath {
                    in_off: p.out_off,
                    mul_in: p.mul_out,
                    out_off: p.in_off,
                    mul_out: p.mul_in,
                    d: p.d,
                    w_off: p.w_off,
                    scale: p.scale,
                })
                .collect(),
            bias: Vec::new(),
            n_bias: 0,
        }
    }

    /// Weight (and bias) gradient of rows `x`, `g` accumulated into `acc`: blocks of
    /// [`BW_ROWS`] rows, per path the block's `∂y` gathered as `(row, m, v)` into `s`, then per
    /// input channel `u` the `mul_out` sums kept in registers over the block's rows and `m` (the
    /// same additions in the same order as row by row).
    #[inline(always)]
    fn backward_w_rows<T: Real>(&self, x: &[T], g: &[T], acc: &mut [T], s: &mut [T]) {
        let n = x.len().checked_div(self.dim_in).unwrap_or(0);
        let mut r0 = 0;
        while r0 < n {
            let rb = BW_ROWS.min(n - r0);
            let xb = &x[r0 * self.dim_in..(r0 + rb) * self.dim_in];
            let gb = &g[r0 * self.dim_out..(r0 + rb) * self.dim_out];
            for p in &self.paths {
                let (mo, d) = (p.mul_out, p.d);
                let blk = d * mo;
                for r in 0..rb {
                    let gr = &gb[r * self.dim_out..(r + 1) * self.dim_out];
                    let dst = &mut s[r * blk..(r + 1) * blk];
                    for v in 0..mo {
                        for m in 0..d {
                            dst[m * mo + v] = gr[p.out_off + v * d + m];
                        }
                    }
                }
                let gs = &s[..rb * blk];
                match mo {
                    2 => bw_path::<T, 2>(p, self.dim_in, xb, gs, rb, acc),
                    4 => bw_path::<T, 4>(p, self.dim_in, xb, gs, rb, acc),
                    8 => bw_path::<T, 8>(p, self.dim_in, xb, gs, rb, acc),
                    12 => bw_path::<T, 12>(p, self.dim_in, xb, gs, rb, acc),
                    16 => bw_path::<T, 16>(p, self.dim_in, xb, gs, rb, acc),
                    24 => bw_path::<T, 24>(p, self.dim_in, xb, gs, rb, acc),
                    32 => bw_path::<T, 32>(p, self.dim_in, xb, gs, rb, acc),
                    _ => {
                        for u in 0..p.mul_in {
                            let dw = &mut acc[p.w_off + u * mo..p.w_off + (u + 1) * mo];
                            for r in 0..rb {
                                let xr = &xb[r * self.dim_in..(r + 1) * self.dim_in];
                                for m in 0..d {
                                    let xv = xr[p.in_off + u * d + m];
                                    let gm = &gs[r * blk + m * mo..r * blk + (m + 1) * mo];
                                    for (a, &c) in dw.iter_mut().zip(gm) {
                                        *a += xv * c;
                                    }
                                }
                            }
                        }
                    }
                }
            }
            for gr in gb.chunks_exact(self.dim_out) {
                for &(off, mul, boff) in &self.bias {
                    let db = &mut acc[self.n_weight + boff..self.n_weight + boff + mul];
                    for (a, &c) in db.iter_mut().zip(&gr[off..off + mul]) {
                        *a += c;
                    }
                }
            }
            r0 += rb;
        }
    }

    /// `[∂W, ∂b]` concatenated (length `n_weight + n_bias`).
    fn backward_w<T: Real>(&self, x: &[T], g: &[T]) -> Vec<T> {
        let len = self.n_weight + self.n_bias;
        let n = g.len().checked_div(self.dim_out).unwrap_or(0);
        super::flops::add(2 * n as u64 * self.macs_per_row());
        if n == 0 || len == 0 {
            return vec![T::zero(); len];
        }
        let per = n.div_ceil(W_CHUNKS);
        let sl = BW_ROWS * self.scratch_len();
        let avx = has_avx2();
        let partials: Vec<Vec<T>> = (0..n.div_ceil(per))
            .into_par_iter()
            .map(|c| {
                let mut acc = vec![T::zero(); len];
                let mut s = vec![T::zero(); sl];
                let (r0, r1) = (c * per, ((c + 1) * per).min(n));
                let xs = &x[r0 * self.dim_in..r1 * self.dim_in];
                let gs = &g[r0 * self.dim_out..r1 * self.dim_out];
                if avx {
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                    unsafe {
                        backward_w_rows_avx2(self, xs, gs, &mut acc, &mut s)
                    }
                } else {
                    self.backward_w_rows(xs, gs, &mut acc, &mut s);
                }
                acc
            })
            .collect();
        let mut out = vec![T::zero(); len];
        for part in &partials {
            for (a, &c) in out.iter_mut().zip(part) {
                *a += c;
            }
        }
        for p in &self.paths {
            let s = T::from_f64(p.scale);
            for v in &mut out[p.w_off..p.w_off + p.mul_in * p.mul_out] {
                *v *= s;
            }
        }
        out
    }
}

/// Rows per block of the weight gradient.
const BW_ROWS: usize = 16;

/// `∂W[u, ·] += Σ_{r,m} x[r, in, u, m] ∂y[r, m, ·]` for one path with `mul_out = MO` (the
/// gradient row in registers over the block), `gs` the block's `∂y` as `(row, m, v)`.
#[inline(always)]
fn bw_path<T: Real, const MO: usize>(
    p: &LinearPath,
    dim_in: usize,
    xb: &[T],
    gs: &[T],
    rb: usize,
    acc: &mut [T],
) {
    let d = p.d;
    let blk = d * MO;
    for u in 0..p.mul_in {
        let dw: &mut [T; MO] = (&mut acc[p.w_off + u * MO..p.w_off + (u + 1) * MO])
            .try_into()
            .expect("gradient row");
        let mut a = *dw;
        for r in 0..rb {
            let xr = &xb[r * dim_in..(r + 1) * dim_in];
            for m in 0..d {
                let xv = xr[p.in_off + u * d + m];
                let gm: &[T; MO] = gs[r * blk + m * MO..r * blk + (m + 1) * MO]
                    .try_into()
                    .expect("gradient block");
                for j in 0..MO {
                    a[j] += xv * gm[j];
                }
            }
        }
        *dw = a;
    }
}

/// Rows per parallel work item of the forward map.
const FWD_ROWS: usize = 16;

/// `y[out, v, m] += Σ_u x[in, u, m] W[u, v]` for one path with `mul_out = MO` known at compile
/// time (the accumulator rows stay in registers), `m` outer and `u` inner as in
/// [`path_fwd_dyn`], for `R` consecutive rows at once (`x` holds `R` rows of `dim_in`, `y` `R`
/// rows of `dim_out`): the rows' accumulators are independent, so their additions overlap
/// instead of waiting on one dependency chain per output row. Every output is the same sum in
/// the same order for any `R`, so the result is bitwise the same.
#[inline(always)]
fn path_fwd_rows<T: Real, const MO: usize, const R: usize>(
    p: &LinearPath,
    ws: &[T],
    x: &[T],
    dim_in: usize,
    y: &mut [T],
    dim_out: usize,
) {
    let w = &ws[p.w_off..p.w_off + p.mul_in * MO];
    let d = p.d;
    for m in 0..d {
        let mut acc = [[T::zero(); MO]; R];
        for u in 0..p.mul_in {
            let wr: &[T; MO] = w[u * MO..(u + 1) * MO].try_into().expect("weight row");
            let col = p.in_off + u * d + m;
            for (r, a) in acc.iter_mut().enumerate() {
                let xv = x[r * dim_in + col];
                for j in 0..MO {
                    a[j] += xv * wr[j];
                }
            }
        }
        for (r, a) in acc.iter().enumerate() {
            let yr = &mut y[r * dim_out..(r + 1) * dim_out];
            for (j, &v) in a.iter().enumerate() {
                yr[p.out_off + j * d + m] += v;
            }
        }
    }
}

/// [`path_fwd_rows`] of one row for any `mul_out` (scratch `s` of `d · mul_out`).
#[inline(always)]
fn path_fwd_dyn<T: Real>(p: &LinearPath, ws: &[T], xr: &[T], y: &mut [T], s: &mut [T]) {
    let (mo, d) = (p.mul_out, p.d);
    let s = &mut s[..d * mo];
    s.fill(T::zero());
    for m in 0..d {
        let acc = &mut s[m * mo..(m + 1) * mo];
        for u in 0..p.mul_in {
            let xv = xr[p.in_off + u * d + m];
            let wr = &ws[p.w_off + u * mo..p.w_off + (u + 1) * mo];
            for (a, &c) in acc.iter_mut().zip(wr) {
                *a += xv * c;
            }
        }
    }
    for v in 0..mo {
        for m in 0..d {
            y[p.out_off + v * d + m] += s[m * mo + v];
        }
    }
}

#[inline(always)]
fn forward_rows<T: Real>(
    plan: &LinearPlan,
    ws: &[T],
    b: Option<&[T]>,
    x: &[T],
    y: &mut [T],
    s: &mut [T],
) {
    let (di, dout) = (plan.dim_in, plan.dim_out);
    let blocks = x.len().checked_div(ROW_BLOCK * di).unwrap_or(0);
    for (xb, yb) in x
        .chunks_exact(ROW_BLOCK * di)
        .zip(y.chunks_exact_mut(ROW_BLOCK * dout))
    {
        plan.forward_block(ws, b, xb, yb, s);
    }
    for (xr, yr) in x[blocks * ROW_BLOCK * di..]
        .chunks_exact(di)
        .zip(y[blocks * ROW_BLOCK * dout..].chunks_exact_mut(dout))
    {
        plan.forward_row(ws, b, xr, yr, s);
    }
}

/// Rows the forward map runs together ([`LinearPlan::forward_block`]).
const ROW_BLOCK: usize = 4;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_rows_avx2<T: Real>(
    plan: &LinearPlan,
    ws: &[T],
    b: Option<&[T]>,
    x: &[T],
    y: &mut [T],
    s: &mut [T],
) {
    forward_rows(plan, ws, b, x, y, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn backward_w_rows_avx2<T: Real>(plan: &LinearPlan, x: &[T], g: &[T], acc: &mut [T], s: &mut [T]) {
    plan.backward_w_rows(x, g, acc, s)
}

/// Applies the fused linear map: `x` `(N, dim_in)`, `weight` `(n_weight,)`, optional `bias`
/// `(n_bias,)`. Differentiable (first order) in all three. CPU only.
pub(crate) fn fused_linear(
    plan: &Arc<LinearPlan>,
    x: &Tensor,
    weight: &Tensor,
    bias: Option<&Tensor>,
) -> Result<Tensor> {
    WeightBias(FusedLinear { plan: plan.clone() }).apply(x, weight, bias)
}

struct FusedLinear {
    plan: Arc<LinearPlan>,
}

impl WeightBiasOp for FusedLinear {
    const NAME: &'static str = "fused-linear";

    fn fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        b: Option<(&CpuStorage, &Layout)>,
    ) -> Result<(CpuStorage, Shape)> {
        let p = &self.plan;
        let lb = b.map(|(_, l)| (l, p.n_bias));
        let n = check_weight_bias(Self::NAME, lx, p.dim_in, lw, p.n_weight, lb)?;
        let dt = float_dtype_of(Self::NAME, &[sx, sw])?;
        let out = dispatch!(dt, T, {
            let bias = match b {
                Some((s, l)) => Some(cpu_slice::<T>(Self::NAME, "bias", s, l)?),
                None => None,
            };
            p.forward(
                cpu_slice::<T>(Self::NAME, "x", sx, lx)?,
                cpu_slice::<T>(Self::NAME, "weight", sw, lw)?,
                bias,
            )
        });
        Ok((out, Shape::from((n, p.dim_out))))
    }

    fn grads(&self, x: &Tensor, w: &Tensor, g: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let g = g.contiguous()?;
        let dx = g.apply_op2_no_bwd(
            w,
            &FusedLinearBackward {
                plan: self.plan.clone(),
                input: true,
            },
        )?;
        let dwb = x.apply_op2_no_bwd(
            &g,
            &FusedLinearBackward {
                plan: self.plan.clone(),
                input: false,
            },
        )?;
        let [dw, db] = split_grads(
            &dwb,
            [
                &Shape::from(self.plan.n_weight),
                &Shape::from(self.plan.n_bias),
            ],
        )?;
        Ok((dx, dw, db))
    }
}

/// Backward of [`FusedLinear`]: `input` selects `∂x` from `(∂y, W)`, otherwise `[∂W, ∂b]` from
/// `(x, ∂y)`.
struct FusedLinearBackward {
    plan: Arc<LinearPlan>,
    input: bool,
}

impl CustomOp2 for FusedLinearBackward {
    fn name(&self) -> &'static str {
        "fused-linear-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let p = &self.plan;
        let dt = float_dtype_of(name, &[s1, s2])?;
        if self.input {
            let n = rows_of(name, "grad", l1, p.dim_out)?;
            let out = dispatch!(
                dt,
                T,
                p.backward_x(
                    cpu_slice::<T>(name, "grad", s1, l1)?,
                    cpu_slice::<T>(name, "weight", s2, l2)?,
                )
            );
            Ok((out, Shape::from((n, p.dim_in))))
        } else {
            if l1.dims().first() != l2.dims().first() {
                bail!(
                    "{name}: x {:?} and grad {:?} rows differ",
                    l1.dims(),
                    l2.dims()
                );
            }
            let out = dispatch!(
                dt,
                T,
                p.backward_w(
                    cpu_slice::<T>(name, "x", s1, l1)?,
                    cpu_slice::<T>(name, "grad", s2, l2)?,
                )
            );
            Ok((out, Shape::from(p.n_weight + p.n_bias)))
        }
    }
}
