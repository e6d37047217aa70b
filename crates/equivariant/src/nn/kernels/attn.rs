//! Fused glue of the graph attention, each a candle custom op with a hand-written backward pass
//! that replaces a chain of small candle ops over `(E, ·)` tensors:
//!
//! * [`gather_add`]: `m[e] = a[src(e)] + b[dst(e)]` (the message of the tensor-field block);
//!   backward sums the edge gradients per source and per destination node (CSR, no atomics).
//! * [`alpha_logits`]: `z[e,h] = Σ_j slrelu(x[e,h,j]) w[h,j]` with Equiformer's
//!   SmoothLeakyReLU(0.2), the per-head dot of the attention logits.
//! * [`head_aggregate`]: `out[i,c] = Σ_{e→i} α[e, head(c)] v[e,c]`, the per-head weighted sum of
//!   the values into the destinations.
//!
//! Parallel over nodes (destination rows are disjoint) or over a fixed number of edge chunks
//! (for parameter gradients, summed in a fixed order so results are bitwise reproducible).

use candle_core::bail;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;
use std::sync::Arc;

use super::SyncPtr;
use super::common::{EdgeIndex, Real, cpu_slice, dims2, dispatch, float_dtype_of, split_grads};

/// Number of edge chunks of a parameter gradient (fixed, so the summation order is too).
const P_CHUNKS: usize = 16;

#[inline(always)]
fn zero<T: Real>() -> T {
    T::zero()
}

#[inline(always)]
fn from_f64<T: Real>(x: f64) -> T {
    T::from_f64(x)
}

// ---------------------------------------------------------------------------------------------
// gather_add

/// `m[e] = a[src(e)] + b[dst(e)]` for `a` `(n_src, D)`, `b` `(n_dst, D)`; returns `(E, D)`.
/// Differentiable (first order) in `a` and `b`. CPU only.
pub fn gather_add(a: &Tensor, b: &Tensor, index: &EdgeIndex) -> Result<Tensor> {
    a.contiguous()?.apply_op2(
        &b.contiguous()?,
        GatherAdd {
            index: index.clone(),
        },
    )
}

struct GatherAdd {
    index: EdgeIndex,
}

impl CustomOp2 for GatherAdd {
    fn name(&self) -> &'static str {
        "gather-add"
    }

    fn cpu_fwd(
        &self,
        sa: &CpuStorage,
        la: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (na, d) = dims2(name, "a", la)?;
        let (nb, db) = dims2(name, "b", lb)?;
        if na != self.index.n_src() || nb != self.index.n_dst() || db != d {
            bail!(
                "{name}: a {na}×{d}, b {nb}×{db} for {} → {} nodes",
                self.index.n_src(),
                self.index.n_dst()
            );
        }
        let e = self.index.n_edges();
        let dt = float_dtype_of(name, &[sa, sb])?;
        let out = dispatch!(dt, T, {
            let a = cpu_slice::<T>(name, "a", sa, la)?;
            let b = cpu_slice::<T>(name, "b", sb, lb)?;
            let (src, dst) = (self.index.src(), self.index.dst());
            let mut out = vec![zero::<T>(); e * d];
            if d > 0 {
                out.par_chunks_mut(d * 64).enumerate().for_each(|(c, blk)| {
                    for (k, row) in blk.chunks_exact_mut(d).enumerate() {
                        let ed = c * 64 + k;
                        let (s, t) = (src[ed] as usize, dst[ed] as usize);
                        let (ar, br) = (&a[s * d..(s + 1) * d], &b[t * d..(t + 1) * d]);
                        for j in 0..d {
                            row[j] = ar[j] + br[j];
                        }
                    }
                });
            }
            out
        });
        Ok((out, Shape::from((e, d))))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let da = g.apply_op1_no_bwd(&SegmentSum {
            index: self.index.clone(),
            by_src: true,
        })?;
        let db = g.apply_op1_no_bwd(&SegmentSum {
            index: self.index.clone(),
            by_src: false,
        })?;
        debug_assert_eq!(da.dims(), a.dims());
        debug_assert_eq!(db.dims(), b.dims());
        Ok((Some(da), Some(db)))
    }
}

