//! Denoising score-matching training on tiny synthetic scenes.

mod common;

use candle_core::{Device, Tensor};
use edf_lie::{Se3, So3};
use edf_model::train::{StepTiming, TrainEvent, Trainer, TrainingExample};
use edf_model::{Cloud, ModelConfig, Resolution, Task, TrainConfig, TrainError};
use nalgebra::Vector3;
use std::collections::BTreeMap;

/// A scene of 160 random points in a 20 cm cube and a gripper-like grasp cloud around
/// `(0, 0, 10)` cm in the end-effector frame; the demonstrated pose puts the grasp cloud at the
/// scene's centre.
fn example(name: &str) -> TrainingExample {
    let scene = common::random_cloud(160, 10.0, 1);
    let g = common::random_cloud(40, 2.0, 2);
    let grasp = Cloud::try_new(
        "grasp cloud",
        g.positions()
            .iter()
            .map(|p| [p[0], p[1], p[2] + 10.0])
            .collect(),
        g.colors().to_vec(),
    )
    .unwrap();
    TrainingExample {
        name: name.into(),
        scene,
        grasp,
        targets: vec![Se3::new(
            So3::exp(&Vector3::new(0.3, -0.2, 0.1)),
            Vector3::new(0.0, 0.0, -10.0),
        )],
        raw: None,
    }
}

fn train_cfg(steps: u64) -> TrainConfig {
    let mut c = TrainConfig::reference(Resolution::Low, steps, 7);
    c.contact_radius_m = 0.03;
    c.n_origins = 4;
    c
}

fn model_cfg() -> ModelConfig {
    common::tiny(Task::Pick)
}

#[test]
fn one_training_step_on_a_tiny_scene_changes_the_loss() {
    let ex = example("tiny/0/pick");
    let mut tr = Trainer::new(&model_cfg(), train_cfg(1)).unwrap();
    let before = tr.evaluate(&ex, 100).unwrap();
    let l = tr.step(&ex).unwrap();
    assert!(l.loss.is_finite() && l.loss > 0.0);
    assert!((l.loss - (l.angular + l.linear)).abs() < 1e-5 * l.loss);
    let after = tr.evaluate(&ex, 100).unwrap();
    assert_ne!(
        before.loss, after.loss,
        "the step did not move the parameters"
    );
    assert_eq!(tr.steps_done(), 1);
}

