//! Real-basis Clebsch–Gordan tensors (e3nn's `wigner_3j`), computed in the crate.
//!
//! # Construction (reproduces e3nn exactly, signs included)
//!
//! 1. The Condon–Shortley SU(2) coefficients `⟨l1 m1 l2 m2 | l3 m3⟩` by Racah's formula, in
//!    f64 (factorials are exact up to `18!`, so every coefficient with `l1 + l2 + l3 ≤ 17` is
//!    correctly rounded).
//! 2. e3nn's change of basis `Q_l = (−i)^l q` from real to complex harmonics: `q[l, l] = 1`;
//!    for `m < 0`: `q[l+m, l−m] = 1/√2`, `q[l+m, l+m] = −i/√2`; for `m > 0`:
//!    `q[l+m, l+m] = (−1)^m/√2`, `q[l+m, l−m] = i(−1)^m/√2`.
//! 3. `C[j,l,m] = Re Σ_{i,k,n} Q1[i,j] Q2[k,l] conj(Q3[n,m]) C_su2[i,k,n]`, divided by its
//!    Frobenius norm (`Σ C² = 1`, e3nn's normalization, not the textbook one).
//!
//! The result is invariant: `C_lmn = Σ C_ijk D1_il D2_jm D3_kn` for the Wigner matrices of
//! [`crate::wigner`] (the basis there is the textbook real basis with `y` as polar axis, a
//! fixed proper rotation of the z-polar basis, so invariance carries over).
//!
//! ```
//! use edf_equivariant::cg::wigner_3j;
//! let c = wigner_3j(1, 1, 1).unwrap(); // ε_ijk / √6
//! assert!((c.get(0, 1, 2) - 1.0 / 6f64.sqrt()).abs() < 1e-15);
//! ```

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::{Complex, DMatrix};

/// A real Clebsch–Gordan tensor of shape `(2l1+1, 2l2+1, 2l3+1)`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct CgTensor {
    /// Degrees `(l1, l2, l3)`.
    pub l: [u32; 3],
    /// Shape `(2l1+1, 2l2+1, 2l3+1)`.
    pub shape: [usize; 3],
    /// Entries, index `(i·d2 + j)·d3 + k`.
    pub data: Vec<f64>,
}

impl CgTensor {
    /// Entry `C[i, j, k]`.
    pub fn get(&self, i: usize, j: usize, k: usize) -> f64 {
        self.data[(i * self.shape[1] + j) * self.shape[2] + k]
    }

    /// The nonzero entries `(i, j, k, C_ijk)` (those with `|C| > 1e-14`), in index order:
    /// the sparse form tensor-product kernels iterate over.
    pub fn nonzeros(&self) -> Vec<(usize, usize, usize, f64)> {
        let [_, d2, d3] = self.shape;
        self.data
            .iter()
            .enumerate()
            .filter(|(_, v)| v.abs() > 1e-14)
            .map(|(idx, &v)| (idx / (d2 * d3), (idx / d3) % d2, idx % d3, v))
            .collect()
    }
}

fn factorial(n: i64) -> f64 {
    (1..=n).map(|i| i as f64).product()
}

/// Condon–Shortley `⟨j1 m1 j2 m2 | j3 m3⟩` by Racah's formula (integer spins).
pub fn su2_clebsch_gordan(j1: i64, m1: i64, j2: i64, m2: i64, j3: i64, m3: i64) -> f64 {
    if m3 != m1 + m2 || j3 < (j1 - j2).abs() || j3 > j1 + j2 {
        return 0.0;
    }
    if m1.abs() > j1 || m2.abs() > j2 || m3.abs() > j3 {
        return 0.0;
    }
    let pre = ((2 * j3 + 1) as f64
        * factorial(j3 + j1 - j2)
        * factorial(j3 - j1 + j2)
        * factorial(j1 + j2 - j3)
        / factorial(j1 + j2 + j3 + 1))
    .sqrt();
    let pre2 = (factorial(j3 + m3)
        * factorial(j3 - m3)
        * factorial(j1 - m1)
        * factorial(j1 + m1)
        * factorial(j2 - m2)
        * factorial(j2 + m2))
    .sqrt();
    let kmin = 0.max(j2 - j3 - m1).max(j1 - j3 + m2);
    let kmax = (j1 + j2 - j3).min(j1 - m1).min(j2 + m2);
    let mut sum = 0.0;
    for k in kmin..=kmax {
        let den = factorial(k)
            * factorial(j1 + j2 - j3 - k)
            * factorial(j1 - m1 - k)
            * factorial(j2 + m2 - k)
            * factorial(j3 - j2 + m1 + k)
            * factorial(j3 - j1 - m2 + k);
        let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
        sum += sign / den;
    }
    pre * pre2 * sum
}