/// `out[j] = Σ_{e: src(e) = j} g[e]` (or by destination): the gradient of a gather.
struct SegmentSum {
    index: EdgeIndex,
    by_src: bool,
}

impl CustomOp1 for SegmentSum {
    fn name(&self) -> &'static str {
        "segment-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (e, d) = dims2(name, "grad", l)?;
        if e != self.index.n_edges() {
            bail!("{name}: {e} rows for {} edges", self.index.n_edges());
        }
        let dt = float_dtype_of(name, &[s])?;
        let inner = &self.index.inner;
        let (csr, n) = if self.by_src {
            (&inner.by_src, inner.n_src)
        } else {
            (&inner.by_dst, inner.n_dst)
        };
        let out = dispatch!(dt, T, {
            let g = cpu_slice::<T>(name, "grad", s, l)?;
            let mut out = vec![zero::<T>(); n * d];
            if d > 0 {
                out.par_chunks_mut(d).enumerate().for_each(|(i, row)| {
                    for &ed in csr.row(i) {
                        let gr = &g[ed as usize * d..(ed as usize + 1) * d];
                        for j in 0..d {
                            row[j] += gr[j];
                        }
                    }
                });
            }
            out
        });
        Ok((out, Shape::from((n, d))))
    }
}

// ---------------------------------------------------------------------------------------------
// alpha_logits

#[inline(always)]
fn slrelu<T: Real>(x: T, alpha: T) -> (T, T) {
    let half = T::from_f64(0.5);
    let two = T::from_f64(2.0);
    let sg = T::one() / (T::one() + (T::zero() - x).exp());
    let (cp, cm) = ((T::one() + alpha) * half, (T::one() - alpha) * half);
    let t = two * sg - T::one();
    let y = cp * x + cm * x * t;
    let dy = cp + cm * (t + x * two * sg * (T::one() - sg));
    (y, dy)
}

/// `z[e,h] = Σ_j slrelu(x[e, h·k + j]) w[h,j]` for `x` `(E, H·k)` and `w` with `H·k` elements
/// (Equiformer's SmoothLeakyReLU with negative slope `alpha`); returns `(E, H)`.
/// Differentiable (first order) in `x` and `w`. CPU only.
pub fn alpha_logits(x: &Tensor, w: &Tensor, heads: usize, alpha: f64) -> Result<Tensor> {
    let w = w.flatten_all()?.contiguous()?;
    x.contiguous()?.apply_op2(&w, AlphaLogits { heads, alpha })
}

struct AlphaLogits {
    heads: usize,
    alpha: f64,
}

