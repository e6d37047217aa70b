//! Bi-equivariance of the score model (Proposition 5, Supp. Eq. 71) on randomly initialised
//! models in f32: moving the scene and the pose together leaves the score unchanged (left), and
//! moving the grasp side by Δg maps the score like a body wrench (right).

mod common;

use candle_core::{DType, Device};
use edf_equivariant::nn::SeededVarMap;
use edf_lie::{Se3, Twist};
use edf_model::{EdfModel, OrbitalLever, Task};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn rel_err(a: &[Twist], b: &[Twist]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        num += (x.to_rot_first() - y.to_rot_first()).norm_squared();
        den += y.to_rot_first().norm_squared();
    }
    (num / den).sqrt()
}

fn model(task: Task, lever: OrbitalLever, seed: u64) -> EdfModel {
    let mut cfg = common::tiny(task);
    cfg.head.lever = lever;
    let vars = SeededVarMap::new(seed);
    EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu)).unwrap()
}

/// A tiny model after three DSM steps on a synthetic demonstration.
fn trained(task: Task) -> edf_model::Trainer {
    let mut tc = edf_model::TrainConfig::reference(edf_model::Resolution::Low, 3, 8);
    tc.n_origins = 3;
    tc.contact_radius_m = 0.05;
    tc.adam.lr = 3e-3;
    let ex = edf_model::TrainingExample {
        name: "brief".into(),
        scene: common::random_cloud(160, 10.0, 1),
        grasp: common::random_cloud(120, 6.0, 2),
        targets: vec![Se3::identity()],
        raw: None,
    };
    let mut tr = edf_model::Trainer::new(&common::tiny(task), tc).unwrap();
    tr.run(&[ex], None, |_| {}).unwrap();
    tr
}

fn physical(m: &EdfModel, s: &[Twist], t: f64) -> Vec<Twist> {
    s.iter()
        .map(|x| m.kernel().to_physical(t, x).unwrap())
        .collect()
}

fn check_left(task: Task) {
    check_left_on(&model(task, OrbitalLever::AngMultOverLinMult, 3), task);
}

fn check_left_on(m: &EdfModel, task: Task) {
    let scene = common::random_cloud(160, 10.0, 1);
    let grasp = common::random_cloud(120, 6.0, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let poses: Vec<Se3> = (0..5).map(|_| common::random_pose(&mut rng, 3.0)).collect();
    let dg = common::random_pose(&mut rng, 20.0);
    let t = 0.3;
    let enc = m
        .encode_scene(&scene, &mut ChaCha8Rng::seed_from_u64(5))
        .unwrap();
    let gr = m
        .encode_grasp(&grasp, &mut ChaCha8Rng::seed_from_u64(6))
        .unwrap();
    let s = m.score_twists(&enc, &gr, &poses, t).unwrap();
    let enc2 = m
        .encode_scene(&scene.transformed(&dg), &mut ChaCha8Rng::seed_from_u64(5))
        .unwrap();
    let moved: Vec<Se3> = poses.iter().map(|g| &dg * g).collect();
    let s2 = m.score_twists(&enc2, &gr, &moved, t).unwrap();
    let e = rel_err(&s2, &s);
    eprintln!("{task:?}: left relative error {e:.2e}");
    assert!(
        s.iter().all(|x| x.to_rot_first().norm() > 1e-6),
        "degenerate score {s:?}"
    );
    assert!(e < 1e-3, "{task:?}: left relative error {e}");
}

fn right_error(task: Task, through_encoder: bool, lever: OrbitalLever) -> f64 {
    right_error_on(&model(task, lever, 4), through_encoder)
}

fn right_error_on(m: &EdfModel, through_encoder: bool) -> f64 {
    let scene = common::random_cloud(160, 10.0, 1);
    let grasp = common::random_cloud(120, 6.0, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let poses: Vec<Se3> = (0..5).map(|_| common::random_pose(&mut rng, 3.0)).collect();
    let dg = common::random_pose(&mut rng, 4.0);
    let t = 0.2;
    let enc = m
        .encode_scene(&scene, &mut ChaCha8Rng::seed_from_u64(5))
        .unwrap();
    let gr = m
        .encode_grasp(&grasp, &mut ChaCha8Rng::seed_from_u64(6))
        .unwrap();
    let gr2 = if through_encoder {
        m.encode_grasp(&grasp.transformed(&dg), &mut ChaCha8Rng::seed_from_u64(6))
            .unwrap()
    } else {
        gr.transformed(&dg).unwrap()
    };
    let s = physical(m, &m.score_twists(&enc, &gr, &poses, t).unwrap(), t);
    let moved: Vec<Se3> = poses.iter().map(|g| g * &dg.inverse()).collect();
    let s2 = physical(m, &m.score_twists(&enc, &gr2, &moved, t).unwrap(), t);
    let r = dg.rotation();
    let expect: Vec<Twist> = s
        .iter()
        .map(|x| {
            let nu = r.rotate(&x.nu);
            Twist::new(r.rotate(&x.omega) + dg.translation().cross(&nu), nu)
        })
        .collect();
    rel_err(&s2, &expect)
}

fn check_right(task: Task, through_encoder: bool) {
    let e = right_error(task, through_encoder, OrbitalLever::AngMultOverLinMult);
    eprintln!("{task:?}: right relative error {e:.2e}");
    assert!(e < 1e-3, "{task:?}: right relative error {e}");
}

#[test]
fn pick_score_is_left_invariant() {
    check_left(Task::Pick);
}

#[test]
fn place_score_is_left_invariant() {
    check_left(Task::Place);
}

#[test]
fn pick_score_transforms_as_a_body_wrench_under_query_motion() {
    check_right(Task::Pick, false);
}

#[test]
fn place_score_transforms_as_a_body_wrench_under_grasp_cloud_motion() {
    check_right(Task::Place, true);
}

#[test]
fn reference_lever_breaks_the_physical_right_law_when_a_is_not_one() {
    // With the reference's q/L lever and A = 2.5 the orbital term is off by 1/A (§11 item 2), so
    // the exact law fails for a translated grasp side; this shows the test above can fail and
    // guards the default lever.
    assert!(right_error(Task::Pick, false, OrbitalLever::Reference) > 1e-2);
}

#[test]
fn queries_out_of_every_radius_get_the_zero_message_field() {
    // All scales finite: poses far from the scene see no source point at all; the field is then
    // the block's response to zero messages, identical for every such pose.
    let mut cfg = common::tiny(Task::Pick);
    cfg.field.r_cluster = vec![Some(3.0), Some(5.0)];
    let vars = SeededVarMap::new(1);
    let m = EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu)).unwrap();
    let scene = common::random_cloud(100, 5.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let enc = m.encode_scene(&scene, &mut rng).unwrap();
    let gr = m.encode_grasp(&scene, &mut rng).unwrap();
    let far = |x: f64| Se3::from_translation(nalgebra::Vector3::new(x, 500.0, 0.0));
    let s = m
        .score_twists(&enc, &gr, &[far(0.0), far(100.0)], 0.1)
        .unwrap();
    assert!(
        s.iter()
            .all(|x| x.to_rot_first().iter().all(|v| v.is_finite()))
    );
    assert!((s[0].nu - s[1].nu).norm() < 1e-5 * (1.0 + s[0].nu.norm()));
}

#[test]
fn bi_equivariance_holds_after_brief_training() {
    for (task, through_encoder) in [(Task::Pick, false), (Task::Place, true)] {
        let tr = trained(task);
        check_left_on(tr.model(), task);
        let e = right_error_on(tr.model(), through_encoder);
        assert!(e < 1e-3, "{task:?} trained: right relative error {e}");
    }
}

/// A tiny `PointAttentiveScoreModel` (scene keypoints, one global field scale).
fn point_attentive(task: Task, seed: u64) -> EdfModel {
    let cfg = common::tiny(task).with_scene_keypoints(0.25);
    let vars = SeededVarMap::new(seed);
    EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu)).unwrap()
}

