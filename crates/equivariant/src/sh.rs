//! Real spherical harmonics identical to e3nn 0.6 (`o3.spherical_harmonics`), with their
//! analytic gradient, in `f32` and `f64`, one vector or a batch.
//!
//! # Convention
//!
//! e3nn's real basis is the textbook real basis with **`y` as the polar axis**:
//! `Y_e3nn,l(x, y, z) = Y_std,l(X = z, Y = x, Z = y)`, where `Y_std` is the `z`-polar real
//! harmonic of Wikipedia's table (`m = -l..l`, no extra Condon–Shortley sign in the real form).
//! In particular the `l = 1` block is `(x, y, z)` (times `√3` in `component` normalization).
//! Block `l` occupies `[l², (l+1)²)` of the output and is indexed by `m + l`.
//!
//! # Formula
//!
//! With `s = X² + Y² + Z²`, `a_m + i b_m = (X + iY)^m` and the homogeneous associated-Legendre
//! polynomials `q_l^m(Z, s) = (d^m P_l/dZ^m) / (2m-1)!!` (so `q_m^m = 1`), obtained by the
//! recursion `q_l^m = ((2l-1) Z q_{l-1}^m − (l+m-1) s q_{l-2}^m) / (l−m)`,
//!
//! ```text
//! Y_{l,0}  = K_l0 q_l^0,   Y_{l,+m} = K_lm q_l^m a_m,   Y_{l,-m} = K_lm q_l^m b_m,
//! K_lm     = (2m-1)!! · √((2l+1) (l-m)!/(l+m)!) · (√2 if m > 0)      (component)
//! ```
//!
//! `integral` divides by `√(4π)` and `norm` by `√(2l+1)`. Every block is a homogeneous
//! polynomial of degree `l`: with `normalize = false`, `Y(r·u) = r^l Y(u)`. With
//! `normalize = true`, the input is first divided by `max(|x|, 1e-12)` like torch's
//! `F.normalize` in e3nn, so the zero vector gives `Y_0 = 1` and zeros elsewhere.
//!
//! Any `lmax ≤` [`MAX_LMAX`] works; `lmax ≤ 4` runs monomorphized, fully unrolled kernels
//! (the batch forward pass 8 vectors at a time in structure-of-arrays form, so it vectorizes).
//!
//! ```
//! use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
//! let sh = SphericalHarmonics::new(2, ShNormalization::Component, true);
//! let y = sh.eval([0.0_f64, 0.0, 2.0]);
//! assert_eq!(y.len(), 9);
//! assert!((y[3] - 3f64.sqrt()).abs() < 1e-15); // l = 1 block is √3 (x, y, z)
//! ```

use rayon::prelude::*;

use crate::error::{Parallelism, ShapeError, check_len};
use crate::irreps::Irreps;
use crate::real::Real;

/// The largest degree [`SphericalHarmonics`] accepts.
pub const MAX_LMAX: u32 = 32;

/// Vectors per rayon task in the batch kernels.
const CHUNK: usize = 2048;

/// e3nn's normalizations of the harmonics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum ShNormalization {
    /// `Σ_m Y_lm² = 2l+1` on the unit sphere, `Y_0 = 1` (e3nn's default).
    #[default]
    Component,
    /// Orthonormal on the sphere: `component / √(4π)`.
    Integral,
    /// `Σ_m Y_lm² = 1` on the unit sphere: `component / √(2l+1)`.
    Norm,
}

/// Evaluator of the real spherical harmonics `l = 0..=lmax` (e3nn's `o3.SphericalHarmonics`
/// with `irreps_out = 0e+1o+…`): a degree, a normalization and whether to normalize inputs.
#[derive(Clone, Debug, PartialEq)]
pub struct SphericalHarmonics {
    lmax: u32,
    normalization: ShNormalization,
    normalize: bool,
    /// `K_lm`, `(2l-1)/(l-m)` and `(l+m-1)/(l-m)`, indexed by `l(l+1)/2 + m`.
    k: Vec<f64>,
    c1: Vec<f64>,
    c2: Vec<f64>,
}

