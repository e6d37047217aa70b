//! Training, sampling and checkpoints: a tiny overfit run recovers the demonstrated grasp,
//! steps are deterministic by seed, checkpoints round-trip, and the place variant conditions on
//! the grasp cloud.

mod common;

use candle_core::DType;
use edf_lie::Se3;
use edf_se3dif::{LangevinConfig, LangevinSampler, Se3DifModel, TrainConfig, Trainer, checkpoint};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Trains the tiny model on one demonstration and samples; the lowest-energy samples land on
/// the demonstrated grasp.
#[test]
fn tiny_overfit_recovers_the_demonstrated_grasp() {
    let mut cfg = common::tiny(false);
    cfg.feature.hidden = 64;
    cfg.energy.hidden = 32;
    let ex = common::bottle_example(200, 300, 1);
    let target = ex.targets[0];
    let (model, store) = Se3DifModel::init(&cfg, 2, DType::F32).unwrap();
    let tcfg = TrainConfig {
        lr_encoder: 2e-3,
        lr_feature: 2e-3,
        lr_head: 2e-3,
        poses_per_step: 48,
        sdf_points_per_step: 200,
        augment_rotation: false,
        ..TrainConfig::cpu()
    };
    let mut trainer = Trainer::new(model, store, tcfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let steps = 600;
    let m = trainer
        .fit(std::slice::from_ref(&ex), steps, &mut rng, |_| {})
        .unwrap();
    let first: f64 = m[..20].iter().map(|m| m.score_loss).sum::<f64>() / 20.0;
    let last: f64 = m[steps - 20..].iter().map(|m| m.score_loss).sum::<f64>() / 20.0;
    assert!(
        last < 0.7 * first,
        "denoising loss did not drop: {first} → {last}"
    );

    let model = trainer.model();
    let cond = model.encode(&ex.scene, None).unwrap();
    let sampler = LangevinSampler::new(LangevinConfig::default()).unwrap();
    let out = sampler.sample(model, &cond, 16, &mut rng).unwrap();
    let errs: Vec<(f64, f64)> = out
        .iter()
        .map(|(g, _)| common::pose_error(g, &target))
        .collect();
    eprintln!("errors (rad, m), lowest energy first: {errs:?}");
    let (ang, dist) = errs[0];
    assert!(dist < 0.03, "best sample {dist} m from the demonstration");
    assert!(
        ang < 10f64.to_radians(),
        "best sample {} deg from the demonstration",
        ang.to_degrees()
    );
    let close = errs
        .iter()
        .filter(|(a, d)| *d < 0.03 && *a < 10f64.to_radians())
        .count();
    assert!(
        close >= 4,
        "only {close} of 16 samples near the demonstration"
    );
}

#[test]
fn training_is_deterministic_by_seed() {
    let cfg = common::tiny(false);
    let ex = common::bottle_example(80, 60, 4);
    let run = || {
        let (model, store) = Se3DifModel::init(&cfg, 5, DType::F32).unwrap();
        let mut tcfg = TrainConfig::cpu();
        tcfg.poses_per_step = 8;
        tcfg.sdf_points_per_step = 30;
        tcfg.cloud_points = 50;
        let mut t = Trainer::new(model, store, tcfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        t.fit(std::slice::from_ref(&ex), 3, &mut rng, |_| {})
            .unwrap()
    };
    let a = run();
    let b = run();
    assert_eq!(a, b);
    assert_ne!(a[0].loss, a[2].loss);
}

#[test]
fn checkpoint_round_trip_preserves_the_model() {
    let mut cfg = common::tiny(true);
    cfg.feature.dropout = 0.2;
    let (model, store) = Se3DifModel::init(&cfg, 7, DType::F32).unwrap();
    let ex = common::bottle_example(60, 20, 8);
    let grasp = common::grasp_cloud(20, 9);
    let dir = tempfile::tempdir().unwrap();
    checkpoint::save(dir.path(), &cfg, &store).unwrap();
    let (loaded, lstore) = checkpoint::load(dir.path(), DType::F32).unwrap();
    assert_eq!(loaded.config(), &cfg);
    assert_eq!(lstore.parameter_count(), store.parameter_count());
    let poses: Vec<Se3> = (0..4)
        .map(|i| Se3::from_translation(Vector3::new(0.5, 0.1 + 0.01 * f64::from(i), 0.1)))
        .collect();
    let c1 = model.encode(&ex.scene, Some(&grasp)).unwrap();
    let c2 = loaded.encode(&ex.scene, Some(&grasp)).unwrap();
    assert_eq!(
        model.energy(&c1, &poses, 0.3).unwrap(),
        loaded.energy(&c2, &poses, 0.3).unwrap()
    );
    assert_eq!(
        model.sdf(&c1, &ex.sdf_points, 0.5).unwrap(),
        loaded.sdf(&c2, &ex.sdf_points, 0.5).unwrap()
    );

    // A checkpoint does not load under a configuration it does not match.
    let mut other = cfg.clone();
    other.place = false;
    std::fs::write(
        dir.path().join(checkpoint::CONFIG_FILE),
        serde_json::to_string(&other).unwrap(),
    )
    .unwrap();
    assert!(checkpoint::load(dir.path(), DType::F32).is_err());
    other = cfg.clone();
    other.feature.hidden += 1;
    std::fs::write(
        dir.path().join(checkpoint::CONFIG_FILE),
        serde_json::to_string(&other).unwrap(),
    )
    .unwrap();
    assert!(checkpoint::load(dir.path(), DType::F32).is_err());
}

#[test]
fn place_variant_conditions_on_the_grasp_cloud() {
    let cfg = common::tiny(true);
    let (model, store) = Se3DifModel::init(&cfg, 10, DType::F32).unwrap();
    let ex = common::bottle_example(60, 20, 11);
    let g1 = common::grasp_cloud(20, 12);
    let g2: Vec<[f32; 3]> = g1.iter().map(|p| [p[0] + 0.02, p[1], p[2] * 1.5]).collect();
    assert!(
        model.encode(&ex.scene, None).is_err(),
        "place needs a grasp cloud"
    );
    let pose = [ex.targets[0]];
    let e1 = model
        .energy(&model.encode(&ex.scene, Some(&g1)).unwrap(), &pose, 0.5)
        .unwrap();
    let e2 = model
        .energy(&model.encode(&ex.scene, Some(&g2)).unwrap(), &pose, 0.5)
        .unwrap();
    assert_ne!(e1, e2);
    // And it trains.
    let mut tcfg = TrainConfig::cpu();
    tcfg.poses_per_step = 8;
    tcfg.sdf_points_per_step = 20;
    let mut trainer = Trainer::new(model, store, tcfg).unwrap();
    let mut ex = ex;
    ex.grasp = Some(g1);
    let m = trainer
        .step(&ex, &mut ChaCha8Rng::seed_from_u64(13))
        .unwrap();
    assert!(m.loss.is_finite() && m.score_loss > 0.0);

    let pick = common::tiny(false);
    let (pm, _) = Se3DifModel::init(&pick, 1, DType::F32).unwrap();
    assert!(
        pm.encode(&ex.scene, ex.grasp.as_deref()).is_err(),
        "pick takes no grasp cloud"
    );
}

#[test]
fn world_scores_match_finite_differences_of_world_energies() {
    // The metre-level API: translation scores are per metre, in the world frame.
    let cfg = common::tiny(false);
    let (model, _) = Se3DifModel::init(&cfg, 14, DType::F64).unwrap();
    let ex = common::bottle_example(60, 10, 15);
    let cond = model.encode(&ex.scene, None).unwrap();
    let g = ex.targets[0];
    let (_, s) = model.energy_and_score(&cond, &[g], 0.4).unwrap();
    let h = 1e-6;
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = h;
        let gp = Se3::new(*g.rotation(), g.translation() + d);
        let gm = Se3::new(*g.rotation(), g.translation() - d);
        let e = model.energy(&cond, &[gp, gm], 0.4).unwrap();
        let fd = (e[0] - e[1]) / (2.0 * h);
        assert!(
            (fd - s[0][3 + k]).abs() < 1e-4 * (1.0 + fd.abs()),
            "{fd} vs {}",
            s[0][3 + k]
        );
    }
}

/// A run stopped after two steps and resumed from its training checkpoint ends with the
/// parameters and optimizer moments of an uninterrupted run, bit for bit; the parameter-only
/// loader reads the training checkpoint too.
#[test]
fn resumed_training_equals_an_uninterrupted_run() {
    let cfg = common::tiny(true);
    let mut examples = vec![
        common::bottle_example(120, 150, 4),
        common::bottle_example(120, 150, 5),
    ];
    for (k, ex) in examples.iter_mut().enumerate() {
        ex.grasp = Some(common::grasp_cloud(60, k as u64));
    }
    let tcfg = TrainConfig {
        poses_per_step: 8,
        sdf_points_per_step: 40,
        ..TrainConfig::cpu()
    };
    let fresh = || {
        let (model, store) = Se3DifModel::init(&cfg, 9, DType::F32).unwrap();
        Trainer::new(model, store, tcfg.clone()).unwrap()
    };
    let bits = |t: &Trainer| -> Vec<(String, Vec<u32>)> {
        let mut all = t.store().tensors().into_iter().collect::<Vec<_>>();
        all.extend(t.state());
        all.sort_by(|a, b| a.0.cmp(&b.0));
        all.into_iter()
            .map(|(k, v)| {
                let v = v.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                (k, v.iter().map(|x| x.to_bits()).collect())
            })
            .collect()
    };
    let mut whole = fresh();
    let mut seen = Vec::new();
    for _ in 0..4 {
        seen.push(whole.step_at(&examples, 21).unwrap().1);
    }
    // Both examples are visited in each epoch of two steps.
    assert_eq!(seen[0] + seen[1], 1);
    assert_eq!(seen[2] + seen[3], 1);

    let dir = tempfile::tempdir().unwrap();
    let mut first = fresh();
    for _ in 0..2 {
        first.step_at(&examples, 21).unwrap();
    }
    checkpoint::save_training(dir.path(), &first).unwrap();
    drop(first);
    assert_eq!(checkpoint::steps_of(dir.path()).unwrap(), 2);
    let mut resumed = checkpoint::load_training(dir.path(), DType::F32).unwrap();
    assert_eq!(resumed.steps(), 2);
    assert_eq!(resumed.config(), &tcfg);
    for _ in 0..2 {
        resumed.step_at(&examples, 21).unwrap();
    }
    assert_eq!(bits(&resumed), bits(&whole));
    let (model, _) = checkpoint::load(dir.path(), DType::F32).unwrap();
    assert_eq!(model.config(), &cfg);
}
