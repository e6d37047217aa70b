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

#[test]
fn a_widened_preset_multiplies_every_width_and_keeps_the_rest() {
    for (t, r) in [
        (Task::Place, Resolution::Low),
        (Task::Place, Resolution::High),
    ] {
        let base = ModelConfig::preset(Preset::Cpu, t, r);
        assert_eq!(ModelConfig::preset_widened(Preset::Cpu, t, r, 1), base);
        let w = ModelConfig::preset_widened(Preset::Cpu, t, r, 2);
        w.validate().unwrap();
        assert_eq!(w.field.irreps_out, "32x0e+16x1e+8x2e");
        assert_eq!(w.encoder.irreps_emb[0], "16x0e+8x1e+4x2e");
        assert_eq!(w.encoder.fc_neurons[0], vec![32, 16, 16]);
        assert_eq!(w.field.fc_hidden, vec![64, 32]);
        assert_eq!(w.field.length_emb_dim, 2 * base.field.length_emb_dim);
        assert_eq!(w.head.n_vectors, 2 * base.head.n_vectors);
        // Heads, scales, radii and the query points are the preset's.
        assert_eq!(w.encoder.num_heads, base.encoder.num_heads);
        assert_eq!(w.encoder.radius, base.encoder.radius);
        assert_eq!(w.field.r_cluster, base.field.r_cluster);
        let vars = SeededVarMap::new(0);
        EdfModel::new(&w, vars.var_builder(DType::F32, &Device::Cpu)).unwrap();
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

#[test]
fn the_learning_rate_schedule_warms_up_then_decays_on_a_half_cosine() {
    use edf_model::{LrSchedule, TrainConfig};
    assert_eq!(LrSchedule::Constant.factor(0, 10), 1.0);
    assert_eq!(LrSchedule::Constant.factor(9, 10), 1.0);
    let s = LrSchedule::WarmupCosine {
        warmup: 4,
        final_ratio: 0.1,
    };
    let f: Vec<f64> = (0..15).map(|k| s.factor(k, 15)).collect();
    // Linear warm-up 1/5 … 4/5, the full rate at step 4, the final ratio at the last step.
    for (k, want) in [(0, 0.2), (1, 0.4), (3, 0.8), (4, 1.0), (14, 0.1)] {
        assert!(
            (f[k] - want).abs() < 1e-12,
            "step {k}: {} (want {want})",
            f[k]
        );
    }
    // Half way through the decay: the mean of the full and the final rate.
    assert!(
        (s.factor(9, 15) - 0.55).abs() < 1e-12,
        "{}",
        s.factor(9, 15)
    );
    assert!(f[4..].windows(2).all(|w| w[1] < w[0]), "decays: {f:?}");
    // Older manifests read as constant; a ratio above 1 is refused, naming the field.
    let mut c = TrainConfig::sim(Resolution::High, 15, 0);
    assert_eq!(c.lr_schedule, LrSchedule::Constant);
    let mut json = serde_json::to_value(&c).unwrap();
    json.as_object_mut().unwrap().remove("lr_schedule");
    json.as_object_mut().unwrap().remove("time_sampling");
    let back: TrainConfig = serde_json::from_value(json).unwrap();
    assert_eq!(back, c);
    c.lr_schedule = LrSchedule::WarmupCosine {
        warmup: 1,
        final_ratio: 1.5,
    };
    let err = c.validate().unwrap_err().to_string();
    assert!(err.contains("lr_schedule.final_ratio"), "{err}");
}

#[test]
fn log_uniform_times_fill_the_small_end_of_an_interval() {
    use edf_model::TimeSampling;
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let n = 20_000;
    let below = |s: TimeSampling, rng: &mut rand_chacha::ChaCha8Rng| {
        (0..n)
            .map(|_| s.draw(0.03, 0.003, rng))
            .inspect(|t| assert!((0.003..=0.03).contains(t), "{t}"))
            .filter(|t| *t < 0.03f64.sqrt() * 0.003f64.sqrt())
            .count() as f64
            / n as f64
    };
    // Below the geometric mean: half of the log-uniform draws, a fifth or so of the uniform.
    let log = below(TimeSampling::LogUniform, &mut rng);
    let uni = below(TimeSampling::Uniform, &mut rng);
    assert!((log - 0.5).abs() < 0.02, "{log}");
    assert!((uni - (0.0095 - 0.003) / 0.027).abs() < 0.02, "{uni}");
    assert_eq!(TimeSampling::LogUniform.draw(0.03, 0.03, &mut rng), 0.03);
}
