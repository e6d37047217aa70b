//! End-to-end sampling time with the model (issue 8's speed target): encodes a synthetic 1 cm-voxel
//! scene (a 60 × 60 cm table and a 12 cm box, 4176 points) and grasp cloud once per model, then
//! runs the annealed-Langevin cascade of a reference schedule preset (low-res model, then
//! high-res model) for 20 pick poses and 10 place poses, and reports the sampling time, the time
//! inside the score calls and the sampler's overhead share. Weights are randomly initialised
//! (seeded): the timing, not the poses, is the point.
//!
//! `cargo run --profile bench -p edf-model --example sample_timing -- [real_server|simulation|...] [runs]`
//!
//! Candle's CPU thread count follows `RAYON_NUM_THREADS` (default: all cores).

use std::time::Instant;

use candle_core::{DType, Device};
use edf_equivariant::nn::SeededVarMap;
use edf_model::{EdfModel, ModelConfig, Preset, Resolution, Task};
use edf_sampler::{Sampler, SamplerConfig, SchedulePreset, ScoreField};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

mod common;

fn parse_preset(s: &str) -> SchedulePreset {
    match s {
        "real_server" => SchedulePreset::RealServer,
        "real_mug" => SchedulePreset::RealMugNotebook,
        "real_bowl" => SchedulePreset::RealBowlNotebook,
        "real_bottle" => SchedulePreset::RealBottleNotebook,
        "simulation" => SchedulePreset::Simulation,
        other => {
            eprintln!(
                "unknown schedule preset {other:?} (expected real_server, real_mug, real_bowl, \
                 real_bottle or simulation)"
            );
            std::process::exit(2);
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset = parse_preset(args.first().map_or("real_server", String::as_str));
    let runs: usize = args.get(1).map_or(3, |s| s.parse().expect("runs: a count"));
    let scene = common::scene();
    let grasp = common::grasp();
    let sampler = Sampler::new(SamplerConfig::preset(preset)).expect("preset validates");
    println!(
        "schedule {preset:?}: {} steps; threads: RAYON_NUM_THREADS={}",
        sampler.config().total_steps(),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset".into())
    );
    for (task, n) in [(Task::Pick, 20), (Task::Place, 10)] {
        let mut models = Vec::new();
        for (seed, res) in [(0, Resolution::Low), (1, Resolution::High)] {
            let cfg = ModelConfig::preset(Preset::Cpu, task, res);
            let vars = SeededVarMap::new(seed);
            let m = EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu))
                .expect("preset builds");
            models.push(m);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let enc = Instant::now();
        let encoded: Vec<_> = models
            .iter()
            .map(|m| {
                let es = m.encode_scene(&scene, &mut rng).expect("encode scene");
                let eg = m.encode_grasp(&grasp, &mut rng).expect("encode grasp");
                (es, eg)
            })
            .collect();
        let enc = enc.elapsed();
        let mut fields: Vec<_> = models
            .iter()
            .zip(encoded)
            .map(|(m, (es, eg))| m.score_field(es, eg))
            .collect();
        let mut totals = Vec::new();
        for run in 0..runs {
            let mut refs: Vec<&mut dyn ScoreField> = fields
                .iter_mut()
                .map(|f| f as &mut dyn ScoreField)
                .collect();
            let out = sampler
                .sample(&mut refs, n, &mut rng)
                .expect("sampling runs");
            let st = out.stats;
            println!(
                "{task:?} ×{n}, run {run}: total {:.2} s, in score calls {:.2} s \
                 ({:.2} ms per call over {} steps), sampler overhead {:.2} %",
                st.total_time.as_secs_f64(),
                st.score_time.as_secs_f64(),
                1e3 * st.score_time.as_secs_f64() / st.steps.max(1) as f64,
                st.steps,
                100.0 * st.overhead_share()
            );
            totals.push(st.total_time.as_secs_f64());
        }
        totals.sort_by(f64::total_cmp);
        println!(
            "{task:?} ×{n}: median total {:.2} s over {runs} runs (encoding both models: {:.2} s, \
             not included)",
            totals[totals.len() / 2],
            enc.as_secs_f64()
        );
    }
}
