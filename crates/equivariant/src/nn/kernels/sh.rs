//! Edge spherical harmonics: e3nn's real spherical harmonics (`normalize=True`,
//! `normalization='component'`) of edge vectors, `l = 0..=lmax` with `lmax ≤ 3`, as one fused op
//! with its gradient with respect to the edge vectors.
//!
//! Output row layout: block `l` at columns `[l², (l+1)²)`, index `m + l`; the `l = 1` block is
//! `√3·(x, y, z)/|r|`. The polynomials are e3nn's (`_spherical_harmonics.py`), evaluated on
//! `u = r/|r|`. Backward: with `p` the polynomial map and `g` the output cotangent,
//! `∂L/∂r = (I − u uᵀ)(∇p(u)ᵀ g)/|r|`, with the derivatives of the polynomials written out
//! (checked against central differences at every `lmax` in `tests/kernel_ops.rs`).
//!
//! Both passes run on blocks of 8 rows through the same polynomial code: in f32 on a CPU with
//! AVX2 and FMA as 8-lane registers (8 × 8 register transposes between rows and lanes, each
//! block written straight into the uninitialized output), otherwise as arrays of 8 (collected
//! into the output). A zero vector has `Y_0 = 1`, all `l > 0` harmonics 0 and zero gradient
//! (e3nn returns NaN there); a NaN component gives NaN harmonics above `l = 0` and a NaN
//! gradient; `Y_0`'s gradient is 0.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;
use std::ops::{Add, Mul, Sub};

use super::common::{Real, cpu_slice, dispatch, expect_dims, float_dtype_of, has_avx2};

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

/// Arithmetic needed by the polynomial code: floats and blocks of [`LANES`] floats.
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

/// Rows evaluated together: one AVX2 register of `f32`.
const LANES: usize = 8;

/// One value per row of a block of [`LANES`] rows: the polynomial code runs on it unchanged.
/// This is the path of f64 and of CPUs without AVX2 (f32 with AVX2 runs `avx::F8`).
#[derive(Clone, Copy)]
struct Lanes<T>([T; LANES]);

impl<T: Num> Add for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        Lanes(std::array::from_fn(|i| self.0[i] + o.0[i]))
    }
}

impl<T: Num> Sub for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        Lanes(std::array::from_fn(|i| self.0[i] - o.0[i]))
    }
}

impl<T: Num> Mul for Lanes<T> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        Lanes(std::array::from_fn(|i| self.0[i] * o.0[i]))
    }
}