impl CustomOp2 for AlphaLogits {
    fn name(&self) -> &'static str {
        "alpha-logits"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (e, c) = dims2(name, "x", lx)?;
        let h = self.heads;
        if h == 0 || c % h != 0 || lw.dims() != [c] {
            bail!("{name}: x has {c} columns, w {:?}, {h} heads", lw.dims());
        }
        let dt = float_dtype_of(name, &[sx, sw])?;
        let k = c / h;
        let out = dispatch!(dt, T, {
            let x = cpu_slice::<T>(name, "x", sx, lx)?;
            let w = cpu_slice::<T>(name, "w", sw, lw)?;
            let al = from_f64::<T>(self.alpha);
            let mut out = vec![zero::<T>(); e * h];
            if c > 0 {
                out.par_chunks_mut(h * 256)
                    .zip(x.par_chunks(c * 256))
                    .for_each(|(zo, xs)| {
                        for (zr, xr) in zo.chunks_exact_mut(h).zip(xs.chunks_exact(c)) {
                            for hh in 0..h {
                                let mut s = zero::<T>();
                                for j in 0..k {
                                    s += slrelu(xr[hh * k + j], al).0 * w[hh * k + j];
                                }
                                zr[hh] = s;
                            }
                        }
                    });
            }
            out
        });
        Ok((out, Shape::from((e, h))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let both = x.apply_op3_no_bwd(
            w,
            &g,
            &AlphaLogitsBackward {
                heads: self.heads,
                alpha: self.alpha,
            },
        )?;
        let [dx, dw] = split_grads(&both, [x.shape(), w.shape()])?;
        Ok((Some(dx), Some(dw)))
    }
}

struct AlphaLogitsBackward {
    heads: usize,
    alpha: f64,
}

impl CustomOp3 for AlphaLogitsBackward {
    fn name(&self) -> &'static str {
        "alpha-logits-backward"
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
        let (e, c) = dims2(name, "x", lx)?;
        let h = self.heads;
        if h == 0 || c % h != 0 || lw.dims() != [c] || lg.dims() != [e, h] {
            bail!(
                "{name}: shapes x {:?}, w {:?}, grad {:?}",
                lx.dims(),
                lw.dims(),
                lg.dims()
            );
        }
        let dt = float_dtype_of(name, &[sx, sw, sg])?;
        let k = c / h;
        let out = dispatch!(dt, T, {
            let x = cpu_slice::<T>(name, "x", sx, lx)?;
            let w = cpu_slice::<T>(name, "w", sw, lw)?;
            let g = cpu_slice::<T>(name, "grad", sg, lg)?;
            let al = from_f64::<T>(self.alpha);
            let mut out = vec![zero::<T>(); e * c + c];
            let (dx, dw_out) = out.split_at_mut(e * c);
            if e > 0 && c > 0 {
                let chunk = e.div_ceil(P_CHUNKS).max(1);
                let parts: Vec<Vec<T>> = dx
                    .par_chunks_mut(chunk * c)
                    .zip(x.par_chunks(chunk * c).zip(g.par_chunks(chunk * h)))
                    .map(|(dxc, (xc, gc))| {
                        let mut dw = vec![zero::<T>(); c];
                        for ((dr, xr), gr) in dxc
                            .chunks_exact_mut(c)
                            .zip(xc.chunks_exact(c))
                            .zip(gc.chunks_exact(h))
                        {
                            for hh in 0..h {
                                let gg = gr[hh];
                                for j in 0..k {
                                    let q = hh * k + j;
                                    let (y, dy) = slrelu(xr[q], al);
                                    dw[q] += gg * y;
                                    dr[q] = gg * w[q] * dy;
                                }
                            }
                        }
                        dw
                    })
                    .collect();
                for p in &parts {
                    for (a, &b) in dw_out.iter_mut().zip(p) {
                        *a += b;
                    }
                }
            }
            out
        });
        Ok((out, Shape::from(e * c + c)))
    }
}

// ---------------------------------------------------------------------------------------------
// head_aggregate

/// `out[i,c] = Σ_{e→i} α[e, head(c)] v[e,c]` for values `v` `(E, D)`, weights `α` `(E, H)` and
/// the head of every column `head_of_col` (`D` entries `< H`); returns `(n_dst, D)`.
/// Differentiable (first order) in `v` and `α`. CPU only.
pub fn head_aggregate(
    v: &Tensor,
    alpha: &Tensor,
    head_of_col: &Arc<Vec<u32>>,
    index: &EdgeIndex,
) -> Result<Tensor> {
    v.contiguous()?.apply_op2(
        &alpha.contiguous()?,
        HeadAggregate {
            index: index.clone(),
            heads: head_of_col.clone(),
        },
    )
}

struct HeadAggregate {
    index: EdgeIndex,
    heads: Arc<Vec<u32>>,
}

fn check_agg(name: &str, op: &HeadAggregate, lv: &Layout, la: &Layout) -> Result<(usize, usize)> {
    let (e, d) = dims2(name, "v", lv)?;
    let (ea, h) = dims2(name, "alpha", la)?;
    if e != op.index.n_edges() || ea != e || d != op.heads.len() {
        bail!(
            "{name}: v {e}×{d}, alpha {ea}×{h} for {} edges and {} columns",
            op.index.n_edges(),
            op.heads.len()
        );
    }
    if op.heads.iter().any(|&k| k as usize >= h) {
        bail!("{name}: a column's head is out of range for {h} heads");
    }
    Ok((d, h))
}

