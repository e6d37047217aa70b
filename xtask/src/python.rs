//! The Python step of `cargo xtask ci`: the package `diffusion_edfs` (`python/`, crate
//! `edf-py`) built and tested as a user would.
//!
//! 1. A fresh virtual environment in `TARGET/python-ci/venv` (`TARGET`: `CARGO_TARGET_DIR`,
//!    else `target/`), with the pinned [`PINS`] installed by pip.
//! 2. `maturin build --profile dev` of `python/pyproject.toml` into `TARGET/python-ci/wheels`,
//!    with the same target directory as the cargo tests, so the dependencies built by
//!    `cargo test --workspace` are reused; the wheel installed into the venv.
//! 3. [`RAY`] installed by pip, for the tests of the Ray driver (`python/tests/test_scale.py`,
//!    on a local Ray instance). Ray has no wheel for every interpreter: when it cannot be
//!    installed the step prints `ray tests NOT RUN: <reason>` and those tests are skipped
//!    (with `EDF_REQUIRE_PYTHON=1` it fails instead); when it is installed pytest gets
//!    `EDF_REQUIRE_RAY=1`, so they cannot be skipped.
//! 4. `pytest python/tests`, with `EDF_BIN` naming the `edf` binary that `cargo test` built
//!    (the Rust side of the determinism test, `edf infer`, and the server of the client's
//!    tests, `edf serve`).
//!
//! The interpreter is `python3` (`EDF_PYTHON` names another). When it is missing, or pip cannot
//! reach the package index, the step prints
//! `python tests NOT RUN: <reason>` and CI goes on, unless `EDF_REQUIRE_PYTHON=1` is set (then
//! it fails). A failing build, install or test always fails.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// The packages pip installs into the venv, pinned.
pub const PINS: [&str; 3] = ["maturin==1.16.0", "numpy==2.4.6", "pytest==9.2.0"];

/// Ray, pinned, for the tests of `diffusion_edfs.scale` (installed after [`PINS`], on its own:
/// see the module docs).
pub const RAY: &str = "ray==2.40.0";

fn pip_install(py: &Path) -> Command {
    let mut pip = Command::new(py);
    pip.args([
        "-m",
        "pip",
        "install",
        "--disable-pip-version-check",
        "--quiet",
        "--retries",
        "1",
        "--timeout",
        "30",
    ]);
    pip
}

fn require_python() -> bool {
    std::env::var("EDF_REQUIRE_PYTHON").as_deref() == Ok("1")
}

/// Runs the Python step.
pub fn ci() -> Result<(), String> {
    let start = Instant::now();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .ok_or("xtask has no parent directory")?
        .to_path_buf();
    let target = match std::env::var_os("CARGO_TARGET_DIR") {
        Some(t) => root.join(t),
        None => root.join("target"),
    };
    let work = target.join("python-ci");
    let venv = work.join("venv");
    let wheels = work.join("wheels");
    let python = std::env::var("EDF_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    eprintln!("xtask: python: fresh venv in {}", venv.display());
    if venv.exists() {
        std::fs::remove_dir_all(&venv)
            .map_err(|e| format!("removing the old venv {}: {e}", venv.display()))?;
    }
    if let Err(why) = run(Command::new(&python).args(["-m", "venv"]).arg(&venv)) {
        return not_run(&format!("`{python} -m venv` failed ({why})"));
    }
    let py = venv.join("bin").join("python");
    if let Err(why) = run(pip_install(&py).args(PINS)) {
        return not_run(&format!("pip could not install {} ({why})", PINS.join(" ")));
    }
    let ray_start = Instant::now();
    let ray = match run(pip_install(&py).arg(RAY)) {
        Ok(()) => true,
        Err(why) => {
            let line = format!("ray tests NOT RUN: pip could not install {RAY} ({why})");
            if require_python() {
                return Err(format!("{line} (EDF_REQUIRE_PYTHON=1)"));
            }
            eprintln!("\n{}\n{line}\n{}\n", "!".repeat(78), "!".repeat(78));
            false
        }
    };
    let ray_s = ray_start.elapsed().as_secs_f64();
    if wheels.exists() {
        std::fs::remove_dir_all(&wheels)
            .map_err(|e| format!("removing {}: {e}", wheels.display()))?;
    }
    let built = Instant::now();
    run(Command::new(venv.join("bin").join("maturin"))
        .current_dir(root.join("python"))
        .env("CARGO_TARGET_DIR", &target)
        .args(["build", "--profile", "dev", "--locked", "--interpreter"])
        .arg(&py)
        .arg("--out")
        .arg(&wheels))
    .map_err(|e| format!("python: maturin build failed ({e})"))?;
    let build_s = built.elapsed().as_secs_f64();
    let wheel = wheel_in(&wheels)?;
    run(Command::new(&py)
        .args([
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "--quiet",
            "--no-index",
            "--no-deps",
            "--force-reinstall",
        ])
        .arg(&wheel))
    .map_err(|e| format!("python: installing {} failed ({e})", wheel.display()))?;
    let mut pytest = Command::new(&py);
    pytest
        .current_dir(&root)
        .env("CARGO_TARGET_DIR", &target)
        .args(["-m", "pytest", "-q", "--durations=8", "python/tests"]);
    let edf = target.join("debug").join("edf");
    if edf.exists() {
        pytest.env("EDF_BIN", &edf);
    }
    if ray {
        pytest.env("EDF_REQUIRE_RAY", "1");
    }
    let tested = Instant::now();
    run(&mut pytest).map_err(|e| {
        if e.contains("exit status: 5") {
            "python: pytest collected no test".to_owned()
        } else {
            format!("python: pytest failed ({e})")
        }
    })?;
    eprintln!(
        "xtask: python: {:.0} s in all (pip install of {RAY} {ray_s:.0} s, maturin build \
         {build_s:.0} s, pytest {:.0} s)",
        start.elapsed().as_secs_f64(),
        tested.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Skips the step with a loud line, or fails when `EDF_REQUIRE_PYTHON=1`.
fn not_run(reason: &str) -> Result<(), String> {
    let line = format!("python tests NOT RUN: {reason}");
    if require_python() {
        return Err(format!("{line} (EDF_REQUIRE_PYTHON=1)"));
    }
    eprintln!("\n{}\n{line}\n{}\n", "!".repeat(78), "!".repeat(78));
    Ok(())
}

/// Runs `cmd` (its output goes to the terminal).
fn run(cmd: &mut Command) -> Result<(), String> {
    eprintln!("xtask: {cmd:?}");
    let status = cmd
        .status()
        .map_err(|e| format!("could not start {:?}: {e}", cmd.get_program()))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{status}"))
    }
}

/// The one wheel maturin wrote into `dir`.
fn wheel_in(dir: &Path) -> Result<PathBuf, String> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("reading {}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "whl"))
        .collect();
    match found.len() {
        1 => Ok(found.remove(0)),
        n => Err(format!(
            "python: expected one wheel in {}, found {n}",
            dir.display()
        )),
    }
}
