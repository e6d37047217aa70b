//! Edge spherical harmonics: e3nn's real spherical harmonics (`normalize=True`,
//! `normalization='component'`) of edge vectors, `l = 0..=lmax` with `lmax ≤ 3`, as one fused op
//! with its gradient with respect to the edge vectors.
//!
//! Output row layout: block `l` at columns `[l², (l+1)²)`, index `m + l`; the `l = 1` block is
//! `√3·(x, y, z)/|r|`. The polynomials are e3nn's (`_spherical_harmonics.py`), evaluated on
//! `u = r/|r|`. Backward: with `p` the polynomial map and `g` the output cotangent,
//! `∂L/∂r = (I − u uᵀ)(∇p(u)ᵀ g)/|r|`; the polynomial gradient is computed with forward-mode
//! dual numbers through the same code that evaluates `p`, so forward and backward cannot drift
//! apart. A zero vector has `Y_0 = 1`, all `l > 0` harmonics 0 and zero gradient (e3nn returns
//! NaN there).

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;
use std::ops::{Add, Mul, Sub};

use super::common::{Real, cpu_slice, float_dtype};

/// Largest degree the fused harmonics support.
pub const MAX_SH_L: usize = 3;

/// Real spherical harmonics of each row of `vectors` (`(E, 3)`), `l = 0..=lmax`, component
/// normalization, inputs normalized: returns `(E, (lmax+1)²)`. Differentiable with respect to
/// `vectors` (first order). CPU only; `lmax ≤ 3`.
pub fn edge_spherical_harmonics(vectors: &Tensor, lmax: usize) -> Result<Tensor> {
    if lmax > MAX_SH_L {
        bail!("edge_spherical_harmonics: lmax {lmax} > {MAX_SH_L}");
    }
    vectors.contiguous()?.apply_op1(EdgeSh { lmax })
}

/// The f64 harmonics of one vector, for tests and reference use (`out.len() == (lmax+1)²`).
pub fn spherical_harmonics_f64(v: [f64; 3], lmax: usize, out: &mut [f64]) {
    assert!(lmax <= MAX_SH_L && out.len() == (lmax + 1) * (lmax + 1));
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n == 0.0 {
        out.fill(0.0);
        out[0] = 1.0;
        return;
    }
    poly(v[0] / n, v[1] / n, v[2] / n, lmax, out);
}

/// Arithmetic needed by the polynomial code: floats and dual numbers.
trait Num: Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> {
    fn c(x: f64) -> Self;
}

impl Num for f32 {
    fn c(x: f64) -> Self {
        x as f32
    }
}

impl Num for f64 {
    fn c(x: f64) -> Self {
        x
    }
}

/// e3nn's component-normalized harmonics of a unit vector (x, y, z), written into `out`.
#[inline(always)]
fn poly<N: Num>(x: N, y: N, z: N, lmax: usize, out: &mut [N]) {
    let s3 = N::c(3f64.sqrt());
    out[0] = N::c(1.0);
    if lmax == 0 {
        return;
    }
    out[1] = s3 * x;
    out[2] = s3 * y;
    out[3] = s3 * z;
    if lmax == 1 {
        return;
    }
    let (x2, y2, z2) = (x * x, y * y, z * z);
    let x2z2 = x2 + z2;
    let s20 = s3 * x * z;
    let s21 = s3 * x * y;
    let s22 = y2 - N::c(0.5) * x2z2;
    let s23 = s3 * y * z;
    let s24 = N::c(3f64.sqrt() / 2.0) * (z2 - x2);
    let s5 = N::c(5f64.sqrt());
    out[4] = s5 * s20;
    out[5] = s5 * s21;
    out[6] = s5 * s22;
    out[7] = s5 * s23;
    out[8] = s5 * s24;
    if lmax == 2 {
        return;
    }
    let s7 = N::c(7f64.sqrt());
    let a = N::c((5.0f64 / 6.0).sqrt());
    let b = N::c((3.0f64 / 8.0).sqrt());
    let q = N::c(4.0) * y2 - x2z2;
    out[9] = s7 * a * (s20 * z + s24 * x);
    out[10] = s7 * s5 * s20 * y;
    out[11] = s7 * b * q * x;
    out[12] = s7 * N::c(0.5) * y * (N::c(2.0) * y2 - N::c(3.0) * x2z2);
    out[13] = s7 * b * z * q;
    out[14] = s7 * s5 * s24 * y;
    out[15] = s7 * a * (s24 * z - s20 * x);
}

