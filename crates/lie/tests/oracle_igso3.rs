//! IGSO(3) against `fixtures/oracle/igso3.json` (mpmath at 60 digits).

mod common;

use common::*;
use edf_lie::{Igso3, So3};
use rand::SeedableRng;

#[test]
fn log_density_derivative_pdf_and_cdf() {
    let d = oracle("igso3.json");
    let per_eps = d["per_eps"].as_array().unwrap();
    assert!(per_eps.len() >= 10);
    for e in per_eps {
        let eps = f(&e["eps"]);
        let dist = Igso3::new(eps).unwrap();
        let omegas = vec_f(&e["omega"]);
        let log_f = vec_f(&e["log_f"]);
        let dlog = vec_f(&e["dlogf_domega"]);
        let pdf = vec_f(&e["marginal_pdf"]);
        for (k, &w) in omegas.iter().enumerate() {
            let got = dist.log_density(w);
            let rel = (got - log_f[k]).abs() / log_f[k].abs().max(1.0);
            assert!(
                rel < 1e-10,
                "eps {eps} omega {w}: log f {got} vs {}",
                log_f[k]
            );
            let gd = dist.dlog_density(w);
            let tol = 1e-9 * dlog[k].abs().max(1.0);
            assert!(
                (gd - dlog[k]).abs() < tol,
                "eps {eps} omega {w}: dlogf {gd} vs {}",
                dlog[k]
            );
            let gp = dist.angle_pdf(w);
            assert!(
                (gp - pdf[k]).abs() <= 1e-10 * pdf[k].abs() + 1e-300,
                "eps {eps} omega {w}: pdf {gp} vs {}",
                pdf[k]
            );
        }
        let f0 = f(&e["f_at_0"]);
        assert!(
            (dist.density(0.0) - f0).abs() < 1e-10 * f0,
            "eps {eps}: f(0)"
        );
        let uw = vec_f(&e["uniform_omega"]);
        let cdf = vec_f(&e["cdf_at_uniform_omega"]);
        for (w, c) in uw.iter().zip(cdf.iter()) {
            let got = dist.angle_cdf(*w);
            assert!(
                (got - c).abs() < 1e-12,
                "eps {eps} omega {w}: cdf {got} vs {c}"
            );
        }
        let mean = f(&e["mean_angle_exact"]);
        assert!(
            (dist.mean_angle() - mean).abs() < 1e-12 * mean.max(1.0),
            "eps {eps}: mean"
        );
    }
}

#[test]
fn scores_left_and_right() {
    let d = oracle("igso3.json");
    let scores = d["scores"].as_array().unwrap();
    assert!(scores.len() >= 20);
    for s in scores {
        let eps = f(&s["eps"]);
        let dist = Igso3::new(eps).unwrap();
        let r = So3::try_from_matrix(&m3(&s["R"])).unwrap();
        let want_r = v3(&s["score_right"]);
        let want_l = v3(&s["score_left"]);
        let (got_r, got_l) = if s["centered_at"] == "identity" {
            let g = dist.score(&r);
            (g, g)
        } else {
            let r0 = So3::try_from_matrix(&m3(&s["R0"])).unwrap();
            (
                dist.score_right_centered(&r0, &r),
                dist.score_left_centered(&r0, &r),
            )
        };
        let scale = want_r.norm().max(1.0);
        assert!(
            (got_r - want_r).norm() < 1e-9 * scale,
            "eps {eps}: right {got_r:?} vs {want_r:?}"
        );
        assert!(
            (got_l - want_l).norm() < 1e-9 * scale,
            "eps {eps}: left {got_l:?} vs {want_l:?}"
        );
    }
}

/// The mean angle of 200k exact inverse-CDF draws is within 3 standard errors of the exact
/// mean for every eps of the oracle (the reference's sampler is ~4 standard errors low).
#[test]
fn sampler_mean_angle_is_unbiased() {
    let d = oracle("igso3.json");
    let per_eps: Vec<_> = d["per_eps"].as_array().unwrap().clone();
    std::thread::scope(|scope| {
        let handles: Vec<_> = per_eps
            .chunks(per_eps.len().div_ceil(2))
            .enumerate()
            .map(|(chunk, items)| {
                scope.spawn(move || {
                    for (k, e) in items.iter().enumerate() {
                        let eps = f(&e["eps"]);
                        let exact = f(&e["mean_angle_exact"]);
                        let second = f(&e["mean_sq_angle_exact"]);
                        let sampler = Igso3::new(eps).unwrap().sampler();
                        let seed = 1000 + (chunk * 100 + k) as u64;
                        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                        let n = 200_000;
                        let mean =
                            (0..n).map(|_| sampler.sample_angle(&mut rng)).sum::<f64>() / n as f64;
                        let stderr = ((second - exact * exact) / n as f64).sqrt();
                        let z = (mean - exact) / stderr;
                        assert!(
                            z.abs() < 3.0,
                            "eps {eps}: mean {mean} vs {exact} ({z:.2} se)"
                        );
                    }
                })
            })
            .collect();
        for h in handles {
            h.join().unwrap();
        }
    });
}
