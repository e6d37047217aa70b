//! Model benchmarks: one DSM training step per preset (pick, low-res), and score evaluation for
//! a batch of 20 pick poses and 10 place poses after encoding, on a synthetic 1 cm-voxel scene
//! (a 60 × 60 cm table and a 12 × 12 × 12 cm box, ≈4100 points).
//!
//! `cargo bench -p edf-model --bench model` (set `EDF_BENCH_REFERENCE=1` to include the
//! reference preset, which takes seconds per iteration on a 2-core CPU).

// `criterion_group!` expands to an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;

use candle_core::{DType, Device};
use criterion::{Criterion, criterion_group, criterion_main};
use edf_equivariant::nn::SeededVarMap;
use edf_lie::{Se3, So3};
use edf_model::train::{Trainer, TrainingExample};
use edf_model::{EdfModel, ModelConfig, Preset, Resolution, Task, TrainConfig};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[path = "../examples/common/mod.rs"]
mod common;

fn poses(n: usize) -> Vec<Se3> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    (0..n)
        .map(|_| {
            let t = Vector3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                20.0,
            );
            Se3::new(So3::sample_uniform(&mut rng), t)
        })
        .collect()
}

fn presets() -> Vec<(&'static str, Preset)> {
    let mut v = vec![("cpu", Preset::Cpu)];
    if std::env::var("EDF_BENCH_REFERENCE").is_ok_and(|s| s == "1") {
        v.push(("reference", Preset::Reference));
    }
    v
}

fn bench(c: &mut Criterion) {
    let scene = common::scene();
    let grasp = common::grasp();
    let mut g = c.benchmark_group("model");
    g.sample_size(10);
    for (name, preset) in presets() {
        for (task, n) in [(Task::Pick, 20), (Task::Place, 10)] {
            let cfg = ModelConfig::preset(preset, task, Resolution::Low);
            let vars = SeededVarMap::new(0);
            let m = EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu)).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let es = m.encode_scene(&scene, &mut rng).unwrap();
            let eg = m.encode_grasp(&grasp, &mut rng).unwrap();
            let ps = poses(n);
            g.bench_function(format!("score/{name}/{task:?}/{n}_poses"), |b| {
                b.iter(|| black_box(m.scores(&es, &eg, &ps, 0.1).unwrap()))
            });
            g.bench_function(format!("encode_scene/{name}/{task:?}"), |b| {
                b.iter(|| black_box(m.encode_scene(&scene, &mut rng).unwrap()))
            });
        }
        for task in [Task::Pick, Task::Place] {
            let cfg = ModelConfig::preset(preset, task, Resolution::Low);
            let mut tc = TrainConfig::reference(Resolution::Low, u64::MAX, 0);
            tc.contact_radius_m = 0.05;
            if preset == Preset::Cpu {
                // As `edf train`: the cpu preset trains without dropout.
                (tc.alpha_drop, tc.proj_drop) = (0.0, 0.0);
            }
            let mut tr = Trainer::new(&cfg, tc).unwrap();
            let ex = TrainingExample {
                name: "bench".into(),
                scene: scene.clone(),
                grasp: grasp.clone(),
                targets: vec![Se3::new(
                    So3::exp(&Vector3::new(std::f64::consts::PI, 0.0, 0.0)),
                    Vector3::new(0.0, 0.0, 22.0),
                )],
                raw: None,
            };
            g.bench_function(format!("train_step/{name}/{task:?}"), |b| {
                b.iter(|| black_box(tr.step(&ex).unwrap()))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
