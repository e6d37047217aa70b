//! `edf`: the Diffusion-EDFs pipelines (see the `edf_cli` crate docs).
//!
//! ```text
//! edf train  [--task mug-on-hanger] [--preset cpu] [--out DIR] [--seed N] …
//! edf eval   [--task …] [--scenario default|…|all] [--episodes N] [--run DIR] …
//! edf export --run DIR --out DIR
//! ```

use clap::{Parser, Subcommand};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Diffusion-EDFs: train and evaluate pick-and-place policies on the simulated benchmark.
#[derive(Parser)]
#[command(name = "edf", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate the demonstration dataset (if missing) and train the six models of a task.
    Train(edf_cli::train::TrainArgs),
    /// Sample poses with trained models and execute them in the physics evaluator.
    Eval(edf_cli::eval::EvalArgs),
    /// Copy a run's models with their parameters only (no optimizer state), for shipping.
    Export(edf_cli::train::ExportArgs),
}

fn main() {
    let cli = Cli::parse();
    let res = match cli.command {
        Command::Train(a) => edf_cli::train::run(&a),
        Command::Eval(a) => edf_cli::eval::run(&a),
        Command::Export(a) => edf_cli::train::export_run(&a),
    };
    if let Err(e) = res {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
