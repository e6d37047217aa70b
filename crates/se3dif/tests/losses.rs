//! The noise schedule, the denoising target and loss, the SDF loss and the score against
//! closed forms, candle's autodiff and finite differences.

mod common;

use candle_core::{DType, Device, Tensor, Var};
use edf_lie::So3;
use edf_se3dif::Se3DifModel;
use edf_se3dif::loss::{denoising_l1, denoising_target, perturb, sdf_l1, sigma};
use edf_se3dif::model::pose_tensors;
use edf_se3dif::params::standard_normal;
use edf_se3dif::train::{losses, prepare_example};
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn sigma_matches_its_closed_form() {
    assert_eq!(sigma(0.0, 0.5), 0.0);
    let s1 = (0.75 / (2.0 * std::f64::consts::LN_2)).sqrt();
    assert!((sigma(1.0, 0.5) - s1).abs() < 1e-14);
    assert!((sigma(1.0, 0.5) - 0.735_534).abs() < 1e-6);
    // σ² is the variance of dx = b^t dW: dσ²/dt = b^{2t}.
    for &t in &[0.01, 0.2, 0.5, 0.9] {
        let h = 1e-6;
        let d = (sigma(t + h, 0.5).powi(2) - sigma(t - h, 0.5).powi(2)) / (2.0 * h);
        assert!((d - 0.5f64.powf(2.0 * t)).abs() < 1e-7, "t = {t}: {d}");
    }
}

/// The energy of the perturbation kernel, `‖log(R₀ᵀR)‖²/(2σ²) + ‖t − t₀‖²/(2σ²)`.
fn kernel_energy(
    r0: &Matrix3<f64>,
    t0: &Vector3<f64>,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    s: f64,
) -> f64 {
    let rel = So3::try_from_matrix(&(r0.transpose() * r)).unwrap().log();
    (rel.norm_squared() + (t - t0).norm_squared()) / (2.0 * s * s)
}

#[test]
fn denoising_target_is_the_score_of_the_perturbation_kernel() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..20 {
        let r0 = So3::sample_uniform(&mut rng).matrix();
        let t0 = Vector3::from_fn(|_, _| standard_normal(&mut rng));
        let s = 0.05 + 0.65 * rng.random::<f64>();
        let z: [f64; 6] = std::array::from_fn(|_| standard_normal(&mut rng));
        let (r, t) = perturb(&r0, &t0, &z, s);
        let target = denoising_target(&z, s);
        // Central differences of the kernel energy along δ at the perturbed pose.
        let h = 1e-6;
        for k in 0..6 {
            let mut e = [0.0; 2];
            for (i, sign) in [1.0, -1.0].into_iter().enumerate() {
                let mut d = Vector3::zeros();
                let (rp, tp) = if k < 3 {
                    d[k] = sign * h;
                    (r * So3::exp(&d).matrix(), t)
                } else {
                    d[k - 3] = sign * h;
                    (r, t + d)
                };
                e[i] = kernel_energy(&r0, &t0, &rp, &tp, s);
            }
            let g = (e[0] - e[1]) / (2.0 * h);
            assert!(
                (g - target[k]).abs() < 1e-5 * (1.0 + target[k].abs()),
                "component {k}: finite difference {g}, target {}",
                target[k]
            );
        }
    }
}

fn random_poses(n: usize, rng: &mut ChaCha8Rng) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    (0..n)
        .map(|_| {
            (
                So3::sample_uniform(rng).matrix(),
                Vector3::from_fn(|_, _| 0.5 * standard_normal(rng)),
            )
        })
        .collect()
}

fn cloud(n: usize, rng: &mut ChaCha8Rng) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| std::array::from_fn(|_| 0.4 * standard_normal(rng)))
        .collect()
}

#[test]
fn score_matches_candle_autodiff_and_finite_differences() {
    let cfg = common::tiny(false);
    let (model, _store) = Se3DifModel::init(&cfg, 3, DType::F64).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let latent = model.encode_internal(&cloud(40, &mut rng), None).unwrap();
    let poses = random_poses(5, &mut rng);
    let (rot, trans) = pose_tensors(&poses, DType::F64, &Device::Cpu).unwrap();
    let times: Vec<f64> = (0..5).map(|_| rng.random::<f64>()).collect();
    let tt = Tensor::from_vec(times.clone(), 5, &Device::Cpu).unwrap();
    let (e, g) = model
        .energy_and_score_internal(&latent, &rot, &trans, &tt, None)
        .unwrap();
    let g = g.to_vec2::<f64>().unwrap();
    let e = e.to_vec1::<f64>().unwrap();
    let scale = g.iter().flatten().fold(0f64, |m, v| m.max(v.abs()));
    assert!(scale > 1e-6, "scores are trivially zero");

    // 1. candle's own backward through the first-order perturbation.
    let delta = Var::zeros((5, 6), DType::F64, &Device::Cpu).unwrap();
    let ep = model
        .energy_of_perturbation(&latent, &rot, &trans, delta.as_tensor(), &tt)
        .unwrap();
    let e2 = ep.to_vec1::<f64>().unwrap();
    for (a, b) in e.iter().zip(&e2) {
        assert!((a - b).abs() < 1e-12, "energies differ: {a} vs {b}");
    }
    let grads = ep.sum_all().unwrap().backward().unwrap();
    let ad = grads
        .get(delta.as_tensor())
        .unwrap()
        .to_vec2::<f64>()
        .unwrap();
    for (row_a, row_b) in g.iter().zip(&ad) {
        for (a, b) in row_a.iter().zip(row_b) {
            assert!(
                (a - b).abs() < 1e-10 * scale.max(1.0),
                "score {a} vs autodiff {b}"
            );
        }
    }

    // 2. Central differences of the energy under the exact group perturbation.
    let h = 1e-5;
    for (b, (r, t)) in poses.iter().enumerate() {
        for k in 0..6 {
            let mut ev = [0.0; 2];
            for (i, sign) in [1.0, -1.0].into_iter().enumerate() {
                let mut d = Vector3::zeros();
                let p = if k < 3 {
                    d[k] = sign * h;
                    (r * So3::exp(&d).matrix(), *t)
                } else {
                    d[k - 3] = sign * h;
                    (*r, t + d)
                };
                let (rr, tr) = pose_tensors(&[p], DType::F64, &Device::Cpu).unwrap();
                let t1 = Tensor::from_vec(vec![times[b]], 1, &Device::Cpu).unwrap();
                ev[i] = model
                    .energy_internal(&latent, &rr, &tr, &t1, None)
                    .unwrap()
                    .to_vec1::<f64>()
                    .unwrap()[0];
            }
            let fd = (ev[0] - ev[1]) / (2.0 * h);
            assert!(
                (fd - g[b][k]).abs() < 1e-6 * scale.max(1.0),
                "pose {b} component {k}: finite difference {fd}, score {}",
                g[b][k]
            );
        }
    }
}

