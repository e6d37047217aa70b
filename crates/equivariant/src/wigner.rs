//! Real Wigner-D matrices `D_l(R)` in e3nn's basis, from a rotation matrix or a quaternion,
//! with no Euler angles (and so no gimbal singularity).
//!
//! # Construction
//!
//! `D_l(R)` is defined by `Y_l(R x) = D_l(R) Y_l(x)` for every `x` ([`crate::sh`]). For each
//! `l` the crate fixes once `N = 3(2l+1)` well-spread unit points `x_j` (a Fibonacci lattice),
//! the matrix `Y = [Y_l(x_j)]` (`(2l+1) × N`) and its pseudo-inverse `Y⁺ = Yᵀ(YYᵀ)⁻¹`; then
//!
//! ```text
//! D_l(R) = [Y_l(R x_j)]_j · Y⁺
//! ```
//!
//! which is exact up to rounding (the `Y_l(x_j)` span the whole irrep) and consistent with the
//! harmonics by construction: `D_1(R) = R` (returned exactly), `D(R₁R₂) = D(R₁)D(R₂)`,
//! `D(Rᵀ) = D(R)ᵀ`. The so(3) generators follow from the harmonics' gradient:
//! `G_k Y(x) = ∇Y(x)·(e_k × x)`.
//!
//! Quaternions are `(w, x, y, z)`, Hamilton, scalar first (any sign; `q` and `−q` give the same
//! rotation).
//!
//! ```
//! use edf_equivariant::wigner::wigner_d_from_quaternion;
//! let half = std::f64::consts::FRAC_1_SQRT_2;
//! let d1 = wigner_d_from_quaternion(1, [half, 0.0, 0.0, half]); // 90° about z
//! assert!((d1[(1, 0)] - 1.0).abs() < 1e-15);
//! ```

use std::sync::OnceLock;

use nalgebra::{DMatrix, Matrix3};

use crate::irreps::Irreps;
use crate::sh::{MAX_LMAX, ShNormalization, SphericalHarmonics};

struct Basis {
    sh: SphericalHarmonics,
    points: Vec<[f64; 3]>,
    pinv: DMatrix<f64>,
}

fn basis(l: u32) -> &'static Basis {
    const N: usize = MAX_LMAX as usize + 1;
    static CACHE: [OnceLock<Basis>; N] = [const { OnceLock::new() }; N];
    assert!(l <= MAX_LMAX, "wigner: l = {l} > MAX_LMAX = {MAX_LMAX}");
    CACHE[l as usize].get_or_init(|| {
        let d = 2 * l as usize + 1;
        let n = 3 * d;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let points: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let t = golden * i as f64;
                [r * t.cos(), r * t.sin(), z]
            })
            .collect();
        let sh = SphericalHarmonics::new(l, ShNormalization::Norm, false);
        let y = block_at(&sh, l, &points);
        let gram = &y * y.transpose();
        let gram_inv = gram
            .try_inverse()
            .expect("wigner: the Fibonacci points span the irrep");
        let pinv = y.transpose() * gram_inv;
        Basis { sh, points, pinv }
    })
}

/// The `l` block of the harmonics at the points, as a `(2l+1) × N` matrix.
fn block_at(sh: &SphericalHarmonics, l: u32, points: &[[f64; 3]]) -> DMatrix<f64> {
    let d = 2 * l as usize + 1;
    let off = (l * l) as usize;
    let mut y = DMatrix::zeros(d, points.len());
    for (j, p) in points.iter().enumerate() {
        let v = sh.eval(*p);
        for i in 0..d {
            y[(i, j)] = v[off + i];
        }
    }
    y
}

/// `D_l(R)`, `(2l+1) × (2l+1)`, in e3nn's real basis, for a proper rotation matrix `R`.
///
/// The matrix is defined through the harmonics, `Y_l(R x) = D_l(R) Y_l(x)`, so for an improper
/// `R` (`det R = −1`) it returns `(−1)^l D_l(−R)`, the action on the harmonics. For the
/// parity-aware representation of arbitrary irreps use [`crate::Irreps::wigner_d`].
///
/// # Panics
/// If `l > MAX_LMAX`.
pub fn wigner_d(l: u32, r: &Matrix3<f64>) -> DMatrix<f64> {
    match l {
        0 => DMatrix::from_element(1, 1, 1.0),
        1 => DMatrix::from_fn(3, 3, |i, j| r[(i, j)]),
        _ => {
            let b = basis(l);
            let rotated: Vec<[f64; 3]> = b
                .points
                .iter()
                .map(|p| {
                    let v = r * nalgebra::Vector3::from(*p);
                    [v.x, v.y, v.z]
                })
                .collect();
            block_at(&b.sh, l, &rotated) * &b.pinv
        }
    }
}