/// e3nn's change of basis `Q_l` (real index × complex index), including the `(−i)^l` factor.
pub fn change_basis_real_to_complex(l: u32) -> DMatrix<Complex<f64>> {
    let li = l as i64;
    let d = 2 * l as usize + 1;
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let mut q = DMatrix::from_element(d, d, Complex::new(0.0, 0.0));
    let idx = |m: i64| (li + m) as usize;
    for m in -li..0 {
        q[(idx(m), idx(-m))] = Complex::new(h, 0.0);
        q[(idx(m), idx(m))] = Complex::new(0.0, -h);
    }
    q[(idx(0), idx(0))] = Complex::new(1.0, 0.0);
    for m in 1..=li {
        let s = if m % 2 == 0 { 1.0 } else { -1.0 };
        q[(idx(m), idx(m))] = Complex::new(s * h, 0.0);
        q[(idx(m), idx(-m))] = Complex::new(0.0, s * h);
    }
    // (−i)^l
    let phase = match l % 4 {
        0 => Complex::new(1.0, 0.0),
        1 => Complex::new(0.0, -1.0),
        2 => Complex::new(-1.0, 0.0),
        _ => Complex::new(0.0, 1.0),
    };
    q * phase
}

fn compute(l1: u32, l2: u32, l3: u32) -> CgTensor {
    let (d1, d2, d3) = (
        2 * l1 as usize + 1,
        2 * l2 as usize + 1,
        2 * l3 as usize + 1,
    );
    let (q1, q2, q3) = (
        change_basis_real_to_complex(l1),
        change_basis_real_to_complex(l2),
        change_basis_real_to_complex(l3),
    );
    let (a, b, c) = (l1 as i64, l2 as i64, l3 as i64);
    // Nonzero SU(2) entries only (m3 = m1 + m2).
    let mut su2 = Vec::new();
    for i in 0..d1 {
        for k in 0..d2 {
            let (m1, m2) = (i as i64 - a, k as i64 - b);
            let m3 = m1 + m2;
            if m3.abs() <= c {
                let v = su2_clebsch_gordan(a, m1, b, m2, c, m3);
                if v != 0.0 {
                    su2.push((i, k, (m3 + c) as usize, v));
                }
            }
        }
    }
    let mut data = vec![0.0; d1 * d2 * d3];
    for j in 0..d1 {
        for l in 0..d2 {
            for m in 0..d3 {
                let mut acc = Complex::new(0.0, 0.0);
                for &(i, k, n, v) in &su2 {
                    acc += q1[(i, j)] * q2[(k, l)] * q3[(n, m)].conj() * v;
                }
                data[(j * d2 + l) * d3 + m] = acc.re;
            }
        }
    }
    let norm = data.iter().map(|v| v * v).sum::<f64>().sqrt();
    for v in &mut data {
        *v /= norm;
    }
    CgTensor {
        l: [l1, l2, l3],
        shape: [d1, d2, d3],
        data,
    }
}

/// The real CG tensor `C(l1, l2, l3)` (cached), or `None` when the triangle rule
/// `|l1 − l2| ≤ l3 ≤ l1 + l2` fails. Parity is not checked (e3nn's `wigner_3j` neither).
pub fn wigner_3j(l1: u32, l2: u32, l3: u32) -> Option<Arc<CgTensor>> {
    if l3 < l1.abs_diff(l2) || l3 > l1 + l2 {
        return None;
    }
    type Cache = Mutex<BTreeMap<[u32; 3], Arc<CgTensor>>>;
    static CACHE: OnceLock<Cache> = OnceLock::new();
    let cache = CACHE.get_or_init(|| Mutex::new(BTreeMap::new()));
    if let Some(c) = cache
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .get(&[l1, l2, l3])
    {
        return Some(Arc::clone(c));
    }
    let t = Arc::new(compute(l1, l2, l3));
    cache
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .insert([l1, l2, l3], Arc::clone(&t));
    Some(t)
}