struct EdgeSh {
    lmax: usize,
}

fn forward<T: Real + Num>(v: &[T], lmax: usize) -> Vec<T> {
    let d = (lmax + 1) * (lmax + 1);
    let n = v.len() / 3;
    let mut out = vec![T::zero(); n * d];
    out.par_chunks_mut(d * 1024)
        .zip(v.par_chunks(3 * 1024))
        .for_each(|(o, vv)| {
            for (row, r) in o.chunks_exact_mut(d).zip(vv.chunks_exact(3)) {
                let nn = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
                if nn == T::zero() {
                    row[0] = T::one();
                    continue;
                }
                let inv = T::one() / nn;
                poly(r[0] * inv, r[1] * inv, r[2] * inv, lmax, row);
            }
        });
    out
}

/// `Σ_j g_j ∇_u Y_j(u)` with the components of `u` taken as independent (the derivatives of
/// [`poly`] written out, l ≤ 3); the caller projects it onto the sphere's tangent plane.
#[inline(always)]
fn grad_unit<T: Real>(u: [T; 3], g: &[T], lmax: usize) -> [T; 3] {
    let c = |v: f64| T::from_f64(v);
    let (x, y, z) = (u[0], u[1], u[2]);
    if lmax == 0 {
        return [T::zero(); 3];
    }
    let s3 = c(3f64.sqrt());
    let (mut gx, mut gy, mut gz) = (s3 * g[1], s3 * g[2], s3 * g[3]);
    if lmax == 1 {
        return [gx, gy, gz];
    }
    // Y_4..8 = √5 (s20, s21, s22, s23, s24) with s20 = √3 xz, s21 = √3 xy,
    // s22 = y² − (x² + z²)/2, s23 = √3 yz, s24 = (√3/2)(z² − x²).
    let s5 = c(5f64.sqrt());
    let (g4, g5, g6, g7, g8) = (s5 * g[4], s5 * g[5], s5 * g[6], s5 * g[7], s5 * g[8]);
    gx = gx + s3 * (g4 * z + g5 * y - g8 * x) - g6 * x;
    gy = gy + s3 * (g5 * x + g7 * z) + c(2.0) * g6 * y;
    gz = gz + s3 * (g4 * x + g7 * y + g8 * z) - g6 * z;
    if lmax == 2 {
        return [gx, gy, gz];
    }
    let s7 = c(7f64.sqrt());
    let (ka, kb) = (s7 * c((5.0f64 / 6.0).sqrt()), s7 * c((3.0f64 / 8.0).sqrt()));
    let h9 = ka * g[9];
    let h10 = s7 * s5 * g[10];
    let h11 = kb * g[11];
    let h12 = s7 * c(0.5) * g[12];
    let h13 = kb * g[13];
    let h14 = s7 * s5 * g[14];
    let h15 = ka * g[15];
    let (x2, y2, z2) = (x * x, y * y, z * z);
    let q = c(4.0) * y2 - x2 - z2;
    let r = c(2.0) * y2 - c(3.0) * (x2 + z2);
    let s24 = s3 * c(0.5) * (z2 - x2);
    let zx = c(1.5) * s3 * (z2 - x2);
    let (xy, yz, xz) = (x * y, y * z, x * z);
    gx = gx + h9 * zx + h10 * s3 * yz + h11 * (q - c(2.0) * x2)
        - h12 * c(6.0) * xy
        - h13 * c(2.0) * xz
        - h14 * s3 * xy
        - h15 * c(3.0) * s3 * xz;
    gy = gy
        + h10 * s3 * xz
        + h11 * c(8.0) * xy
        + h12 * (r + c(4.0) * y2)
        + h13 * c(8.0) * yz
        + h14 * s24;
    gz = gz + h9 * c(3.0) * s3 * xz + h10 * s3 * xy - h11 * c(2.0) * xz - h12 * c(6.0) * yz
        + h13 * (q - c(2.0) * z2)
        + h14 * s3 * yz
        + h15 * zx;
    [gx, gy, gz]
}