/// The rotation matrix of the quaternion `q = (w, x, y, z)` (Hamilton; normalized first).
pub fn quaternion_to_matrix(q: [f64; 4]) -> Matrix3<f64> {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    )
}

/// `D_l` of the rotation of quaternion `q = (w, x, y, z)`.
pub fn wigner_d_from_quaternion(l: u32, q: [f64; 4]) -> DMatrix<f64> {
    wigner_d(l, &quaternion_to_matrix(q))
}

/// e3nn's real so(3) generators `[G_x, G_y, G_z]` for degree `l`, with
/// `D_l(expm(hat(ω))) = expm(Σ_k ω_k G_k)`; `G_1[k] = hat(e_k)`.
pub fn so3_generators(l: u32) -> [DMatrix<f64>; 3] {
    let b = basis(l);
    let d = 2 * l as usize + 1;
    let off = (l * l) as usize;
    std::array::from_fn(|k| {
        let mut e = [0.0; 3];
        e[k] = 1.0;
        let mut m = DMatrix::zeros(d, b.points.len());
        for (j, p) in b.points.iter().enumerate() {
            let t = [
                e[1] * p[2] - e[2] * p[1],
                e[2] * p[0] - e[0] * p[2],
                e[0] * p[1] - e[1] * p[0],
            ];
            let (_, g) = b.sh.eval_with_grad(*p);
            for i in 0..d {
                let gi = g[off + i];
                m[(i, j)] = gi[0] * t[0] + gi[1] * t[1] + gi[2] * t[2];
            }
        }
        m * &b.pinv
    })
}

impl Irreps {
    /// The block-diagonal real representation matrix of these irreps for an orthogonal matrix
    /// `R` (dimension `dim × dim`, e3nn's `Irreps.D_from_matrix`): `D_l(R)` per copy for a
    /// proper rotation, and `p · D_l(−R)` when `det R < 0` (the inversion acts by the parity).
    /// Defined here rather than in [`crate::irreps`] so that `irreps` depends on neither `sh` nor
    /// `wigner` (the module graph is `irreps` ← `sh` ← `wigner`).
    pub fn wigner_d(&self, r: &Matrix3<f64>) -> DMatrix<f64> {
        let improper = r.determinant() < 0.0;
        let proper = if improper { -r } else { *r };
        let n = self.dim();
        let mut d = DMatrix::zeros(n, n);
        let mut off = 0;
        for b in self {
            let mut dl = wigner_d(b.ir.l(), &proper);
            if improper {
                dl *= f64::from(b.ir.p());
            }
            let k = b.ir.dim();
            for _ in 0..b.mul {
                d.view_mut((off, off), (k, k)).copy_from(&dl);
                off += k;
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn representation_matrix_handles_the_inversion() {
        let ir: Irreps = "1x0e+1x0o+1x1o+1x1e+0x2e".parse().unwrap();
        assert_eq!(
            ir.remove_zero_multiplicities().to_string(),
            "1x0e+1x0o+1x1o+1x1e"
        );
        assert_eq!(ir.block_ls(), vec![0, 0, 1, 1, 2]);
        let r = nalgebra::Rotation3::new(nalgebra::Vector3::new(0.3, -0.5, 0.8)).into_inner();
        let d = ir.wigner_d(&r);
        let di = ir.wigner_d(&(-r));
        for i in 0..8 {
            for j in 0..8 {
                let p = [1.0, -1.0, -1.0, -1.0, -1.0, 1.0, 1.0, 1.0][i];
                assert!((di[(i, j)] - p * d[(i, j)]).abs() < 1e-15);
            }
        }
        // The 1o block of an improper matrix is the matrix itself.
        for i in 0..3 {
            for j in 0..3 {
                assert!((di[(2 + i, 2 + j)] + r[(i, j)]).abs() < 1e-15);
            }
        }
    }
}
