//! Times DSM training steps of a preset on a synthetic 1 cm-voxel scene (a 60 × 60 cm table and a
//! 12 cm box, ≈4100 points) and reports the peak resident memory of the process.
//!
//! `cargo run --profile bench -p edf-model --example train_steps -- <cpu|reference> <pick|place> [steps] [score|critic]`
//!
//! Score models train as the low-resolution model, critics at their fixed time; the reference
//! preset with the reference's dropout (0.1/0.1), the cpu preset without (as `edf train`).

use std::time::Instant;

use edf_lie::{Se3, So3};
use edf_model::train::{Trainer, TrainingExample};
use edf_model::{ModelConfig, Preset, Resolution, Task, TrainConfig};
use nalgebra::Vector3;
use rand::SeedableRng;

mod common;

fn peak_rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset = match args.get(1).map(String::as_str) {
        Some("reference") => Preset::Reference,
        _ => Preset::Cpu,
    };
    let task = match args.get(2).map(String::as_str) {
        Some("place") => Task::Place,
        _ => Task::Pick,
    };
    let steps: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(5);
    let critic = args.get(4).map(String::as_str) == Some("critic");
    let (cfg, mut tc) = if critic {
        (
            ModelConfig::critic_preset(preset, task),
            TrainConfig::critic(steps, 0),
        )
    } else {
        (
            ModelConfig::preset(preset, task, Resolution::Low),
            TrainConfig::reference(Resolution::Low, steps, 0),
        )
    };
    tc.contact_radius_m = 0.05;
    if preset == Preset::Cpu {
        (tc.alpha_drop, tc.proj_drop) = (0.0, 0.0);
    }
    let ex = TrainingExample {
        name: "synthetic".into(),
        scene: common::scene(),
        grasp: common::grasp(),
        targets: vec![Se3::new(
            So3::exp(&Vector3::new(std::f64::consts::PI, 0.0, 0.0)),
            Vector3::new(0.0, 0.0, 22.0),
        )],
        raw: None,
    };
    let rss0 = peak_rss_mib().unwrap_or(f64::NAN);
    let mut tr = Trainer::new(&cfg, tc)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let t0 = Instant::now();
    let enc = tr.model().encode_scene(&ex.scene, &mut rng)?;
    let t_enc = t0.elapsed().as_secs_f64();
    let gr = tr.model().encode_grasp(&ex.grasp, &mut rng)?;
    let poses: Vec<Se3> = (0..20).map(|_| ex.targets[0]).collect();
    let t0 = Instant::now();
    if critic {
        let _ = tr.model().energy_scores(&enc, &gr, &poses, 0.03)?;
    } else {
        let _ = tr.model().scores(&enc, &gr, &poses, 0.1)?;
    }
    let t_score = t0.elapsed().as_secs_f64();
    eprintln!(
        "forward: encode scene {t_enc:.3} s ({:?} points per scale), scores of 20 poses {t_score:.3} s",
        enc.counts()
    );
    let mut times = Vec::new();
    for _ in 0..steps {
        let t0 = Instant::now();
        let l = tr.step(&ex)?;
        times.push(t0.elapsed().as_secs_f64());
        eprintln!("loss {:.4} ({:.3} s)", l.loss, times.last().unwrap());
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{preset:?} {task:?}{}: {} scene points; median step {:.3} s over {steps} steps; peak RSS {:.0} MiB (before model {:.0} MiB)",
        if critic { " critic" } else { "" },
        ex.scene.len(),
        times[times.len() / 2],
        peak_rss_mib().unwrap_or(f64::NAN),
        rss0
    );
    Ok(())
}