impl CustomOp2 for HeadAggregate {
    fn name(&self) -> &'static str {
        "head-aggregate"
    }

    fn cpu_fwd(
        &self,
        sv: &CpuStorage,
        lv: &Layout,
        sa: &CpuStorage,
        la: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (d, h) = check_agg(name, self, lv, la)?;
        let dt = float_dtype_of(name, &[sv, sa])?;
        let n = self.index.n_dst();
        let csr = &self.index.inner.by_dst;
        let hc = &self.heads;
        let out = dispatch!(dt, T, {
            let v = cpu_slice::<T>(name, "v", sv, lv)?;
            let a = cpu_slice::<T>(name, "alpha", sa, la)?;
            let mut out = vec![zero::<T>(); n * d];
            if d > 0 {
                out.par_chunks_mut(d).enumerate().for_each(|(i, row)| {
                    for &ed in csr.row(i) {
                        let ed = ed as usize;
                        let vr = &v[ed * d..(ed + 1) * d];
                        let ar = &a[ed * h..(ed + 1) * h];
                        for c in 0..d {
                            row[c] += ar[hc[c] as usize] * vr[c];
                        }
                    }
                });
            }
            out
        });
        Ok((out, Shape::from((n, d))))
    }

    fn bwd(
        &self,
        v: &Tensor,
        a: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let both = v.apply_op3_no_bwd(
            a,
            &g,
            &HeadAggregateBackward {
                inner: HeadAggregate {
                    index: self.index.clone(),
                    heads: self.heads.clone(),
                },
            },
        )?;
        let [dv, da] = split_grads(&both, [v.shape(), a.shape()])?;
        Ok((Some(dv), Some(da)))
    }
}

/// `[∂v (E·D), ∂α (E·H)]` from `(v, α, ∂out)`: `∂v[e,c] = α[e,h(c)] g[dst e, c]`,
/// `∂α[e,h] = Σ_{c: h(c) = h} v[e,c] g[dst e, c]`. Parallel over destinations (each edge has
/// one).
struct HeadAggregateBackward {
    inner: HeadAggregate,
}

impl CustomOp3 for HeadAggregateBackward {
    fn name(&self) -> &'static str {
        "head-aggregate-backward"
    }

    fn cpu_fwd(
        &self,
        sv: &CpuStorage,
        lv: &Layout,
        sa: &CpuStorage,
        la: &Layout,
        sg: &CpuStorage,
        lg: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let op = &self.inner;
        let (d, h) = check_agg(name, op, lv, la)?;
        let n = op.index.n_dst();
        if lg.dims() != [n, d] {
            bail!("{name}: gradient {:?}, expected [{n}, {d}]", lg.dims());
        }
        let dt = float_dtype_of(name, &[sv, sa, sg])?;
        let e = op.index.n_edges();
        let csr = &op.index.inner.by_dst;
        let hc = &op.heads;
        let out = dispatch!(dt, T, {
            let v = cpu_slice::<T>(name, "v", sv, lv)?;
            let a = cpu_slice::<T>(name, "alpha", sa, la)?;
            let g = cpu_slice::<T>(name, "grad", sg, lg)?;
            let mut out = vec![zero::<T>(); e * d + e * h];
            let ptr = SyncPtr(out.as_mut_ptr());
            (0..n).into_par_iter().for_each(|i| {
                let gr = &g[i * d..(i + 1) * d];
                for &ed in csr.row(i) {
                    let ed = ed as usize;
                    let vr = &v[ed * d..(ed + 1) * d];
                    let ar = &a[ed * h..(ed + 1) * h];
                    // SAFETY: every edge has exactly one destination, so the rows `ed` of ∂v
                    // and ∂α are written by this task only, and they lie inside `out`.
                    let (dv, da) = unsafe {
                        (
                            std::slice::from_raw_parts_mut(ptr.get().add(ed * d), d),
                            std::slice::from_raw_parts_mut(ptr.get().add(e * d + ed * h), h),
                        )
                    };
                    for c in 0..d {
                        let k = hc[c] as usize;
                        dv[c] = ar[k] * gr[c];
                        da[k] += vr[c] * gr[c];
                    }
                }
            });
            out
        });
        Ok((out, Shape::from(e * d + e * h)))
    }
}

