//! The pipeline bench: the training-step time of the six models of a task and the
//! score-call time of the four score models after encoding, on the synthetic scene of
//! `examples/common` (a 60 × 60 cm table at 1 cm spacing plus a 12 cm box, 4176 points; a two-finger
//! grasp cloud holding an 8 cm cube, 312 points), in the `edf` binary's process setup: mimalloc
//! with purging off and candle's barrier spin limit at 50.
//!
//! ```sh
//! RAYON_NUM_THREADS=1 cargo run --release -p edf-model --example bench -- [cpu|reference] [steps] [calls]
//! ```
//!
//! Per model it prints the median wall time and the median CPU time (all threads of the process,
//! from `/proc/self/task/*/schedstat`) of DSM steps 2 to `steps` (the first warms the allocator up), the peak RSS so far and the first
//! step's loss (a fixed seed: equal losses across builds mean equal training numbers). Then, for
//! each score model, the median CPU time of `calls` score calls (20 pick poses, 10 place poses, at
//! fixed poses 10 cm above the table, inference mode), with a checksum of the scores, and the
//! stage time the default sampler would spend in them: 1000 steps per stage (500 low-res + 500
//! high-res calls, the `Simulation` schedule of `edf eval`), as an estimate.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use candle_core::{DType, Device};
use edf_equivariant::nn::{SeededVarMap, no_grad};
use edf_lie::{Se3, So3};
use edf_model::train::{Trainer, TrainingExample};
use edf_model::{EdfModel, ModelConfig, Preset, Resolution, Task, TrainConfig};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

mod common;

/// CPU time of every thread of this process so far, in seconds.
fn cpu_seconds() -> f64 {
    let mut ns = 0u64;
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for t in dir.flatten() {
            if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
                ns += s
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse::<u64>().ok())
                    .unwrap_or(0);
            }
        }
    }
    ns as f64 * 1e-9
}

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let line = s.lines().find(|l| l.starts_with("VmHWM:"))?.to_owned();
            line.split_whitespace().nth(1)?.parse::<f64>().ok()
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (as the `edf` binary sets it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // SAFETY: a plain integer allocator option, and the environment before any other thread.
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
        if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
            std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "50");
        }
    }
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset = match args.first().map(String::as_str) {
        Some("reference") => Preset::Reference,
        _ => Preset::Cpu,
    };
    let steps: usize = args
        .get(1)
        .map_or(5, |s| s.parse().expect("steps: a count"))
        .max(2);
    let calls: usize = args
        .get(2)
        .map_or(20, |s| s.parse().expect("calls: a count"));
    let only = std::env::var("EDF_BENCH_ONLY").ok();
    let scene = common::scene();
    let grasp = common::grasp();
    let target = Se3::new(
        So3::exp(&Vector3::new(std::f64::consts::PI, 0.0, 0.0)),
        Vector3::new(0.0, 0.0, 22.0),
    );
    let ex = TrainingExample {
        name: "synthetic".into(),
        scene: scene.clone(),
        grasp: grasp.clone(),
        targets: vec![target],
        raw: None,
    };
    println!(
        "{preset:?} preset, {} scene points, {} grasp points; RAYON_NUM_THREADS={}",
        scene.len(),
        grasp.len(),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into())
    );
    let models = [
        ("pick-low", Task::Pick, Some(Resolution::Low)),
        ("pick-high", Task::Pick, Some(Resolution::High)),
        ("pick-critic", Task::Pick, None),
        ("place-low", Task::Place, Some(Resolution::Low)),
        ("place-high", Task::Place, Some(Resolution::High)),
        ("place-critic", Task::Place, None),
    ];
    for (name, task, res) in models {
        if only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let (cfg, mut tc) = match res {
            Some(r) => (
                ModelConfig::preset(preset, task, r),
                TrainConfig::reference(r, steps as u64, 0),
            ),
            None => (
                ModelConfig::critic_preset(preset, task),
                TrainConfig::critic(steps as u64, 0),
            ),
        };
        tc.contact_radius_m = 0.05;
        if preset == Preset::Cpu {
            (tc.alpha_drop, tc.proj_drop) = (0.0, 0.0);
        }
        let mut tr = Trainer::new(&cfg, tc)?;
        let (mut wall, mut cpu) = (Vec::new(), Vec::new());
        let mut first = f64::NAN;
        for k in 0..steps {
            let (t0, c0) = (Instant::now(), cpu_seconds());
            let l = tr.step(&ex)?;
            // The first step faults the process's memory in: not counted (the pipeline runs
            // thousands of steps).
            if k == 0 {
                first = l.loss;
            } else {
                wall.push(t0.elapsed().as_secs_f64());
                cpu.push(cpu_seconds() - c0);
            }
        }
        println!(
            "train {name:>12}: median step {:.3} s wall, {:.3} s CPU over steps 2..={steps}; \
             peak RSS {:.0} MiB; first loss {first:.6}",
            median(&mut wall),
            median(&mut cpu),
            peak_rss_mib()
        );
    }
    if calls == 0 {
        return Ok(());
    }
    for (task, n) in [(Task::Pick, 20), (Task::Place, 10)] {
        let mut stage = 0.0;
        for (res, share) in [(Resolution::Low, 500.0), (Resolution::High, 500.0)] {
            let name = format!("{task:?}-{res:?}").to_lowercase();
            if only.as_deref().is_some_and(|o| !name.contains(o)) {
                continue;
            }
            let cfg = ModelConfig::preset(preset, task, res);
            let vars = SeededVarMap::new(0);
            // `EDF_BENCH_F64=1`: the score calls in f64 (to tell rounding from real differences
            // when comparing builds).
            let dt = if std::env::var_os("EDF_BENCH_F64").is_some() {
                DType::F64
            } else {
                DType::F32
            };
            let model = EdfModel::new(&cfg, vars.var_builder(dt, &Device::Cpu))?;
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let c0 = cpu_seconds();
            let es = no_grad(|| model.encode_scene(&scene, &mut rng))?;
            let eg = no_grad(|| model.encode_grasp(&grasp, &mut rng))?;
            let enc = cpu_seconds() - c0;
            let poses = common::poses_above_table(n, &mut rng);
            let mut times = Vec::with_capacity(calls);
            let mut checksum = 0.0;
            for k in 0..calls {
                let t = 0.05 + 0.9 * (k % 10) as f64 / 10.0;
                let c0 = cpu_seconds();
                let s = no_grad(|| model.score_twists(&es, &eg, &poses, t))?;
                times.push(cpu_seconds() - c0);
                checksum += s
                    .iter()
                    .map(|x| x.to_rot_first().iter().sum::<f64>())
                    .sum::<f64>();
            }
            let per = median(&mut times);
            stage += share * per;
            println!(
                "score {name:>12} ×{n}: median {:.2} ms CPU per call over {calls} calls; \
                 encoding {enc:.3} s CPU; checksum {checksum:.12e}",
                1e3 * per
            );
        }
        println!(
            "stage {task:?}: about {stage:.2} s CPU in score calls for 1000 steps \
             (500 low-res + 500 high-res calls)"
        );
    }
    Ok(())
}