#[inline(always)]
fn tri(l: usize, m: usize) -> usize {
    l * (l + 1) / 2 + m
}

struct Coeffs<T> {
    k: Vec<T>,
    c1: Vec<T>,
    c2: Vec<T>,
}

impl SphericalHarmonics {
    /// Harmonics `l = 0..=lmax`.
    ///
    /// # Panics
    /// If `lmax > MAX_LMAX`.
    pub fn new(lmax: u32, normalization: ShNormalization, normalize: bool) -> Self {
        assert!(
            lmax <= MAX_LMAX,
            "SphericalHarmonics::new: lmax {lmax} > MAX_LMAX {MAX_LMAX}"
        );
        let n = tri(lmax as usize, lmax as usize) + 1;
        let (mut k, mut c1, mut c2) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        for l in 0..=lmax as usize {
            for m in 0..=l {
                // (l-m)!/(l+m)! as a product, (2m-1)!!.
                let ratio: f64 = ((l - m + 1)..=(l + m)).map(|i| 1.0 / i as f64).product();
                let dfact: f64 = (1..=m).map(|i| (2 * i - 1) as f64).product();
                let mut kk = dfact * ((2 * l + 1) as f64 * ratio).sqrt();
                if m > 0 {
                    kk *= std::f64::consts::SQRT_2;
                }
                kk *= match normalization {
                    ShNormalization::Component => 1.0,
                    ShNormalization::Integral => 1.0 / (4.0 * std::f64::consts::PI).sqrt(),
                    ShNormalization::Norm => 1.0 / ((2 * l + 1) as f64).sqrt(),
                };
                let t = tri(l, m);
                k[t] = kk;
                if l > m {
                    c1[t] = (2 * l - 1) as f64 / (l - m) as f64;
                    c2[t] = (l + m - 1) as f64 / (l - m) as f64;
                }
            }
        }
        Self {
            lmax,
            normalization,
            normalize,
            k,
            c1,
            c2,
        }
    }

    /// The largest degree.
    pub fn lmax(&self) -> u32 {
        self.lmax
    }

    /// The normalization.
    pub fn normalization(&self) -> ShNormalization {
        self.normalization
    }

    /// Whether inputs are normalized to unit length first.
    pub fn normalizes_input(&self) -> bool {
        self.normalize
    }

    /// Output dimension `(lmax + 1)²`.
    pub fn dim(&self) -> usize {
        let n = self.lmax as usize + 1;
        n * n
    }

    /// The output irreps `1x0e+1x1o+1x2e+…`.
    pub fn irreps(&self) -> Irreps {
        Irreps::spherical_harmonics(self.lmax)
    }

    fn coeffs<T: Real>(&self) -> Coeffs<T> {
        let conv = |v: &[f64]| v.iter().map(|&x| T::from_f64(x)).collect();
        Coeffs {
            k: conv(&self.k),
            c1: conv(&self.c1),
            c2: conv(&self.c2),
        }
    }

    /// The harmonics of one vector (allocates; see [`Self::eval_batch`] for bulk work).
    pub fn eval<T: Real>(&self, v: [T; 3]) -> Vec<T> {
        let mut out = vec![T::ZERO; self.dim()];
        let c = self.coeffs();
        self.dispatch_fwd(&c, std::slice::from_ref(&v), &mut out);
        out
    }

    /// The harmonics of one vector and their gradient: `grad[i]` is `∂Y_i/∂v`.
    pub fn eval_with_grad<T: Real>(&self, v: [T; 3]) -> (Vec<T>, Vec<[T; 3]>) {
        let c = self.coeffs();
        let mut res = (Vec::new(), Vec::new());
        grad_loop(self.lmax as usize, self.normalize, &c, &[v], |_, o, g| {
            res = (o.to_vec(), g.to_vec());
        });
        res
    }