// ---------------------------------------------------------------------------------------------
// head_sums / head_select: the value map after the aggregation

/// `U[i·H + h, :] = Σ_{e→i} α[e,h] u[e,:]` for `u` `(E, D)` and `α` `(E, H)`; returns
/// `(n_dst·H, D)`. With a linear map `W` after it, `(W U)[i·H + h(c), c]` is the per-head
/// aggregate of `W u` ([`head_select`]), on `n_dst·H` rows instead of `E`. Differentiable
/// (first order) in `u` and `α`. CPU only.
pub fn head_sums(u: &Tensor, alpha: &Tensor, index: &EdgeIndex) -> Result<Tensor> {
    u.contiguous()?.apply_op2(
        &alpha.contiguous()?,
        HeadSums {
            index: index.clone(),
        },
    )
}

struct HeadSums {
    index: EdgeIndex,
}

impl HeadSums {
    fn check(&self, name: &str, lu: &Layout, la: &Layout) -> Result<(usize, usize)> {
        let (e, d) = dims2(name, "u", lu)?;
        let (ea, h) = dims2(name, "alpha", la)?;
        if e != self.index.n_edges() || ea != e {
            bail!(
                "{name}: u {e}×{d}, alpha {ea}×{h} for {} edges",
                self.index.n_edges()
            );
        }
        Ok((d, h))
    }
}

impl CustomOp2 for HeadSums {
    fn name(&self) -> &'static str {
        "head-sums"
    }

    fn cpu_fwd(
        &self,
        su: &CpuStorage,
        lu: &Layout,
        sa: &CpuStorage,
        la: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (d, h) = self.check(name, lu, la)?;
        let dt = float_dtype_of(name, &[su, sa])?;
        let n = self.index.n_dst();
        let csr = &self.index.inner.by_dst;
        let out = dispatch!(dt, T, {
            let u = cpu_slice::<T>(name, "u", su, lu)?;
            let a = cpu_slice::<T>(name, "alpha", sa, la)?;
            let mut out = vec![zero::<T>(); n * h * d];
            if d > 0 && h > 0 {
                out.par_chunks_mut(h * d).enumerate().for_each(|(i, acc)| {
                    for &ed in csr.row(i) {
                        let ed = ed as usize;
                        let ur = &u[ed * d..(ed + 1) * d];
                        for k in 0..h {
                            let w = a[ed * h + k];
                            for (o, &x) in acc[k * d..(k + 1) * d].iter_mut().zip(ur) {
                                *o += w * x;
                            }
                        }
                    }
                });
            }
            out
        });
        Ok((out, Shape::from((n * h, d))))
    }

    fn bwd(
        &self,
        u: &Tensor,
        a: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        let both = u.apply_op3_no_bwd(
            a,
            &g,
            &HeadSumsBackward {
                inner: HeadSums {
                    index: self.index.clone(),
                },
            },
        )?;
        let [du, da] = split_grads(&both, [u.shape(), a.shape()])?;
        Ok((Some(du), Some(da)))
    }
}

/// `[∂u (E·D), ∂α (E·H)]`: `∂u[e,:] = Σ_h α[e,h] G[dst e·H + h, :]`,
/// `∂α[e,h] = ⟨u[e,:], G[dst e·H + h, :]⟩`. Parallel over destinations.
struct HeadSumsBackward {
    inner: HeadSums,
}

