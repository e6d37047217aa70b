//! The batched API at the crate's boundaries: preprocessing, the sampler adapter (units), a
//! short Langevin run on the model, and the non-finite guard of training.

mod common;

use candle_core::{DType, Device};
use edf_data::PointCloud;
use edf_equivariant::nn::SeededVarMap;
use edf_lie::{Se3, Twist};
use edf_model::train::{Trainer, TrainingExample};
use edf_model::{
    BoxBounds, Cloud, EdfModel, PreprocessConfig, Resolution, Task, TrainConfig, TrainError,
    preprocess_grasp, preprocess_scene,
};
use edf_sampler::{EnergyField, Piece, Sampler, SamplerConfig, ScoreField, StageSchedule};
use nalgebra::{Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn preprocessing_crops_voxelizes_and_scales() {
    let pts = vec![
        Point3::new(0.001f32, 0.001, 0.001),
        Point3::new(0.004, 0.002, 0.003),
        Point3::new(0.5, 0.5, 0.5),
        Point3::new(2.0, 0.0, 0.0),
    ];
    let cols = vec![
        [0.0f32, 0.0, 0.0],
        [1.0, 1.0, 1.0],
        [0.5, 0.5, 0.5],
        [0.2; 3],
    ];
    let cloud = PointCloud::try_new(pts, cols, None).unwrap();
    let cfg = PreprocessConfig {
        scene_crop_m: Some(BoxBounds {
            min: [-1.0; 3],
            max: [1.0; 3],
        }),
        voxel_size_m: Some(0.01),
        unit_per_metre: 100.0,
    };
    let c = preprocess_scene(&cloud, &cfg).unwrap();
    assert_eq!(
        c.len(),
        2,
        "crop drops (2, 0, 0); the first two share a 1 cm voxel"
    );
    let p = c.positions()[0];
    assert!((p[0] - 0.25).abs() < 1e-5 && (p[1] - 0.15).abs() < 1e-5 && (p[2] - 0.2).abs() < 1e-5);
    assert!((c.colors()[0][0] - 0.5).abs() < 1e-6);
    assert!((c.positions()[1][0] - 50.0).abs() < 1e-4);
    let empty = PreprocessConfig {
        scene_crop_m: Some(BoxBounds {
            min: [5.0; 3],
            max: [6.0; 3],
        }),
        ..cfg
    };
    let err = preprocess_scene(&cloud, &empty).unwrap_err().to_string();
    assert!(
        err.contains("scene cloud") && err.contains("none of its 4 points"),
        "{err}"
    );
    let err = preprocess_grasp(&PointCloud::empty(), &cfg)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("grasp cloud") && err.contains("no points"),
        "{err}"
    );
}

#[test]
fn the_model_cloud_refuses_empty_mismatched_and_non_finite_input() {
    let err = |p: Vec<[f64; 3]>, c: Vec<[f64; 3]>| {
        Cloud::try_new("scene cloud", p, c).unwrap_err().to_string()
    };
    let e = err(Vec::new(), Vec::new());
    assert!(e.contains("scene cloud") && e.contains("no points"), "{e}");
    let e = err(vec![[0.0; 3]; 2], vec![[0.5; 3]]);
    assert!(e.contains("1 colours for 2 points"), "{e}");
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let e = err(vec![[0.0; 3], [0.0, bad, 1.0]], vec![[0.5; 3]; 2]);
        assert!(
            e.contains("scene cloud") && e.contains("position of point 1 is not finite"),
            "{e}"
        );
        let e = err(vec![[0.0; 3]; 3], vec![[0.5; 3], [0.5; 3], [bad, 0.5, 0.5]]);
        assert!(e.contains("colour of point 2 is not finite"), "{e}");
    }
    // A filter that keeps nothing is refused the same way, naming the new cloud.
    let c = Cloud::try_new("scene cloud", vec![[0.0; 3]], vec![[0.5; 3]]).unwrap();
    let e = c
        .filtered("cropped cloud", |_| false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cropped cloud") && e.contains("no points"),
        "{e}"
    );
    // A scale that overflows f64 is caught when the scaled cloud is built.
    let cloud =
        PointCloud::try_new(vec![Point3::new(1.0f32, 0.0, 0.0)], vec![[0.5; 3]], None).unwrap();
    let cfg = PreprocessConfig {
        scene_crop_m: None,
        voxel_size_m: None,
        unit_per_metre: f64::MAX,
    };
    preprocess_scene(&cloud, &cfg).unwrap();
    let cfg = PreprocessConfig {
        unit_per_metre: f64::INFINITY,
        ..cfg
    };
    let e = preprocess_scene(&cloud, &cfg).unwrap_err().to_string();
    assert!(e.contains("position of point 0 is not finite"), "{e}");
}