fn backward<T: Real + Num>(v: &[T], g: &[T], lmax: usize) -> Vec<T> {
    let d = (lmax + 1) * (lmax + 1);
    let mut out = vec![T::zero(); v.len()];
    out.par_chunks_mut(3 * 1024)
        .zip(v.par_chunks(3 * 1024))
        .zip(g.par_chunks(d * 1024))
        .for_each(|((o, vv), gg)| {
            for ((orow, r), grow) in o
                .chunks_exact_mut(3)
                .zip(vv.chunks_exact(3))
                .zip(gg.chunks_exact(d))
            {
                let nn = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
                if nn == T::zero() {
                    continue;
                }
                let inv = T::one() / nn;
                let u = [r[0] * inv, r[1] * inv, r[2] * inv];
                let gu = grad_unit(u, grow, lmax);
                let ug = u[0] * gu[0] + u[1] * gu[1] + u[2] * gu[2];
                for a in 0..3 {
                    orow[a] = (gu[a] - u[a] * ug) * inv;
                }
            }
        });
    out
}

fn check_vectors(op: &'static str, l: &Layout) -> Result<()> {
    match l.dims() {
        [_, 3] => Ok(()),
        d => bail!("{op}: vectors must have shape (E, 3), got {d:?}"),
    }
}

impl CustomOp1 for EdgeSh {
    fn name(&self) -> &'static str {
        "edge-spherical-harmonics"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = self.name();
        check_vectors(n, l)?;
        float_dtype(n, s.dtype())?;
        let e = l.dims()[0];
        let out = match s {
            CpuStorage::F32(_) => {
                CpuStorage::F32(forward(cpu_slice::<f32>(n, "vectors", s, l)?, self.lmax))
            }
            _ => CpuStorage::F64(forward(cpu_slice::<f64>(n, "vectors", s, l)?, self.lmax)),
        };
        Ok((out, Shape::from((e, (self.lmax + 1) * (self.lmax + 1)))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let g = grad_res.contiguous()?;
        Ok(Some(arg.contiguous()?.apply_op2_no_bwd(
            &g,
            &EdgeShBackward { lmax: self.lmax },
        )?))
    }
}

struct EdgeShBackward {
    lmax: usize,
}

impl CustomOp2 for EdgeShBackward {
    fn name(&self) -> &'static str {
        "edge-spherical-harmonics-backward"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let n = self.name();
        check_vectors(n, l1)?;
        let d = (self.lmax + 1) * (self.lmax + 1);
        if l2.dims() != [l1.dims()[0], d] {
            bail!(
                "{n}: gradient shape {:?}, expected [{}, {d}]",
                l2.dims(),
                l1.dims()[0]
            );
        }
        let out = match (s1, s2) {
            (CpuStorage::F32(_), CpuStorage::F32(_)) => CpuStorage::F32(backward(
                cpu_slice::<f32>(n, "vectors", s1, l1)?,
                cpu_slice::<f32>(n, "grad", s2, l2)?,
                self.lmax,
            )),
            (CpuStorage::F64(_), CpuStorage::F64(_)) => CpuStorage::F64(backward(
                cpu_slice::<f64>(n, "vectors", s1, l1)?,
                cpu_slice::<f64>(n, "grad", s2, l2)?,
                self.lmax,
            )),
            _ => bail!("{n}: vectors and grad must have the same float dtype"),
        };
        Ok((out, l1.shape().clone()))
    }
}