    /// Harmonics of `vectors.len()` vectors into `out` (row-major, `n × dim`).
    pub fn eval_batch<T: Real>(
        &self,
        vectors: &[[T; 3]],
        out: &mut [T],
        par: Parallelism,
    ) -> Result<(), ShapeError> {
        let d = self.dim();
        check_len(
            "SphericalHarmonics::eval_batch: out",
            vectors.len() * d,
            out.len(),
        )?;
        let c = self.coeffs();
        match par {
            Parallelism::Rayon if vectors.len() > CHUNK => out
                .par_chunks_mut(CHUNK * d)
                .zip(vectors.par_chunks(CHUNK))
                .for_each(|(o, v)| self.dispatch_fwd(&c, v, o)),
            _ => self.dispatch_fwd(&c, vectors, out),
        }
        Ok(())
    }

    /// Harmonics and their Jacobians: `out` is `n × dim`, `grad` is `n × dim × 3` with
    /// `grad[(i·dim + j)·3 + k] = ∂Y_j(v_i)/∂v_i[k]`.
    pub fn eval_batch_with_grad<T: Real>(
        &self,
        vectors: &[[T; 3]],
        out: &mut [T],
        grad: &mut [T],
        par: Parallelism,
    ) -> Result<(), ShapeError> {
        let d = self.dim();
        let n = vectors.len();
        check_len(
            "SphericalHarmonics::eval_batch_with_grad: out",
            n * d,
            out.len(),
        )?;
        check_len(
            "SphericalHarmonics::eval_batch_with_grad: grad",
            n * d * 3,
            grad.len(),
        )?;
        let c = self.coeffs();
        let lmax = self.lmax as usize;
        let run = |v: &[[T; 3]], o: &mut [T], g: &mut [T]| {
            grad_loop(lmax, self.normalize, &c, v, |i, yo, yg| {
                o[i * d..(i + 1) * d].copy_from_slice(yo);
                for (gi, gb) in g[i * 3 * d..(i + 1) * 3 * d].chunks_exact_mut(3).zip(yg) {
                    gi.copy_from_slice(gb);
                }
            });
        };
        match par {
            Parallelism::Rayon if n > CHUNK => out
                .par_chunks_mut(CHUNK * d)
                .zip(grad.par_chunks_mut(CHUNK * d * 3))
                .zip(vectors.par_chunks(CHUNK))
                .for_each(|((o, g), v)| run(v, o, g)),
            _ => run(vectors, out, grad),
        }
        Ok(())
    }

    /// Backward pass (vector–Jacobian product): given `grad_out = ∂L/∂Y` (`n × dim`), writes
    /// `grad_vectors[i] = Σ_j grad_out[i, j] ∂Y_j/∂v_i` (`n` vectors).
    pub fn backward_batch<T: Real>(
        &self,
        vectors: &[[T; 3]],
        grad_out: &[T],
        grad_vectors: &mut [[T; 3]],
        par: Parallelism,
    ) -> Result<(), ShapeError> {
        let d = self.dim();
        let n = vectors.len();
        check_len(
            "SphericalHarmonics::backward_batch: grad_out",
            n * d,
            grad_out.len(),
        )?;
        check_len(
            "SphericalHarmonics::backward_batch: grad_vectors",
            n,
            grad_vectors.len(),
        )?;
        let c = self.coeffs();
        let lmax = self.lmax as usize;
        let run = |v: &[[T; 3]], go: &[T], gv: &mut [[T; 3]]| {
            vjp_loop(lmax, self.normalize, &c, v, go, gv)
        };
        match par {
            Parallelism::Rayon if n > CHUNK => grad_vectors
                .par_chunks_mut(CHUNK)
                .zip(grad_out.par_chunks(CHUNK * d))
                .zip(vectors.par_chunks(CHUNK))
                .for_each(|((gv, go), v)| run(v, go, gv)),
            _ => run(vectors, grad_out, grad_vectors),
        }
        Ok(())
    }