impl CustomOp3 for HeadSumsBackward {
    fn name(&self) -> &'static str {
        "head-sums-backward"
    }

    fn cpu_fwd(
        &self,
        su: &CpuStorage,
        lu: &Layout,
        sa: &CpuStorage,
        la: &Layout,
        sg: &CpuStorage,
        lg: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let op = &self.inner;
        let (d, h) = op.check(name, lu, la)?;
        let n = op.index.n_dst();
        if lg.dims() != [n * h, d] {
            bail!(
                "{name}: gradient {:?}, expected [{}, {d}]",
                lg.dims(),
                n * h
            );
        }
        let dt = float_dtype_of(name, &[su, sa, sg])?;
        let e = op.index.n_edges();
        let csr = &op.index.inner.by_dst;
        let out = dispatch!(dt, T, {
            let u = cpu_slice::<T>(name, "u", su, lu)?;
            let a = cpu_slice::<T>(name, "alpha", sa, la)?;
            let g = cpu_slice::<T>(name, "grad", sg, lg)?;
            let mut out = vec![zero::<T>(); e * d + e * h];
            let ptr = SyncPtr(out.as_mut_ptr());
            (0..n).into_par_iter().for_each(|i| {
                let gi = &g[i * h * d..(i + 1) * h * d];
                for &ed in csr.row(i) {
                    let ed = ed as usize;
                    let ur = &u[ed * d..(ed + 1) * d];
                    // SAFETY: every edge has exactly one destination, so rows `ed` of ∂u and ∂α
                    // are written by this task only, and they lie inside `out`.
                    let (du, da) = unsafe {
                        (
                            std::slice::from_raw_parts_mut(ptr.get().add(ed * d), d),
                            std::slice::from_raw_parts_mut(ptr.get().add(e * d + ed * h), h),
                        )
                    };
                    for k in 0..h {
                        let w = a[ed * h + k];
                        let gk = &gi[k * d..(k + 1) * d];
                        let mut dot = zero::<T>();
                        for c in 0..d {
                            du[c] += w * gk[c];
                            dot += ur[c] * gk[c];
                        }
                        da[k] = dot;
                    }
                }
            });
            out
        });
        Ok((out, Shape::from(e * d + e * h)))
    }
}

/// `out[i,c] = y[i·H + head(c), c]` for `y` `(n·H, D)`; returns `(n, D)`. Differentiable (first
/// order). CPU only.
pub fn head_select(y: &Tensor, head_of_col: &Arc<Vec<u32>>, heads: usize) -> Result<Tensor> {
    y.contiguous()?.apply_op1(HeadSelect {
        heads: head_of_col.clone(),
        h: heads,
        backward: false,
    })
}

struct HeadSelect {
    heads: Arc<Vec<u32>>,
    h: usize,
    /// The transposed map (scatter of `(n, D)` into zeros `(n·H, D)`).
    backward: bool,
}

impl CustomOp1 for HeadSelect {
    fn name(&self) -> &'static str {
        if self.backward {
            "head-select-backward"
        } else {
            "head-select"
        }
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (rows, d) = dims2(name, "input", l)?;
        let h = self.h;
        if d != self.heads.len() || h == 0 || self.heads.iter().any(|&k| k as usize >= h) {
            bail!(
                "{name}: {d} columns, {} column heads, {h} heads",
                self.heads.len()
            );
        }
        if !self.backward && !rows.is_multiple_of(h) {
            bail!("{name}: {rows} rows are not a multiple of {h} heads");
        }
        let dt = float_dtype_of(name, &[s])?;
        let n = if self.backward { rows } else { rows / h };
        let hc = &self.heads;
        let out = dispatch!(dt, T, {
            let x = cpu_slice::<T>(name, "input", s, l)?;
            if self.backward {
                let mut out = vec![zero::<T>(); n * h * d];
                for i in 0..n {
                    for c in 0..d {
                        out[(i * h + hc[c] as usize) * d + c] = x[i * d + c];
                    }
                }
                out
            } else {
                let mut out = vec![zero::<T>(); n * d];
                for i in 0..n {
                    for c in 0..d {
                        out[i * d + c] = x[(i * h + hc[c] as usize) * d + c];
                    }
                }
                out
            }
        });
        let shape = if self.backward {
            Shape::from((n * h, d))
        } else {
            Shape::from((n, d))
        };
        Ok((out, shape))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, g: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(g.contiguous()?.apply_op1_no_bwd(&HeadSelect {
            heads: self.heads.clone(),
            h: self.h,
            backward: true,
        })?))
    }
}
