//! Camera speed: all nine ceiling cameras at 320 × 240 (docs/BENCHMARK_DESIGN.md §3.4; target < 1 s on
//! 2 cores), plus the fused, cropped cloud of a whole scene and the six grasp cameras.
//!
//! `cargo bench -p edf-sim --bench cameras`

use criterion::{Criterion, criterion_main};
use edf_sim::camera::{CameraRig, RayScene, RenderConfig};
use edf_sim::demo::DemoConfig;
use edf_sim::gripper::Gripper;
use edf_sim::observe::grasp_cloud;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use std::hint::black_box;

fn cameras(c: &mut Criterion) {
    let mut g = c.benchmark_group("cameras");
    g.sample_size(10);
    for task in Task::ALL {
        let id = EpisodeId::try_new(task, Scenario::Combined, Split::Eval, 0).unwrap();
        let scene = Scene::build(&EpisodeSpec::generate(id).unwrap());
        let cfg = RenderConfig::default();
        let rig = CameraRig::ceiling(cfg.width, cfg.height);
        let rs = RayScene::new(&scene.world_render_parts(&[])).unwrap();
        g.bench_function(format!("nine_ceiling_320x240/{task}"), |b| {
            b.iter(|| black_box(rig.render(&rs, &cfg)))
        });
        g.bench_function(format!("scene_cloud_320x240/{task}"), |b| {
            b.iter(|| black_box(rig.scene_cloud(&scene, &cfg, &[]).unwrap()))
        });
    }
    let gripper = Gripper::franka();
    let cfg = DemoConfig::default().grasp;
    g.bench_function("six_grasp_320x240/gripper", |b| {
        b.iter(|| black_box(grasp_cloud(&gripper, 0.08, None, &cfg).unwrap()))
    });
    g.finish();
}

#[allow(missing_docs)] // criterion_group! generates an undocumented public function.
mod group {
    criterion::criterion_group!(benches, super::cameras);
}
use group::benches;
criterion_main!(benches);