impl<T: Num> Num for Lanes<T> {
    #[inline(always)]
    fn c(x: f64) -> Self {
        Lanes([T::c(x); LANES])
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

/// `Σ_j g_j ∇_u Y_j(u)` with the components of `u` taken as independent (the derivatives of
/// [`poly`] written out, l ≤ 3); the caller projects it onto the sphere's tangent plane.
#[inline(always)]
fn grad_unit<N: Num>(u: [N; 3], g: &[N], lmax: usize) -> [N; 3] {
    let c = |v: f64| N::c(v);
    let (x, y, z) = (u[0], u[1], u[2]);
    if lmax == 0 {
        return [c(0.0); 3];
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

/// The degree whose harmonics fill `d = (lmax + 1)²` columns.
const fn lmax_of(d: usize) -> usize {
    match d {
        1 => 0,
        4 => 1,
        9 => 2,
        _ => 3,
    }
}

/// The unit vectors of a block of up to [`LANES`] rows of `(x, y, z)` (missing rows are zero
/// vectors) and the reciprocal norms, `0` for a zero vector (whose harmonics above `l = 0` and
/// gradient are then 0: every polynomial of [`poly`] with `l > 0` is homogeneous). A NaN input
/// stays NaN.
#[inline(always)]
fn unit_block<T: Real + Num>(rows: &[T]) -> ([Lanes<T>; 3], Lanes<T>) {
    let mut u = [Lanes([T::zero(); LANES]); 3];
    for (i, r) in rows.chunks_exact(3).enumerate() {
        for a in 0..3 {
            u[a].0[i] = r[a];
        }
    }
    let inv = Lanes(std::array::from_fn(|i| {
        let n = (u[0].0[i] * u[0].0[i] + u[1].0[i] * u[1].0[i] + u[2].0[i] * u[2].0[i]).sqrt();
        if n == T::zero() {
            T::zero()
        } else {
            T::one() / n
        }
    }));
    (u.map(|a| a * inv), inv)
}

/// Harmonics of one block of rows (`3·LANES` inputs at most), row-major.
#[inline(always)]
fn forward_block<T: Real + Num, const D: usize>(rows: &[T]) -> [[T; D]; LANES] {
    let ([x, y, z], _) = unit_block(rows);
    let mut o = [Lanes([T::zero(); LANES]); D];
    poly(x, y, z, lmax_of(D), &mut o);
    std::array::from_fn(|i| std::array::from_fn(|j| o[j].0[i]))
}

/// Gradient with respect to one block of rows, row-major `(x, y, z)`.
#[inline(always)]
fn backward_block<T: Real + Num, const D: usize>(rows: &[T], grad: &[T]) -> [[T; 3]; LANES] {
    let (u, inv) = unit_block(rows);
    let mut g = [Lanes([T::zero(); LANES]); D];
    for (i, gr) in grad.chunks_exact(D).enumerate() {
        for j in 0..D {
            g[j].0[i] = gr[j];
        }
    }
    let gu = grad_unit(u, &g, lmax_of(D));
    let ug = u[0] * gu[0] + u[1] * gu[1] + u[2] * gu[2];
    let o: [Lanes<T>; 3] = std::array::from_fn(|a| (gu[a] - u[a] * ug) * inv);
    std::array::from_fn(|i| std::array::from_fn(|a| o[a].0[i]))
}

/// The f32 blocks in AVX2 registers: the same [`poly`] and [`grad_unit`] code on 8-lane
/// vectors, with 8 × 8 register transposes between the row-major buffers and the lanes.
#[cfg(target_arch = "x86_64")]
mod avx {
    use super::{LANES, Num, grad_unit, lmax_of, poly};
    use rayon::prelude::*;
    use std::arch::x86_64::*;
    use std::ops::{Add, Mul, Sub};

    /// Eight `f32` lanes. Values of this type are created only inside the `target_feature`
    /// functions of this module (run after AVX2 and FMA were detected), into which its
    /// always-inlined operators are inlined.
    #[derive(Clone, Copy)]
    pub(super) struct F8(__m256);

    impl Add for F8 {
        type Output = Self;
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            // SAFETY: see the type's documentation.
            F8(unsafe { _mm256_add_ps(self.0, o.0) })
        }
    }

    impl Sub for F8 {
        type Output = Self;
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            // SAFETY: see the type's documentation.
            F8(unsafe { _mm256_sub_ps(self.0, o.0) })
        }
    }

    impl Mul for F8 {
        type Output = Self;
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            // SAFETY: see the type's documentation.
            F8(unsafe { _mm256_mul_ps(self.0, o.0) })
        }
    }

    impl Num for F8 {
        #[inline(always)]
        fn c(x: f64) -> Self {
            // SAFETY: see the type's documentation.
            F8(unsafe { _mm256_set1_ps(x as f32) })
        }
    }

    /// Transposes an 8 × 8 block held as 8 row registers.
    #[inline(always)]
    fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
        // SAFETY: only called from the `target_feature` functions below.
        unsafe {
            let t0 = _mm256_unpacklo_ps(r[0], r[1]);
            let t1 = _mm256_unpackhi_ps(r[0], r[1]);
            let t2 = _mm256_unpacklo_ps(r[2], r[3]);
            let t3 = _mm256_unpackhi_ps(r[2], r[3]);
            let t4 = _mm256_unpacklo_ps(r[4], r[5]);
            let t5 = _mm256_unpackhi_ps(r[4], r[5]);
            let t6 = _mm256_unpacklo_ps(r[6], r[7]);
            let t7 = _mm256_unpackhi_ps(r[6], r[7]);
            let s0 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let s1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let s2 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let s3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let s4 = _mm256_shuffle_ps::<0x44>(t4, t6);
            let s5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
            let s6 = _mm256_shuffle_ps::<0x44>(t5, t7);
            let s7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
            [
                _mm256_permute2f128_ps::<0x20>(s0, s4),
                _mm256_permute2f128_ps::<0x20>(s1, s5),
                _mm256_permute2f128_ps::<0x20>(s2, s6),
                _mm256_permute2f128_ps::<0x20>(s3, s7),
                _mm256_permute2f128_ps::<0x31>(s0, s4),
                _mm256_permute2f128_ps::<0x31>(s1, s5),
                _mm256_permute2f128_ps::<0x31>(s2, s6),
                _mm256_permute2f128_ps::<0x31>(s3, s7),
            ]
        }
    }

