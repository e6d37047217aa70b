//! The fused per-edge tensor product with gather and scatter:
//!
//! `out[i] = Σ_{e: src(e)→i} TP(x1[src(e)], x2[e]; w[e])`
//!
//! where `TP` is a list of `uvw`/`uvu` paths (the formula of fixtures/oracle/README.md, with each
//! path's Clebsch–Gordan tensor stored sparsely and pre-multiplied by its path weight), `x1` are
//! node features, `x2` per-edge attributes (typically edge harmonics) and `w` per-edge weights
//! (one row per edge) or one shared weight vector. Forward and backward (to `x1`, `x2` and `w`)
//! never materialize per-path or per-edge intermediates beyond a few scratch rows per thread.
//!
//! Parallelization: the forward pass runs over destination nodes (each thread owns the output rows
//! it writes), the backward pass over source nodes (each thread owns the `x1` gradient rows it
//! writes; per-edge gradients of `x2` and `w` are written exactly once). Shared-weight gradients
//! are accumulated per fixed block of nodes and summed in block order, so results do not depend
//! on the thread count or on scheduling.
//!
//! Inner loops run over the multiplicity index `u` or the output multiplicity `w`, on features
//! held in a *block-transposed* layout (`[m][u]` inside each irrep block instead of the mul-major
//! `[u][m]`), so they are contiguous and vectorize; on x86-64 an AVX2+FMA copy of the loops is
//! selected at run time.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Storage, Tensor, bail};
use rayon::prelude::*;
use std::mem::MaybeUninit;
use std::sync::Arc;

use super::SyncPtr;
use super::common::{
    EdgeIndex, Real, cpu_slice, dispatch, expect_dims, float_dtype_of, has_avx2, with_float,
};
#[cfg(target_arch = "x86_64")]
use super::simd;

/// How a path couples multiplicities (e3nn's connection modes used here).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathMode {
    /// Fully connected: `out[w] += Σ_{u,v} W[u,v,w] (a[u] ⊗ b[v])`; weights `(mul1, mul2, mul_out)`.
    Uvw,
    /// Depthwise: `out[u] += Σ_v W[u,v] (a[u] ⊗ b[v])`, `mul_out == mul1`; weights `(mul1, mul2)`.
    Uvu,
}

/// One path of a tensor product, as the kernel needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct KernelPath {
    /// Connection mode.
    pub mode: PathMode,
    /// Index of the input-1 block.
    pub i1: usize,
    /// Index of the input-2 block.
    pub i2: usize,
    /// Index of the output block.
    pub i_out: usize,
    /// Path weight (normalization) multiplying the Clebsch–Gordan coefficients.
    pub path_weight: f64,
}

/// Errors compiling a fused tensor-product plan.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusedTpError {
    /// A path refers to a block that does not exist.
    #[error("path {path}: {side} block index {index} out of range ({n} blocks)")]
    BlockOutOfRange {
        /// Path number.
        path: usize,
        /// `in1`, `in2` or `out`.
        side: &'static str,
        /// Offending index.
        index: usize,
        /// Number of blocks on that side.
        n: usize,
    },
    /// The degrees of a path violate the triangle rule.
    #[error("path {path}: l_out {l_out} is not in {l1} ⊗ {l2}")]
    Triangle {
        /// Path number.
        path: usize,
        /// Degree of input 1.
        l1: usize,
        /// Degree of input 2.
        l2: usize,
        /// Degree of the output.
        l_out: usize,
    },
    /// A `uvu` path whose output multiplicity differs from input 1's.
    #[error("path {path}: uvu needs mul_out == mul1, got {mul_out} and {mul1}")]
    UvuMul {
        /// Path number.
        path: usize,
        /// Input-1 multiplicity.
        mul1: usize,
        /// Output multiplicity.
        mul_out: usize,
    },
    /// A path of the plan has no weights (the fused kernel always takes weights).
    #[error("path {path} is unweighted; the fused kernel needs weighted paths")]
    Unweighted {
        /// Path number.
        path: usize,
    },
    /// The CG tensor given for a path has the wrong size.
    #[error("path {path}: CG tensor has {got} entries, expected {expected}")]
    CgSize {
        /// Path number.
        path: usize,
        /// Entries received.
        got: usize,
        /// Entries expected.
        expected: usize,
    },
}

#[derive(Debug, Clone)]
struct Block {
    mul: usize,
    dim: usize,
    off: usize,
}

#[derive(Debug, Clone)]
struct CPath {
    mode: PathMode,
    mul1: usize,
    mul2: usize,
    mulo: usize,
    d1: usize,
    d2: usize,
    dout: usize,
    off1: usize,
    off2: usize,
    offo: usize,
    woff: usize,
    cg: (usize, usize),
    /// Range of the dense coupling table in `FusedTp::dense*` (`mul2 = 1` paths with
    /// `d1·dout ≤ MAX_COUPLED`; empty otherwise): `C[i, j, k]·path_weight` at
    /// `j·padded8(d1·dout) + i·dout + k`, each `j` slice zero-padded to a multiple of 8.
    dense: (usize, usize),
}

/// A tensor-product plan compiled for the fused kernels: block offsets, weight offsets and the
/// nonzero Clebsch–Gordan entries of every path (scaled by the path weight), flattened.
#[derive(Debug, Clone)]
pub struct FusedTp {
    in1: Vec<Block>,
    out: Vec<Block>,
    paths: Vec<CPath>,
    /// Flattened CG entries: (i, j, k) inside the path's blocks.
    ijk: Vec<[u16; 3]>,
    c64: Vec<f64>,
    c32: Vec<f32>,
    /// Dense per-`j` coupling tables of the `mul2 = 1` paths (see `CPath::dense`).
    dense64: Vec<f64>,
    dense32: Vec<f32>,
    dim1: usize,
    dim2: usize,
    dim_out: usize,
    weight_numel: usize,
    scratch: usize,
}

fn blocks(irreps: &[(usize, usize)]) -> (Vec<Block>, usize) {
    let mut off = 0;
    let b = irreps
        .iter()
        .map(|&(mul, l)| {
            let b = Block {
                mul,
                dim: 2 * l + 1,
                off,
            };
            off += mul * (2 * l + 1);
            b
        })
        .collect();
    (b, off)
}