    fn dispatch_fwd<T: Real>(&self, c: &Coeffs<T>, v: &[[T; 3]], out: &mut [T]) {
        // Constant `lmax` arguments let the compiler unroll the recursion for l ≤ 4.
        match (self.lmax, self.normalize) {
            (0, _) => out.fill(c.k[0]),
            (1, true) => fwd_loop::<T, true>(1, c, v, out),
            (2, true) => fwd_loop::<T, true>(2, c, v, out),
            (3, true) => fwd_loop::<T, true>(3, c, v, out),
            (4, true) => fwd_loop::<T, true>(4, c, v, out),
            (1, false) => fwd_loop::<T, false>(1, c, v, out),
            (2, false) => fwd_loop::<T, false>(2, c, v, out),
            (3, false) => fwd_loop::<T, false>(3, c, v, out),
            (4, false) => fwd_loop::<T, false>(4, c, v, out),
            (l, true) => fwd_loop::<T, true>(l as usize, c, v, out),
            (l, false) => fwd_loop::<T, false>(l as usize, c, v, out),
        }
    }
}

/// `v / max(|v|, 1e-12)` (torch's `F.normalize`, as e3nn uses it).
#[inline(always)]
fn normalized<T: Real>(v: [T; 3]) -> ([T; 3], T) {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let eps = T::from_f64(1e-12);
    let n = if n > eps { n } else { eps };
    let inv = T::ONE / n;
    ([v[0] * inv, v[1] * inv, v[2] * inv], n)
}

/// Vectors per lane block of the forward kernel.
const LANES: usize = 8;

#[inline(always)]
fn fwd_loop<T: Real, const NORMALIZE: bool>(
    lmax: usize,
    c: &Coeffs<T>,
    v: &[[T; 3]],
    out: &mut [T],
) {
    let d = (lmax + 1) * (lmax + 1);
    let n = tri(lmax, lmax) + 1;
    let (k, c1, c2) = (&c.k[..n], &c.c1[..n], &c.c2[..n]);
    let mut rest_v = v;
    let mut rest_o = &mut out[..v.len() * d];
    if lmax <= 4 {
        let blocks = v.len() / LANES;
        let (vb, vr) = v.split_at(blocks * LANES);
        let (ob, or) = out.split_at_mut(blocks * LANES * d);
        for (vv, oo) in vb.chunks_exact(LANES).zip(ob.chunks_exact_mut(LANES * d)) {
            fwd_lanes::<T, NORMALIZE>(lmax, k, c1, c2, vv, oo);
        }
        rest_v = vr;
        rest_o = or;
    }
    for (v, o) in rest_v.iter().zip(rest_o.chunks_exact_mut(d)) {
        let u = if NORMALIZE { normalized(*v).0 } else { *v };
        fwd_kernel(lmax, k, c1, c2, u, o);
    }
}

/// The forward kernel on `LANES` vectors at once (structure of arrays, so the lane loops
/// vectorize), for `lmax ≤ 4`; same operations, in the same order, as [`fwd_kernel`].
#[inline(always)]
fn fwd_lanes<T: Real, const NORMALIZE: bool>(
    lmax: usize,
    k: &[T],
    c1: &[T],
    c2: &[T],
    v: &[[T; 3]],
    out: &mut [T],
) {
    let d = (lmax + 1) * (lmax + 1);
    let (v, out) = (&v[..LANES], &mut out[..LANES * d]);
    let (mut sx, mut sy, mut sz, mut s) = (
        [T::ZERO; LANES],
        [T::ZERO; LANES],
        [T::ZERO; LANES],
        [T::ZERO; LANES],
    );
    for i in 0..LANES {
        let u = if NORMALIZE { normalized(v[i]).0 } else { v[i] };
        (sx[i], sy[i], sz[i]) = (u[2], u[0], u[1]);
        s[i] = sx[i] * sx[i] + sy[i] * sy[i] + sz[i] * sz[i];
    }
    let mut buf = [[T::ZERO; LANES]; 25];
    let mut a = [T::ONE; LANES];
    let mut b = [T::ZERO; LANES];
    for m in 0..=lmax {
        if m > 0 {
            for i in 0..LANES {
                let na = sx[i] * a[i] - sy[i] * b[i];
                b[i] = sx[i] * b[i] + sy[i] * a[i];
                a[i] = na;
            }
        }
        let mut q2 = [T::ZERO; LANES];
        let mut q1 = [T::ONE; LANES];
        for l in m..=lmax {
            let t = tri(l, m);
            let mut q = [T::ONE; LANES];
            if l > m {
                for i in 0..LANES {
                    q[i] = c1[t] * sz[i] * q1[i] - c2[t] * s[i] * q2[i];
                }
            }
            let base = l * l + l;
            for i in 0..LANES {
                let kq = k[t] * q[i];
                if m == 0 {
                    buf[base][i] = kq;
                } else {
                    buf[base + m][i] = kq * a[i];
                    buf[base - m][i] = kq * b[i];
                }
            }
            if l > m {
                q2 = q1;
                q1 = q;
            }
        }
    }
    for i in 0..LANES {
        for j in 0..d {
            out[i * d + j] = buf[j][i];
        }
    }
}