#[test]
fn loss_decreases_on_a_small_fixture() {
    let ex = example("tiny/0/pick");
    let mut tc = train_cfg(40);
    tc.adam.lr = 3e-3;
    tc.time_intervals = vec![[0.3, 0.1]];
    let mut tr = Trainer::new(&model_cfg(), tc).unwrap();
    let eval = |tr: &Trainer| -> f64 {
        (1000..1006)
            .map(|s| tr.evaluate(&ex, s).unwrap().loss)
            .sum::<f64>()
            / 6.0
    };
    let before = eval(&tr);
    tr.run(std::slice::from_ref(&ex), None, |_| {}).unwrap();
    let after = eval(&tr);
    eprintln!("held-out loss {before:.4} -> {after:.4}");
    assert!(after < 0.8 * before, "loss {before} -> {after}");
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("edf-model-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn resuming_from_a_checkpoint_reproduces_the_loss_curve() {
    let ex = example("tiny/0/pick");
    let data = [ex.clone()];
    let mut full = Trainer::new(&model_cfg(), train_cfg(4)).unwrap();
    let mut curve = Vec::new();
    full.run(&data, None, |e| {
        if let TrainEvent::Step { loss, .. } = e {
            curve.push(*loss);
        }
    })
    .unwrap();
    let dir = temp_dir("resume");
    let mut first = Trainer::new(&model_cfg(), train_cfg(4)).unwrap();
    assert_eq!(first.last_step_timing(), StepTiming::default());
    let mut resumed = vec![first.step(&ex).unwrap().loss, first.step(&ex).unwrap().loss];
    // A step's time split is recorded (the bench's forward / backward / update columns).
    let t = first.last_step_timing();
    assert!(
        t.forward_s > 0.0 && t.backward_s > 0.0 && t.update_s > 0.0,
        "{t:?}"
    );
    let manifest = first.save_checkpoint(&dir).unwrap();
    assert!(manifest.exists());
    let mut second = Trainer::resume(&dir).unwrap();
    assert_eq!(second.steps_done(), 2);
    second
        .run(&data, Some(&dir), |e| {
            if let TrainEvent::Step { loss, .. } = e {
                resumed.push(*loss);
            }
        })
        .unwrap();
    assert_eq!(curve, resumed);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The parameters (`model.*`) of the checkpoint `tr` writes into `dir`, by variable path.
fn saved_parameters(tr: &Trainer, dir: &std::path::Path) -> BTreeMap<String, Tensor> {
    let manifest = tr.save_checkpoint(dir).unwrap();
    let m: edf_model::train::CheckpointManifest =
        serde_json::from_slice(&std::fs::read(manifest).unwrap()).unwrap();
    candle_core::safetensors::load(dir.join(m.tensors), &Device::Cpu)
        .unwrap()
        .into_iter()
        .filter_map(|(k, t)| Some((k.strip_prefix("model.")?.to_owned(), t)))
        .collect()
}

fn max_abs_diff(a: &BTreeMap<String, Tensor>, b: &BTreeMap<String, Tensor>) -> f32 {
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    a.iter()
        .map(|(k, x)| {
            (x - &b[k])
                .unwrap()
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        })
        .fold(0.0, f32::max)
}

#[test]
fn a_moving_average_of_the_parameters_follows_its_recurrence_and_survives_a_resume() {
    let ex = example("tiny/0/pick");
    let dir = temp_dir("ema");
    let mut cfg = train_cfg(4);
    cfg.adam.lr = 3e-2;
    let mut plain = Trainer::new(&model_cfg(), cfg.clone()).unwrap();
    cfg.ema_decay = Some(0.2);
    assert!(plain.averaged_parameters().is_none());
    let mut tr = Trainer::new(&model_cfg(), cfg.clone()).unwrap();
    let mut expect = saved_parameters(&tr, &dir);
    assert_eq!(
        max_abs_diff(&tr.averaged_parameters().unwrap(), &expect),
        0.0
    );
    for k in 1..=3u32 {
        let (a, b) = (tr.step(&ex).unwrap(), plain.step(&ex).unwrap());
        // The average does not change the training itself.
        assert_eq!(a.loss, b.loss, "step {k}");
        let theta = saved_parameters(&tr, &dir);
        assert_eq!(max_abs_diff(&theta, &saved_parameters(&plain, &dir)), 0.0);
        // Decay min(0.2, (1 + k) / (10 + k)): 0.18 after the first step, then 0.2.
        let d = 0.2f64.min(f64::from(1 + k) / f64::from(10 + k));
        for (name, avg) in expect.iter_mut() {
            *avg = ((&*avg * d).unwrap() + (&theta[name] * (1.0 - d)).unwrap()).unwrap();
        }
        let got = tr.averaged_parameters().unwrap();
        assert!(max_abs_diff(&got, &expect) < 1e-6, "step {k}");
        assert!(
            max_abs_diff(&got, &theta) > 1e-5,
            "step {k}: the average is the parameters"
        );
    }
    // A resumed trainer continues the same average.
    tr.save_checkpoint(&dir).unwrap();
    let mut resumed = Trainer::resume(&dir).unwrap();
    assert_eq!(
        max_abs_diff(
            &resumed.averaged_parameters().unwrap(),
            &tr.averaged_parameters().unwrap()
        ),
        0.0
    );
    tr.step(&ex).unwrap();
    resumed.step(&ex).unwrap();
    assert_eq!(
        max_abs_diff(
            &resumed.averaged_parameters().unwrap(),
            &tr.averaged_parameters().unwrap()
        ),
        0.0
    );
    // Bad decays are refused by name.
    for bad in [0.0, 1.0, f64::NAN] {
        cfg.ema_decay = Some(bad);
        let err = Trainer::new(&model_cfg(), cfg.clone())
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("ema_decay"), "{err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_grasp_cloud_that_touches_nothing_names_the_demonstration() {
    let mut ex = example("far/3/pick");
    ex.targets[0] = Se3::from_translation(Vector3::new(0.0, 0.0, 500.0));
    let mut tr = Trainer::new(&model_cfg(), train_cfg(1)).unwrap();
    match tr.step(&ex) {
        Err(TrainError::NoContact { demo, .. }) => assert_eq!(demo, "far/3/pick"),
        other => panic!("expected NoContact, got {other:?}"),
    }
}

#[test]
fn every_target_pose_of_a_multi_mode_demonstration_is_trained_on() {
    // The second mode puts the grasp cloud far from the scene: drawing any sample from it must
    // fail, naming the demonstration and the pose (with 4 origins in each of two intervals, all
    // eight landing on the first mode has probability 2⁻⁸; the seed is fixed).
    let mut ex = example("modes/1/pick");
    ex.targets
        .push(Se3::from_translation(Vector3::new(0.0, 0.0, 500.0)));
    let mut tr = Trainer::new(&model_cfg(), train_cfg(1)).unwrap();
    match tr.step(&ex) {
        Err(TrainError::NoContact { demo, .. }) => {
            assert_eq!(demo, "modes/1/pick (target pose 1)")
        }
        other => panic!("expected NoContact, got {other:?}"),
    }
    // Two copies of the same mode train like one (the draws change, the data do not).
    let mut twice = example("modes/2/pick");
    twice.targets.push(twice.targets[0]);
    let l = Trainer::new(&model_cfg(), train_cfg(1))
        .unwrap()
        .step(&twice)
        .unwrap();
    assert!(l.loss.is_finite() && l.loss > 0.0);
}

#[test]
fn an_example_without_target_poses_is_an_error() {
    let mut ex = example("empty/0/pick");
    ex.targets.clear();
    let mut tr = Trainer::new(&model_cfg(), train_cfg(1)).unwrap();
    match tr.step(&ex) {
        Err(e @ TrainError::NoTarget { .. }) => {
            assert!(e.to_string().contains("empty/0/pick"), "{e}")
        }
        other => panic!("expected NoTarget, got {other:?}"),
    }
}

#[test]
fn dropout_is_seeded_and_only_active_in_optimizer_steps() {
    let ex = example("drop/0/pick");
    let with = |alpha: f64, proj: f64| {
        let mut tc = train_cfg(1);
        (tc.alpha_drop, tc.proj_drop) = (alpha, proj);
        Trainer::new(&model_cfg(), tc).unwrap()
    };
    // Evaluation has inference semantics: the rates do not matter.
    let (mut a, mut b, mut none) = (with(0.5, 0.5), with(0.5, 0.5), with(0.0, 0.0));
    assert_eq!(a.evaluate(&ex, 3).unwrap(), none.evaluate(&ex, 3).unwrap());
    // Same seed, same masks; the masks change the step's loss.
    let (la, lb, ln) = (
        a.step(&ex).unwrap(),
        b.step(&ex).unwrap(),
        none.step(&ex).unwrap(),
    );
    assert_eq!(la, lb);
    assert_ne!(la.loss, ln.loss, "dropout at 0.5 left the loss unchanged");
    let mut bad = train_cfg(1);
    bad.proj_drop = 1.0;
    match Trainer::new(&model_cfg(), bad) {
        Err(TrainError::Config { field, .. }) => assert_eq!(field, "proj_drop"),
        other => panic!("expected a config error, got {:?}", other.err()),
    }
}

#[test]
fn a_point_attentive_model_trains() {
    let ex = example("keypoints/0/pick");
    let cfg = model_cfg().with_scene_keypoints(0.1);
    let mut tr = Trainer::new(&cfg, train_cfg(1)).unwrap();
    let before = tr.evaluate(&ex, 100).unwrap();
    let l = tr.step(&ex).unwrap();
    assert!(l.loss.is_finite() && l.loss > 0.0);
    assert_ne!(before.loss, tr.evaluate(&ex, 100).unwrap().loss);
}

#[test]
fn every_epoch_visits_every_demonstration_once() {
    let data: Vec<TrainingExample> = (0..3).map(|i| example(&format!("tiny/{i}/pick"))).collect();
    let mut tc = train_cfg(6);
    tc.n_origins = 1;
    tc.time_intervals = vec![[0.2, 0.1]];
    let mut tr = Trainer::new(&model_cfg(), tc).unwrap();
    let mut seen = Vec::new();
    tr.run(&data, None, |e| {
        if let TrainEvent::Step { example, .. } = e {
            seen.push(*example);
        }
    })
    .unwrap();
    for epoch in seen.chunks(3) {
        let mut e = epoch.to_vec();
        e.sort_unstable();
        assert_eq!(e, vec![0, 1, 2], "{seen:?}");
    }
}