impl FusedTp {
    /// Compiles a plan. Irreps are given as `(mul, l)` blocks in order (parity does not enter the
    /// arithmetic), `paths` in weight order, and `cg(l1, l2, l_out)` returns the real
    /// Clebsch–Gordan tensor `C[i][j][k]` flattened row-major (shape `(2l1+1, 2l2+1, 2l_out+1)`).
    pub fn new(
        irreps1: &[(usize, usize)],
        irreps2: &[(usize, usize)],
        irreps_out: &[(usize, usize)],
        paths: &[KernelPath],
        cg: impl Fn(usize, usize, usize) -> Vec<f64>,
    ) -> std::result::Result<Self, FusedTpError> {
        let (in1, dim1) = blocks(irreps1);
        let (in2, dim2) = blocks(irreps2);
        let (out, dim_out) = blocks(irreps_out);
        let mut cpaths = Vec::new();
        let (mut ijk, mut c64) = (Vec::new(), Vec::new());
        let mut woff = 0;
        let mut scratch = 1;
        let mut dense64 = Vec::new();
        for (n, p) in paths.iter().enumerate() {
            for (side, index, len) in [
                ("in1", p.i1, in1.len()),
                ("in2", p.i2, in2.len()),
                ("out", p.i_out, out.len()),
            ] {
                if index >= len {
                    return Err(FusedTpError::BlockOutOfRange {
                        path: n,
                        side,
                        index,
                        n: len,
                    });
                }
            }
            let (b1, b2, bo) = (&in1[p.i1], &in2[p.i2], &out[p.i_out]);
            let (l1, l2, lo) = (irreps1[p.i1].1, irreps2[p.i2].1, irreps_out[p.i_out].1);
            if lo < l1.abs_diff(l2) || lo > l1 + l2 {
                return Err(FusedTpError::Triangle {
                    path: n,
                    l1,
                    l2,
                    l_out: lo,
                });
            }
            if p.mode == PathMode::Uvu && bo.mul != b1.mul {
                return Err(FusedTpError::UvuMul {
                    path: n,
                    mul1: b1.mul,
                    mul_out: bo.mul,
                });
            }
            let c = cg(l1, l2, lo);
            let expected = b1.dim * b2.dim * bo.dim;
            if c.len() != expected {
                return Err(FusedTpError::CgSize {
                    path: n,
                    got: c.len(),
                    expected,
                });
            }
            let start = ijk.len();
            for i in 0..b1.dim {
                for j in 0..b2.dim {
                    for k in 0..bo.dim {
                        let v = c[(i * b2.dim + j) * bo.dim + k];
                        if v.abs() > 1e-14 {
                            ijk.push([i as u16, j as u16, k as u16]);
                            c64.push(v * p.path_weight);
                        }
                    }
                }
            }
            let numel = match p.mode {
                PathMode::Uvw => b1.mul * b2.mul * bo.mul,
                PathMode::Uvu => b1.mul * b2.mul,
            };
            let dense_start = dense64.len();
            if b2.mul == 1 && b1.dim * bo.dim <= MAX_COUPLED {
                for j in 0..b2.dim {
                    for i in 0..b1.dim {
                        for k in 0..bo.dim {
                            let v = c[(i * b2.dim + j) * bo.dim + k];
                            dense64.push(if v.abs() > 1e-14 {
                                v * p.path_weight
                            } else {
                                0.0
                            });
                        }
                    }
                    let n = b1.dim * bo.dim;
                    dense64.resize(dense64.len() + padded8(n) - n, 0.0);
                }
            }
            cpaths.push(CPath {
                mode: p.mode,
                mul1: b1.mul,
                mul2: b2.mul,
                mulo: bo.mul,
                d1: b1.dim,
                d2: b2.dim,
                dout: bo.dim,
                off1: b1.off,
                off2: b2.off,
                offo: bo.off,
                woff,
                cg: (start, ijk.len()),
                dense: (dense_start, dense64.len()),
            });
            woff += numel;
            scratch = scratch.max(bo.dim * b2.mul * b1.mul);
        }
        let c32 = c64.iter().map(|&v| v as f32).collect();
        let dense32 = dense64.iter().map(|&v| v as f32).collect();
        Ok(Self {
            in1,
            out,
            paths: cpaths,
            ijk,
            c64,
            c32,
            dense64,
            dense32,
            dim1,
            dim2,
            dim_out,
            weight_numel: woff,
            scratch,
        })
    }

    /// Compiles a tensor-product plan of [`crate::tp`] (its paths, path weights, weight layout and
    /// Clebsch–Gordan tensors) into the flattened sparse form the kernels run.
    pub fn from_plan(
        plan: &crate::tp::TensorProductPlan,
    ) -> std::result::Result<Self, FusedTpError> {
        let ls = |ir: &crate::irreps::Irreps| -> Vec<(usize, usize)> {
            ir.iter().map(|b| (b.mul, b.ir.l() as usize)).collect()
        };
        let mut paths = Vec::with_capacity(plan.paths().len());
        for (n, p) in plan.paths().iter().enumerate() {
            if !p.has_weight {
                return Err(FusedTpError::Unweighted { path: n });
            }
            paths.push(KernelPath {
                mode: match p.mode {
                    crate::tp::ConnectionMode::Uvw => PathMode::Uvw,
                    crate::tp::ConnectionMode::Uvu => PathMode::Uvu,
                },
                i1: p.i_in1,
                i2: p.i_in2,
                i_out: p.i_out,
                path_weight: p.path_weight,
            });
        }
        let compiled = Self::new(
            &ls(plan.irreps_in1()),
            &ls(plan.irreps_in2()),
            &ls(plan.irreps_out()),
            &paths,
            |l1, l2, l3| {
                plan.paths()
                    .iter()
                    .find(|p| p.l == [l1 as u32, l2 as u32, l3 as u32])
                    .map(|p| p.cg().data.clone())
                    .unwrap_or_default()
            },
        )?;
        // The plan's weight layout must be the one the kernel derives (paths in order).
        debug_assert!(
            plan.paths()
                .iter()
                .zip(&compiled.paths)
                .all(|(a, b)| a.weight_offset == b.woff)
        );
        Ok(compiled)
    }

    /// Width of input 1 (node features).
    pub fn dim1(&self) -> usize {
        self.dim1
    }

    /// Width of input 2 (edge attributes).
    pub fn dim2(&self) -> usize {
        self.dim2
    }

    /// Width of the output.
    pub fn dim_out(&self) -> usize {
        self.dim_out
    }

    /// Number of weights per edge (or shared).
    pub fn weight_numel(&self) -> usize {
        self.weight_numel
    }

    /// Number of paths.
    pub fn n_paths(&self) -> usize {
        self.paths.len()
    }

    /// Number of stored (nonzero) CG coefficients over all paths.
    pub fn n_coefficients(&self) -> usize {
        self.c64.len()
    }