/// Forward kernel at one (already normalized, if requested) point.
#[inline(always)]
fn fwd_kernel<T: Real>(lmax: usize, k: &[T], c1: &[T], c2: &[T], u: [T; 3], out: &mut [T]) {
    // Standard z-polar coordinates of the e3nn point: (X, Y, Z) = (z, x, y).
    let (sx, sy, sz) = (u[2], u[0], u[1]);
    let s = sx * sx + sy * sy + sz * sz;
    let mut a = T::ONE;
    let mut b = T::ZERO;
    for m in 0..=lmax {
        if m > 0 {
            let na = sx * a - sy * b;
            b = sx * b + sy * a;
            a = na;
        }
        let mut q2 = T::ZERO;
        let mut q1 = T::ONE;
        for l in m..=lmax {
            let t = tri(l, m);
            let q = if l == m {
                T::ONE
            } else {
                c1[t] * sz * q1 - c2[t] * s * q2
            };
            let base = l * l + l;
            let kq = k[t] * q;
            if m == 0 {
                out[base] = kq;
            } else {
                out[base + m] = kq * a;
                out[base - m] = kq * b;
            }
            if l > m {
                q2 = q1;
                q1 = q;
            }
        }
    }
}

/// Runs [`grad_kernel`] over `v`, handing each row's values and gradients to `sink`, with
/// the degree and the normalization as compile-time constants for `lmax ≤ 4`.
#[inline(always)]
fn grad_loop<T: Real, F: FnMut(usize, &[T], &[[T; 3]])>(
    lmax: usize,
    normalize: bool,
    c: &Coeffs<T>,
    v: &[[T; 3]],
    mut sink: F,
) {
    match (lmax, normalize) {
        (0, true) => grad_loop_inner::<T, true, F>(0, c, v, &mut sink),
        (1, true) => grad_loop_inner::<T, true, F>(1, c, v, &mut sink),
        (2, true) => grad_loop_inner::<T, true, F>(2, c, v, &mut sink),
        (3, true) => grad_loop_inner::<T, true, F>(3, c, v, &mut sink),
        (4, true) => grad_loop_inner::<T, true, F>(4, c, v, &mut sink),
        (0, false) => grad_loop_inner::<T, false, F>(0, c, v, &mut sink),
        (1, false) => grad_loop_inner::<T, false, F>(1, c, v, &mut sink),
        (2, false) => grad_loop_inner::<T, false, F>(2, c, v, &mut sink),
        (3, false) => grad_loop_inner::<T, false, F>(3, c, v, &mut sink),
        (4, false) => grad_loop_inner::<T, false, F>(4, c, v, &mut sink),
        (l, true) => grad_loop_inner::<T, true, F>(l, c, v, &mut sink),
        (l, false) => grad_loop_inner::<T, false, F>(l, c, v, &mut sink),
    }
}

