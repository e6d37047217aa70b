//! Hand-vectorized f32 inner loops (x86-64 AVX2 + FMA) of the fused tensor product's fully
//! connected (`uvw`) weight contraction, for paths with `mul2 = 1` and an output multiplicity
//! that is a multiple of 8 — the e3nn `FullyConnectedTensorProduct` shape.
//!
//! Rust does not contract `a * b + c` into a fused multiply-add, and the generic loops of
//! `tp.rs` reload accumulators per output component; these kernels hold a block of
//! `D` output components × 8 or 16 output channels in registers while sweeping the input
//! multiplicity, with one broadcast and `D` FMAs per loaded weight vector.
//!
//! Every function here is `unsafe`: it must only be called after checking at run time that the
//! CPU has AVX2 and FMA (`tp.rs` does, once per call), and with slices at least as long as the
//! asserted sizes (checked once per call with `assert!`, not per element).

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

/// Largest number of output components (`2l + 1`, l ≤ 3) a register block holds.
pub(crate) const MAX_D: usize = 7;

/// `o[r·n + j] += Σ_u t[r·k + u] · w[u·n + j]` for `r < d`, `j < n` (`n.is_multiple_of(8)`, `d ≤ 7`):
/// a `d × k` block of the expanded product times one `k × n` weight matrix.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn rows_times_w(
    t: &[f32],
    d: usize,
    k: usize,
    w: &[f32],
    n: usize,
    o: &mut [f32],
) {
    assert!(n.is_multiple_of(8) && (1..=MAX_D).contains(&d));
    assert!(t.len() >= d * k && w.len() >= k * n && o.len() >= d * n);
    // SAFETY: the sizes are asserted above; AVX2/FMA are guaranteed by the caller.
    unsafe {
        match d {
            1 => rows_block::<1>(t, k, w, n, o),
            2 => rows_block::<2>(t, k, w, n, o),
            3 => rows_block::<3>(t, k, w, n, o),
            4 => rows_block::<4>(t, k, w, n, o),
            5 => rows_block::<5>(t, k, w, n, o),
            6 => rows_block::<6>(t, k, w, n, o),
            _ => rows_block::<7>(t, k, w, n, o),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn rows_block<const D: usize>(t: &[f32], k: usize, w: &[f32], n: usize, o: &mut [f32]) {
    let (tp, wp, op) = (t.as_ptr(), w.as_ptr(), o.as_mut_ptr());
    let mut j0 = 0;
    // SAFETY (whole body): every index is < d·k for t, < k·n for w and < d·n for o, which the
    // caller asserted; the loads and stores are unaligned.
    unsafe {
        // Blocks of 16 channels while D·2 accumulators + 2 weight vectors fit the 16 registers.
        if D <= 6 {
            while j0 + 16 <= n {
                let mut acc = [[_mm256_setzero_ps(); 2]; D];
                for r in 0..D {
                    acc[r][0] = _mm256_loadu_ps(op.add(r * n + j0));
                    acc[r][1] = _mm256_loadu_ps(op.add(r * n + j0 + 8));
                }
                for u in 0..k {
                    let w0 = _mm256_loadu_ps(wp.add(u * n + j0));
                    let w1 = _mm256_loadu_ps(wp.add(u * n + j0 + 8));
                    for r in 0..D {
                        let b = _mm256_broadcast_ss(&*tp.add(r * k + u));
                        acc[r][0] = _mm256_fmadd_ps(b, w0, acc[r][0]);
                        acc[r][1] = _mm256_fmadd_ps(b, w1, acc[r][1]);
                    }
                }
                for r in 0..D {
                    _mm256_storeu_ps(op.add(r * n + j0), acc[r][0]);
                    _mm256_storeu_ps(op.add(r * n + j0 + 8), acc[r][1]);
                }
                j0 += 16;
            }
        }
        while j0 + 8 <= n {
            let mut acc = [_mm256_setzero_ps(); D];
            for r in 0..D {
                acc[r] = _mm256_loadu_ps(op.add(r * n + j0));
            }
            for u in 0..k {
                let w0 = _mm256_loadu_ps(wp.add(u * n + j0));
                for r in 0..D {
                    let b = _mm256_broadcast_ss(&*tp.add(r * k + u));
                    acc[r] = _mm256_fmadd_ps(b, w0, acc[r]);
                }
            }
            for r in 0..D {
                _mm256_storeu_ps(op.add(r * n + j0), acc[r]);
            }
            j0 += 8;
        }
    }
}

/// Backward of [`rows_times_w`] for one block: `gt[r·k + u] = Σ_j w[u·n + j] · g[r·n + j]`
/// (overwritten) and `gw[u·n + j] += Σ_r t[r·k + u] · g[r·n + j]`.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn rows_times_w_backward(
    gt: &mut [f32],
    gw: &mut [f32],
    t: &[f32],
    g: &[f32],
    w: &[f32],
    d: usize,
    k: usize,
    n: usize,
) {
    assert!(n.is_multiple_of(8) && (1..=MAX_D).contains(&d));
    assert!(t.len() >= d * k && gt.len() >= d * k);
    assert!(w.len() >= k * n && gw.len() >= k * n && g.len() >= d * n);
    // SAFETY: the sizes are asserted above; AVX2/FMA are guaranteed by the caller.
    unsafe {
        match d {
            1 => back_block::<1>(gt, gw, t, g, w, k, n),
            2 => back_block::<2>(gt, gw, t, g, w, k, n),
            3 => back_block::<3>(gt, gw, t, g, w, k, n),
            4 => back_block::<4>(gt, gw, t, g, w, k, n),
            5 => back_block::<5>(gt, gw, t, g, w, k, n),
            6 => back_block::<6>(gt, gw, t, g, w, k, n),
            _ => back_block::<7>(gt, gw, t, g, w, k, n),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn hsum(v: __m256) -> f32 {
    let lo = _mm256_castps256_ps128(v);
    let hi = _mm256_extractf128_ps::<1>(v);
    let s = _mm_add_ps(lo, hi);
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_shuffle_ps::<0b01>(s, s));
    _mm_cvtss_f32(s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn back_block<const D: usize>(
    gt: &mut [f32],
    gw: &mut [f32],
    t: &[f32],
    g: &[f32],
    w: &[f32],
    k: usize,
    n: usize,
) {
    let (tp, gp, wp) = (t.as_ptr(), g.as_ptr(), w.as_ptr());
    let gwp = gw.as_mut_ptr();
    // SAFETY (whole body): indices are < d·k for t and gt, < d·n for g and < k·n for w and gw,
    // as the caller asserted.
    unsafe {
        for u in 0..k {
            let mut tb = [_mm256_setzero_ps(); D];
            for r in 0..D {
                tb[r] = _mm256_broadcast_ss(&*tp.add(r * k + u));
            }
            let mut dacc = [_mm256_setzero_ps(); D];
            let mut j0 = 0;
            while j0 < n {
                let wv = _mm256_loadu_ps(wp.add(u * n + j0));
                let mut gwv = _mm256_loadu_ps(gwp.add(u * n + j0));
                for r in 0..D {
                    let gr = _mm256_loadu_ps(gp.add(r * n + j0));
                    gwv = _mm256_fmadd_ps(tb[r], gr, gwv);
                    dacc[r] = _mm256_fmadd_ps(wv, gr, dacc[r]);
                }
                _mm256_storeu_ps(gwp.add(u * n + j0), gwv);
                j0 += 8;
            }
            for r in 0..D {
                *gt.get_unchecked_mut(r * k + u) = hsum(dacc[r]);
            }
        }
    }
}

/// `t[k·m + u] = Σ_i s[i·dout + k] · a[i·m + u]` for `k < dout`, `u < m` (`m.is_multiple_of(8)`): the
/// expanded product of one `mul2 = 1` path from its coupling matrix `s` (`d1 × dout`, see
/// `tp.rs`) and the block-transposed input block `a` (`d1 × m`). Overwrites `t`.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn couple(s: &[f32], d1: usize, dout: usize, a: &[f32], m: usize, t: &mut [f32]) {
    assert!(
        m.is_multiple_of(8) && s.len() >= d1 * dout && a.len() >= d1 * m && t.len() >= dout * m
    );
    assert!((1..=MAX_D).contains(&d1));
    // SAFETY: the sizes are asserted above; AVX2/FMA are guaranteed by the caller.
    unsafe {
        match d1 {
            1 => couple_i::<1>(s, dout, a, m, t),
            2 => couple_i::<2>(s, dout, a, m, t),
            3 => couple_i::<3>(s, dout, a, m, t),
            4 => couple_i::<4>(s, dout, a, m, t),
            5 => couple_i::<5>(s, dout, a, m, t),
            6 => couple_i::<6>(s, dout, a, m, t),
            _ => couple_i::<7>(s, dout, a, m, t),
        }
    }
}

/// [`couple`] for `d1 = I`: each block of 8 channels of the `I` input rows is loaded once and
/// held in registers while the `dout` output rows are formed.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn couple_i<const I: usize>(s: &[f32], dout: usize, a: &[f32], m: usize, t: &mut [f32]) {
    let (sp, ap, tp) = (s.as_ptr(), a.as_ptr(), t.as_mut_ptr());
    // SAFETY: indices are < I·dout for s, < I·m for a and < dout·m for t (asserted by the
    // caller).
    unsafe {
        let mut u0 = 0;
        while u0 < m {
            let av: [__m256; I] = std::array::from_fn(|i| _mm256_loadu_ps(ap.add(i * m + u0)));
            for k in 0..dout {
                let mut c = _mm256_mul_ps(_mm256_broadcast_ss(&*sp.add(k)), av[0]);
                for (i, ai) in av.iter().enumerate().skip(1) {
                    c = _mm256_fmadd_ps(_mm256_broadcast_ss(&*sp.add(i * dout + k)), *ai, c);
                }
                _mm256_storeu_ps(tp.add(k * m + u0), c);
            }
            u0 += 8;
        }
    }
}

/// `o[k·m + u] += w[u] · Σ_i s[i·dout + k] · a[i·m + u]` for `k < dout`, `u < m`
/// (`m % 4 == 0`): the forward of one depthwise (`uvu`) path with `mul2 = 1` from its coupling
/// matrix `s` (`d1 × dout`), the block-transposed input block `a` (`d1 × m`) and the path's
/// weights `w` (`m`).
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn uvu_forward(
    s: &[f32],
    d1: usize,
    dout: usize,
    a: &[f32],
    m: usize,
    w: &[f32],
    o: &mut [f32],
) {
    assert!(m.is_multiple_of(4) && s.len() >= d1 * dout && a.len() >= d1 * m);
    assert!(w.len() >= m && o.len() >= dout * m);
    let (sp, ap, wp, op) = (s.as_ptr(), a.as_ptr(), w.as_ptr(), o.as_mut_ptr());
    // One chunk of channels at `u0`, with the intrinsics of its width (8: AVX, 4: SSE).
    macro_rules! chunk {
        ($ld:ident, $st:ident, $zero:ident, $bc:ident, $fma:ident, $u0:expr) => {{
            let u0 = $u0;
            let wv = $ld(wp.add(u0));
            for k in 0..dout {
                let mut c = $zero();
                for i in 0..d1 {
                    c = $fma($bc(&*sp.add(i * dout + k)), $ld(ap.add(i * m + u0)), c);
                }
                let dst = op.add(k * m + u0);
                $st(dst, $fma(wv, c, $ld(dst)));
            }
        }};
    }
    // SAFETY: indices are < d1·dout for s, < d1·m for a, < m for w and < dout·m for o.
    unsafe {
        let mut u0 = 0;
        while u0 + 8 <= m {
            #[rustfmt::skip]
            chunk!(_mm256_loadu_ps, _mm256_storeu_ps, _mm256_setzero_ps, _mm256_broadcast_ss,
                _mm256_fmadd_ps, u0);
            u0 += 8;
        }
        if u0 < m {
            chunk!(
                _mm_loadu_ps,
                _mm_storeu_ps,
                _mm_setzero_ps,
                _mm_broadcast_ss,
                _mm_fmadd_ps,
                u0
            );
        }
    }
}

/// Backward of [`uvu_forward`] given the output gradient `g` (`dout × m`):
/// `gw[u] += Σ_k g[k·m+u] · T[k·m+u]` with `T[k] = Σ_i s[i·dout+k] a[i]`;
/// `ga[i·m+u] += Σ_k s[i·dout+k] · w[u] · g[k·m+u]`; and
/// `dd[i·dout+k] = Σ_u a[i·m+u] · w[u] · g[k·m+u]` (overwritten), from which the caller forms the
/// gradient of the edge attributes through the Clebsch–Gordan entries.
/// Without `GB` (the edge attributes need no gradient) `dd` is neither computed nor written.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn uvu_backward<const GB: bool>(
    s: &[f32],
    d1: usize,
    dout: usize,
    a: &[f32],
    m: usize,
    w: &[f32],
    g: &[f32],
    gw: &mut [f32],
    ga: &mut [f32],
    dd: &mut [f32],
) {
    assert!(m.is_multiple_of(4) && s.len() >= d1 * dout && a.len() >= d1 * m);
    assert!(w.len() >= m && gw.len() >= m && g.len() >= dout * m && ga.len() >= d1 * m);
    assert!(dd.len() >= d1 * dout && d1 * dout <= 64);
    let (sp, ap, wp, gp) = (s.as_ptr(), a.as_ptr(), w.as_ptr(), g.as_ptr());
    let (gwp, gap) = (gw.as_mut_ptr(), ga.as_mut_ptr());
    // Per (i, k) dot products, accumulated over channel chunks.
    let mut dacc = [0f32; 64];
    // One chunk of channels at `u0`, with the intrinsics of its width (8: AVX, 4: SSE).
    macro_rules! chunk {
        ($ld:ident, $st:ident, $zero:ident, $bc:ident, $fma:ident, $mul:ident, $hs:ident, $u0:expr) => {{
            let u0 = $u0;
            let wv = $ld(wp.add(u0));
            let mut gwv = $ld(gwp.add(u0));
            for k in 0..dout {
                let gv = $ld(gp.add(k * m + u0));
                let mut t = $zero();
                for i in 0..d1 {
                    let b = $bc(&*sp.add(i * dout + k));
                    t = $fma(b, $ld(ap.add(i * m + u0)), t);
                }
                gwv = $fma(gv, t, gwv);
                let gk = $mul(wv, gv);
                for i in 0..d1 {
                    let b = $bc(&*sp.add(i * dout + k));
                    let dst = gap.add(i * m + u0);
                    $st(dst, $fma(b, gk, $ld(dst)));
                    if GB {
                        dacc[i * dout + k] += $hs($mul($ld(ap.add(i * m + u0)), gk));
                    }
                }
            }
            $st(gwp.add(u0), gwv);
        }};
    }
    // SAFETY: indices are < d1·dout for s and dd, < d1·m for a and ga, < m for w and gw, and
    // < dout·m for g (asserted above).
    unsafe {
        let mut u0 = 0;
        while u0 + 8 <= m {
            #[rustfmt::skip]
            chunk!(_mm256_loadu_ps, _mm256_storeu_ps, _mm256_setzero_ps, _mm256_broadcast_ss,
                _mm256_fmadd_ps, _mm256_mul_ps, hsum, u0);
            u0 += 8;
        }
        if u0 < m {
            #[rustfmt::skip]
            chunk!(_mm_loadu_ps, _mm_storeu_ps, _mm_setzero_ps, _mm_broadcast_ss,
                _mm_fmadd_ps, _mm_mul_ps, hsum4, u0);
        }
    }
    if GB {
        dd[..d1 * dout].copy_from_slice(&dacc[..d1 * dout]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn hsum4(s: __m128) -> f32 {
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_shuffle_ps::<0b01>(s, s));
    _mm_cvtss_f32(s)
}

/// Backward of [`couple`] given the gradient `gt` of its output (`dout × m`, `m % 8 == 0`):
/// `ga[i·m + u] += Σ_k s[i·dout + k] · gt[k·m + u]` and `dd[i·dout + k] = Σ_u a[i·m + u] ·
/// gt[k·m + u]` (overwritten), from which the caller forms the gradient of the edge attributes
/// through the Clebsch–Gordan entries.
/// Without `GB` only `ga` is computed and `dd` is left as it is.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn couple_backward<const GB: bool>(
    s: &[f32],
    d1: usize,
    dout: usize,
    a: &[f32],
    m: usize,
    gt: &[f32],
    ga: &mut [f32],
    dd: &mut [f32],
) {
    assert!(m.is_multiple_of(8) && s.len() >= d1 * dout && a.len() >= d1 * m);
    assert!(gt.len() >= dout * m && ga.len() >= d1 * m && dd.len() >= d1 * dout);
    assert!((1..=MAX_D).contains(&dout));
    // SAFETY: the sizes are asserted above; AVX2/FMA are guaranteed by the caller.
    unsafe {
        match dout {
            1 => couple_backward_k::<1, GB>(s, d1, a, m, gt, ga, dd),
            2 => couple_backward_k::<2, GB>(s, d1, a, m, gt, ga, dd),
            3 => couple_backward_k::<3, GB>(s, d1, a, m, gt, ga, dd),
            4 => couple_backward_k::<4, GB>(s, d1, a, m, gt, ga, dd),
            5 => couple_backward_k::<5, GB>(s, d1, a, m, gt, ga, dd),
            6 => couple_backward_k::<6, GB>(s, d1, a, m, gt, ga, dd),
            _ => couple_backward_k::<7, GB>(s, d1, a, m, gt, ga, dd),
        }
    }
}

/// [`couple_backward`] for `dout = K`: one sweep over the channels per input component `i`,
/// with `ga[i]` and the `K` dot products in registers, the dots reduced together at the end.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn couple_backward_k<const K: usize, const GB: bool>(
    s: &[f32],
    d1: usize,
    a: &[f32],
    m: usize,
    gt: &[f32],
    ga: &mut [f32],
    dd: &mut [f32],
) {
    let (ap, gp, gap) = (a.as_ptr(), gt.as_ptr(), ga.as_mut_ptr());
    // SAFETY: indices are < d1·K for s and dd, < d1·m for a and ga and < K·m for gt (asserted
    // by the caller).
    unsafe {
        for i in 0..d1 {
            let sv: [__m256; K] = std::array::from_fn(|k| _mm256_set1_ps(s[i * K + k]));
            let mut acc = [_mm256_setzero_ps(); K];
            let mut u0 = 0;
            while u0 < m {
                let av = _mm256_loadu_ps(ap.add(i * m + u0));
                let dst = gap.add(i * m + u0);
                let mut gav = _mm256_loadu_ps(dst);
                for k in 0..K {
                    let g = _mm256_loadu_ps(gp.add(k * m + u0));
                    gav = _mm256_fmadd_ps(sv[k], g, gav);
                    if GB {
                        acc[k] = _mm256_fmadd_ps(av, g, acc[k]);
                    }
                }
                _mm256_storeu_ps(dst, gav);
                u0 += 8;
            }
            if !GB {
                continue;
            }
            if K == 1 {
                dd[i] = hsum(acc[0]);
            } else {
                let sums = hsum8(std::array::from_fn(|k| {
                    if k < K { acc[k] } else { _mm256_setzero_ps() }
                }));
                dd[i * K..(i + 1) * K].copy_from_slice(&sums[..K]);
            }
        }
    }
}

/// The horizontal sums of 8 registers at once (a `hadd` tree).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn hsum8(v: [__m256; 8]) -> [f32; 8] {
    let h01 = _mm256_hadd_ps(v[0], v[1]);
    let h23 = _mm256_hadd_ps(v[2], v[3]);
    let h45 = _mm256_hadd_ps(v[4], v[5]);
    let h67 = _mm256_hadd_ps(v[6], v[7]);
    let q0 = _mm256_hadd_ps(h01, h23);
    let q1 = _mm256_hadd_ps(h45, h67);
    let r = _mm256_add_ps(
        _mm256_permute2f128_ps::<0x20>(q0, q1),
        _mm256_permute2f128_ps::<0x31>(q0, q1),
    );
    let mut out = [0f32; 8];
    // SAFETY: `out` holds 8 floats.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), r) };
    out
}

/// `gw[u·n + j] += Σ_r t[r·k + u] · g[r·n + j]` for `r < rows`, `u < k`, `j < n`
/// (`k % 4 == 0`, `n % 8 == 0`): `tᵀ g` of row-stacked `t` (`rows × k`) and `g` (`rows × n`),
/// in blocks of 4 `u` × 16 (or 8) `j` held in registers over all rows.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn gemm_tn_accumulate(
    gw: &mut [f32],
    t: &[f32],
    g: &[f32],
    rows: usize,
    k: usize,
    n: usize,
) {
    assert!(k.is_multiple_of(4) && n.is_multiple_of(8));
    assert!(t.len() >= rows * k && g.len() >= rows * n && gw.len() >= k * n);
    let (tp, gp, gwp) = (t.as_ptr(), g.as_ptr(), gw.as_mut_ptr());
    // SAFETY: indices are < rows·k for t, < rows·n for g and < k·n for gw (asserted above).
    unsafe {
        for u0 in (0..k).step_by(4) {
            let mut j0 = 0;
            while j0 + 16 <= n {
                let mut acc = [[_mm256_setzero_ps(); 2]; 4];
                for r in 0..rows {
                    let g0 = _mm256_loadu_ps(gp.add(r * n + j0));
                    let g1 = _mm256_loadu_ps(gp.add(r * n + j0 + 8));
                    for uu in 0..4 {
                        let b = _mm256_broadcast_ss(&*tp.add(r * k + u0 + uu));
                        acc[uu][0] = _mm256_fmadd_ps(b, g0, acc[uu][0]);
                        acc[uu][1] = _mm256_fmadd_ps(b, g1, acc[uu][1]);
                    }
                }
                for uu in 0..4 {
                    let dst = gwp.add((u0 + uu) * n + j0);
                    _mm256_storeu_ps(dst, _mm256_add_ps(_mm256_loadu_ps(dst), acc[uu][0]));
                    let dst = dst.add(8);
                    _mm256_storeu_ps(dst, _mm256_add_ps(_mm256_loadu_ps(dst), acc[uu][1]));
                }
                j0 += 16;
            }
            while j0 < n {
                let mut acc = [_mm256_setzero_ps(); 4];
                for r in 0..rows {
                    let g0 = _mm256_loadu_ps(gp.add(r * n + j0));
                    for uu in 0..4 {
                        let b = _mm256_broadcast_ss(&*tp.add(r * k + u0 + uu));
                        acc[uu] = _mm256_fmadd_ps(b, g0, acc[uu]);
                    }
                }
                for uu in 0..4 {
                    let dst = gwp.add((u0 + uu) * n + j0);
                    _mm256_storeu_ps(dst, _mm256_add_ps(_mm256_loadu_ps(dst), acc[uu]));
                }
                j0 += 8;
            }
        }
    }
}

/// `s[..n8] = Σ_j b[j] · c[j·n8..(j+1)·n8]`: a path's coupling matrix from its zero-padded
/// dense Clebsch–Gordan tables (`n8 = 8·chunks`, `chunks ≤ 7`), held in registers.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn coupling(c: &[f32], b: &[f32], n8: usize, s: &mut [f32]) {
    assert!(n8.is_multiple_of(8) && (8..=56).contains(&n8));
    assert!(c.len() >= b.len() * n8 && s.len() >= n8);
    // SAFETY: the sizes are asserted above; AVX2/FMA are guaranteed by the caller.
    unsafe {
        match n8 / 8 {
            1 => coupling_n::<1>(c, b, s),
            2 => coupling_n::<2>(c, b, s),
            3 => coupling_n::<3>(c, b, s),
            4 => coupling_n::<4>(c, b, s),
            5 => coupling_n::<5>(c, b, s),
            6 => coupling_n::<6>(c, b, s),
            _ => coupling_n::<7>(c, b, s),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn coupling_n<const C: usize>(c: &[f32], b: &[f32], s: &mut [f32]) {
    let mut acc = [_mm256_setzero_ps(); C];
    // SAFETY: the caller asserted `c.len() ≥ b.len()·8C` and `s.len() ≥ 8C`.
    unsafe {
        for (j, &bj) in b.iter().enumerate() {
            let bv = _mm256_set1_ps(bj);
            let cj = c.as_ptr().add(j * 8 * C);
            for (q, a) in acc.iter_mut().enumerate() {
                *a = _mm256_fmadd_ps(bv, _mm256_loadu_ps(cj.add(8 * q)), *a);
            }
        }
        for (q, a) in acc.iter().enumerate() {
            _mm256_storeu_ps(s.as_mut_ptr().add(8 * q), *a);
        }
    }
}

/// Backward of [`coupling`]: `gb[j] += c[j·n8..(j+1)·n8] · dd[..n8]` for `j < gb.len()`.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn coupling_backward(c: &[f32], dd: &[f32], n8: usize, gb: &mut [f32]) {
    assert!(n8.is_multiple_of(8) && (8..=56).contains(&n8));
    assert!(c.len() >= gb.len() * n8 && dd.len() >= n8);
    // SAFETY: the sizes are asserted above; AVX2/FMA are guaranteed by the caller.
    unsafe {
        match n8 / 8 {
            1 => coupling_backward_n::<1>(c, dd, gb),
            2 => coupling_backward_n::<2>(c, dd, gb),
            3 => coupling_backward_n::<3>(c, dd, gb),
            4 => coupling_backward_n::<4>(c, dd, gb),
            5 => coupling_backward_n::<5>(c, dd, gb),
            6 => coupling_backward_n::<6>(c, dd, gb),
            _ => coupling_backward_n::<7>(c, dd, gb),
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn coupling_backward_n<const C: usize>(c: &[f32], dd: &[f32], gb: &mut [f32]) {
    // SAFETY: the caller asserted `c.len() ≥ gb.len()·8C` and `dd.len() ≥ 8C`.
    unsafe {
        let d: [__m256; C] = std::array::from_fn(|q| _mm256_loadu_ps(dd.as_ptr().add(8 * q)));
        for (j, g) in gb.iter_mut().enumerate() {
            let cj = c.as_ptr().add(j * 8 * C);
            let mut acc = _mm256_mul_ps(_mm256_loadu_ps(cj), d[0]);
            for (q, dq) in d.iter().enumerate().skip(1) {
                acc = _mm256_fmadd_ps(_mm256_loadu_ps(cj.add(8 * q)), *dq, acc);
            }
            *g += hsum(acc);
        }
    }
}