    /// The f64 reference evaluation of one sample, written for clarity from the mul-major formula
    /// (no transposition, no fusion): `out += TP(a, b; w)`. Used to test the kernels.
    pub fn reference_f64(&self, a: &[f64], b: &[f64], w: &[f64], out: &mut [f64]) {
        for p in &self.paths {
            let (s, e) = p.cg;
            for n in s..e {
                let [i, j, k] = self.ijk[n].map(usize::from);
                let c = self.c64[n];
                for u in 0..p.mul1 {
                    for v in 0..p.mul2 {
                        let ab = c * a[p.off1 + u * p.d1 + i] * b[p.off2 + v * p.d2 + j];
                        match p.mode {
                            PathMode::Uvw => {
                                for ww in 0..p.mulo {
                                    out[p.offo + ww * p.dout + k] +=
                                        w[p.woff + (u * p.mul2 + v) * p.mulo + ww] * ab;
                                }
                            }
                            PathMode::Uvu => {
                                out[p.offo + u * p.dout + k] += w[p.woff + u * p.mul2 + v] * ab;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Copies a mul-major row into block-transposed layout (writes every element of `dst`).
#[inline(always)]
fn to_bt<T: Copy>(blocks: &[Block], src: &[T], dst: &mut [MaybeUninit<T>]) {
    for b in blocks {
        let n = b.mul * b.dim;
        let (s, d) = (&src[b.off..b.off + n], &mut dst[b.off..b.off + n]);
        match b.dim {
            1 => to_bt_dim::<T, 1>(s, d),
            3 => to_bt_dim::<T, 3>(s, d),
            5 => to_bt_dim::<T, 5>(s, d),
            7 => to_bt_dim::<T, 7>(s, d),
            dim => {
                for (u, c) in s.chunks_exact(dim).enumerate() {
                    for (m, &v) in c.iter().enumerate() {
                        d[m * b.mul + u].write(v);
                    }
                }
            }
        }
    }
}

/// [`to_bt`] of one block of `D`-dimensional irreps: `s` is `mul × D`, `d` is `D × mul`.
#[inline(always)]
fn to_bt_dim<T: Copy, const D: usize>(s: &[T], d: &mut [MaybeUninit<T>]) {
    let mul = s.len() / D;
    for m in 0..D {
        for (x, c) in d[m * mul..(m + 1) * mul].iter_mut().zip(s.chunks_exact(D)) {
            x.write(c[m]);
        }
    }
}

/// Writes a block-transposed row back to mul-major layout (every element of `dst`).
#[inline(always)]
fn from_bt<T: Copy>(blocks: &[Block], src: &[T], dst: &mut [MaybeUninit<T>]) {
    for b in blocks {
        let n = b.mul * b.dim;
        let (s, d) = (&src[b.off..b.off + n], &mut dst[b.off..b.off + n]);
        match b.dim {
            1 => from_bt_dim::<T, 1>(s, d),
            3 => from_bt_dim::<T, 3>(s, d),
            5 => from_bt_dim::<T, 5>(s, d),
            7 => from_bt_dim::<T, 7>(s, d),
            dim => {
                for (u, c) in d.chunks_exact_mut(dim).enumerate() {
                    for (m, x) in c.iter_mut().enumerate() {
                        x.write(s[m * b.mul + u]);
                    }
                }
            }
        }
    }
}

/// [`from_bt`] of one block of `D`-dimensional irreps: `s` is `D × mul`, `d` is `mul × D`.
#[inline(always)]
fn from_bt_dim<T: Copy, const D: usize>(s: &[T], d: &mut [MaybeUninit<T>]) {
    let mul = s.len() / D;
    for m in 0..D {
        for (c, &v) in d.chunks_exact_mut(D).zip(&s[m * mul..(m + 1) * mul]) {
            c[m].write(v);
        }
    }
}

/// `rows × dim` values written by `fill(row_index, row)`, rows in parallel, without zeroing
/// first; `fill` must write every element of its row.
fn par_rows<T: Send>(
    rows: usize,
    dim: usize,
    fill: impl Fn(usize, &mut [MaybeUninit<T>]) + Sync + Send,
) -> Vec<T> {
    let n = rows * dim;
    let mut out = Vec::with_capacity(n);
    if dim > 0 {
        out.spare_capacity_mut()[..n]
            .par_chunks_mut(dim)
            .enumerate()
            .for_each(|(r, row)| fill(r, row));
    }
    // SAFETY: the rows cover `out[..n]` and `fill` writes every element of its row (the
    // layout copies do: the blocks tile the row).
    unsafe { out.set_len(n) };
    out
}

#[inline(always)]
fn axpy<T: Real>(y: &mut [T], a: T, x: &[T]) {
    for (y, &x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

#[inline(always)]
fn dot<T: Real>(x: &[T], y: &[T]) -> T {
    let mut acc = [T::zero(); 8];
    let mut xc = x.chunks_exact(8);
    let mut yc = y.chunks_exact(8);
    for (a, b) in (&mut xc).zip(&mut yc) {
        for l in 0..8 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut s = T::zero();
    for (&a, &b) in xc.remainder().iter().zip(yc.remainder()) {
        s += a * b;
    }
    (acc[0] + acc[4]) + (acc[1] + acc[5]) + (acc[2] + acc[6]) + (acc[3] + acc[7]) + s
}

/// Largest `(2l1+1)·(2l_out+1)` handled by the coupling-matrix fast path (l ≤ 3).
const MAX_COUPLED: usize = 49;

/// Length of the coupling-matrix buffers: [`MAX_COUPLED`] rounded up to a multiple of 8.
const SMAX: usize = 56;

/// `n` rounded up to a multiple of 8 (the coupling tables' row stride).
const fn padded8(n: usize) -> usize {
    n.div_ceil(8) * 8
}

/// `y += a·x` with the length dispatched to a fixed-size copy for common multiplicities.
#[inline(always)]
fn axpy_fixed<T: Real>(y: &mut [T], a: T, x: &[T]) {
    macro_rules! fixed {
        ($n:literal) => {{
            let y: &mut [T; $n] = (&mut y[..$n]).try_into().expect("len");
            let x: &[T; $n] = x[..$n].try_into().expect("len");
            for j in 0..$n {
                y[j] += a * x[j];
            }
        }};
    }
    match y.len() {
        4 => fixed!(4),
        8 => fixed!(8),
        16 => fixed!(16),
        32 => fixed!(32),
        64 => fixed!(64),
        _ => axpy(y, a, x),
    }
}

/// The coupling matrix of one path with `mul2 = 1`: `s[i][k] = Σ_j C[i,j,k] b[j]` (row-major
/// `d1 × dout`), so that `t[k][u] = Σ_i s[i][k] a[i][u]`. Returns false when the degrees are too
/// large for the stack buffer (the caller then uses the sparse loop).
#[inline(always)]
fn coupling<T: Real>(p: &CPath, dense: &[T], b: &[T], s: &mut [T; SMAX], simd: bool) -> bool {
    let n = p.d1 * p.dout;
    if p.mul2 != 1 || n > MAX_COUPLED {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    if simd
        && let (Some(cf), Some(bf), Some(sf)) = (
            T::as_f32(&dense[p.dense.0..p.dense.1]),
            T::as_f32(&b[..p.d2]),
            T::as_f32_mut(s),
        )
    {
        // SAFETY: `simd` is set only after AVX2 and FMA were detected at run time.
        unsafe { simd::coupling(cf, bf, padded8(n), sf) };
        return true;
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = simd;
    // Dense over the `2l+1` harmonics components (the tables are small; the zeros cost less than
    // the sparse loop's index arithmetic and dependent scalar updates), in whole blocks of 8
    // (the tables are zero-padded) so that the loop is vectorized.
    let n8 = padded8(n);
    let s = &mut s[..n8];
    s.fill(T::zero());
    for (cj, &bj) in dense[p.dense.0..p.dense.1].chunks_exact(n8).zip(b) {
        for (sv, cv) in s.chunks_exact_mut(8).zip(cj.chunks_exact(8)) {
            for l in 0..8 {
                sv[l] += bj * cv[l];
            }
        }
    }
    true
}

/// Backward of [`coupling`] to the edge attributes: `gb[j] += Σ_{i,k} C[i,j,k]·dd[i][k]`, where
/// `dd[i][k]` is the gradient of the coupling matrix entry `s[i][k]` (dense over the tables).
#[inline(always)]
fn coupling_backward<T: Real>(p: &CPath, dense: &[T], dd: &[T; SMAX], gb: &mut [T], simd: bool) {
    // `dd` is zero past `d1·dout`, as are the tables' padding.
    let n8 = padded8(p.d1 * p.dout);
    #[cfg(target_arch = "x86_64")]
    if simd
        && let (Some(cf), Some(df), Some(gf)) = (
            T::as_f32(&dense[p.dense.0..p.dense.1]),
            T::as_f32(dd),
            T::as_f32_mut(&mut gb[..p.d2]),
        )
    {
        // SAFETY: `simd` is set only after AVX2 and FMA were detected at run time.
        unsafe { simd::coupling_backward(cf, df, n8, gf) };
        return;
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = simd;
    for (cj, g) in dense[p.dense.0..p.dense.1]
        .chunks_exact(n8)
        .zip(gb.iter_mut())
    {
        let mut acc = [T::zero(); 8];
        for (cv, dv) in cj.chunks_exact(8).zip(dd[..n8].chunks_exact(8)) {
            for l in 0..8 {
                acc[l] += cv[l] * dv[l];
            }
        }
        *g += (acc[0] + acc[4]) + (acc[1] + acc[5]) + (acc[2] + acc[6]) + (acc[3] + acc[7]);
    }
}

/// `t[k][v][u] = Σ c b[v][j] aT[i][u]` for one uvw path (overwrites `t`, of length
/// `dout·mul2·mul1`), given the path's [`coupling`] matrix and whether it applies. With `simd`
/// (f32, AVX2 and FMA detected) a `mul2 = 1` path with a multiple of 8 input channels runs the
/// vectorized [`simd::couple`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn uvw_t<T: Real>(
    p: &CPath,
    ijk: &[[u16; 3]],
    c: &[T],
    a: &[T],
    b: &[T],
    t: &mut [T],
    simd: bool,
    (s, coupled): (&[T; SMAX], bool),
) {
    let (mul1, mul2) = (p.mul1, p.mul2);
    #[cfg(target_arch = "x86_64")]
    if simd
        && coupled
        && mul1.is_multiple_of(8)
        && let (Some(sf), Some(af), Some(tf)) = (T::as_f32(s), T::as_f32(a), T::as_f32_mut(t))
    {
        // SAFETY: `simd` is set only after AVX2 and FMA were detected at run time.
        unsafe { simd::couple(sf, p.d1, p.dout, af, mul1, tf) };
        return;
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = simd;
    t.fill(T::zero());
    if coupled {
        for k in 0..p.dout {
            let trow = &mut t[k * mul1..(k + 1) * mul1];
            for i in 0..p.d1 {
                let sik = s[i * p.dout + k];
                if sik != T::zero() {
                    axpy_fixed(trow, sik, &a[i * mul1..(i + 1) * mul1]);
                }
            }
        }
        return;
    }
    for (n, &[i, j, k]) in ijk.iter().enumerate() {
        let (i, j, k) = (i as usize, j as usize, k as usize);
        let arow = &a[i * mul1..(i + 1) * mul1];
        for v in 0..mul2 {
            let cb = c[n] * b[v * p.d2 + j];
            let o = (k * mul2 + v) * mul1;
            axpy(&mut t[o..o + mul1], cb, arow);
        }
    }
}

/// `orow[w] += Σ_{u,v} t[v][u] · W[(u·mul2 + v)·mulo + w]` for one output component `k`
/// (`t` is that component's `[v][u]` slice), dispatched to a register-blocked copy for the common
/// output multiplicities.
#[inline(always)]
fn contract_w<T: Real>(orow: &mut [T], t: &[T], w: &[T], mul1: usize, mul2: usize, mulo: usize) {
    macro_rules! fixed {
        ($n:literal) => {{
            let mut acc = [T::zero(); $n];
            for u in 0..mul1 {
                for v in 0..mul2 {
                    let tk = t[v * mul1 + u];
                    let r = (u * mul2 + v) * $n;
                    let wr: &[T; $n] = w[r..r + $n].try_into().expect("row");
                    for j in 0..$n {
                        acc[j] += tk * wr[j];
                    }
                }
            }
            for j in 0..$n {
                orow[j] += acc[j];
            }
        }};
    }
    match mulo {
        8 => fixed!(8),
        16 => fixed!(16),
        32 => fixed!(32),
        64 => fixed!(64),
        _ => {
            for u in 0..mul1 {
                for v in 0..mul2 {
                    let r = (u * mul2 + v) * mulo;
                    axpy(orow, t[v * mul1 + u], &w[r..r + mulo]);
                }
            }
        }
    }
}

/// Backward of [`contract_w`] over all output components `k < dout` at once:
/// `gt[k][v][u] = Σ_w W[uv][w] g[k][w]` and `gW[uv][w] += Σ_k t[k][v][u] g[k][w]`, holding one
/// weight row and its gradient in registers while sweeping `k`.
#[inline(always)]
fn contract_w_backward<T: Real>(
    gt: &mut [T],
    gw: &mut [T],
    t: &[T],
    g: &[T],
    w: &[T],
    mul1: usize,
    mul2: usize,
    mulo: usize,
    dout: usize,
) {
    macro_rules! fixed {
        ($n:literal) => {{
            for u in 0..mul1 {
                for v in 0..mul2 {
                    let r = (u * mul2 + v) * $n;
                    let wr: [T; $n] = w[r..r + $n].try_into().expect("row");
                    let mut acc: [T; $n] = gw[r..r + $n].try_into().expect("row");
                    for k in 0..dout {
                        let gk: &[T; $n] = g[k * $n..(k + 1) * $n].try_into().expect("row");
                        let idx = (k * mul2 + v) * mul1 + u;
                        let tk = t[idx];
                        let mut d = [T::zero(); 8];
                        for j in 0..$n {
                            acc[j] += tk * gk[j];
                            d[j % 8] += wr[j] * gk[j];
                        }
                        gt[idx] = ((d[0] + d[4]) + (d[1] + d[5])) + ((d[2] + d[6]) + (d[3] + d[7]));
                    }
                    gw[r..r + $n].copy_from_slice(&acc);
                }
            }
        }};
    }
    match mulo {
        8 => fixed!(8),
        16 => fixed!(16),
        32 => fixed!(32),
        64 => fixed!(64),
        _ => {
            for k in 0..dout {
                let grow = &g[k * mulo..(k + 1) * mulo];
                for v in 0..mul2 {
                    for u in 0..mul1 {
                        let r = (u * mul2 + v) * mulo;
                        let idx = (k * mul2 + v) * mul1 + u;
                        gt[idx] = dot(&w[r..r + mulo], grow);
                        axpy(&mut gw[r..r + mulo], t[idx], grow);
                    }
                }
            }
        }
    }
}

struct Inputs<'a, T> {
    x1t: &'a [T],
    x2: &'a [T],
    w: &'a [T],
    shared: bool,
    /// f32 on a CPU with AVX2 and FMA (detected at run time): the `uvw` contraction of paths
    /// with `mul2 = 1` and a multiple of 8 output channels runs in `simd.rs`.
    simd: bool,
    /// Shared weights only, backward only: each `mul2 = 1` `uvw` path's weight block transposed
    /// (`mulo × mul1` at the path's weight offset), for the vectorized `g·Wᵀ`.
    wt: Option<&'a [T]>,
    /// Backward only: whether the gradient of the edge attributes (`x2`) is wanted. The score
    /// models' attributes are harmonics of constant positions, so their gradient is skipped.
    want_gb: bool,
}

impl<T: Real> Inputs<'_, T> {
    /// Whether path `p` takes the hand-vectorized f32 contraction.
    #[inline(always)]
    fn simd_path(&self, p: &CPath) -> bool {
        self.simd && p.mul2 == 1 && p.mulo.is_multiple_of(8) && p.dout <= MAX_SIMD_D
    }
}

#[cfg(target_arch = "x86_64")]
const MAX_SIMD_D: usize = simd::MAX_D;
#[cfg(not(target_arch = "x86_64"))]
const MAX_SIMD_D: usize = 0;

/// Forward for one destination node: accumulates into `acc` (block-transposed, zeroed by caller).
#[inline(always)]
fn fwd_node_impl<T: Real>(
    tp: &FusedTp,
    c: &[T],
    inp: &Inputs<'_, T>,
    edges: &EdgeIndex,
    node: usize,
    acc: &mut [T],
    t: &mut [T],
) {
    let src = &edges.inner.src;
    let nw = tp.weight_numel;
    let dense = T::pick(&tp.dense32, &tp.dense64);
    for &e in edges.inner.by_dst.row(node) {
        let e = e as usize;
        let s = src[e] as usize;
        let a_all = &inp.x1t[s * tp.dim1..(s + 1) * tp.dim1];
        let b_all = &inp.x2[e * tp.dim2..(e + 1) * tp.dim2];
        let w_all = if inp.shared {
            inp.w
        } else {
            &inp.w[e * nw..(e + 1) * nw]
        };
        for p in &tp.paths {
            let (cs, ce) = p.cg;
            let (ijk, cc) = (&tp.ijk[cs..ce], &c[cs..ce]);
            let a = &a_all[p.off1..];
            let b = &b_all[p.off2..];
            let w = &w_all[p.woff..];
            let o = &mut acc[p.offo..];
            match p.mode {
                PathMode::Uvw => {
                    let (mul1, mul2, mulo) = (p.mul1, p.mul2, p.mulo);
                    let dout = p.dout;
                    let tt = &mut t[..dout * mul2 * mul1];
                    let mut sm = [T::zero(); SMAX];
                    let coupled = coupling(p, dense, b, &mut sm, inp.simd);
                    uvw_t(p, ijk, cc, a, b, tt, inp.simd, (&sm, coupled));
                    if inp.simd_path(p) {
                        #[cfg(target_arch = "x86_64")]
                        if let (Some(tf), Some(wf), Some(of)) =
                            (T::as_f32(tt), T::as_f32(w), T::as_f32_mut(o))
                        {
                            // SAFETY: `simd` is set only after AVX2 and FMA were detected.
                            unsafe { simd::rows_times_w(tf, dout, mul1, wf, mulo, of) };
                            continue;
                        }
                    }
                    for k in 0..dout {
                        let orow = &mut o[k * mulo..(k + 1) * mulo];
                        let trow = &tt[k * mul2 * mul1..(k + 1) * mul2 * mul1];
                        contract_w(orow, trow, w, mul1, mul2, mulo);
                    }
                }
                PathMode::Uvu => {
                    let (mul1, mul2) = (p.mul1, p.mul2);
                    let mut sm = [T::zero(); SMAX];
                    if coupling(p, dense, b, &mut sm, inp.simd) {
                        #[cfg(target_arch = "x86_64")]
                        if inp.simd
                            && mul1.is_multiple_of(4)
                            && let (Some(sf), Some(af), Some(wf), Some(of)) =
                                (T::as_f32(&sm), T::as_f32(a), T::as_f32(w), T::as_f32_mut(o))
                        {
                            // SAFETY: `simd` is set only after AVX2 and FMA were detected.
                            unsafe { simd::uvu_forward(sf, p.d1, p.dout, af, mul1, wf, of) };
                            continue;
                        }
                        // out[k][u] += w[u] Σ_i s[i][k] a[i][u]
                        let tk = &mut t[..mul1];
                        for k in 0..p.dout {
                            tk.fill(T::zero());
                            for i in 0..p.d1 {
                                let sik = sm[i * p.dout + k];
                                if sik != T::zero() {
                                    axpy_fixed(tk, sik, &a[i * mul1..(i + 1) * mul1]);
                                }
                            }
                            let orow = &mut o[k * mul1..(k + 1) * mul1];
                            for u in 0..mul1 {
                                orow[u] += w[u] * tk[u];
                            }
                        }
                        continue;
                    }
                    for (n, &[i, j, k]) in ijk.iter().enumerate() {
                        let (i, j, k) = (i as usize, j as usize, k as usize);
                        let arow = &a[i * mul1..(i + 1) * mul1];
                        let orow = &mut o[k * mul1..(k + 1) * mul1];
                        for v in 0..mul2 {
                            let cb = cc[n] * b[v * p.d2 + j];
                            if mul2 == 1 {
                                for u in 0..mul1 {
                                    orow[u] += cb * w[u] * arow[u];
                                }
                            } else {
                                for u in 0..mul1 {
                                    orow[u] += cb * w[u * mul2 + v] * arow[u];
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Backward for one source node: accumulates the x1 gradient into `ga` (block-transposed, zeroed
/// by caller), writes the per-edge x2 gradients through `gb_ptr` and the weight gradients through
/// `gw_ptr` (per-edge rows) or into `gw_shared`.
#[inline(always)]
fn bwd_node_impl<T: Real>(
    tp: &FusedTp,
    c: &[T],
    inp: &Inputs<'_, T>,
    gt_all: &[T],
    edges: &EdgeIndex,
    node: usize,
    ga: &mut [T],
    t: &mut [T],
    gtt: &mut [T],
    gb_ptr: &SyncPtr<T>,
    gw_ptr: &SyncPtr<T>,
    gw_shared: &mut [T],
    stage: &mut Stage<T>,
    gb_scratch: &mut [T],
) {
    let dst = &edges.inner.dst;
    let nw = tp.weight_numel;
    let dense = T::pick(&tp.dense32, &tp.dense64);
    let a_all = &inp.x1t[node * tp.dim1..(node + 1) * tp.dim1];
    for &e in edges.inner.by_src.row(node) {
        let e = e as usize;
        let d = dst[e] as usize;
        let b_all = &inp.x2[e * tp.dim2..(e + 1) * tp.dim2];
        let g_all = &gt_all[d * tp.dim_out..(d + 1) * tp.dim_out];
        let gb: &mut [T] = if inp.want_gb {
            // SAFETY: edge `e` has exactly one source, so only this call touches row `e` of the
            // x2 and weight gradients; the rows are in bounds (`e < n_edges`).
            unsafe { std::slice::from_raw_parts_mut(gb_ptr.get().add(e * tp.dim2), tp.dim2) }
        } else {
            &mut *gb_scratch
        };
        let want_gb = inp.want_gb;
        let (w_all, gw_all): (&[T], &mut [T]) = if inp.shared {
            (inp.w, &mut *gw_shared)
        } else {
            // SAFETY: as above.
            let gw = unsafe { std::slice::from_raw_parts_mut(gw_ptr.get().add(e * nw), nw) };
            (&inp.w[e * nw..(e + 1) * nw], gw)
        };
        for (pi, p) in tp.paths.iter().enumerate() {
            let (cs, ce) = p.cg;
            let (ijk, cc) = (&tp.ijk[cs..ce], &c[cs..ce]);
            let a = &a_all[p.off1..];
            let ga = &mut ga[p.off1..];
            let b = &b_all[p.off2..];
            let gb = &mut gb[p.off2..];
            let w = &w_all[p.woff..];
            let gw = &mut gw_all[p.woff..];
            let g = &g_all[p.offo..];
            let (mul1, mul2) = (p.mul1, p.mul2);
            match p.mode {
                PathMode::Uvw => {
                    let mulo = p.mulo;
                    let dout = p.dout;
                    let n = dout * mul2 * mul1;
                    let tt = &mut t[..n];
                    let mut sm = [T::zero(); SMAX];
                    let coupled = coupling(p, dense, b, &mut sm, inp.simd);
                    uvw_t(p, ijk, cc, a, b, tt, inp.simd, (&sm, coupled));
                    let gt = &mut gtt[..n];
                    let mut vectorized = false;
                    #[cfg(target_arch = "x86_64")]
                    if inp.simd_path(p)
                        && let (Some(gtf), Some(tf), Some(gf), Some(wf)) =
                            (T::as_f32_mut(gt), T::as_f32(tt), T::as_f32(g), T::as_f32(w))
                    {
                        match inp.wt.and_then(T::as_f32) {
                            // Shared weights: gt = g·Wᵀ from the transposed copy (no horizontal
                            // sums), then the weight gradient alone.
                            Some(wtf) if mul1.is_multiple_of(8) => {
                                gtf.fill(0.0);
                                // SAFETY: `simd` is set only after AVX2 and FMA were detected.
                                unsafe {
                                    simd::rows_times_w(gf, dout, mulo, &wtf[p.woff..], mul1, gtf)
                                };
                                // The weight gradient of this block of edges is one GEMM per
                                // path (`Stage::flush`).
                                stage.t[pi].extend_from_slice(tt);
                                stage.g[pi].extend_from_slice(&g[..dout * mulo]);
                            }
                            _ => {
                                let gwf = T::as_f32_mut(gw).expect("f32, like the other slices");
                                // SAFETY: as above.
                                unsafe {
                                    simd::rows_times_w_backward(
                                        gtf, gwf, tf, gf, wf, dout, mul1, mulo,
                                    )
                                }
                            }
                        }
                        vectorized = true;
                    }
                    if !vectorized {
                        contract_w_backward(gt, gw, tt, g, w, mul1, mul2, mulo, dout);
                    }
                    if coupled {
                        // ga[i] += Σ_k s[i][k] gt[k];  D[i][k] = a[i]·gt[k];
                        // gb[j] += Σ_{(i,j,k)} C D[i][k].
                        let mut dd = [T::zero(); SMAX];
                        let mut vectorized = false;
                        #[cfg(target_arch = "x86_64")]
                        if inp.simd
                            && mul1.is_multiple_of(8)
                            && let (Some(sf), Some(af), Some(gtf), Some(gaf), Some(ddf)) = (
                                T::as_f32(&sm),
                                T::as_f32(a),
                                T::as_f32(gt),
                                T::as_f32_mut(ga),
                                T::as_f32_mut(&mut dd),
                            )
                        {
                            // SAFETY: `simd` is set only after AVX2 and FMA were detected.
                            unsafe {
                                if want_gb {
                                    simd::couple_backward::<true>(
                                        sf, p.d1, dout, af, mul1, gtf, gaf, ddf,
                                    )
                                } else {
                                    simd::couple_backward::<false>(
                                        sf, p.d1, dout, af, mul1, gtf, gaf, ddf,
                                    )
                                }
                            };
                            vectorized = true;
                        }
                        for i in (0..p.d1).filter(|_| !vectorized) {
                            let arow = &a[i * mul1..(i + 1) * mul1];
                            for k in 0..dout {
                                let trow = &gt[k * mul1..(k + 1) * mul1];
                                let sik = sm[i * dout + k];
                                if sik != T::zero() {
                                    axpy_fixed(&mut ga[i * mul1..(i + 1) * mul1], sik, trow);
                                }
                                if want_gb {
                                    dd[i * dout + k] = dot(arow, trow);
                                }
                            }
                        }
                        if want_gb {
                            coupling_backward(p, dense, &dd, gb, inp.simd);
                        }
                        continue;
                    }
                    for (n, &[i, j, k]) in ijk.iter().enumerate() {
                        let (i, j, k) = (i as usize, j as usize, k as usize);
                        let arow = &a[i * mul1..(i + 1) * mul1];
                        for v in 0..mul2 {
                            let o = (k * mul2 + v) * mul1;
                            let trow = &gt[o..o + mul1];
                            axpy(
                                &mut ga[i * mul1..(i + 1) * mul1],
                                cc[n] * b[v * p.d2 + j],
                                trow,
                            );
                            if want_gb {
                                gb[v * p.d2 + j] += cc[n] * dot(arow, trow);
                            }
                        }
                    }
                }
                PathMode::Uvu => {
                    let mut sm = [T::zero(); SMAX];
                    if coupling(p, dense, b, &mut sm, inp.simd) {
                        let dout = p.dout;
                        let mut dd = [T::zero(); SMAX];
                        let mut vectorized = false;
                        #[cfg(target_arch = "x86_64")]
                        if inp.simd
                            && mul1.is_multiple_of(4)
                            && let (
                                Some(sf),
                                Some(af),
                                Some(wf),
                                Some(gf),
                                Some(gwf),
                                Some(gaf),
                                Some(ddf),
                            ) = (
                                T::as_f32(&sm),
                                T::as_f32(a),
                                T::as_f32(w),
                                T::as_f32(g),
                                T::as_f32_mut(gw),
                                T::as_f32_mut(ga),
                                T::as_f32_mut(&mut dd),
                            )
                        {
                            // SAFETY: `simd` is set only after AVX2 and FMA were detected.
                            unsafe {
                                if want_gb {
                                    simd::uvu_backward::<true>(
                                        sf, p.d1, dout, af, mul1, wf, gf, gwf, gaf, ddf,
                                    )
                                } else {
                                    simd::uvu_backward::<false>(
                                        sf, p.d1, dout, af, mul1, wf, gf, gwf, gaf, ddf,
                                    )
                                }
                            };
                            vectorized = true;
                        }
                        let tk = &mut t[..mul1];
                        let gk = &mut gtt[..mul1];
                        for k in (0..dout).filter(|_| !vectorized) {
                            // T[k] = Σ_i s[i][k] a[i]; gw += g[k]·T[k]; gT[k] = w·g[k].
                            tk.fill(T::zero());
                            for i in 0..p.d1 {
                                let sik = sm[i * dout + k];
                                if sik != T::zero() {
                                    axpy_fixed(tk, sik, &a[i * mul1..(i + 1) * mul1]);
                                }
                            }
                            let grow = &g[k * mul1..(k + 1) * mul1];
                            for u in 0..mul1 {
                                gw[u] += grow[u] * tk[u];
                                gk[u] = w[u] * grow[u];
                            }
                            for i in 0..p.d1 {
                                let sik = sm[i * dout + k];
                                if sik != T::zero() {
                                    axpy_fixed(&mut ga[i * mul1..(i + 1) * mul1], sik, gk);
                                }
                                if want_gb {
                                    dd[i * dout + k] = dot(&a[i * mul1..(i + 1) * mul1], gk);
                                }
                            }
                        }
                        if want_gb {
                            coupling_backward(p, dense, &dd, gb, inp.simd);
                        }
                        continue;
                    }
                    for (n, &[i, j, k]) in ijk.iter().enumerate() {
                        let (i, j, k) = (i as usize, j as usize, k as usize);
                        let arow = &a[i * mul1..(i + 1) * mul1];
                        let grow = &g[k * mul1..(k + 1) * mul1];
                        for v in 0..mul2 {
                            let bj = b[v * p.d2 + j];
                            let cb = cc[n] * bj;
                            let mut acc = T::zero();
                            let garow = &mut ga[i * mul1..(i + 1) * mul1];
                            for u in 0..mul1 {
                                let wi = u * mul2 + v;
                                let ag = arow[u] * grow[u];
                                gw[wi] += cb * ag;
                                garow[u] += cb * w[wi] * grow[u];
                                acc += w[wi] * ag;
                            }
                            if want_gb {
                                gb[v * p.d2 + j] += cc[n] * acc;
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fwd_node_avx2<T: Real>(
    tp: &FusedTp,
    c: &[T],
    inp: &Inputs<'_, T>,
    edges: &EdgeIndex,
    node: usize,
    acc: &mut [T],
    t: &mut [T],
) {
    fwd_node_impl(tp, c, inp, edges, node, acc, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn bwd_node_avx2<T: Real>(
    tp: &FusedTp,
    c: &[T],
    inp: &Inputs<'_, T>,
    gt_all: &[T],
    edges: &EdgeIndex,
    node: usize,
    ga: &mut [T],
    t: &mut [T],
    gtt: &mut [T],
    gb_ptr: &SyncPtr<T>,
    gw_ptr: &SyncPtr<T>,
    gw_shared: &mut [T],
    stage: &mut Stage<T>,
    gb_scratch: &mut [T],
) {
    bwd_node_impl(
        tp, c, inp, gt_all, edges, node, ga, t, gtt, gb_ptr, gw_ptr, gw_shared, stage, gb_scratch,
    )
}

/// Per-path staging, for a block of edges, of the expanded products `t` (`dout × mul1` per
/// edge) and the output gradients `g` (`dout × mulo`) of the shared-weight `uvw` paths that run
/// vectorized, so that their weight gradient `Σ_e tᵀ g` is one register-blocked GEMM per path
/// and block instead of a rank-`dout` update per edge.
struct Stage<T> {
    t: Vec<Vec<T>>,
    g: Vec<Vec<T>>,
}

/// Staged rows (per path) after which a block flushes early, bounding the staging memory.
const STAGE_ROWS: usize = 2048;

impl<T: Real> Stage<T> {
    fn new(n_paths: usize) -> Self {
        Self {
            t: vec![Vec::new(); n_paths],
            g: vec![Vec::new(); n_paths],
        }
    }

    fn rows(&self, tp: &FusedTp) -> usize {
        tp.paths
            .iter()
            .zip(&self.g)
            .map(|(p, g)| g.len() / p.mulo.max(1))
            .max()
            .unwrap_or(0)
    }

    /// Adds the staged `Σ tᵀ g` of every path into the shared weight gradient and empties the
    /// stage.
    fn flush(&mut self, tp: &FusedTp, gw: &mut [T]) {
        for (pi, p) in tp.paths.iter().enumerate() {
            if self.g[pi].is_empty() {
                continue;
            }
            let rows = self.g[pi].len() / p.mulo;
            #[cfg(target_arch = "x86_64")]
            if let (Some(tf), Some(gf), Some(gwf)) = (
                T::as_f32(&self.t[pi]),
                T::as_f32(&self.g[pi]),
                T::as_f32_mut(&mut gw[p.woff..]),
            ) {
                // SAFETY: rows are staged only when `simd` was set, i.e. after AVX2 and FMA
                // were detected at run time.
                unsafe { simd::gemm_tn_accumulate(gwf, tf, gf, rows, p.mul1, p.mulo) };
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = rows;
            self.t[pi].clear();
            self.g[pi].clear();
        }
    }
}

fn transpose_rows<T: Real>(blocks: &[Block], dim: usize, x: &[T]) -> Vec<T> {
    let rows = x.len().checked_div(dim).unwrap_or(0);
    par_rows(rows, dim, |r, o| {
        to_bt(blocks, &x[r * dim..(r + 1) * dim], o)
    })
}

/// Nodes per block for the deterministic shared-weight gradient reduction.
const NODE_BLOCK: usize = 64;

impl FusedTp {
    fn coefficients<T: Real>(&self) -> &[T] {
        T::pick(&self.c32, &self.c64)
    }

    /// The shared weight vector with each `mul2 = 1` `uvw` path's `mul1 × mulo` block
    /// transposed in place (other paths copied unchanged).
    fn transposed_weights<T: Real>(&self, w: &[T]) -> Vec<T> {
        let mut wt = w.to_vec();
        for p in self
            .paths
            .iter()
            .filter(|p| p.mode == PathMode::Uvw && p.mul2 == 1)
        {
            for u in 0..p.mul1 {
                for o in 0..p.mulo {
                    wt[p.woff + o * p.mul1 + u] = w[p.woff + u * p.mulo + o];
                }
            }
        }
        wt
    }

    /// Multiply-adds per edge of the forward map: per path, the nonzero Clebsch–Gordan
    /// entries once per input channel pair (`t = C·a·b`), then the weights' contraction of `t`
    /// into the output channels. Returns `(coupling, contraction)`.
    fn macs_per_edge(&self) -> (u64, u64) {
        self.paths.iter().fold((0, 0), |(c, w), p| {
            let pairs = (p.mul1 * p.mul2) as u64;
            let nnz = (p.cg.1 - p.cg.0) as u64;
            let outs = match p.mode {
                PathMode::Uvw => p.mulo as u64,
                PathMode::Uvu => 1,
            };
            (c + nnz * pairs, w + pairs * outs * p.dout as u64)
        })
    }

    fn forward<T: Real>(
        &self,
        x1: &[T],
        x2: &[T],
        w: &[T],
        shared: bool,
        edges: &EdgeIndex,
    ) -> Vec<T> {
        let (cpl, con) = self.macs_per_edge();
        super::flops::add(2 * edges.n_edges() as u64 * (cpl + con));
        let x1t = transpose_rows(&self.in1, self.dim1, x1);
        let inp = Inputs {
            x1t: &x1t,
            x2,
            w,
            shared,
            simd: has_avx2() && T::as_f32(&[]).is_some(),
            wt: None,
            want_gb: false,
        };
        let c = self.coefficients::<T>();
        let avx = has_avx2();
        let n = edges.n_dst() * self.dim_out;
        let mut out = Vec::with_capacity(n);
        if self.dim_out == 0 {
            return out;
        }
        out.spare_capacity_mut()[..n]
            .par_chunks_mut(self.dim_out)
            .enumerate()
            .for_each_init(
                || (vec![T::zero(); self.dim_out], vec![T::zero(); self.scratch]),
                |(acc, t), (node, row)| {
                    acc.fill(T::zero());
                    if avx {
                        #[cfg(target_arch = "x86_64")]
                        // SAFETY: the CPU supports AVX2 and FMA (checked at run time).
                        unsafe {
                            fwd_node_avx2(self, c, &inp, edges, node, acc, t)
                        }
                    } else {
                        fwd_node_impl(self, c, &inp, edges, node, acc, t);
                    }
                    from_bt(&self.out, acc, row);
                },
            );
        // SAFETY: every row of `out[..n]` was written whole by `from_bt`.
        unsafe { out.set_len(n) };
        out
    }

    /// Returns (grad_x1, grad_x2, grad_w).
    fn backward<T: Real>(
        &self,
        x1: &[T],
        x2: &[T],
        w: &[T],
        shared: bool,
        g: &[T],
        edges: &EdgeIndex,
        want_gb: bool,
    ) -> (Vec<T>, Vec<T>, Vec<T>) {
        // `t` again, the input-1 gradient through the couplings, the output gradient through
        // the weights and the weight gradient, and the attributes' gradient when wanted.
        let (cpl, con) = self.macs_per_edge();
        let macs = 2 * cpl + 2 * con + if want_gb { cpl } else { 0 };
        super::flops::add(2 * edges.n_edges() as u64 * macs);
        let x1t = transpose_rows(&self.in1, self.dim1, x1);
        let gt = transpose_rows(&self.out, self.dim_out, g);
        let simd = has_avx2() && T::as_f32(&[]).is_some();
        let wt = (shared && simd).then(|| self.transposed_weights(w));
        let inp = Inputs {
            x1t: &x1t,
            x2,
            w,
            shared,
            simd,
            wt: wt.as_deref(),
            want_gb,
        };
        let c = self.coefficients::<T>();
        let avx = has_avx2();
        let nw = self.weight_numel;
        let n_src = edges.n_src();
        let mut gx1: Vec<T> = Vec::with_capacity(n_src * self.dim1);
        // Without `want_gb` the x2 gradient stays empty and the kernels write a scratch row.
        let mut gx2 = vec![
            T::zero();
            if want_gb {
                edges.n_edges() * self.dim2
            } else {
                0
            }
        ];
        let mut gw = vec![T::zero(); if shared { nw } else { edges.n_edges() * nw }];
        let gb_ptr = SyncPtr(gx2.as_mut_ptr());
        let gw_ptr = SyncPtr(gw.as_mut_ptr());
        let n_blocks = n_src.div_ceil(NODE_BLOCK);
        let dim1 = self.dim1.max(1);
        if n_src * self.dim1 == 0 {
            // No source features: only x2 and weight gradients could be nonzero, and with no
            // source nodes there are no edges either.
            return (vec![T::zero(); n_src * self.dim1], gx2, gw);
        }
        let partials: Vec<Vec<T>> = gx1.spare_capacity_mut()[..n_src * self.dim1]
            .par_chunks_mut(NODE_BLOCK * dim1)
            .enumerate()
            .map_init(
                // Scratch and staging buffers live as long as a rayon job, not a node block,
                // so the staging rows keep their capacity (no regrowth per block).
                || {
                    (
                        vec![T::zero(); self.dim1],
                        vec![T::zero(); self.scratch],
                        vec![T::zero(); self.scratch],
                        Stage::new(self.paths.len()),
                        vec![T::zero(); self.dim2],
                    )
                },
                |(ga, t, gtt, stage, gb_scratch), (blk, rows)| {
                    let mut gws = vec![T::zero(); if shared { nw } else { 0 }];
                    for (r, row) in rows.chunks_mut(dim1).enumerate() {
                        let node = blk * NODE_BLOCK + r;
                        ga.fill(T::zero());
                        if avx {
                            #[cfg(target_arch = "x86_64")]
                            // SAFETY: AVX2 and FMA are available (checked at run time).
                            unsafe {
                                bwd_node_avx2(
                                    self, c, &inp, &gt, edges, node, ga, t, gtt, &gb_ptr, &gw_ptr,
                                    &mut gws, stage, gb_scratch,
                                )
                            }
                        } else {
                            bwd_node_impl(
                                self, c, &inp, &gt, edges, node, ga, t, gtt, &gb_ptr, &gw_ptr,
                                &mut gws, stage, gb_scratch,
                            );
                        }
                        from_bt(&self.in1, ga, row);
                        if stage.rows(self) >= STAGE_ROWS {
                            stage.flush(self, &mut gws);
                        }
                    }
                    stage.flush(self, &mut gws);
                    gws
                },
            )
            .collect();
        debug_assert_eq!(partials.len(), n_blocks);
        // SAFETY: every row of `gx1` was written whole by `from_bt` (one per source node).
        unsafe { gx1.set_len(n_src * self.dim1) };
        if shared {
            for p in &partials {
                for (a, &b) in gw.iter_mut().zip(p) {
                    *a += b;
                }
            }
        }
        (gx1, gx2, gw)
    }
}

/// The fused per-edge tensor product (see the module docs). Shapes: `x1` `(n_src, dim1)`, `x2`
/// `(E, dim2)`, `w` `(E, weight_numel)` per edge or `(weight_numel,)` shared; result
/// `(n_dst, dim_out)`. Differentiable (first order) in all three. CPU only, f32 or f64.
pub fn fused_tensor_product(
    x1: &Tensor,
    x2: &Tensor,
    w: &Tensor,
    plan: &Arc<FusedTp>,
    edges: &EdgeIndex,
) -> Result<Tensor> {
    x1.contiguous()?.apply_op3(
        &x2.contiguous()?,
        &w.contiguous()?,
        FusedTpOp {
            plan: plan.clone(),
            edges: edges.clone(),
        },
    )
}

struct FusedTpOp {
    plan: Arc<FusedTp>,
    edges: EdgeIndex,
}

impl FusedTpOp {
    fn check(&self, l1: &Layout, l2: &Layout, l3: &Layout) -> Result<bool> {
        let n = "fused-tensor-product";
        let p = &self.plan;
        let e = self.edges.n_edges();
        expect_dims(n, "x1", l1, self.edges.n_src(), p.dim1)?;
        expect_dims(n, "x2", l2, e, p.dim2)?;
        match l3.dims() {
            [k] if *k == p.weight_numel => Ok(true),
            [a, k] if *a == e && *k == p.weight_numel => Ok(false),
            d => bail!(
                "{n}: weights have shape {d:?}, expected [{}] (shared) or [{e}, {}]",
                p.weight_numel,
                p.weight_numel
            ),
        }
    }
}

fn cpu_of<'a>(op: &'static str, s: &'a Storage) -> Result<&'a CpuStorage> {
    match s {
        Storage::Cpu(c) => Ok(c),
        _ => bail!("{op}: only CPU tensors are supported"),
    }
}

impl CustomOp3 for FusedTpOp {
    fn name(&self) -> &'static str {
        "fused-tensor-product"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let n = self.name();
        let shared = self.check(l1, l2, l3)?;
        let dt = float_dtype_of(n, &[s1, s2, s3])?;
        let out = dispatch!(
            dt,
            T,
            self.plan.forward(
                cpu_slice::<T>(n, "x1", s1, l1)?,
                cpu_slice::<T>(n, "x2", s2, l2)?,
                cpu_slice::<T>(n, "w", s3, l3)?,
                shared,
                &self.edges,
            )
        );
        Ok((out, Shape::from((self.edges.n_dst(), self.plan.dim_out))))
    }

    fn bwd(
        &self,
        x1: &Tensor,
        x2: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let n = self.name();
        let g = grad.contiguous()?;
        let (s1, l1) = x1.storage_and_layout();
        let (s2, l2) = x2.storage_and_layout();
        let (s3, l3) = w.storage_and_layout();
        let (sg, lg) = g.storage_and_layout();
        let shared = self.check(l1, l2, l3)?;
        expect_dims(n, "grad", lg, self.edges.n_dst(), self.plan.dim_out)?;
        let (c1, c2, c3, cg) = (
            cpu_of(n, &s1)?,
            cpu_of(n, &s2)?,
            cpu_of(n, &s3)?,
            cpu_of(n, &sg)?,
        );
        let dev = x1.device();
        let dt = float_dtype_of(n, &[c1, c2, c3, cg])?;
        // The edge attributes' gradient costs about a third of the backward; it is formed only
        // when they are on the graph (the critic's pose derivative), not for harmonics of
        // constant positions.
        let want_gb = x2.track_op();
        let (g1, g2, g3) = with_float!(dt, T, {
            let (a, b, c) = self.plan.backward(
                cpu_slice::<T>(n, "x1", c1, l1)?,
                cpu_slice::<T>(n, "x2", c2, l2)?,
                cpu_slice::<T>(n, "w", c3, l3)?,
                shared,
                cpu_slice::<T>(n, "grad", cg, lg)?,
                &self.edges,
                want_gb,
            );
            (
                Tensor::from_vec(a, l1.shape(), dev)?,
                if want_gb {
                    Some(Tensor::from_vec(b, l2.shape(), dev)?)
                } else {
                    None
                },
                Tensor::from_vec(c, l3.shape(), dev)?,
            )
        });
        Ok((Some(g1), g2, Some(g3)))
    }
}