#[inline(always)]
fn grad_loop_inner<T: Real, const NORMALIZE: bool, F: FnMut(usize, &[T], &[[T; 3]])>(
    lmax: usize,
    c: &Coeffs<T>,
    v: &[[T; 3]],
    sink: &mut F,
) {
    let d = (lmax + 1) * (lmax + 1);
    let mut out = vec![T::ZERO; d];
    let mut grad = vec![[T::ZERO; 3]; d];
    for (i, v) in v.iter().enumerate() {
        grad_kernel::<T, NORMALIZE>(lmax, c, *v, &mut out, &mut grad);
        sink(i, &out, &grad);
    }
}

/// [`vjp_kernel`] over a batch, with constant degree and normalization for `lmax ≤ 4`.
#[inline(always)]
fn vjp_loop<T: Real>(
    lmax: usize,
    normalize: bool,
    c: &Coeffs<T>,
    v: &[[T; 3]],
    go: &[T],
    gv: &mut [[T; 3]],
) {
    #[inline(always)]
    fn inner<T: Real, const NORMALIZE: bool>(
        lmax: usize,
        c: &Coeffs<T>,
        v: &[[T; 3]],
        go: &[T],
        gv: &mut [[T; 3]],
    ) {
        let d = (lmax + 1) * (lmax + 1);
        for ((v, go), gv) in v.iter().zip(go.chunks_exact(d)).zip(gv.iter_mut()) {
            *gv = vjp_kernel::<T, NORMALIZE>(lmax, c, *v, go);
        }
    }
    match (lmax, normalize) {
        (0, true) => inner::<T, true>(0, c, v, go, gv),
        (1, true) => inner::<T, true>(1, c, v, go, gv),
        (2, true) => inner::<T, true>(2, c, v, go, gv),
        (3, true) => inner::<T, true>(3, c, v, go, gv),
        (4, true) => inner::<T, true>(4, c, v, go, gv),
        (0, false) => inner::<T, false>(0, c, v, go, gv),
        (1, false) => inner::<T, false>(1, c, v, go, gv),
        (2, false) => inner::<T, false>(2, c, v, go, gv),
        (3, false) => inner::<T, false>(3, c, v, go, gv),
        (4, false) => inner::<T, false>(4, c, v, go, gv),
        (l, true) => inner::<T, true>(l, c, v, go, gv),
        (l, false) => inner::<T, false>(l, c, v, go, gv),
    }
}