#[test]
fn sdf_loss_matches_its_closed_form_and_gradient() {
    let dev = Device::Cpu;
    let pred = Var::from_vec(vec![0.1f64, 0.7, -0.2, 1.0], 4, &dev).unwrap();
    let target = Tensor::from_vec(vec![0.0f64, 0.9, -0.25, 0.3], 4, &dev).unwrap();
    let l = sdf_l1(pred.as_tensor(), &target, 0.6).unwrap();
    // |0.1 − 0| + |0.6 − 0.6| + |−0.2 + 0.25| + |0.6 − 0.3|, over 4.
    let v = l.to_scalar::<f64>().unwrap();
    assert!((v - 0.1125).abs() < 1e-12, "{v}");
    let g = l.backward().unwrap();
    let gp = g.get(pred.as_tensor()).unwrap().to_vec1::<f64>().unwrap();
    assert_eq!(gp, vec![0.25, 0.0, 0.25, 0.0]);
}

#[test]
fn denoising_l1_is_the_mean_absolute_error() {
    let dev = Device::Cpu;
    let s = Tensor::from_vec(vec![1.0f64, -2.0, 0.5, 0.0, 3.0, 1.0], (1, 6), &dev).unwrap();
    let t = Tensor::from_vec(vec![0.0f64, -1.0, 0.5, 1.0, 1.0, 1.0], (1, 6), &dev).unwrap();
    let v = denoising_l1(&s, &t).unwrap().to_scalar::<f64>().unwrap();
    assert!((v - 5.0 / 6.0).abs() < 1e-12);
}

#[test]
fn training_loss_gradient_matches_finite_differences() {
    let cfg = common::tiny(true);
    let (model, store) = Se3DifModel::init(&cfg, 5, DType::F64).unwrap();
    let mut ex = common::bottle_example(60, 40, 6);
    ex.grasp = Some(common::grasp_cloud(30, 7));
    let mut tcfg = edf_se3dif::TrainConfig::cpu();
    tcfg.poses_per_step = 8;
    tcfg.sdf_points_per_step = 40;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let prepared = prepare_example(
        &ex,
        cfg.coord_scale,
        1000,
        40,
        Some(So3::sample_uniform(&mut rng).matrix()),
        &mut rng,
    )
    .unwrap();
    let eval = |seed: u64| {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        losses(&model, &prepared, &tcfg, &mut r).unwrap()
    };
    let l = eval(9);
    assert!(l.sdf.to_scalar::<f64>().unwrap() > 0.0);
    let grads = l.total.backward().unwrap();
    let names = [
        "encoder.fc_c.weight",
        "grasp_encoder.conv_pos.map_to_feat.weight",
        "feature.lin1.weight_v",
        "feature.lin0.weight_g",
        "feature.x_embed.weight",
        "feature.time_embed.linear.bias",
        "energy_head.lin0.weight",
        "energy_head.norm.weight",
    ];
    let vars = store.named_vars();
    for name in names {
        let var = &vars
            .iter()
            .find(|(k, _)| k == name)
            .unwrap_or_else(|| panic!("{name}"))
            .1;
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let gv = g.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        let orig = var.as_tensor().copy().unwrap();
        let n = gv.len();
        for &i in &[0, n / 2, n - 1] {
            let h = 1e-6;
            let mut lv = [0.0; 2];
            for (j, sign) in [1.0, -1.0].into_iter().enumerate() {
                let mut v = orig.flatten_all().unwrap().to_vec1::<f64>().unwrap();
                v[i] += sign * h;
                var.set(&Tensor::from_vec(v, orig.shape(), &Device::Cpu).unwrap())
                    .unwrap();
                lv[j] = eval(9).total.to_scalar::<f64>().unwrap();
            }
            var.set(&orig).unwrap();
            let fd = (lv[0] - lv[1]) / (2.0 * h);
            assert!(
                (fd - gv[i]).abs() < 1e-5 * (1.0 + gv[i].abs()),
                "{name}[{i}]: finite difference {fd}, backward {}",
                gv[i]
            );
        }
    }
}