#[test]
fn point_attentive_scores_are_bi_equivariant() {
    for task in [Task::Pick, Task::Place] {
        let m = point_attentive(task, 3);
        let scene = common::random_cloud(160, 10.0, 1);
        let enc = m
            .encode_scene(&scene, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        // 160 points at ratio 0.25: one scale of 40 keypoints, each with a weight in (0, 1).
        assert_eq!(enc.counts(), vec![40]);
        check_left_on(&m, task);
        let through_encoder = task == Task::Place;
        let e = right_error_on(&point_attentive(task, 4), through_encoder);
        eprintln!("{task:?} point-attentive: right relative error {e:.2e}");
        assert!(
            e < 1e-3,
            "{task:?} point-attentive: right relative error {e}"
        );
    }
}

#[test]
fn point_attentive_keypoint_weights_scale_the_attention() {
    // Setting every keypoint weight's logit bias far negative (weights → 0) must change the
    // scores: the weights enter after the softmax, so they are not normalized away.
    let m = point_attentive(Task::Pick, 3);
    let scene = common::random_cloud(160, 10.0, 1);
    let gr = m
        .encode_grasp(&scene, &mut ChaCha8Rng::seed_from_u64(6))
        .unwrap();
    let poses = [Se3::identity()];
    let score = |m: &EdfModel| {
        let enc = m
            .encode_scene(&scene, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        m.score_twists(&enc, &gr, &poses, 0.3).unwrap()[0].to_rot_first()
    };
    let before = score(&m);
    let cfg = common::tiny(Task::Pick).with_scene_keypoints(0.25);
    let vars = SeededVarMap::new(3);
    let m2 = EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu)).unwrap();
    {
        let data = vars.varmap.data().lock().unwrap();
        let bias = data
            .iter()
            .find(|(k, _)| k.starts_with("scene.keypoints.w_post.2") && k.ends_with("bias"))
            .map(|(_, v)| v.clone())
            .expect("keypoint weight bias");
        bias.set(&(bias.as_tensor().ones_like().unwrap() * -30.0).unwrap())
            .unwrap();
    }
    let after = score(&m2);
    assert!(
        (before - after).norm() > 1e-3 * before.norm(),
        "{before:?} vs {after:?}"
    );
}