    /// Column `c` of an 8-row block with row stride `d` (`c < d`, `m.len() ≥ 8·d`).
    #[inline(always)]
    fn column(m: &[f32], d: usize, c: usize) -> __m256 {
        let g = |i: usize| m[i * d + c];
        // SAFETY: only called from the `target_feature` functions below.
        unsafe { _mm256_setr_ps(g(0), g(1), g(2), g(3), g(4), g(5), g(6), g(7)) }
    }

    /// Unit vectors and reciprocal norms (0 for a zero vector, NaN stays NaN) of 8 rows.
    #[inline(always)]
    fn unit(rows: &[f32]) -> ([F8; 3], F8) {
        assert!(rows.len() == 3 * LANES);
        // SAFETY: only called from the `target_feature` functions below.
        unsafe {
            let [x, y, z] = [0, 1, 2].map(|a| column(rows, 3, a));
            let n = _mm256_sqrt_ps(_mm256_add_ps(
                _mm256_add_ps(_mm256_mul_ps(x, x), _mm256_mul_ps(y, y)),
                _mm256_mul_ps(z, z),
            ));
            let zero = _mm256_setzero_ps();
            let inv = _mm256_andnot_ps(
                _mm256_cmp_ps::<_CMP_EQ_OQ>(n, zero),
                _mm256_div_ps(_mm256_set1_ps(1.0), n),
            );
            (
                [
                    F8(_mm256_mul_ps(x, inv)),
                    F8(_mm256_mul_ps(y, inv)),
                    F8(_mm256_mul_ps(z, inv)),
                ],
                F8(inv),
            )
        }
    }

