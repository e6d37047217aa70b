//! Times repeated score calls of one `cpu`-preset model after encoding (the sampler's inner loop)
//! on the synthetic 1 cm-voxel scene of `sample_timing` (a 60 × 60 cm table and a 12 cm box), for
//! a fixed seeded batch of poses whose query points lie 2–10 cm above the table, and prints the
//! median per call and the scores' checksum (to compare builds). Small enough to run under
//! `valgrind --tool=callgrind`.
//!
//! Calls run in inference mode (`edf_equivariant::nn::no_grad`), as the sampler's
//! `ModelScoreField` does; a fourth argument `grad` runs them with autodiff tracking instead.
//!
//! `EDF_PLACE_FPS=<ratio>` replaces the place preset's FPS ratio of the query points (a what-if
//! for the preset's cost, not the preset).
//!
//! `cargo run --profile bench -p edf-model --example score_calls -- <pick|place> <low|high> [calls] [grad]`

use std::time::Instant;

use candle_core::{DType, Device};
use edf_equivariant::nn::{SeededVarMap, no_grad};
use edf_model::{EdfModel, ModelConfig, Preset, QueryConfig, Resolution, Task};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

mod common;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (task, n) = match args.first().map(String::as_str) {
        Some("place") => (Task::Place, 10),
        _ => (Task::Pick, 20),
    };
    let res = match args.get(1).map(String::as_str) {
        Some("high") => Resolution::High,
        _ => Resolution::Low,
    };
    let calls: usize = args
        .get(2)
        .map_or(50, |s| s.parse().expect("calls: a count"));
    let grad = args.get(3).is_some_and(|s| s == "grad");
    let mut cfg = ModelConfig::preset(Preset::Cpu, task, res);
    if let (Ok(r), QueryConfig::Grasp { fps_ratio, .. }) =
        (std::env::var("EDF_PLACE_FPS"), &mut cfg.query)
    {
        *fps_ratio = r.parse().expect("EDF_PLACE_FPS: a ratio");
    }
    let vars = SeededVarMap::new(0);
    let model =
        EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu)).expect("preset builds");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let es = model
        .encode_scene(&common::scene(), &mut rng)
        .expect("encode scene");
    let eg = model
        .encode_grasp(&common::grasp(), &mut rng)
        .expect("encode grasp");
    let poses = common::poses_above_table(n, &mut rng);
    let mut times = Vec::with_capacity(calls);
    let mut checksum = 0.0;
    for k in 0..calls {
        let t = 0.05 + 0.9 * (k % 10) as f64 / 10.0;
        let start = Instant::now();
        let call = || model.score_twists(&es, &eg, &poses, t);
        let s = if grad { call() } else { no_grad(call) }.expect("score call");
        times.push(start.elapsed().as_secs_f64());
        checksum += s
            .iter()
            .map(|x| x.to_rot_first().iter().sum::<f64>())
            .sum::<f64>();
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{task:?} {res:?} ×{n} poses{}: median {:.3} ms per call over {calls} calls \
         (min {:.3} ms); checksum {checksum:.9e}",
        if grad { " (autodiff tracking)" } else { "" },
        1e3 * times[calls / 2],
        1e3 * times[0]
    );
}
