//! One stage sampled by the trained policy of `edf eval` on the clouds of a dataset's
//! demonstration, printed as JSON: the Rust side of the Python bindings' determinism test
//! (`python/tests`), and a quick look at a run's samples.
//!
//! ```text
//! cargo run --release -p edf-cli --example sample_poses -- --run RUN --dataset FILE \
//!     [--demo I] [--stage pick|place] [--default-grasp] [--sample-seed S] [edf eval options]
//! ```
//!
//! The policy is `edf_cli::eval::build_policy` with the `edf eval` options given (e.g.
//! `--langevin-steps 2 --pick-samples 6`), the random stream `edf_cli::eval::sample_rng(S)`,
//! the scene and grasp clouds those of step `--stage` of demonstration `--demo` (with
//! `--default-grasp`, the pick's default grasp cloud, `edf_cli::eval::pick_grasp_cloud`).
//! Prints `{"poses": [[qw, qx, qy, qz, x, y, z], …], "kept": […], "energies": […],
//! "chosen": i, "pose": […]}`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use edf_cli::eval::{EvalArgs, build_policy, load_models, pick_grasp_cloud, sample_rng};
use edf_cli::run::{RunDir, Stage};

#[derive(Parser)]
struct Cli {
    /// The MCAP dataset whose clouds are sampled from.
    #[arg(long)]
    dataset: PathBuf,
    /// The demonstration (position in the dataset).
    #[arg(long, default_value_t = 0)]
    demo: usize,
    /// `pick` or `place`.
    #[arg(long, default_value = "pick")]
    stage: String,
    /// Sample the pick with the default grasp cloud (the open gripper) instead of the
    /// demonstration's.
    #[arg(long)]
    default_grasp: bool,
    /// Seed of the sampling stream (`edf_cli::eval::sample_rng`).
    #[arg(long, default_value_t = 0)]
    sample_seed: u64,
    #[command(flatten)]
    eval: EvalArgs,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let stage = match cli.stage.as_str() {
        "pick" => Stage::Pick,
        "place" => Stage::Place,
        other => anyhow::bail!("--stage: expected pick or place, got {other:?}"),
    };
    let mut args = cli.eval.clone();
    args.no_mcap = true;
    let run = RunDir::new(args.run.clone().context("--run is required")?);
    let info = run.read_info()?;
    let models = load_models(&run, &info)?;
    let policy = build_policy(&models, &args, info.task)?;
    let ds = edf_data::read_dataset(&cli.dataset)?;
    let demo = ds
        .demos
        .get(cli.demo)
        .with_context(|| format!("--demo {}: the dataset has {}", cli.demo, ds.demos.len()))?;
    let step = demo.step(stage);
    let grasp = if cli.default_grasp {
        pick_grasp_cloud(&info)?
    } else {
        step.grasp_cloud().clone()
    };
    let out = policy.sample(
        stage,
        step.scene_cloud(),
        &grasp,
        &mut sample_rng(cli.sample_seed),
    )?;
    let json = serde_json::json!({
        "poses": out.poses.iter().map(|p| edf_data::pose::to_vec7(&p.to_isometry())).collect::<Vec<_>>(),
        "kept": out.kept.iter().map(|k| k.index).collect::<Vec<_>>(),
        "energies": out.kept.iter().map(|k| k.energy).collect::<Vec<_>>(),
        "chosen": out.kept[out.chosen].index,
        "pose": edf_data::pose::to_vec7(&out.best),
    });
    println!("{json}");
    Ok(())
}
