//! The SE(3) diffusion kernel: scores against central differences, sample moments, the
//! contact-origin perturbation and the target score.

use edf_lie::{Igso3, Se3, Se3Kernel, So3, Twist, carry_score_to_origin, perturb_about};
use nalgebra::{Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn fd_body_score(f: impl Fn(&Se3) -> f64, g: &Se3) -> Twist {
    let h = 1e-6;
    let mut out = Vector6::zeros();
    for i in 0..6 {
        let mut e = Vector6::zeros();
        e[i] = h;
        let plus = f(&(g * &Se3::exp(&Twist::from_rot_first(&e))));
        let minus = f(&(g * &Se3::exp(&Twist::from_rot_first(&-e))));
        out[i] = (plus - minus) / (2.0 * h);
    }
    Twist::from_rot_first(&out)
}

#[test]
fn kernel_score_matches_central_differences() {
    let kernel = Se3Kernel::new(0.15, 2.5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for t in [0.003, 0.01, 0.09, 0.5, 1.0] {
        let k = kernel.at(t).unwrap();
        let sampler = k.sampler();
        for _ in 0..5 {
            let delta = sampler.sample(&mut rng);
            if delta.rotation().angle() > 3.0 {
                continue;
            }
            let got = k.score(&delta);
            let want = fd_body_score(|g| k.log_density(g), &delta);
            let scale = want.to_rot_first().norm().max(1.0);
            assert!(
                (got.to_rot_first() - want.to_rot_first()).norm() < 1e-5 * scale,
                "t {t}: {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn igso3_score_matches_central_differences_of_log_density() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for eps in [1e-4, 1e-3, 0.05, 0.3, 2.0, 10.0] {
        let d = Igso3::new(eps).unwrap();
        let s = d.sampler();
        for _ in 0..5 {
            let r = s.sample(&mut rng);
            if r.angle() > 3.0 || r.angle() < 1e-3 * eps.sqrt() {
                continue;
            }
            let h = 1e-7 * eps.sqrt().min(1.0);
            let mut fd = Vector3::zeros();
            for i in 0..3 {
                let mut e = Vector3::zeros();
                e[i] = h;
                let plus = d.log_density_at(&(r * So3::exp(&e)));
                let minus = d.log_density_at(&(r * So3::exp(&-e)));
                fd[i] = (plus - minus) / (2.0 * h);
            }
            let got = d.score(&r);
            assert!(
                (got - fd).norm() < 1e-5 * fd.norm().max(1.0),
                "eps {eps}: {got:?} vs {fd:?}"
            );
        }
    }
}

#[test]
fn kernel_sample_moments() {
    let kernel = Se3Kernel::new(0.15, 2.5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let n = 20_000;
    for t in [0.01, 0.15] {
        let k = kernel.at(t).unwrap();
        let sampler = k.sampler();
        let exact_mean = k.igso3().mean_angle();
        let (mut sum_sq, mut sum_angle, mut sum_angle2) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let d = sampler.sample(&mut rng);
            sum_sq += d.translation().x * d.translation().x;
            let a = d.rotation().angle();
            sum_angle += a;
            sum_angle2 += a * a;
        }
        let var = sum_sq / n as f64;
        let s2 = k.sigma() * k.sigma();
        // Var of the sample variance of a Gaussian: 2σ⁴/n.
        let se_var = (2.0 * s2 * s2 / n as f64).sqrt();
        assert!((var - s2).abs() < 3.0 * se_var, "t {t}: var {var} vs {s2}");
        let mean = sum_angle / n as f64;
        let sd = (sum_angle2 / n as f64 - mean * mean).sqrt();
        let se = sd / (n as f64).sqrt();
        assert!(
            (mean - exact_mean).abs() < 3.0 * se,
            "t {t}: mean angle {mean} vs {exact_mean}"
        );
    }
}

#[test]
fn perturbation_about_origin_and_target_score() {
    let g0 = Se3::new(
        So3::exp(&Vector3::new(0.3, 0.2, -0.1)),
        Vector3::new(1.0, 2.0, 3.0),
    );
    let x = Vector3::new(0.0, 0.02, 0.1);
    let delta = Se3::new(
        So3::exp(&Vector3::new(0.0, 0.1, 0.05)),
        Vector3::new(0.01, 0.0, -0.02),
    );
    let g = perturb_about(&g0, &x, &delta);
    let explicit = g0 * Se3::from_translation(x) * delta * Se3::from_translation(-x);
    assert!((g.matrix() - explicit.matrix()).abs().max() < 1e-15);
    // The perturbation leaves the origin point where δ's translation puts it.
    let moved = g.transform_point(&x);
    assert!((moved - g0.transform_point(&(x + delta.translation()))).norm() < 1e-14);

    // The target is the body-frame score at g of log B_t((g0 Tr(x))⁻¹ g Tr(x)).
    let kernel = Se3Kernel::new(0.15, 2.5).unwrap().at(0.02).unwrap();
    let target = kernel.target_score(&delta, &x);
    let log_p = |h: &Se3| {
        let d = (g0 * Se3::from_translation(x)).inverse() * *h * Se3::from_translation(x);
        kernel.log_density(&d)
    };
    let fd = fd_body_score(log_p, &g);
    assert!(
        (target.to_rot_first() - fd.to_rot_first()).norm() < 1e-5 * fd.to_rot_first().norm(),
        "{target:?} vs {fd:?}"
    );
    let s = Twist::new(Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0));
    let carried = carry_score_to_origin(&s, &Vector3::new(0.0, 0.0, 2.0));
    assert_eq!(carried.omega, Vector3::new(-1.0, 0.0, 0.0));
    assert_eq!(carried.nu, s.nu);
}

#[test]
fn dimensionless_round_trip() {
    let k = Se3Kernel::new(15.0, 2.5).unwrap();
    let s = Twist::new(Vector3::new(1.0, -2.0, 3.0), Vector3::new(0.5, 0.25, -1.0));
    let d = k.to_dimensionless(0.04, &s).unwrap();
    assert!((d.omega - s.omega * 0.5).norm() < 1e-15);
    assert!((d.nu - s.nu * 3.0).norm() < 1e-15);
    let back = k.to_physical(0.04, &d).unwrap();
    assert!((back - s).to_rot_first().norm() < 1e-15);
}

#[test]
fn haar_sampling_is_uniform() {
    // Under Haar measure the angle has density (1 − cos ω)/π: mean π/2 + 2/π.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let n = 50_000;
    let (mut s, mut s2) = (0.0, 0.0);
    for _ in 0..n {
        let a = So3::sample_uniform(&mut rng).angle();
        s += a;
        s2 += a * a;
    }
    let mean = s / n as f64;
    let sd = (s2 / n as f64 - mean * mean).sqrt();
    let exact = std::f64::consts::FRAC_PI_2 + 2.0 / std::f64::consts::PI;
    assert!(
        (mean - exact).abs() < 3.0 * sd / (n as f64).sqrt(),
        "{mean} vs {exact}"
    );
    // Same seed, same draw.
    let a = So3::sample_uniform(&mut ChaCha8Rng::seed_from_u64(1));
    let b = So3::sample_uniform(&mut ChaCha8Rng::seed_from_u64(1));
    assert_eq!(a, b);
}
