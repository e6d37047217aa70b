//! The energy critic: its autodiff Lie-derivative score against central differences (f64), and
//! its left invariance (f32).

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

#[test]
fn critic_training_scores_match_the_autodiff_scores() {
    let m = model(DType::F64);
    let scene = common::random_cloud(160, 10.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let enc = m.encode_scene(&scene, &mut rng).unwrap();
    let gr = m.encode_grasp(&scene, &mut rng).unwrap();
    let poses: Vec<Se3> = (0..3).map(|_| common::random_pose(&mut rng, 3.0)).collect();
    let (_, exact) = m.energy_scores(&enc, &gr, &poses, 1.0).unwrap();
    let fd = m.critic_scores(&enc, &gr, &poses, 1.0, 1e-4).unwrap();
    let fd = fd.to_vec2::<f64>().unwrap();
    for (x, y) in exact.iter().zip(&fd) {
        let y = Vector6::from_column_slice(y);
        let err = (x.to_rot_first() - y).norm() / y.norm();
        // O(h²) truncation of the central difference (the soft cutoffs have large higher
        // derivatives near the radii).
        assert!(err < 1e-4, "relative error {err}");
    }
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
        target: Se3::identity(),
    };
    let mut tr = Trainer::new(&cfg, tc).unwrap();
    let before = tr.evaluate(&ex, 50).unwrap().loss;
    let l = tr.step(&ex).unwrap();
    assert!(l.loss.is_finite());
    assert_ne!(tr.evaluate(&ex, 50).unwrap().loss, before);
}
