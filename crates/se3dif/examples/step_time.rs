//! Times training steps and a sampling run of a preset on a synthetic 1000-point scene.
//!
//! `cargo run --release -p edf-se3dif --example step_time -- [cpu|paper] [steps] [samples]`
//! (defaults: cpu, 10 steps, 20 samples, the pick samples of `edf eval`).

use std::time::Instant;

use candle_core::DType;
use edf_lie::{Se3, So3};
use edf_se3dif::train::{losses, prepare_example};
use edf_se3dif::{
    LangevinConfig, LangevinSampler, Se3DifConfig, Se3DifModel, TrainConfig, Trainer,
    TrainingExample,
};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset = args.get(1).map_or("cpu", String::as_str);
    let steps: usize = args.get(2).map_or(Ok(10), |s| s.parse())?;
    let samples: usize = args.get(3).map_or(Ok(20), |s| s.parse())?;
    let (cfg, tcfg) = match preset {
        "cpu" => (Se3DifConfig::cpu(false), TrainConfig::cpu()),
        "paper" => (Se3DifConfig::paper(false), TrainConfig::paper()),
        other => return Err(format!("unknown preset {other}").into()),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    // A 1000-point sphere of radius 5 cm and SDF samples around it.
    let scene: Vec<[f32; 3]> = (0..1000)
        .map(|_| {
            let v = Vector3::from_fn(|_, _| rng.random::<f64>() - 0.5).normalize() * 0.05;
            [0.5 + v[0] as f32, v[1] as f32, 0.05 + v[2] as f32]
        })
        .collect();
    let sdf_points: Vec<[f32; 3]> = (0..2000)
        .map(|_| {
            std::array::from_fn(|a| [0.5f32, 0.0, 0.05][a] + 0.15 * (rng.random::<f32>() - 0.5))
        })
        .collect();
    let sdf_values = sdf_points
        .iter()
        .map(|p| ((p[0] - 0.5).powi(2) + p[1].powi(2) + (p[2] - 0.05).powi(2)).sqrt() - 0.05)
        .collect();
    let ex = TrainingExample {
        scene,
        grasp: None,
        targets: vec![Se3::new(
            So3::exp(&Vector3::new(3.1, 0.0, 0.0)),
            Vector3::new(0.5, 0.0, 0.06),
        )],
        sdf_points,
        sdf_values,
    };
    let (model, store) = Se3DifModel::init(&cfg, 0, DType::F32)?;
    println!("{preset}: {} parameters", store.parameter_count());
    // Breakdown: encoder forward, encoder forward + backward, full loss forward.
    let prepared = prepare_example(
        &ex,
        cfg.coord_scale,
        tcfg.cloud_points,
        tcfg.sdf_points_per_step,
        None,
        &mut rng,
    )?;
    let t0 = Instant::now();
    let z = model.encode_internal(&prepared.scene, None)?;
    let t_enc = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    z.sqr()?.sum_all()?.backward()?;
    let t_enc_b = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let l = losses(&model, &prepared, &tcfg, &mut rng)?;
    let t_loss = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    l.total.backward()?;
    let t_back = t0.elapsed().as_secs_f64();
    println!(
        "{preset}: encoder forward {t_enc:.3} s, its backward {t_enc_b:.3} s; loss forward {t_loss:.3} s, backward {t_back:.3} s"
    );
    let mut trainer = Trainer::new(model, store, tcfg)?;
    trainer.step(&ex, &mut rng)?; // warm-up
    let t0 = Instant::now();
    for _ in 0..steps {
        trainer.step(&ex, &mut rng)?;
    }
    let dt = t0.elapsed().as_secs_f64() / steps as f64;
    println!("{preset}: {dt:.3} s per training step ({steps} steps)");
    let model = trainer.model();
    let cond = model.encode(&ex.scene, None)?;
    let sampler = LangevinSampler::new(LangevinConfig::default())?;
    let t0 = Instant::now();
    let out = sampler.sample(model, &cond, samples, &mut rng)?;
    println!(
        "{preset}: {:.2} s to sample {} poses (70 + 50 steps × 2)",
        t0.elapsed().as_secs_f64(),
        out.len()
    );
    Ok(())
}