    /// Harmonics of 8 rows (`rows`: 24 floats) written row-major to `out` (`8·D` floats).
    ///
    /// # Safety
    /// AVX2 and FMA; `out` must be valid for `8·D` writes.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_block<const D: usize>(rows: &[f32], out: *mut f32) {
        let ([x, y, z], _) = unit(rows);
        let mut o = [F8(_mm256_setzero_ps()); 16];
        poly(x, y, z, lmax_of(D), &mut o[..D]);
        let lo = transpose8(std::array::from_fn(|j| o[j].0));
        // Columns past the transposed ones (8..D for D = 9; none for D = 4 or 16).
        let from = if D > 8 { 8 } else { D };
        let mut rest = [[0f32; LANES]; 16];
        if D != 16 {
            for c in from..D {
                // SAFETY: `rest[c]` holds 8 floats.
                unsafe { _mm256_storeu_ps(rest[c].as_mut_ptr(), o[c].0) };
            }
        }
        let hi = if D == 16 {
            transpose8(std::array::from_fn(|j| o[8 + j].0))
        } else {
            [_mm256_setzero_ps(); 8]
        };
        // SAFETY: every write is below `out + 8·D`: with `D ≥ 8` row i's first 8 floats end at
        // `D·i + 8 ≤ 8·D`; the rest are single floats of row i.
        unsafe {
            for i in 0..LANES {
                let row = out.add(D * i);
                if D >= 8 {
                    _mm256_storeu_ps(row, lo[i]);
                } else {
                    let mut t = [0f32; LANES];
                    _mm256_storeu_ps(t.as_mut_ptr(), lo[i]);
                    std::ptr::copy_nonoverlapping(t.as_ptr(), row, D);
                }
                if D == 16 {
                    _mm256_storeu_ps(row.add(8), hi[i]);
                } else {
                    for (c, col) in rest.iter().enumerate().take(D).skip(from) {
                        *row.add(c) = col[i];
                    }
                }
            }
        }
    }

    /// Gradient with respect to 8 rows (`rows`: 24 floats) given their output cotangents
    /// (`grad`: `8·D` floats), written row-major to `out` (24 floats).
    ///
    /// # Safety
    /// AVX2 and FMA; `out` must be valid for 24 writes.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn backward_block<const D: usize>(rows: &[f32], grad: &[f32], out: *mut f32) {
        assert!(grad.len() == D * LANES);
        let (u, inv) = unit(rows);
        let mut g = [F8(_mm256_setzero_ps()); 16];
        let gp = grad.as_ptr();
        if D >= 8 {
            // SAFETY: row i's first 8 floats end at `D·i + 8 ≤ 8·D = grad.len()`.
            let lo = transpose8(std::array::from_fn(|i| unsafe {
                _mm256_loadu_ps(gp.add(D * i))
            }));
            for j in 0..8 {
                g[j] = F8(lo[j]);
            }
        }
        if D == 16 {
            // SAFETY: as above, columns 8..16.
            let hi = transpose8(std::array::from_fn(|i| unsafe {
                _mm256_loadu_ps(gp.add(D * i + 8))
            }));
            for j in 0..8 {
                g[8 + j] = F8(hi[j]);
            }
        } else {
            for (c, gc) in g.iter_mut().enumerate().take(D).skip((D / 8) * 8) {
                *gc = F8(column(grad, D, c));
            }
        }
        let gu = grad_unit(u, &g[..D], lmax_of(D));
        let ug = u[0] * gu[0] + u[1] * gu[1] + u[2] * gu[2];
        let mut cols = [[0f32; LANES]; 3];
        for a in 0..3 {
            // SAFETY: `cols[a]` holds 8 floats.
            unsafe { _mm256_storeu_ps(cols[a].as_mut_ptr(), ((gu[a] - u[a] * ug) * inv).0) };
        }
        for i in 0..LANES {
            for (a, col) in cols.iter().enumerate() {
                // SAFETY: `3·i + a < 24`.
                unsafe { *out.add(3 * i + a) = col[i] };
            }
        }
    }

    /// Harmonics of `v` `(E, 3)`, returned `(E, (lmax+1)²)`: blocks of 8 rows in parallel,
    /// each written straight into the result (no zero-filled buffer); the partial last block
    /// runs on a zero-padded copy.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    pub(super) unsafe fn forward(v: &[f32], lmax: usize) -> Vec<f32> {
        match lmax {
            0 => vec![1.0; v.len() / 3],
            // SAFETY (each arm): the caller's guarantee.
            1 => unsafe { forward_d::<4>(v) },
            2 => unsafe { forward_d::<9>(v) },
            _ => unsafe { forward_d::<16>(v) },
        }
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    unsafe fn forward_d<const D: usize>(v: &[f32]) -> Vec<f32> {
        let n = v.len() / 3;
        let mut out: Vec<f32> = Vec::with_capacity(n * D);
        out.spare_capacity_mut()[..n * D]
            .par_chunks_mut(D * LANES)
            .zip(v.par_chunks(3 * LANES))
            .for_each(|(o, rows)| {
                // SAFETY: AVX2/FMA by the caller's guarantee; a full block's `o` holds 8·D
                // floats, a partial one goes through the 8·D-float buffer `b`.
                unsafe {
                    if rows.len() == 3 * LANES {
                        forward_block::<D>(rows, o.as_mut_ptr().cast());
                    } else {
                        let mut r = [0f32; 3 * LANES];
                        r[..rows.len()].copy_from_slice(rows);
                        let mut b = [0f32; 16 * LANES];
                        forward_block::<D>(&r, b.as_mut_ptr());
                        for (dst, src) in o.iter_mut().zip(&b) {
                            dst.write(*src);
                        }
                    }
                }
            });
        // SAFETY: the chunks cover `out[..n·D]` and each wrote all of its elements.
        unsafe { out.set_len(n * D) };
        out
    }

    /// The gradient with respect to `v` `(E, 3)` given the output cotangent `g`
    /// `(E, (lmax+1)²)`, returned `(E, 3)`; blocked as [`forward`].
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    pub(super) unsafe fn backward(v: &[f32], g: &[f32], lmax: usize) -> Vec<f32> {
        match lmax {
            0 => vec![0.0; v.len()],
            // SAFETY (each arm): the caller's guarantee.
            1 => unsafe { backward_d::<4>(v, g) },
            2 => unsafe { backward_d::<9>(v, g) },
            _ => unsafe { backward_d::<16>(v, g) },
        }
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    unsafe fn backward_d<const D: usize>(v: &[f32], g: &[f32]) -> Vec<f32> {
        let n = v.len() / 3;
        assert_eq!(g.len(), n * D);
        let mut out: Vec<f32> = Vec::with_capacity(n * 3);
        out.spare_capacity_mut()[..n * 3]
            .par_chunks_mut(3 * LANES)
            .zip(v.par_chunks(3 * LANES))
            .zip(g.par_chunks(D * LANES))
            .for_each(|((o, rows), grad)| {
                // SAFETY: as in `forward_d`, with 24-float output blocks.
                unsafe {
                    if rows.len() == 3 * LANES {
                        backward_block::<D>(rows, grad, o.as_mut_ptr().cast());
                    } else {
                        let mut r = [0f32; 3 * LANES];
                        r[..rows.len()].copy_from_slice(rows);
                        let mut gb = [0f32; 16 * LANES];
                        gb[..grad.len()].copy_from_slice(grad);
                        let mut b = [0f32; 3 * LANES];
                        backward_block::<D>(&r, &gb[..D * LANES], b.as_mut_ptr());
                        for (dst, src) in o.iter_mut().zip(&b) {
                            dst.write(*src);
                        }
                    }
                }
            });
        // SAFETY: the chunks cover `out[..n·3]` and each wrote all of its elements.
        unsafe { out.set_len(n * 3) };
        out
    }
}

