//! Presets validate, build, and round-trip through JSON.

use candle_core::{DType, Device};
use edf_equivariant::nn::SeededVarMap;
use edf_model::{EdfModel, ModelConfig, ModelError, Preset, Resolution, Task};

fn all() -> Vec<ModelConfig> {
    let mut v = Vec::new();
    for p in [Preset::Reference, Preset::Cpu] {
        for t in [Task::Pick, Task::Place] {
            for r in [Resolution::Low, Resolution::High] {
                v.push(ModelConfig::preset(p, t, r));
            }
            v.push(ModelConfig::critic_preset(p, t));
        }
    }
    v
}

#[test]
fn presets_validate_and_round_trip_through_json() {
    for c in all() {
        c.validate().unwrap();
        let json = serde_json::to_string(&c).unwrap();
        let back: ModelConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
    }
}

#[test]
fn reference_radii_follow_method_section_4() {
    let c = ModelConfig::preset(Preset::Reference, Task::Pick, Resolution::Low);
    let r = c.encoder.radii();
    for (got, want) in r.iter().zip([3.0, 6.708, 15.0, 33.54]) {
        assert!((got - want).abs() < 1e-2, "{r:?}");
    }
    assert_eq!(c.encoder.irreps_out, "64x0e+32x1e+16x2e");
    assert_eq!(c.encoder.num_heads, 4);
}

#[test]
fn cpu_presets_build() {
    for c in all().into_iter().filter(|c| c.encoder.num_heads == 2) {
        let vars = SeededVarMap::new(0);
        EdfModel::new(&c, vars.var_builder(DType::F32, &Device::Cpu)).unwrap();
    }
}

/// A cloud of `n` seeded points in the cube `centre ± h` (internal units).
fn cloud(n: usize, h: f64, centre: [f64; 3], seed: u64) -> edf_model::Cloud {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let p = (0..n)
        .map(|_| std::array::from_fn(|k| centre[k] + rng.random_range(-h..h)))
        .collect();
    let c = (0..n).map(|_| [0.5; 3]).collect();
    edf_model::Cloud::try_new("cloud", p, c).unwrap()
}

#[test]
fn every_preset_encodes_and_evaluates_poses() {
    // Every layer shape of every preset runs once (the reference's widths reach kernel paths
    // the narrow test configurations do not).
    use edf_lie::Se3;
    use rand::SeedableRng;
    let scene = cloud(400, 20.0, [0.0; 3], 1);
    let grasp = cloud(200, 4.0, [0.0, 0.0, 5.0], 2);
    let poses = [
        Se3::identity(),
        Se3::from_translation([1.0, -2.0, 3.0].into()),
    ];
    for c in all() {
        let vars = SeededVarMap::new(0);
        let m = EdfModel::new(&c, vars.var_builder(DType::F32, &Device::Cpu)).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let enc = m.encode_scene(&scene, &mut rng).unwrap();
        let gr = m.encode_grasp(&grasp, &mut rng).unwrap();
        let out = match c.kind {
            edf_model::ModelKind::Score => m.scores(&enc, &gr, &poses, 0.1).unwrap(),
            edf_model::ModelKind::Critic { .. } => m.energies(&enc, &gr, &poses, 0.03).unwrap(),
        };
        let v = out.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let what = format!("{:?} {:?} {:?}", c.task, c.resolution, c.kind);
        assert!(
            !v.is_empty() && v.iter().all(|x| x.is_finite()),
            "{what}: {v:?}"
        );
    }
}

#[test]
fn point_attentive_configs_validate_round_trip_and_name_bad_fields() {
    let c =
        ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::Low).with_scene_keypoints(0.05);
    c.validate().unwrap();
    assert_eq!(c.field.r_cluster, vec![None]);
    let json = serde_json::to_string(&c).unwrap();
    assert_eq!(serde_json::from_str::<ModelConfig>(&json).unwrap(), c);
    // Without scene keypoints the key is absent, so older checkpoints' configs read unchanged.
    let plain = ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::Low);
    assert!(
        !serde_json::to_string(&plain)
            .unwrap()
            .contains("scene_keypoints")
    );
    let mut two = c.clone();
    two.field.r_cluster = vec![None, None];
    match two.validate() {
        Err(ModelError::Config { field, .. }) => assert_eq!(field, "field.r_cluster"),
        other => panic!("expected a config error, got {other:?}"),
    }
    let mut timed = c;
    timed.scene_keypoints.as_mut().unwrap().field.time = timed.field.time.clone();
    match timed.validate() {
        Err(ModelError::Config { field, .. }) => assert_eq!(field, "scene_keypoints.field.time"),
        other => panic!("expected a config error, got {other:?}"),
    }
}

#[test]
fn a_bad_config_names_its_field() {
    let mut c = ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::Low);
    c.field.r_cluster.pop();
    match c.validate() {
        Err(ModelError::Config { field, .. }) => assert_eq!(field, "field.r_cluster"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn training_presets_have_the_intervals_of_method_section_2_8() {
    use edf_model::TrainConfig;
    let lo = TrainConfig::reference(Resolution::Low, 1, 0);
    assert_eq!(lo.time_intervals, vec![[1.0, 0.15], [0.15, 0.01]]);
    let hi = TrainConfig::reference(Resolution::High, 1, 0);
    assert_eq!(hi.time_intervals, vec![[0.1, 0.03], [0.03, 0.003]]);
    assert_eq!(
        TrainConfig::sim(Resolution::Low, 1, 0).time_intervals[1],
        [0.15, 0.05]
    );
    assert_eq!(TrainConfig::critic(1, 0).time_intervals, vec![[0.03, 0.03]]);
    for c in [lo, hi, TrainConfig::critic(1, 0)] {
        c.validate().unwrap();
        assert_eq!(c.n_origins, 10);
        assert_eq!((c.adam.lr, c.adam.beta2, c.adam.eps), (3e-4, 0.98, 1e-9));
        assert!(c.adam.amsgrad);
    }
}
