//! Evaluator timings: one scripted pick-and-place step per task, executed in rapier on one
//! thread (the calibration runs many of these in parallel with rayon).

use criterion::{Criterion, criterion_main};
use edf_sim::demo::{DemoNoise, script_step};
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("eval");
    g.sample_size(10);
    for task in Task::ALL {
        let spec = EpisodeSpec::generate(
            EpisodeId::try_new(task, Scenario::Default, Split::Eval, 0).unwrap(),
        )
        .unwrap();
        let scene = Scene::build(&spec);
        let ev = Evaluator::new(task, EvalParams::default());
        let mut rng = spec.id.oracle_rng();
        let s = script_step(
            &spec,
            &scene,
            0,
            ev.gripper(),
            &DemoNoise::default(),
            &mut rng,
        )
        .unwrap();
        g.bench_function(format!("pick_place_step/{task}"), |b| {
            b.iter(|| {
                black_box(
                    ev.evaluate_step(&spec, &scene, 0, &s.pick_tcp, &s.place_tcp, None)
                        .unwrap(),
                )
            })
        });
    }
    g.finish();
}

#[allow(missing_docs)] // criterion_group! generates an undocumented public function.
mod group {
    criterion::criterion_group!(benches, super::bench);
}
use group::benches;
criterion_main!(benches);
