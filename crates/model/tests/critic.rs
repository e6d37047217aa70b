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