struct EdgeSh {
    lmax: usize,
}

fn forward<T: Real + Num>(v: &[T], lmax: usize) -> Vec<T> {
    match lmax {
        0 => forward_d::<T, 1>(v),
        1 => forward_d::<T, 4>(v),
        2 => forward_d::<T, 9>(v),
        _ => forward_d::<T, 16>(v),
    }
}

/// Blocks of rows in parallel, collected straight into the output (no zero-filled buffer).
fn forward_d<T: Real + Num, const D: usize>(v: &[T]) -> Vec<T> {
    let mut blocks: Vec<[[T; D]; LANES]> = Vec::new();
    v.par_chunks(3 * LANES)
        .map(forward_block::<T, D>)
        .collect_into_vec(&mut blocks);
    let mut out = blocks.into_flattened().into_flattened();
    out.truncate(v.len() / 3 * D);
    out
}

fn backward<T: Real + Num>(v: &[T], g: &[T], lmax: usize) -> Vec<T> {
    match lmax {
        // `Y_0` is constant.
        0 => vec![T::zero(); v.len()],
        1 => backward_d::<T, 4>(v, g),
        2 => backward_d::<T, 9>(v, g),
        _ => backward_d::<T, 16>(v, g),
    }
}

fn backward_d<T: Real + Num, const D: usize>(v: &[T], g: &[T]) -> Vec<T> {
    let mut blocks: Vec<[[T; 3]; LANES]> = Vec::new();
    v.par_chunks(3 * LANES)
        .zip(g.par_chunks(D * LANES))
        .map(|(rows, grad)| backward_block::<T, D>(rows, grad))
        .collect_into_vec(&mut blocks);
    let mut out = blocks.into_flattened().into_flattened();
    out.truncate(v.len());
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
        let dt = float_dtype_of(n, &[s])?;
        let shape = Shape::from((l.dims()[0], (self.lmax + 1) * (self.lmax + 1)));
        #[cfg(target_arch = "x86_64")]
        if dt == DType::F32 && has_avx2() {
            let v = cpu_slice::<f32>(n, "vectors", s, l)?;
            // SAFETY: AVX2 and FMA were detected at run time.
            return Ok((
                CpuStorage::F32(unsafe { avx::forward(v, self.lmax) }),
                shape,
            ));
        }
        let v = dispatch!(
            dt,
            T,
            forward(cpu_slice::<T>(n, "vectors", s, l)?, self.lmax)
        );
        Ok((v, shape))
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
        expect_dims(n, "grad", l2, l1.dims()[0], d)?;
        let dt = float_dtype_of(n, &[s1, s2])?;
        #[cfg(target_arch = "x86_64")]
        if dt == DType::F32 && has_avx2() {
            let v = cpu_slice::<f32>(n, "vectors", s1, l1)?;
            let g = cpu_slice::<f32>(n, "grad", s2, l2)?;
            // SAFETY: AVX2 and FMA were detected at run time.
            let out = unsafe { avx::backward(v, g, self.lmax) };
            return Ok((CpuStorage::F32(out), l1.shape().clone()));
        }
        let out = dispatch!(
            dt,
            T,
            backward(
                cpu_slice::<T>(n, "vectors", s1, l1)?,
                cpu_slice::<T>(n, "grad", s2, l2)?,
                self.lmax,
            )
        );
        Ok((out, l1.shape().clone()))
    }
}
