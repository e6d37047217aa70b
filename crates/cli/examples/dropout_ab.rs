//! Held-out DSM loss of one model of a run, trained with given dropout rates: the measurement
//! behind the cpu preset's dropout default (docs/PERFORMANCE.md).
//!
//! ```text
//! cargo run --release -p edf-cli --example dropout_ab -- RUN MODEL STEPS ALPHA PROJ [HELD_OUT]
//! ```
//!
//! `RUN` is a run directory with its dataset (`edf train` writes both), `MODEL` one of its
//! models (`pick-low`, `place-high`, …). The model is trained from scratch with the run's
//! configuration for `STEPS` steps on all demonstration steps but the last `HELD_OUT` (default
//! 2 episodes' worth), at the dropout rates `ALPHA` and `PROJ`; it prints the training loss of
//! the last 20 steps and the loss on the held-out steps before and after training (no dropout,
//! the same 20 random streams per step for every run).

use anyhow::{Context, Result, bail};
use edf_cli::run::{ModelId, RunDir};
use edf_cli::train::{examples, model_configs};
use edf_model::{TrainEvent, Trainer};

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() < 5 {
        bail!("usage: dropout_ab RUN MODEL STEPS ALPHA PROJ [HELD_OUT]");
    }
    let run = RunDir::new(&a[0]);
    let info = run.read_info()?;
    let id = ModelId::all()
        .into_iter()
        .find(|m| m.name() == a[1])
        .with_context(|| format!("MODEL `{}`: not a model of a run", a[1]))?;
    let steps: u64 = a[2].parse().context("STEPS")?;
    let alpha: f64 = a[3].parse().context("ALPHA")?;
    let proj: f64 = a[4].parse().context("PROJ")?;
    let ds = edf_data::mcap_io::read_dataset(&run.dataset_path())
        .with_context(|| format!("reading {}", run.dataset_path().display()))?;
    let (mcfg, mut tcfg) = model_configs(&info, id, 0);
    tcfg.steps = steps;
    (tcfg.alpha_drop, tcfg.proj_drop) = (alpha, proj);
    let all = examples(&ds, id, &mcfg, tcfg.scale_augment.is_some())?;
    let per_episode = all.len() / info.demos.max(1) as usize;
    let held: usize = a
        .get(5)
        .map_or(Ok(2 * per_episode), |s| s.parse())
        .context("HELD_OUT")?;
    if held == 0 || held >= all.len() {
        bail!("HELD_OUT {held}: expected 1..{}", all.len());
    }
    let (train, test) = all.split_at(all.len() - held);
    let mut tr = Trainer::new(&mcfg, tcfg)?;
    let held_out = |tr: &Trainer| -> Result<f64> {
        let mut sum = 0.0;
        for ex in test {
            for s in 0..20 {
                sum += tr.evaluate(ex, 1_000_000 + s)?.loss;
            }
        }
        Ok(sum / (20 * test.len()) as f64)
    };
    println!(
        "{} dropout {alpha}/{proj}: {} training, {} held-out steps; held-out loss at 0: {:.4}",
        a[1],
        train.len(),
        test.len(),
        held_out(&tr)?
    );
    let mut recent = Vec::new();
    tr.run(train, None, |e| {
        if let TrainEvent::Step { loss, .. } = e {
            recent.push(*loss);
        }
    })?;
    let tail = &recent[recent.len().saturating_sub(20)..];
    println!(
        "after {steps} steps: training loss (last 20) {:.4}, held-out loss {:.4}",
        tail.iter().sum::<f64>() / tail.len() as f64,
        held_out(&tr)?
    );
    Ok(())
}
