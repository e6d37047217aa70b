//! Training-set recall: how close the sampled poses come to the demonstrated ones on the
//! demonstrations' own observations.
//!
//! ```text
//! cargo run --release -p edf-cli --example recall -- RUN [pick|place] [DEMOS] [--low-only]
//! ```
//!
//! For each of the first `DEMOS` demonstrations of the run's dataset (default 3), the stage's
//! cascade (low-resolution, then high-resolution model; the simulation schedule from 0.3 m above
//! the table, as `edf eval`) draws 20 poses from the demonstration's scene and grasp clouds, and
//! the example prints, per demonstration, the translation (cm) and rotation (degrees) error of
//! each sample to the nearest demonstrated target pose: minimum, median and the fraction within
//! 2 cm and 15°. A model that cannot bring its own training observations back to their poses
//! will not generalize to new scenes; one that can but fails in `edf eval` points at the
//! observation or the evaluator instead.

use anyhow::{Context, Result, bail};
use edf_cli::checkpoint::load_model;
use edf_cli::diagnose::encode;
use edf_cli::eval::{EvalArgs, sampler_config};
use edf_cli::run::{ModelId, Role, RunDir, Stage};
use edf_lie::Se3;
use edf_sampler::{Sampler, ScoreField};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn errors(pose: &Se3, targets: &[nalgebra::Isometry3<f64>]) -> (f64, f64) {
    targets
        .iter()
        .map(|t| {
            let t = Se3::from_isometry(t);
            let dp = (pose.translation() - t.translation()).norm() * 100.0;
            let dr = (t.rotation().inverse() * *pose.rotation())
                .log()
                .norm()
                .to_degrees();
            (dp, dr)
        })
        .min_by(|a, b| (a.0 + a.1 / 7.5).total_cmp(&(b.0 + b.1 / 7.5)))
        .unwrap_or((f64::NAN, f64::NAN))
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let low_only = args.iter().any(|a| a == "--low-only");
    let pos: Vec<&String> = args.iter().filter(|a| !a.starts_with("--")).collect();
    let Some(root) = pos.first() else {
        bail!("usage: recall RUN [pick|place] [DEMOS] [--low-only]");
    };
    let stage = match pos.get(1).map(|s| s.as_str()) {
        None | Some("pick") => Stage::Pick,
        Some("place") => Stage::Place,
        Some(o) => bail!("stage {o:?}: expected pick or place"),
    };
    let n_demos: usize = pos.get(2).map_or(Ok(3), |s| s.parse())?;
    let run = RunDir::new(root.as_str());
    let load = |role| load_model(&run.model_dir(ModelId { stage, role }), None);
    let low = &load(Role::Low)?.model;
    let high_model = if low_only {
        None
    } else {
        Some(load(Role::High)?)
    };
    let ds = edf_data::read_dataset(&run.dataset_path())
        .with_context(|| format!("reading {}", run.dataset_path().display()))?;
    let kind = stage;
    // Exactly `edf eval`'s default schedule and start pose, without trajectory recording.
    let mut cfg = sampler_config(&EvalArgs::defaults())?;
    cfg.record_every = None;
    if low_only {
        cfg.stages.truncate(1);
    }
    let sampler = Sampler::new(cfg)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    println!("demo  min_cm  med_cm  min_deg  med_deg  within(2cm,15°)");
    for (k, d) in ds.demos.iter().take(n_demos).enumerate() {
        let step = d.step(kind);
        let (es, eg) = encode(low, step, &mut rng)?;
        let mut f_low = low.score_field(es, eg);
        let samples = if low_only {
            sampler.sample(&mut [&mut f_low as &mut dyn ScoreField], 20, &mut rng)?
        } else {
            let high = &high_model.as_ref().expect("loaded unless --low-only").model;
            let (es, eg) = encode(high, step, &mut rng)?;
            let mut f_high = high.score_field(es, eg);
            sampler.sample(
                &mut [&mut f_low as &mut dyn ScoreField, &mut f_high],
                20,
                &mut rng,
            )?
        };
        let e: Vec<(f64, f64)> = samples
            .poses
            .iter()
            .map(|p| errors(p, step.target_poses()))
            .collect();
        let within = e.iter().filter(|(p, r)| *p < 2.0 && *r < 15.0).count();
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            (v[0], v[v.len() / 2])
        };
        let (pmin, pmed) = med(&mut e.iter().map(|x| x.0).collect());
        let (rmin, rmed) = med(&mut e.iter().map(|x| x.1).collect());
        println!(
            "{k:4}  {pmin:6.1}  {pmed:6.1}  {rmin:7.1}  {rmed:7.1}  {within}/{}",
            samples.poses.len()
        );
    }
    Ok(())
}
