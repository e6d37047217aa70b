//! `edf`: the Diffusion-EDFs pipelines (see the `edf_cli` crate docs).
//!
//! ```text
//! edf train  [--task mug-on-hanger] [--preset cpu] [--out DIR] [--seed N] …
//! edf eval   [--task …] [--scenario default|…|all] [--episodes N] [--run DIR] [--shard I/N] …
//! edf eval   --task all [--jobs N] [--out runs/table] …   (the whole benchmark table)
//! edf merge-reports --out DIR SHARD_DIR…
//! edf export --run DIR --out DIR
//! edf infer --run DIR --stage pick|place --scene FILE [--grasp FILE] --out DIR
//! edf example-clouds --out DIR
//! edf serve --run DIR [--addr 127.0.0.1:8080] [--queue N]
//! edf diagnose recall --run DIR | edf diagnose selection --eval DIR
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
    Eval(edf_cli::eval::table::EvalCommand),
    /// Join the reports of a sharded evaluation (`edf eval --shard I/N`, one folder per shard)
    /// into the report of the whole episode range.
    MergeReports(edf_cli::eval::merge::MergeArgs),
    /// Copy a run's models with their parameters only (no optimizer state), for shipping.
    Export(edf_cli::train::ExportArgs),
    /// Sample and rank pick or place poses for your own point clouds with a trained run.
    Infer(edf_cli::infer::InferArgs),
    /// Write one simulated episode's scene and grasp clouds as PLY files (to try `edf infer`).
    ExampleClouds(edf_cli::infer::example::ExampleArgs),
    /// Serve pick and place inference over HTTP (docs/SERVE.md).
    Serve(edf_cli::serve::ServeArgs),
    /// Measure why a trained policy misses: recall at demonstrated poses, sample selection.
    Diagnose(edf_cli::diagnose::DiagnoseArgs),
}

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (v2 and v3).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

fn main() {
    // Training and sampling free and reallocate the same large tensors thousands of times;
    // mimalloc's default 10 ms purge returns that memory to the OS and faults it back in, which
    // cost a third of the CPU time in system calls (docs/PERFORMANCE.md, "edf-cli"). Keep freed
    // memory unless the user chose otherwise with MIMALLOC_PURGE_DELAY.
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
        // SAFETY: sets a plain integer option of the allocator; mimalloc documents it as safe
        // to change at any time.
        unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
    }
    // candle 0.11's CPU thread pool spins 25 000 times after every op before its workers park.
    // Under any other load, such as the second training job of `edf train --jobs 2`, the
    // spinning workers take the cores from the threads doing the work: 50 spins made the cpu
    // preset's steps 25-30 % faster there, with identical results (docs/PERFORMANCE.md,
    // "Pipelines"). Keep the user's value if one is set.
    if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
        // SAFETY: the first thing main does, before any thread exists that could read the
        // environment concurrently.
        unsafe { std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "50") };
    }
    let cli = Cli::parse();
    // On a rayon worker, so that the kernels of a one-thread pool run inline (`edf_cli::pool`).
    let res = edf_cli::pool::install(|| run(cli));
    if let Err(e) = res {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Train(a) => edf_cli::train::run(&a),
        Command::Eval(a) => edf_cli::eval::table::run(&a),
        Command::MergeReports(a) => edf_cli::eval::merge::run(&a),
        Command::Export(a) => edf_cli::train::export_run(&a),
        Command::Diagnose(a) => edf_cli::diagnose::run(&a),
        Command::Infer(a) => edf_cli::infer::run(&a),
        Command::Serve(a) => edf_cli::serve::run(&a),
        Command::ExampleClouds(a) => edf_cli::infer::example::run(&a),
    }
}
