//! Every analytic derivative against central differences: the harmonics' gradient (f64 and
//! f32, normalized or not), the batch backward pass, the tensor-product backward pass (every
//! mode, shared and per-sample weights) and the linear map's backward pass.

use edf_equivariant::Irreps;
use edf_equivariant::Parallelism;
use edf_equivariant::equivariance::gaussian;
use edf_equivariant::linear::Linear;
use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
use edf_equivariant::tp::{ConnectionMode, PathSpec, TensorProductPlan, TpNormalization, Weights};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn randn(rng: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| gaussian(rng)).collect()
}

#[test]
fn sh_gradient_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let h = 1e-6;
    for normalize in [true, false] {
        for norm in [
            ShNormalization::Component,
            ShNormalization::Integral,
            ShNormalization::Norm,
        ] {
            let sh = SphericalHarmonics::new(5, norm, normalize);
            for _ in 0..10 {
                let v = [gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)];
                let (y, g) = sh.eval_with_grad(v);
                assert_eq!(y, sh.eval(v));
                for k in 0..3 {
                    let (mut vp, mut vm) = (v, v);
                    vp[k] += h;
                    vm[k] -= h;
                    let (yp, ym) = (sh.eval(vp), sh.eval(vm));
                    for j in 0..sh.dim() {
                        let fd = (yp[j] - ym[j]) / (2.0 * h);
                        let scale = 1.0 + g[j][k].abs();
                        assert!(
                            (fd - g[j][k]).abs() / scale < 1e-6,
                            "normalize {normalize}, {norm:?}, j {j}, k {k}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn sh_batch_paths_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let n = 5000; // more than one rayon chunk
    let sh = SphericalHarmonics::new(3, ShNormalization::Component, true);
    let v: Vec<[f64; 3]> = (0..n)
        .map(|_| [gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)])
        .collect();
    let d = sh.dim();
    let (mut a, mut b) = (vec![0.0; n * d], vec![0.0; n * d]);
    sh.eval_batch(&v, &mut a, Parallelism::Sequential).unwrap();
    sh.eval_batch(&v, &mut b, Parallelism::Rayon).unwrap();
    assert_eq!(a, b);
    let mut jac = vec![0.0; n * d * 3];
    sh.eval_batch_with_grad(&v, &mut b, &mut jac, Parallelism::Rayon)
        .unwrap();
    assert_eq!(a, b);
    let go = randn(&mut rng, n * d);
    let mut gv = vec![[0.0; 3]; n];
    sh.backward_batch(&v, &go, &mut gv, Parallelism::Rayon)
        .unwrap();
    for i in 0..n {
        for k in 0..3 {
            let expect: f64 = (0..d)
                .map(|j| go[i * d + j] * jac[(i * d + j) * 3 + k])
                .sum();
            assert!((gv[i][k] - expect).abs() < 1e-12);
        }
    }
    // f32 batch follows f64 to single precision, gradient included.
    let v32: Vec<[f32; 3]> = v.iter().map(|p| p.map(|x| x as f32)).collect();
    let (mut o32, mut j32) = (vec![0.0_f32; n * d], vec![0.0_f32; n * d * 3]);
    sh.eval_batch_with_grad(&v32, &mut o32, &mut j32, Parallelism::Rayon)
        .unwrap();
    for (x, y) in o32.iter().zip(&a) {
        assert!((f64::from(*x) - y).abs() < 1e-5);
    }
    for (x, y) in j32.iter().zip(&jac) {
        assert!((f64::from(*x) - y).abs() < 1e-4 * (1.0 + y.abs()));
    }
    assert!(
        sh.eval_batch(&v, &mut a[..10], Parallelism::Sequential)
            .is_err()
    );
}

/// Central-difference directional check of a scalar loss `L(θ) = Σ out(θ)·g`.
fn fd_check(name: &str, base: &[f64], grad: &[f64], mut loss: impl FnMut(&[f64]) -> f64) {
    let h = 1e-6;
    for i in 0..base.len() {
        let (mut p, mut m) = (base.to_vec(), base.to_vec());
        p[i] += h;
        m[i] -= h;
        let fd = (loss(&p) - loss(&m)) / (2.0 * h);
        assert!(
            (fd - grad[i]).abs() < 1e-6 * (1.0 + fd.abs()),
            "{name}[{i}]: fd {fd} vs {}",
            grad[i]
        );
    }
}

fn check_tp_backward(plan: &TensorProductPlan, per_sample: bool, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = 3;
    let (d1, d2, dout, wn) = (
        plan.irreps_in1().dim(),
        plan.irreps_in2().dim(),
        plan.irreps_out().dim(),
        plan.weight_numel(),
    );
    let x1 = randn(&mut rng, n * d1);
    let x2 = randn(&mut rng, n * d2);
    let w = randn(&mut rng, if per_sample { n * wn } else { wn });
    let g = randn(&mut rng, n * dout);
    let loss = |x1: &[f64], x2: &[f64], w: &[f64]| {
        let mut out = vec![0.0; n * dout];
        let ws = if per_sample {
            Weights::PerSample(w)
        } else {
            Weights::Shared(w)
        };
        plan.forward(x1, x2, ws, &mut out).unwrap();
        out.iter().zip(&g).map(|(a, b)| a * b).sum::<f64>()
    };
    let (mut g1, mut g2, mut gw) = (vec![0.0; x1.len()], vec![0.0; x2.len()], vec![0.0; w.len()]);
    let ws = if per_sample {
        Weights::PerSample(&w[..])
    } else {
        Weights::Shared(&w[..])
    };
    plan.backward(&x1, &x2, ws, &g, &mut g1, &mut g2, &mut gw)
        .unwrap();
    fd_check("grad_x1", &x1, &g1, |p| loss(p, &x2, &w));
    fd_check("grad_x2", &x2, &g2, |p| loss(&x1, p, &w));
    fd_check("grad_w", &w, &gw, |p| loss(&x1, &x2, p));
}

#[test]
fn tp_backward_matches_central_differences() {
    let in1: Irreps = "2x0e+2x1o+1x2e+1x3o".parse().unwrap();
    let in2: Irreps = "1x0e+2x1o+1x2e".parse().unwrap();
    let out: Irreps = "2x0e+3x1o+2x2e+1x1e+1x4e".parse().unwrap();
    let norm = TpNormalization::default();
    let fc = TensorProductPlan::fully_connected(&in1, &in2, &out, norm);
    check_tp_backward(&fc, false, 3);
    check_tp_backward(&fc, true, 4);
    let dw = TensorProductPlan::depthwise(&in1, &in2, |_| true, norm);
    check_tp_backward(&dw, true, 5);
    // An unweighted uvu path next to weighted ones.
    let out2: Irreps = "2x1o+2x1o".parse().unwrap();
    let specs = [
        PathSpec {
            has_weight: false,
            ..PathSpec::weighted(1, 0, 0, ConnectionMode::Uvu)
        },
        PathSpec::weighted(0, 1, 1, ConnectionMode::Uvu),
        PathSpec::weighted(1, 2, 1, ConnectionMode::Uvw),
    ];
    let mixed = TensorProductPlan::new(&in1, &in2, &out2, &specs, norm).unwrap();
    assert_eq!(mixed.paths()[0].weight_numel(), 0);
    check_tp_backward(&mixed, false, 6);
}

#[test]
fn linear_backward_matches_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let lin = Linear::new(
        &"3x0e+2x1o+1x2e+2x0e".parse().unwrap(),
        &"2x0e+1x1o+2x2e+1x1e".parse().unwrap(),
        true,
    );
    let n = 4;
    let (din, dout) = (lin.irreps_in().dim(), lin.irreps_out().dim());
    let x = randn(&mut rng, n * din);
    let w = randn(&mut rng, lin.weight_numel());
    let b = randn(&mut rng, lin.bias_numel());
    let g = randn(&mut rng, n * dout);
    let loss = |x: &[f64], w: &[f64], b: &[f64]| {
        let mut out = vec![0.0; n * dout];
        lin.forward(x, w, b, &mut out).unwrap();
        out.iter().zip(&g).map(|(a, c)| a * c).sum::<f64>()
    };
    let (mut gx, mut gw, mut gb) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; b.len()]);
    lin.backward(&x, &w, &g, &mut gx, &mut gw, &mut gb).unwrap();
    fd_check("grad_x", &x, &gx, |p| loss(p, &w, &b));
    fd_check("grad_w", &w, &gw, |p| loss(&x, p, &b));
    fd_check("grad_b", &b, &gb, |p| loss(&x, &w, p));
    // The 1e output has no input of its irrep: it stays zero (no bias on non-scalars).
    let mut out = vec![0.0; n * dout];
    lin.forward(&x, &w, &b, &mut out).unwrap();
    let off = lin.irreps_out().offsets()[3];
    assert!(out[off..off + 3].iter().all(|&v| v == 0.0));
}

#[test]
fn sh_backward_equals_jacobian_contraction_for_every_degree() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let n = 50;
    let v: Vec<[f64; 3]> = (0..n)
        .map(|_| [gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)])
        .collect();
    for lmax in 0..=7 {
        for normalize in [true, false] {
            let sh = SphericalHarmonics::new(lmax, ShNormalization::Integral, normalize);
            let d = sh.dim();
            let (mut y, mut jac) = (vec![0.0; n * d], vec![0.0; n * d * 3]);
            sh.eval_batch_with_grad(&v, &mut y, &mut jac, Parallelism::Sequential)
                .unwrap();
            let go = randn(&mut rng, n * d);
            let mut gv = vec![[0.0; 3]; n];
            sh.backward_batch(&v, &go, &mut gv, Parallelism::Sequential)
                .unwrap();
            for i in 0..n {
                for k in 0..3 {
                    let expect: f64 = (0..d)
                        .map(|j| go[i * d + j] * jac[(i * d + j) * 3 + k])
                        .sum();
                    let scale = 1.0 + expect.abs();
                    assert!(
                        (gv[i][k] - expect).abs() / scale < 1e-12,
                        "lmax {lmax}, normalize {normalize}"
                    );
                }
            }
        }
    }
}
