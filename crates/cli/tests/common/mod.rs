//! Set-up shared by the CLI integration tests (each test binary uses part of it).
#![allow(dead_code)]

use std::path::Path;

use edf_cli::eval::EvalArgs;
use edf_cli::run::{ModelId, PresetName, RunDir, RunInfo};
use edf_model::Trainer;
use edf_sim::spec::Task;

/// A mug-on-hanger run of one demonstration, one step per model and 64 × 48 cameras, at the
/// reference's learning rate and origins.
pub fn tiny_info() -> RunInfo {
    RunInfo {
        task: Task::MugOnHanger,
        preset: PresetName::Cpu,
        seed: 0,
        demos: 1,
        score_steps: 1,
        place_steps: None,
        place_width: None,
        place_scale_augment: None,
        ema: None,
        critic_steps: 1,
        camera: [64, 48],
        lr: edf_cli::run::reference_lr(),
        origins: edf_cli::run::reference_origins(),
        place_origins: None,
        model: Default::default(),
        segmentation: None,
    }
}

/// A [`tiny_info`] run of six untrained models (no step taken): enough for `edf eval` to load
/// them.
pub fn tiny_run(root: &Path) -> RunDir {
    tiny_run_of(root, Task::MugOnHanger)
}

/// [`tiny_run`] of `task`.
pub fn tiny_run_of(root: &Path, task: Task) -> RunDir {
    let run = RunDir::new(root);
    let info = RunInfo {
        task,
        ..tiny_info()
    };
    run.write_info(&info).unwrap();
    for id in ModelId::all() {
        let (m, t) = edf_cli::train::model_configs(&info, id, 0);
        Trainer::new(&m, t)
            .unwrap()
            .save_checkpoint(&run.model_dir(id))
            .unwrap();
    }
    run
}

/// The keys of `report.json` (and `table.json`) that hold wall-clock times.
pub const TIMING: [&str; 9] = [
    "sampling_s",
    "simulation_s",
    "total_s",
    "encode_s",
    "sample_s",
    "rank_s",
    "sampling_s_mean",
    "simulation_s_mean",
    "total_s_mean",
];

/// `v` without its [`TIMING`] keys; returns how many it removed.
pub fn untimed(v: &mut serde_json::Value) -> usize {
    use serde_json::Value;
    match v {
        Value::Object(m) => {
            let mut n = TIMING.iter().filter(|k| m.remove(**k).is_some()).count();
            for x in m.values_mut() {
                n += untimed(x);
            }
            n
        }
        Value::Array(a) => a.iter_mut().map(untimed).sum(),
        _ => 0,
    }
}

/// `edf eval` of `run` into `out` at test size: one episode, three pick and three place
/// samples (one dropped at each end of the ranking), two Langevin steps per schedule piece, no
/// progress bar.
pub fn quick_eval(run: &Path, out: &Path) -> EvalArgs {
    EvalArgs {
        run: Some(run.to_owned()),
        out: Some(out.to_owned()),
        episodes: 1,
        langevin_steps: Some(2),
        pick_samples: 3,
        place_samples: 3,
        drop_lowest: Some(1),
        drop_highest: Some(1),
        quiet: true,
        ..EvalArgs::defaults()
    }
}