fn model() -> EdfModel {
    let vars = SeededVarMap::new(2);
    EdfModel::new(
        &common::tiny(Task::Pick),
        vars.var_builder(DType::F32, &Device::Cpu),
    )
    .unwrap()
}

#[test]
fn score_field_converts_to_physical_scores_in_metres() {
    let m = model();
    let scene = common::random_cloud(160, 10.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let enc = m.encode_scene(&scene, &mut rng).unwrap();
    let gr = m.encode_grasp(&scene, &mut rng).unwrap();
    let poses_cm: Vec<Se3> = (0..4).map(|_| common::random_pose(&mut rng, 3.0)).collect();
    let t = 0.05;
    let hat = m.score_twists(&enc, &gr, &poses_cm, t).unwrap();
    let mut field = m.score_field(enc, gr);
    assert!((field.kernel().lin_mult() - 0.15).abs() < 1e-12);
    let poses_m: Vec<Se3> = poses_cm
        .iter()
        .map(|g| Se3::new(*g.rotation(), g.translation() / 100.0))
        .collect();
    let mut out = vec![Twist::zero(); 4];
    field.score(&poses_m, t, &mut out).unwrap();
    let (a, l) = (2.5, 0.15);
    for (o, h) in out.iter().zip(&hat) {
        // ŝ = (A√t s_ω, L√t s_ν) with L in metres. The score field evaluates in inference mode
        // (`no_grad`: forward-only kernels, another f32 summation order), so the two agree to
        // f32 round-off.
        let back = Twist::new(o.omega * (a * t.sqrt()), o.nu * (l * t.sqrt()));
        assert!(
            (back.to_rot_first() - h.to_rot_first()).norm()
                < 1e-5 * (1.0 + h.to_rot_first().norm())
        );
    }
}

#[test]
fn the_sampler_runs_on_the_model_and_the_critic_ranks() {
    let m = model();
    let scene = common::random_cloud(160, 10.0, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let enc = m.encode_scene(&scene, &mut rng).unwrap();
    let gr = m.encode_grasp(&scene, &mut rng).unwrap();
    let mut field = m.score_field(enc.clone(), gr.clone());
    let mut config = SamplerConfig::new(vec![StageSchedule::new(
        "low",
        vec![Piece::new(1.0, 0.1, 4, 0.02, 1.0)],
    )]);
    config.initial = edf_sampler::InitialPoses::Fixed {
        pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    };
    let sampler = Sampler::new(config).unwrap();
    let out = sampler
        .sample(&mut [&mut field as &mut dyn ScoreField], 3, &mut rng)
        .unwrap();
    assert_eq!(out.poses.len(), 3);
    assert!(out.poses.iter().all(|g| g.translation().norm().is_finite()));
    let mut critic = m.energy_field(enc, gr, 1.0);
    let mut e = vec![0.0; 3];
    critic.energy(&out.poses, &mut e).unwrap();
    assert!(e.iter().all(|x| x.is_finite() && *x > 0.0));
}

#[test]
fn a_diverging_run_stops_with_the_step_and_keeps_the_last_checkpoint() {
    let scene = common::random_cloud(160, 10.0, 1);
    let ex = TrainingExample {
        name: "diverge".into(),
        grasp: Cloud::try_new("grasp cloud", vec![[0.0, 0.0, 10.0]], vec![[0.5; 3]]).unwrap(),
        scene,
        targets: vec![Se3::from_translation(Vector3::new(0.0, 0.0, -10.0))],
        raw: None,
    };
    let mut tc = TrainConfig::reference(Resolution::Low, 5, 1);
    tc.contact_radius_m = 0.05;
    tc.n_origins = 2;
    tc.adam.lr = 1e30;
    tc.checkpoint_every = 1;
    let dir = std::env::temp_dir().join(format!("edf-model-{}-diverge", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut tr = Trainer::new(&common::tiny(Task::Pick), tc).unwrap();
    let err = tr.run(&[ex], Some(&dir), |_| {}).unwrap_err();
    let TrainError::NonFinite { step, .. } = &err else {
        panic!("expected NonFinite, got {err:?}")
    };
    assert!(err.to_string().contains(&format!("step {step}")));
    let resumed = Trainer::resume(&dir).unwrap();
    assert_eq!(
        resumed.steps_done(),
        *step,
        "the last good checkpoint is the step before"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_demonstration_step_becomes_a_training_example_in_model_units() {
    use edf_data::DemoStep;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    let cloud = |n: usize, off: f32| {
        let p = (0..n)
            .map(|i| Point3::new(0.02 * i as f32 + off, 0.0, 0.0))
            .collect();
        PointCloud::try_new(p, vec![[0.5; 3]; n], None).unwrap()
    };
    let pose = Isometry3::from_parts(
        Translation3::new(0.1, 0.2, 0.3),
        UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
    );
    let step = DemoStep::try_new(cloud(10, 0.0), cloud(3, 0.5), vec![pose]).unwrap();
    let cfg = common::tiny(Task::Place);
    let ex = TrainingExample::from_step("demo/0/place", &step, &cfg).unwrap();
    assert_eq!(ex.name, "demo/0/place");
    assert_eq!(ex.scene.len(), 10);
    assert!((ex.targets[0].translation() - Vector3::new(10.0, 20.0, 30.0)).norm() < 1e-9);
    assert!((ex.grasp.positions()[0][0] - 50.0).abs() < 1e-3);
    // Every demonstrated mode is kept, in order.
    let other = Isometry3::from_parts(
        Translation3::new(-0.1, 0.0, 0.2),
        UnitQuaternion::identity(),
    );
    let two = DemoStep::try_new(cloud(10, 0.0), cloud(3, 0.5), vec![pose, other]).unwrap();
    let ex = TrainingExample::from_step("demo/1/place", &two, &cfg).unwrap();
    assert_eq!(ex.targets.len(), 2);
    assert!((ex.targets[1].translation() - Vector3::new(-10.0, 0.0, 20.0)).norm() < 1e-9);
}

#[test]
fn scale_augmentation_scales_the_raw_clouds_and_the_targets_and_is_seeded() {
    use edf_data::DemoStep;
    use nalgebra::Isometry3;
    // Points 2 cm apart on a line: each keeps a voxel of its own above scale 0.5.
    let cloud = |n: usize| {
        let p = (0..n)
            .map(|i| Point3::new(0.02 * i as f32, 0.01, 0.0))
            .collect();
        PointCloud::try_new(p, vec![[0.5; 3]; n], None).unwrap()
    };
    let pose = Isometry3::translation(0.0, 0.0, 0.001);
    let step = DemoStep::try_new(cloud(40), cloud(6), vec![pose]).unwrap();
    let cfg = common::tiny(Task::Place);
    assert!(
        TrainingExample::from_step("demo/0/place", &step, &cfg)
            .unwrap()
            .raw
            .is_none()
    );
    let ex = TrainingExample::from_step_rescalable("demo/0/place", &step, &cfg).unwrap();
    let same = ex.scaled(1.0, &cfg.preprocess).unwrap();
    assert_eq!(same.scene.positions(), ex.scene.positions());
    assert_eq!(same.grasp.positions(), ex.grasp.positions());
    assert_eq!(same.targets, ex.targets);
    let big = ex.scaled(1.5, &cfg.preprocess).unwrap();
    assert_eq!(big.scene.len(), ex.scene.len());
    for (b, a) in big.scene.positions().iter().zip(ex.scene.positions()) {
        for k in 0..3 {
            assert!(
                (b[k] - 1.5 * a[k]).abs() < 1e-6,
                "{b:?} against 1.5 × {a:?}"
            );
        }
    }
    assert!((big.targets[0].translation() - 1.5 * ex.targets[0].translation()).norm() < 1e-9);
    assert_eq!(big.targets[0].rotation(), ex.targets[0].rotation());
    // Shrunk below the voxel size the points merge: the clouds are filtered again, not scaled
    // after the filter.
    assert!(ex.scaled(0.3, &cfg.preprocess).unwrap().scene.len() < ex.scene.len());

    let loss = |aug: Option<[f64; 2]>, data: &TrainingExample| {
        let mut tc = TrainConfig::reference(Resolution::Low, 1, 7);
        tc.contact_radius_m = 0.05;
        tc.n_origins = 2;
        tc.scale_augment = aug;
        let mut tr = Trainer::new(&cfg, tc).unwrap();
        tr.step(data).map(|l| l.loss)
    };
    let a = loss(Some([0.6, 1.6]), &ex).unwrap();
    assert_eq!(
        a,
        loss(Some([0.6, 1.6]), &ex).unwrap(),
        "seeded by the step"
    );
    assert_ne!(
        a,
        loss(None, &ex).unwrap(),
        "the augmentation changes the step"
    );
    // An example without raw clouds cannot be scaled, and the error says why.
    let bare = TrainingExample { raw: None, ..ex };
    let e = loss(Some([0.6, 1.6]), &bare).unwrap_err().to_string();
    assert!(
        e.contains("scale_augment") && e.contains("demo/0/place"),
        "{e}"
    );
}
