//! Property tests with random rotations: the harmonics, the Wigner matrices and the CG
//! tensors (all l ≤ 4) are consistent with each other.

use edf_equivariant::cg::wigner_3j;
use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
use edf_equivariant::wigner::{quaternion_to_matrix, so3_generators, wigner_d};
use nalgebra::{DMatrix, Matrix3, Vector3};
use proptest::prelude::*;

fn rotation() -> impl Strategy<Value = Matrix3<f64>> {
    prop::array::uniform4(-1.0..1.0_f64)
        .prop_filter("non-degenerate quaternion", |q| {
            q.iter().map(|x| x * x).sum::<f64>() > 1e-2
        })
        .prop_map(quaternion_to_matrix)
}

fn unit_vector() -> impl Strategy<Value = [f64; 3]> {
    prop::array::uniform3(-1.0..1.0_f64)
        .prop_filter("non-zero", |v| v.iter().map(|x| x * x).sum::<f64>() > 1e-2)
}

fn max_abs(m: &DMatrix<f64>) -> f64 {
    m.iter().fold(0.0, |a, &b| a.max(b.abs()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn sh_of_rotated_vector_is_d_times_sh(r in rotation(), x in unit_vector(), n in 0..3usize, normalize in any::<bool>()) {
        let norm = [ShNormalization::Component, ShNormalization::Integral, ShNormalization::Norm][n];
        let sh = SphericalHarmonics::new(6, norm, normalize);
        let y = sh.eval(x);
        let rx = r * Vector3::from(x);
        let yr = sh.eval([rx.x, rx.y, rx.z]);
        for l in 0..=6u32 {
            let off = (l * l) as usize;
            let d = 2 * l as usize + 1;
            let got = wigner_d(l, &r) * nalgebra::DVector::from_column_slice(&y[off..off + d]);
            for i in 0..d {
                prop_assert!((got[i] - yr[off + i]).abs() < 1e-12, "l = {}, m index {}", l, i);
            }
        }
    }

    #[test]
    fn d_is_an_orthogonal_homomorphism(r1 in rotation(), r2 in rotation()) {
        for l in 0..=5u32 {
            let (d1, d2, d12) = (wigner_d(l, &r1), wigner_d(l, &r2), wigner_d(l, &(r1 * r2)));
            prop_assert!(max_abs(&(&d1 * &d2 - &d12)) < 1e-12, "D(R1R2) = D(R1)D(R2), l = {}", l);
            prop_assert!(max_abs(&(wigner_d(l, &r1.transpose()) - d1.transpose())) < 1e-12, "D(Rᵀ) = D(R)ᵀ");
            let id = DMatrix::identity(d1.nrows(), d1.nrows());
            prop_assert!(max_abs(&(&d1 * d1.transpose() - id)) < 1e-12, "orthogonal");
        }
        let d1 = wigner_d(1, &r1);
        for i in 0..3 { for j in 0..3 { prop_assert_eq!(d1[(i, j)], r1[(i, j)]); } }
    }

    #[test]
    fn cg_tensors_are_invariant(r in rotation()) {
        let d: Vec<DMatrix<f64>> = (0..=4).map(|l| wigner_d(l, &r)).collect();
        for l1 in 0..=4u32 { for l2 in 0..=4u32 { for l3 in l1.abs_diff(l2)..=(l1 + l2).min(4) {
            let c = wigner_3j(l1, l2, l3).unwrap();
            let [n1, n2, n3] = c.shape;
            let (a, b, e) = (&d[l1 as usize], &d[l2 as usize], &d[l3 as usize]);
            // C'_lmn = Σ C_ijk D1_il D2_jm D3_kn must equal C_lmn.
            let mut worst: f64 = 0.0;
            for l in 0..n1 { for m in 0..n2 { for n in 0..n3 {
                let mut acc = 0.0;
                for i in 0..n1 { for j in 0..n2 { for k in 0..n3 {
                    acc += c.get(i, j, k) * a[(i, l)] * b[(j, m)] * e[(k, n)];
                }}}
                worst = worst.max((acc - c.get(l, m, n)).abs());
            }}}
            prop_assert!(worst < 1e-12, "C({}, {}, {}) not invariant: {:e}", l1, l2, l3, worst);
        }}}
    }
}

#[test]
fn d_of_generator_exponential() {
    // D(expm(hat(w))) = expm(Σ w_k G_k), checked with a Taylor series of the small rotation
    // composed 64 times (exact homomorphism, so the product equals D of the full rotation).
    let w = Vector3::new(0.3, -1.1, 0.7);
    let r = nalgebra::Rotation3::new(w).into_inner();
    for l in 0..=4u32 {
        let g = so3_generators(l);
        let a = (&g[0] * w.x + &g[1] * w.y + &g[2] * w.z) / 64.0;
        let mut e = DMatrix::identity(a.nrows(), a.nrows());
        let mut term = e.clone();
        for k in 1..20 {
            term = &term * &a / k as f64;
            e += &term;
        }
        let mut full = DMatrix::identity(a.nrows(), a.nrows());
        for _ in 0..64 {
            full = &full * &e;
        }
        assert!(max_abs(&(full - wigner_d(l, &r))) < 1e-12, "l = {l}");
    }
}

#[test]
fn cg_special_cases_and_normalization() {
    for l in 0..=4u32 {
        let c = wigner_3j(0, l, l).unwrap();
        let d = 2 * l as usize + 1;
        for i in 0..d {
            for j in 0..d {
                let expect = if i == j { 1.0 / (d as f64).sqrt() } else { 0.0 };
                assert!((c.get(0, i, j) - expect).abs() < 1e-15);
            }
        }
    }
    for l1 in 0..=4u32 {
        for l2 in 0..=4 {
            for l3 in l1.abs_diff(l2)..=l1 + l2 {
                let c = wigner_3j(l1, l2, l3).unwrap();
                let n: f64 = c.data.iter().map(|x| x * x).sum();
                assert!((n - 1.0).abs() < 1e-14, "({l1}, {l2}, {l3}) Frobenius norm");
            }
        }
    }
}