/// Vector–Jacobian product at one point, `Σ_j go[j] ∂Y_j/∂v`, without forming the Jacobian:
/// with `Y_{l,±m} = K q_l^m (a_m | b_m)`, the `a/b` part contributes
/// `Σ_m (S⁺_m ∇a_m + S⁻_m ∇b_m)` (`S^±_m = Σ_l go_{l,±m} K q_l^m`) and the `q` part
/// `Σ_{l,m} (go_{l,+m} a_m + go_{l,−m} b_m) K (∂_Z q, ∂_s q)`, with `∇s = 2(X, Y, Z)`.
#[inline(always)]
fn vjp_kernel<T: Real, const NORMALIZE: bool>(
    lmax: usize,
    c: &Coeffs<T>,
    v: [T; 3],
    go: &[T],
) -> [T; 3] {
    let d = (lmax + 1) * (lmax + 1);
    let n = tri(lmax, lmax) + 1;
    let go = &go[..d];
    let (k, c1, c2) = (&c.k[..n], &c.c1[..n], &c.c2[..n]);
    let (u, norm) = if NORMALIZE {
        normalized(v)
    } else {
        (v, T::ONE)
    };
    let (sx, sy, sz) = (u[2], u[0], u[1]);
    let s = sx * sx + sy * sy + sz * sz;
    let (mut a, mut b) = (T::ONE, T::ZERO);
    let (mut gx, mut gy, mut gz, mut gs) = (T::ZERO, T::ZERO, T::ZERO, T::ZERO);
    for m in 0..=lmax {
        let (pa, pb) = (a, b);
        if m > 0 {
            let na = sx * a - sy * b;
            b = sx * b + sy * a;
            a = na;
        }
        let (mut sa, mut sb) = (T::ZERO, T::ZERO);
        let (mut q1, mut q1z, mut q1s) = (T::ONE, T::ZERO, T::ZERO);
        let (mut q2, mut q2z, mut q2s) = (T::ZERO, T::ZERO, T::ZERO);
        for l in m..=lmax {
            let t = tri(l, m);
            let (q, qz, qs) = if l == m {
                (T::ONE, T::ZERO, T::ZERO)
            } else {
                let (e1, e2) = (c1[t], c2[t]);
                (
                    e1 * sz * q1 - e2 * s * q2,
                    e1 * (q1 + sz * q1z) - e2 * s * q2z,
                    e1 * sz * q1s - e2 * (q2 + s * q2s),
                )
            };
            let base = l * l + l;
            let coef = if m == 0 {
                let w = go[base] * k[t];
                sa += w * q;
                w
            } else {
                let (wa, wb) = (go[base + m] * k[t], go[base - m] * k[t]);
                sa += wa * q;
                sb += wb * q;
                wa * a + wb * b
            };
            gz += coef * qz;
            gs += coef * qs;
            if l > m {
                (q2, q2z, q2s) = (q1, q1z, q1s);
                (q1, q1z, q1s) = (q, qz, qs);
            }
        }
        if m > 0 {
            // ∇a_m = m (a_{m-1}, −b_{m-1}), ∇b_m = m (b_{m-1}, a_{m-1}).
            let mf = T::from_f64(m as f64);
            gx += mf * (sa * pa + sb * pb);
            gy += mf * (sb * pa - sa * pb);
        }
    }
    let two = T::from_f64(2.0);
    let std = [gx + two * sx * gs, gy + two * sy * gs, gz + two * sz * gs];
    // Standard (X, Y, Z) = e3nn (z, x, y).
    let mut g = [std[1], std[2], std[0]];
    if NORMALIZE {
        let inv = T::ONE / norm;
        let dot = u[0] * g[0] + u[1] * g[1] + u[2] * g[2];
        for i in 0..3 {
            g[i] = (g[i] - dot * u[i]) * inv;
        }
    }
    g
}

