//! `diffusion_edfs.evaluate` and `diffusion_edfs.merge_reports`: `edf eval` (one shard or the
//! whole range) and `edf merge-reports` in the calling process, through the library functions
//! the `edf` binary runs (`edf_cli::eval::evaluate`, `edf_cli::eval::merge::merge`), so a Ray
//! or other Python worker needs no `edf` binary. Each returns the report written, as the JSON
//! of its `report.json`.

use std::path::PathBuf;

use edf_cli::eval::arm::{ArmPlanner, ArmThrough};
use edf_cli::eval::merge::MergeArgs;
use edf_cli::eval::policies::PolicyKind;
use edf_cli::eval::report::Report;
use edf_cli::eval::shard::Shard;
use edf_cli::eval::{EvalArgs, check_args};
use edf_sim::spec::Task as SimTask;
use pyo3::prelude::*;

use crate::errors::{Kind, from_anyhow, input};

/// The policy named `name` (`--policy`).
fn policy_kind(name: &str) -> PyResult<PolicyKind> {
    [PolicyKind::Trained, PolicyKind::Oracle, PolicyKind::Se3dif]
        .into_iter()
        .find(|k| k.name() == name)
        .ok_or_else(|| {
            input(format!(
                "policy: expected \"trained\", \"oracle\" or \"se3dif\", got {name:?}"
            ))
        })
}

/// `report` as the text of its `report.json`.
fn report_json(report: &Report) -> PyResult<String> {
    serde_json::to_string(report).map_err(|e| input(format!("report.json: {e}")))
}

/// Runs `edf eval` on the run `run` into `out` (`None`: `RUN/eval`) and returns
/// `(report_json, report_dir)`. The keyword arguments are `edf eval`'s options; `shard` is
/// `"I/N"`; `mcap` / `png` false are `--no-mcap` / `--no-png`; `quiet` is `--quiet` (one line
/// per episode on stderr; without it a progress bar, drawn only on a terminal).
#[pyfunction]
#[pyo3(signature = (
    run, out = None, *, task = None, scenario = "default".to_owned(), episodes = 10,
    first_episode = 0, shard = None, seed = 0, schedule = "simulation".to_owned(),
    langevin_steps = None, refine_steps = 0, initial_height = 0.3, pick_samples = 20,
    place_samples = 10, drop_lowest = None, drop_highest = None, collision_radius_mm = 1.5,
    push_out_mm = 15.0, record_every = 10, scripted_pick = false, policy = "trained",
    arm = None, arm_base = [-0.6, 0.0, 0.0], arm_trust_mm = None, arm_through = "pick".to_owned(), resume = false, force = false, mcap = true,
    png = true, quiet = true
))]
pub fn evaluate(
    py: Python<'_>,
    run: PathBuf,
    out: Option<PathBuf>,
    task: Option<&str>,
    scenario: String,
    episodes: u64,
    first_episode: u64,
    shard: Option<&str>,
    seed: u64,
    schedule: String,
    langevin_steps: Option<usize>,
    refine_steps: usize,
    initial_height: f64,
    pick_samples: usize,
    place_samples: usize,
    drop_lowest: Option<usize>,
    drop_highest: Option<usize>,
    collision_radius_mm: f64,
    push_out_mm: f64,
    record_every: usize,
    scripted_pick: bool,
    policy: &str,
    arm: Option<&str>,
    arm_base: [f64; 3],
    arm_trust_mm: Option<f64>,
    arm_through: String,
    resume: bool,
    force: bool,
    mcap: bool,
    png: bool,
    quiet: bool,
) -> PyResult<(String, PathBuf)> {
    let task = task
        .map(|t| {
            t.parse::<SimTask>()
                .map_err(|e| input(format!("task: {e}")))
        })
        .transpose()?;
    let shard = shard
        .map(|s| s.parse::<Shard>().map_err(|e| input(format!("shard: {e}"))))
        .transpose()?;
    let policy = policy_kind(policy)?;
    if resume && force {
        return Err(input(
            "resume, force: give one of them (resume continues the report in out, force \
             replaces it)",
        ));
    }
    if scripted_pick && policy != PolicyKind::Trained {
        return Err(input(format!(
            "scripted_pick: only with policy=\"trained\", not {:?}",
            policy.name()
        )));
    }
    if record_every == 0 {
        return Err(input("record_every: expected at least 1, got 0"));
    }
    let arm = arm
        .map(|a| {
            [ArmPlanner::Decoupled, ArmPlanner::Joint]
                .into_iter()
                .find(|p| p.name() == a)
                .ok_or_else(|| {
                    input(format!(
                        "arm: expected \"decoupled\" or \"joint\", got {a:?}"
                    ))
                })
        })
        .transpose()?;
    if let Some(i) = arm_base.iter().position(|v| !v.is_finite()) {
        return Err(input(format!(
            "arm_base: expected finite (x, y, yaw_deg), entry {i} is {}",
            arm_base[i]
        )));
    }
    if let Some(mm) = arm_trust_mm
        && !(mm.is_finite() && mm > 0.0)
    {
        return Err(input(format!(
            "arm_trust_mm: expected a positive number of millimetres, got {mm}"
        )));
    }
    let arm_through = [ArmThrough::Pick, ArmThrough::Pregrasp]
        .into_iter()
        .find(|t| t.name() == arm_through)
        .ok_or_else(|| {
            input(format!(
                "arm_through: expected \"pick\" or \"pregrasp\", got {arm_through:?}"
            ))
        })?;
    let args = EvalArgs {
        task,
        scenario,
        episodes,
        first_episode,
        shard,
        run: Some(run),
        out,
        seed,
        schedule,
        langevin_steps,
        refine_steps,
        initial_height,
        pick_samples,
        place_samples,
        drop_lowest,
        drop_highest,
        collision_radius_mm,
        push_out_mm,
        record_every,
        scripted_pick,
        policy,
        arm,
        arm_base,
        arm_trust_mm,
        arm_through,
        resume,
        force,
        no_mcap: !mcap,
        no_png: !png,
        quiet,
    };
    check_args(&args).map_err(|e| from_anyhow(Kind::Input, &e))?;
    let (report, dir) = py
        .detach(|| edf_cli::pool::install(|| edf_cli::eval::evaluate(&args)))
        .map_err(|e| from_anyhow(Kind::Evaluation, &e))?;
    Ok((report_json(&report)?, dir))
}

/// Runs `edf merge-reports`: joins the shard folders `shards` into `out` and returns the
/// merged report's JSON. `force` replaces a report in `out`; `copy` false is `--no-copy`.
#[pyfunction]
#[pyo3(signature = (out, shards, *, force = false, copy = true))]
pub fn merge_reports(
    py: Python<'_>,
    out: PathBuf,
    shards: Vec<PathBuf>,
    force: bool,
    copy: bool,
) -> PyResult<String> {
    if shards.is_empty() {
        return Err(input(
            "shards: expected the folder of each shard (the out of each evaluate(shard=\"I/N\"))",
        ));
    }
    let args = MergeArgs {
        out,
        force,
        no_copy: !copy,
        shards,
    };
    let report = py
        .detach(|| edf_cli::eval::merge::merge(&args))
        .map_err(|e| from_anyhow(Kind::Evaluation, &e))?;
    report_json(&report)
}
