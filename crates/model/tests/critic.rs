//! The energy critic: its autodiff Lie-derivative score against central differences (f64), the
//! parameter gradient of its DSM loss against central differences of the exact loss (f64), its
//! left invariance (f32), and a training step.

mod common;

use candle_core::{DType, Device};
use edf_equivariant::nn::SeededVarMap;
use edf_lie::{Se3, Twist};
use edf_model::{EdfModel, Task};
use nalgebra::Vector6;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn model(dtype: DType) -> EdfModel {
    let mut cfg = common::tiny(Task::Pick);
    cfg.field.time = None;
    let vars = SeededVarMap::new(11);
    EdfModel::new(&cfg, vars.var_builder(dtype, &Device::Cpu)).unwrap()
}

#[test]
fn critic_score_matches_central_differences_of_the_energy() {
    let m = model(DType::F64);
    let scene = common::random_cloud(160, 10.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let enc = m.encode_scene(&scene, &mut rng).unwrap();
    let gr = m.encode_grasp(&scene, &mut rng).unwrap();
    let poses: Vec<Se3> = (0..3).map(|_| common::random_pose(&mut rng, 3.0)).collect();
    let (e, s) = m.energy_scores(&enc, &gr, &poses, 1.0).unwrap();
    let (a, l) = (m.config().ang_mult, m.config().lin_mult);
    let h = 1e-5;
    let mut worst: f64 = 0.0;
    for (b, g) in poses.iter().enumerate() {
        assert!(e[b] > 0.0);
        let mut fd = Vector6::zeros();
        for k in 0..6 {
            let mut v = Vector6::zeros();
            v[k] = h;
            let plus = g * &Se3::exp(&Twist::from_rot_first(&v));
            let minus = g * &Se3::exp(&Twist::from_rot_first(&(-v)));
            let ep = m.energies(&enc, &gr, &[plus, minus], 1.0).unwrap();
            let ep = ep.to_vec1::<f64>().unwrap();
            fd[k] = -(ep[0] - ep[1]) / (2.0 * h) * if k < 3 { a } else { l };
        }
        let got = s[b].to_rot_first();
        let err = (got - fd).norm() / fd.norm();
        worst = worst.max(err);
    }
    eprintln!("critic score vs central differences: worst relative error {worst:.2e}");
    assert!(worst < 1e-5, "relative error {worst}");
}

#[test]
fn critic_energy_is_left_invariant() {
    let m = model(DType::F32);
    let scene = common::random_cloud(160, 10.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let poses: Vec<Se3> = (0..4).map(|_| common::random_pose(&mut rng, 3.0)).collect();
    let dg = common::random_pose(&mut rng, 20.0);
    let gr = m.encode_grasp(&scene, &mut rng).unwrap();
    let enc = m
        .encode_scene(&scene, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    let enc2 = m
        .encode_scene(&scene.transformed(&dg), &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    let moved: Vec<Se3> = poses.iter().map(|g| &dg * g).collect();
    let e = m
        .energies(&enc, &gr, &poses, 1.0)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let e2 = m
        .energies(&enc2, &gr, &moved, 1.0)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    for (x, y) in e.iter().zip(&e2) {
        assert!((x - y).abs() < 1e-3 * x.abs(), "{x} vs {y}");
    }
}

/// The exact DSM loss `Σ_b ‖ŝ_b − s*_b‖²` of the critic's autodiff scores, with the scene and
/// grasp encoded afresh (they depend on the parameters) from fixed seeds.
fn exact_critic_loss(
    m: &EdfModel,
    scene: &edf_model::Cloud,
    poses: &[Se3],
    targets: &[[f64; 6]],
) -> f64 {
    let enc = m
        .encode_scene(scene, &mut ChaCha8Rng::seed_from_u64(4))
        .unwrap();
    let gr = m
        .encode_grasp(scene, &mut ChaCha8Rng::seed_from_u64(5))
        .unwrap();
    let (_, s) = m.energy_scores(&enc, &gr, poses, 1.0).unwrap();
    s.iter()
        .zip(targets)
        .map(|(s, t)| {
            let s = s.to_rot_first();
            (0..6).map(|k| (s[k] - t[k]).powi(2)).sum::<f64>()
        })
        .sum()
}

#[test]
fn critic_loss_gradient_matches_finite_differences_of_the_exact_loss() {
    use rand::Rng;
    let mut cfg = common::tiny(Task::Pick);
    cfg.field.time = None;
    let vars = SeededVarMap::new(11);
    let m = EdfModel::new(&cfg, vars.var_builder(DType::F64, &Device::Cpu)).unwrap();
    let scene = common::random_cloud(160, 10.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let poses: Vec<Se3> = (0..3).map(|_| common::random_pose(&mut rng, 3.0)).collect();
    let targets: Vec<[f64; 6]> = (0..3)
        .map(|_| std::array::from_fn(|_| rng.random_range(-2.0..2.0)))
        .collect();
    let enc = m
        .encode_scene(&scene, &mut ChaCha8Rng::seed_from_u64(4))
        .unwrap();
    let gr = m
        .encode_grasp(&scene, &mut ChaCha8Rng::seed_from_u64(5))
        .unwrap();
    let (r, g) = m
        .critic_loss_terms(&enc, &gr, &poses, &targets, 1.0, 1e-4)
        .unwrap();
    let l0 = exact_critic_loss(&m, &scene, &poses, &targets);
    let lr: f64 = r.iter().flatten().map(|x| x * x).sum();
    assert!(
        (lr - l0).abs() <= 1e-12 * l0,
        "residuals give {lr}, exact loss {l0}"
    );
    let grads = g.backward().unwrap();
    // A random direction in parameter space: the analytic directional derivative against a
    // central difference of the exact loss.
    let data = vars.varmap.data().lock().unwrap();
    let mut named: Vec<_> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    drop(data);
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let mut analytic = 0.0;
    let mut dirs = Vec::new();
    for (_, v) in &named {
        let t = v.as_tensor();
        let n = t.elem_count();
        let d: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let d = candle_core::Tensor::from_vec(d, t.shape(), &Device::Cpu).unwrap();
        if let Some(gv) = grads.get(t) {
            analytic += (gv * &d)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap();
        }
        dirs.push(d);
    }
    let eps = 1e-5;
    let shift = |sign: f64| {
        for ((_, v), d) in named.iter().zip(&dirs) {
            let moved = (v.as_tensor() + (d * (sign * eps)).unwrap()).unwrap();
            v.set(&moved).unwrap();
        }
    };
    shift(1.0);
    let lp = exact_critic_loss(&m, &scene, &poses, &targets);
    shift(-2.0);
    let lm = exact_critic_loss(&m, &scene, &poses, &targets);
    shift(1.0);
    let fd = (lp - lm) / (2.0 * eps);
    let err = (analytic - fd).abs() / fd.abs();
    eprintln!(
        "critic loss gradient: analytic {analytic:.6e}, finite differences {fd:.6e}, relative error {err:.2e}"
    );
    assert!(fd.abs() > 1e-6, "degenerate direction: {fd}");
    assert!(err < 1e-4, "relative error {err}");
}

#[test]
fn a_critic_trains_with_the_dsm_loss_at_a_fixed_time() {
    use edf_model::train::{Trainer, TrainingExample};
    let mut cfg = common::tiny(Task::Pick);
    cfg.field.time = None;
    cfg.kind = edf_model::ModelKind::Critic { fd_step: 1e-3 };
    let mut tc = edf_model::TrainConfig::critic(1, 5);
    tc.n_origins = 3;
    tc.contact_radius_m = 0.05;
    let ex = TrainingExample {
        name: "critic/0".into(),
        scene: common::random_cloud(160, 10.0, 1),
        grasp: common::random_cloud(20, 2.0, 3),
        targets: vec![Se3::identity()],
        raw: None,
    };
    let mut tr = Trainer::new(&cfg, tc).unwrap();
    let before = tr.evaluate(&ex, 50).unwrap().loss;
    let l = tr.step(&ex).unwrap();
    assert!(l.loss.is_finite());
    assert_ne!(tr.evaluate(&ex, 50).unwrap().loss, before);
}

#[test]
fn the_energy_fields_metre_gradient_matches_central_differences() {
    use edf_sampler::EnergyField;
    let m = model(DType::F64);
    let s = m.config().preprocess.unit_per_metre;
    let scene = common::random_cloud(160, 10.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let enc = m.encode_scene(&scene, &mut rng).unwrap();
    let gr = m.encode_grasp(&scene, &mut rng).unwrap();
    let mut field = m.energy_field(enc, gr, 1.0);
    // Poses in metres (the internal frame is `unit_per_metre` times larger).
    let poses: Vec<Se3> = (0..3)
        .map(|_| {
            let g = common::random_pose(&mut rng, 3.0);
            Se3::new(*g.rotation(), g.translation() / s)
        })
        .collect();
    let (e, grads) = field.energies_and_gradients(&poses).unwrap();
    let mut direct = vec![0.0; poses.len()];
    field.energy(&poses, &mut direct).unwrap();
    let mut worst: f64 = 0.0;
    for (b, g) in poses.iter().enumerate() {
        assert!((e[b] - direct[b]).abs() < 1e-9 * direct[b].abs().max(1.0));
        let mut fd = Vector6::zeros();
        for k in 0..6 {
            // Radians for ω, metres for ν.
            let h = if k < 3 { 1e-5 } else { 1e-5 / s };
            let mut v = Vector6::zeros();
            v[k] = h;
            let pm = [
                g * &Se3::exp(&Twist::from_rot_first(&v)),
                g * &Se3::exp(&Twist::from_rot_first(&(-v))),
            ];
            let mut out = [0.0; 2];
            field.energy(&pm, &mut out).unwrap();
            fd[k] = (out[0] - out[1]) / (2.0 * h);
        }
        let got = grads[b].to_rot_first();
        worst = worst.max((got - fd).norm() / fd.norm());
    }
    assert!(worst < 1e-5, "relative error {worst}");
}