/// Forward and gradient at one point; `grad[j]` is `∂Y_j/∂v` in e3nn coordinates.
#[inline(always)]
fn grad_kernel<T: Real, const NORMALIZE: bool>(
    lmax: usize,
    c: &Coeffs<T>,
    v: [T; 3],
    out: &mut [T],
    grad: &mut [[T; 3]],
) {
    let d = (lmax + 1) * (lmax + 1);
    let n = tri(lmax, lmax) + 1;
    let (out, grad) = (&mut out[..d], &mut grad[..d]);
    let (k, c1, c2) = (&c.k[..n], &c.c1[..n], &c.c2[..n]);
    let (u, norm) = if NORMALIZE {
        normalized(v)
    } else {
        (v, T::ONE)
    };
    let two = T::from_f64(2.0);
    let (sx, sy, sz) = (u[2], u[0], u[1]);
    let s = sx * sx + sy * sy + sz * sz;
    // (a, b) = (X + iY)^m and the previous power, for ∂/∂X = m (X+iY)^{m-1}, ∂/∂Y = i m (…).
    let (mut a, mut b) = (T::ONE, T::ZERO);
    let (mut pa, mut pb) = (T::ZERO, T::ZERO);
    for m in 0..=lmax {
        if m > 0 {
            pa = a;
            pb = b;
            let na = sx * a - sy * b;
            b = sx * b + sy * a;
            a = na;
        }
        let mf = T::from_f64(m as f64);
        // Gradients of a and b in standard coordinates (X, Y, Z).
        let ga = [mf * pa, -(mf * pb), T::ZERO];
        let gb = [mf * pb, mf * pa, T::ZERO];
        // q and its partials ∂_Z (s fixed) and ∂_s, for l-1 and l-2.
        let (mut q1, mut q1z, mut q1s) = (T::ONE, T::ZERO, T::ZERO);
        let (mut q2, mut q2z, mut q2s) = (T::ZERO, T::ZERO, T::ZERO);
        for l in m..=lmax {
            let t = tri(l, m);
            let (q, qz, qs) = if l == m {
                (T::ONE, T::ZERO, T::ZERO)
            } else {
                let (e1, e2) = (c1[t], c2[t]);
                (
                    e1 * sz * q1 - e2 * s * q2,
                    e1 * (q1 + sz * q1z) - e2 * s * q2z,
                    e1 * sz * q1s - e2 * (q2 + s * q2s),
                )
            };
            let gq = [two * sx * qs, two * sy * qs, qz + two * sz * qs];
            let kk = k[t];
            let base = l * l + l;
            let mut emit = |idx: usize, f: T, gf: &[T; 3]| {
                out[idx] = kk * q * f;
                // Standard gradient, then back to e3nn coordinates: (x, y, z) = (Y, Z, X).
                let gs = [
                    kk * (f * gq[0] + q * gf[0]),
                    kk * (f * gq[1] + q * gf[1]),
                    kk * (f * gq[2] + q * gf[2]),
                ];
                grad[idx] = [gs[1], gs[2], gs[0]];
            };
            if m == 0 {
                emit(base, T::ONE, &[T::ZERO; 3]);
            } else {
                emit(base + m, a, &ga);
                emit(base - m, b, &gb);
            }
            if l > m {
                (q2, q2z, q2s) = (q1, q1z, q1s);
                (q1, q1z, q1s) = (q, qz, qs);
            }
        }
    }
    if NORMALIZE {
        // d/dv P(v/|v|) = (∇P(u) − (u·∇P(u)) u) / |v|.
        let inv = T::ONE / norm;
        for g in grad.iter_mut() {
            let dot = u[0] * g[0] + u[1] * g[1] + u[2] * g[2];
            for k in 0..3 {
                g[k] = (g[k] - dot * u[k]) * inv;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn low_degrees_closed_form() {
        let sh = SphericalHarmonics::new(2, ShNormalization::Component, false);
        let (x, y, z) = (0.3_f64, -0.7, 0.2);
        let out = sh.eval([x, y, z]);
        let s3 = 3f64.sqrt();
        let expect = [
            1.0,
            s3 * x,
            s3 * y,
            s3 * z,
            15f64.sqrt() * x * z,
            15f64.sqrt() * x * y,
            5f64.sqrt() * (y * y - 0.5 * (x * x + z * z)),
            15f64.sqrt() * y * z,
            15f64.sqrt() / 2.0 * (z * z - x * x),
        ];
        for (a, b) in out.iter().zip(expect) {
            assert!((a - b).abs() < 1e-14, "{out:?}");
        }
    }

    #[test]
    fn every_lmax_agrees_with_the_leading_blocks_of_a_larger_one() {
        let v = [0.2_f64, -0.9, 0.4];
        for norm in [
            ShNormalization::Component,
            ShNormalization::Integral,
            ShNormalization::Norm,
        ] {
            for normalize in [true, false] {
                let big = SphericalHarmonics::new(6, norm, normalize).eval(v);
                for lmax in 0..6 {
                    let small = SphericalHarmonics::new(lmax, norm, normalize);
                    let mut out = vec![0.0; small.dim()];
                    small
                        .eval_batch(&[v], &mut out, Parallelism::Sequential)
                        .unwrap();
                    assert_eq!(&out[..], &big[..small.dim()], "{norm:?}, lmax {lmax}");
                    assert_eq!(small.eval_with_grad(v).0, out);
                }
            }
        }
    }

    #[test]
    fn zero_vector_like_e3nn() {
        let sh = SphericalHarmonics::new(3, ShNormalization::Component, true);
        let out = sh.eval([0.0_f64; 3]);
        assert_eq!(out[0], 1.0);
        assert!(out[1..].iter().all(|&v| v == 0.0));
    }
}
