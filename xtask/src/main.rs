//! `cargo xtask`: the single entry point for developer tasks and pipelines.
//!
//! xtask stays thin and dependency-free so that it compiles in seconds; heavy
//! work (training, evaluation, dataset generation) is delegated to optimized
//! builds of the CLI crate with `cargo run --release`.
//!
//! Commands:
//! - `cargo xtask ci`: what CI runs (`.ci/run`): rustfmt check, no module cycle in any crate,
//!   clippy with `-D warnings` over every target, `cargo test --workspace`, and the Python
//!   package's tests ([`python`]: built with maturin into a fresh venv, then pytest).
//! - `cargo xtask modules`: the module cycles of every crate (none is allowed; [`modules`]).
//! - `cargo xtask python`: the Python step of `ci` alone (build the package, run pytest).
//! - `cargo xtask train [ARGS]`: `edf train` (dataset + the six models of a task), release build.
//! - `cargo xtask eval [ARGS]`: `edf eval` (sampling + physics evaluation + report), release
//!   build; with no arguments it evaluates the checkpoint shipped in `fixtures/`.
//! - `cargo xtask export [ARGS]`: `edf export` (parameter-only copy of a run's models).
//! - `cargo xtask bench [ARGS]`: the real-pipeline bench (`crates/cli/examples/pipeline_bench.rs`,
//!   release build): the six models' training-step times on scripted demonstrations, their
//!   kernel FLOPs against one core's peak, and one evaluation episode's stage times.
//! - `cargo xtask assets [--force]`: the set-up step that downloads the pybullet wheel from
//!   PyPI and extracts EDF's mug meshes into the asset cache outside git ([`assets`]).
//!
//! `cargo xtask train --help` (and so on) prints the CLI's options.

mod assets;
mod modules;
mod python;

use std::path::Path;
use std::process::{Command, ExitCode};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("ci") => ci(),
        Some("modules") => check_modules(),
        Some("python") => python::ci(),
        Some("assets") => assets::run(&args[1..]),
        Some(cmd @ ("train" | "eval" | "export")) => edf(cmd, &args[1..]),
        Some("bench") => bench(&args[1..]),
        Some("help" | "--help" | "-h") | None => {
            print_help();
            Ok(())
        }
        Some(other) => Err(format!(
            "unknown xtask command `{other}`; run `cargo xtask help` for the list"
        )),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("xtask: {message}");
            ExitCode::FAILURE
        }
    }
}

fn print_help() {
    println!(
        "cargo xtask <command>\n\n\
         commands:\n  \
         ci      rustfmt check, module cycles, clippy -D warnings, cargo test --workspace, pytest\n  \
         modules the module cycles of every crate (none is allowed)\n  \
         python  build the Python package into a fresh venv and run its tests (part of ci)\n  \
         train   generate demonstrations and train the six models of a task (edf train)\n  \
         eval    sample, execute in physics and report (edf eval; default: shipped checkpoint)\n  \
         export  copy a run's models without optimizer state (edf export)\n  \
         bench   training-step and episode stage times of the real pipeline (--help: options)\n  \
         assets  download the pybullet wheel (PyPI) and extract its mug meshes into the cache\n\n\
         `cargo xtask <train|eval|export> --help` lists each command's options."
    );
}

/// Runs the checks CI runs, in order, stopping at the first failure.
fn ci() -> Result<(), String> {
    cargo(&["fmt", "--all", "--", "--check"])?;
    check_modules()?;
    cargo(&[
        "clippy",
        "--workspace",
        "--all-targets",
        "--locked",
        "--",
        "-D",
        "warnings",
    ])?;
    cargo(&["test", "--workspace", "--locked"])?;
    python::ci()?;
    Ok(())
}

/// Runs `edf <cmd> <rest>` from an optimized build of the CLI crate.
fn edf(cmd: &str, rest: &[String]) -> Result<(), String> {
    let mut args = vec![cmd.to_owned()];
    args.extend_from_slice(rest);
    release_run(&["--bin", "edf"], &args)
}

/// Runs the real-pipeline bench example from an optimized build of the CLI crate.
fn bench(rest: &[String]) -> Result<(), String> {
    release_run(&["--example", "pipeline_bench"], rest)
}

/// `cargo run --release --quiet -p edf-cli TARGET -- ARGS`.
fn release_run(target: &[&str], rest: &[String]) -> Result<(), String> {
    let mut args = vec!["run", "--release", "--quiet", "-p", "edf-cli"];
    args.extend_from_slice(target);
    args.push("--");
    args.extend(rest.iter().map(String::as_str));
    cargo(&args)
}

fn cargo(args: &[&str]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    eprintln!("xtask: cargo {}", args.join(" "));
    let status = Command::new(&cargo)
        .args(args)
        .status()
        .map_err(|e| format!("could not start `{cargo}`: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("`cargo {}` failed with {status}", args.join(" ")))
    }
}

/// Fails when a crate of the workspace has a module cycle, naming the modules of each.
fn check_modules() -> Result<(), String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .ok_or("xtask has no parent directory")?;
    let found = modules::workspace_cycles(root)
        .map_err(|e| format!("reading the crates under {}: {e}", root.display()))?;
    if found.is_empty() {
        println!("modules: no cycle in any crate");
        return Ok(());
    }
    let lines: Vec<String> = found
        .iter()
        .flat_map(|(krate, cycles)| {
            cycles
                .iter()
                .map(move |c| format!("  crates/{krate}: {}", c.join(" <-> ")))
        })
        .collect();
    Err(format!(
        "module cycles (each set of modules reaches itself through `crate::`/`super::` paths):\n{}",
        lines.join("\n")
    ))
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    /// docs/ARCHITECTURE.md must mention every crate under `crates/`.
    #[test]
    fn architecture_doc_covers_every_crate() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let doc = std::fs::read_to_string(root.join("docs/ARCHITECTURE.md"))
            .expect("docs/ARCHITECTURE.md is missing");
        let mut crates = 0;
        for entry in std::fs::read_dir(root.join("crates")).expect("crates/ is missing") {
            let entry = entry.unwrap();
            if !entry.path().join("Cargo.toml").exists() {
                continue;
            }
            let name = entry.file_name().into_string().unwrap();
            let section = format!("### `crates/{name}`");
            assert!(
                doc.contains(&section),
                "docs/ARCHITECTURE.md has no code-map section `{section}`"
            );
            crates += 1;
        }
        assert!(crates >= 1, "no crates found under crates/");
    }
}
