//! `edf-calibrate`: the scripted oracle's success rates under the rapier evaluator, and the
//! negative controls, for every task × scenario (docs/BENCHMARK_DESIGN.md §3.7).
//!
//! ```text
//! cargo run --release -p edf-sim --bin edf-calibrate -- [--episodes 100] [--first 0] [--controls 10] \
//!     [--tasks all|mug-on-hanger,...] [--scenarios all|default,...] [--out report.json] [--force] \
//!     [--batch N] [--replay DIR] [--param NAME=VALUE ...] [--noise MM,DEG]
//! ```
//!
//! Prints one line per task × scenario (a cell whose episodes cannot exist here, such as
//! `unseen-instances-mesh` without its asset or for a task with no mesh asset, prints why it is
//! skipped instead; pick rate, place rate conditional on the pick, legacy
//! z-drop rate, first-failure-label histogram, wall time, then the failed episodes as
//! `index:label`) and one per negative control. With `--out`, the [`CalibrationReport`] (JSON)
//! is written durably after every batch of `--batch` episodes (default: twice the rayon threads)
//! and every control, so a crash loses at most one batch; run the same command again and it
//! resumes from the report (the settings must be the same, or it refuses, naming the one that
//! differs; `--force` starts over). `--replay DIR` writes an
//! MCAP replay (Foxglove) of the run's first episode (`--first`, default 0) of each task ×
//! scenario, every step of it, as `DIR/<task>_<scenario>_<index>.mcap`; so `--first 37
//! --episodes 1 --replay DIR` replays episode 37. Evaluation episodes
//! `first..first + episodes` (seeds from 10 000); rayon runs episodes in parallel (`RAYON_NUM_THREADS`).
//! `--param` overrides one field of the frozen `EvalParams` (for sensitivity runs), e.g.
//! `--param finger_force=40`. `--noise MM,DEG` sets the oracle's pose noise (RMS translation in
//! millimetres, RMS rotation in degrees; default 3,5) for the noise sweep of docs/BENCHMARK_DESIGN.md §3.7.

use anyhow::{Context, Result, anyhow, bail};
use edf_sim::calibrate::{
    CalibrationReport, CalibrationSettings, ControlKind, EpisodeSummary, PartialCell,
    ScenarioStats, calibrate_episodes, negative_controls,
};
use edf_sim::camera::{CameraRig, RenderConfig};
use edf_sim::demo::{DemoNoise, PoseNoise};
use edf_sim::eval::replay::write_replay;
use edf_sim::eval::{EvalParams, Evaluator, Trace};
use edf_sim::observe::workspace;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task, check_available};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The most episodes per cell (`--episodes`): 100 000 oracle episodes take days.
const MAX_EPISODES: u64 = 100_000;
/// The most trials per negative control (`--controls`).
const MAX_CONTROLS: usize = 1000;
/// The most episodes per report write (`--batch`).
const MAX_BATCH: u64 = 10_000;
/// The largest episode index (`--first` + `--episodes` - 1): 2³² - 1, as `edf eval`.
const MAX_INDEX: u64 = (1 << 32) - 1;

struct Args {
    episodes: u64,
    first: u64,
    controls: usize,
    tasks: Vec<Task>,
    scenarios: Vec<Scenario>,
    out: Option<PathBuf>,
    force: bool,
    batch: Option<u64>,
    replay: Option<PathBuf>,
    params: EvalParams,
    noise: PoseNoise,
}

/// A comma list of names of `all` (or `all` itself), each once.
fn list<T>(flag: &str, s: &str, all: &[T]) -> Result<Vec<T>>
where
    T: Copy + PartialEq + std::fmt::Display + std::str::FromStr,
    T::Err: std::fmt::Display,
{
    if s == "all" {
        return Ok(all.to_vec());
    }
    let mut out: Vec<T> = Vec::new();
    for x in s.split(',') {
        let v: T = x.trim().parse().map_err(|e| anyhow!("{flag} {s:?}: {e}"))?;
        if out.contains(&v) {
            bail!("{flag} {s:?}: {v} is listed twice");
        }
        out.push(v);
    }
    Ok(out)
}

/// `value` parsed as a number at most `max`, or an error naming the flag and the limit.
fn number<T>(flag: &str, value: &str, max: T) -> Result<T>
where
    T: std::str::FromStr + PartialOrd + std::fmt::Display + Copy,
    T::Err: std::fmt::Display,
{
    let v: T = value
        .parse()
        .map_err(|e| anyhow!("{flag} {value:?}: {e} (expected a whole number up to {max})"))?;
    if v > max {
        bail!("{flag} {value}: at most {max}");
    }
    Ok(v)
}

/// `params` with one field (an `EvalParams` field name) set from `name=value`.
fn with_param(params: &EvalParams, kv: &str) -> Result<EvalParams> {
    let (k, v) = kv
        .split_once('=')
        .with_context(|| format!("--param {kv:?}: expected NAME=VALUE"))?;
    let mut j = serde_json::to_value(params)?;
    let slot = j
        .get_mut(k)
        .with_context(|| format!("--param: no evaluator parameter {k:?}"))?;
    *slot = serde_json::from_str(v).with_context(|| format!("--param {k}: bad value {v:?}"))?;
    Ok(serde_json::from_value(j)?)
}

/// `MM,DEG` → the oracle's pose noise.
fn noise(s: &str) -> Result<PoseNoise> {
    let (t, r) = s
        .split_once(',')
        .with_context(|| format!("--noise {s:?}: expected MM,DEG (e.g. 3,5)"))?;
    let t: f64 = t
        .trim()
        .parse()
        .with_context(|| format!("--noise: bad translation {t:?} (millimetres)"))?;
    let r: f64 = r
        .trim()
        .parse()
        .with_context(|| format!("--noise: bad rotation {r:?} (degrees)"))?;
    if !(t.is_finite() && r.is_finite() && t >= 0.0 && r >= 0.0) {
        bail!("--noise {s:?}: both values must be finite and non-negative");
    }
    Ok(PoseNoise {
        translation: 1e-3 * t,
        rotation: r.to_radians(),
    })
}

fn parse() -> Result<Args> {
    let mut a = Args {
        episodes: 100,
        first: 0,
        controls: 10,
        tasks: Task::ALL.to_vec(),
        scenarios: Scenario::ALL.to_vec(),
        out: None,
        force: false,
        batch: None,
        replay: None,
        params: EvalParams::default(),
        noise: PoseNoise::default(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        if k == "--force" {
            a.force = true;
            continue;
        }
        let v = it.next().with_context(|| format!("{k} needs a value"))?;
        match k.as_str() {
            "--episodes" => a.episodes = number(&k, &v, MAX_EPISODES)?,
            "--first" => a.first = number(&k, &v, MAX_INDEX)?,
            "--controls" => a.controls = number(&k, &v, MAX_CONTROLS)?,
            "--batch" => {
                let b = number(&k, &v, MAX_BATCH)?;
                if b == 0 {
                    bail!("--batch 0: at least 1 episode per report write");
                }
                a.batch = Some(b);
            }
            "--tasks" => a.tasks = list(&k, &v, &Task::ALL)?,
            "--scenarios" => a.scenarios = list(&k, &v, &Scenario::ALL)?,
            "--out" => a.out = Some(PathBuf::from(v)),
            "--replay" => a.replay = Some(PathBuf::from(v)),
            "--param" => a.params = with_param(&a.params, &v)?,
            "--noise" => a.noise = noise(&v)?,
            other => bail!(
                "unknown argument {other:?} (expected --episodes, --first, --controls, --tasks, --scenarios, --out, --force, --batch, --replay, --param NAME=VALUE, --noise MM,DEG)"
            ),
        }
    }
    if a.episodes > 0 && a.first + (a.episodes - 1) > MAX_INDEX {
        bail!(
            "--first {} --episodes {}: the last episode index would pass {MAX_INDEX} (2^32 - 1)",
            a.first,
            a.episodes
        );
    }
    if a.episodes == 0 && a.controls == 0 {
        bail!("--episodes 0 --controls 0: nothing to run");
    }
    Ok(a)
}

fn replay(
    ev: &Evaluator,
    task: Task,
    scenario: Scenario,
    index: u64,
    noise: &DemoNoise,
    dir: &Path,
) -> Result<()> {
    let spec = EpisodeSpec::generate(EpisodeId::try_new(task, scenario, Split::Eval, index)?)?;
    let scene = Scene::build(&spec);
    // As the calibration: every step, each placed from the measured in-hand transform.
    let mut trace = Trace::default();
    ev.oracle_episode_traced(&spec, noise, &mut trace)?;
    let cfg = RenderConfig {
        width: 160,
        height: 120,
        crop: Some(workspace(task)),
        ..RenderConfig::default()
    };
    let cloud = CameraRig::ceiling(cfg.width, cfg.height).scene_cloud(&scene, &cfg, &[])?;
    std::fs::create_dir_all(dir)?;
    let path = replay_path(dir, task, scenario, index);
    write_replay(&path, &scene, ev.gripper(), &cloud, &trace)?;
    println!("replay: {}", path.display());
    Ok(())
}

fn replay_path(dir: &Path, task: Task, scenario: Scenario, index: u64) -> PathBuf {
    dir.join(format!("{task}_{scenario}_{index}.mcap"))
}

fn print_cell(stats: &ScenarioStats, seconds: Option<f64>) {
    let time = seconds.map_or_else(
        || "  (from the report)".to_owned(),
        |t| format!("{t:6.1} s"),
    );
    println!(
        "{:17} {:18} pick {:5.1}%  place|pick {:5.1}%  per step {:5.1}% / {:5.1}% of {}  z-drop {:5.1}%  slip {:.1} mm  {time}  {:?}",
        stats.task,
        stats.scenario,
        100.0 * stats.pick_rate(),
        100.0 * stats.place_rate(),
        100.0 * stats.step_pick_rate(),
        100.0 * stats.step_place_rate(),
        stats.step_attempts,
        100.0 * stats.zdrop as f64 / stats.episodes.max(1) as f64,
        1000.0 * stats.median_slip,
        stats.labels
    );
    // Which episodes failed, and how (for `pick_debug`).
    if !stats.failed.is_empty() {
        let failed: Vec<String> = stats
            .failed
            .iter()
            .map(|(i, l)| format!("{i}:{l}"))
            .collect();
        println!("  failed episodes: {}", failed.join(" "));
    }
}

/// Writes `report` to `out` (if any) durably and atomically.
fn save(out: Option<&Path>, report: &CalibrationReport) -> Result<()> {
    if let Some(out) = out {
        edf_data::atomic::write_file(out, serde_json::to_string_pretty(report)?.as_bytes())?;
    }
    Ok(())
}

/// The report to continue: the one at `out` when it was made with the same settings, else a
/// new one (none at `out`, or `--force`).
fn start(a: &Args, fresh: CalibrationReport) -> Result<CalibrationReport> {
    let Some(out) = a.out.as_deref() else {
        return Ok(fresh);
    };
    if a.force || !out.exists() {
        return Ok(fresh);
    }
    let advice = "run again with the report's settings to resume it, pass --force to replace \
                  it, or choose another --out";
    let bytes = std::fs::read(out).with_context(|| format!("--out {}: reading", out.display()))?;
    let prev: CalibrationReport = serde_json::from_slice(&bytes).map_err(|e| {
        anyhow!(
            "--out {}: not a calibration report ({e}); pass --force to replace it, or choose \
             another --out",
            out.display()
        )
    })?;
    prev.check_resumable(&fresh)
        .map_err(|e| anyhow!("--out {}: {e}; {advice}", out.display()))?;
    if prev.complete {
        println!("{}: complete, nothing left to run", out.display());
    } else {
        println!(
            "resuming {}: {} cells, {} episodes of the next and {} controls done",
            out.display(),
            prev.scenarios.len(),
            prev.partial.as_ref().map_or(0, |p| p.episodes.len()),
            prev.controls.len()
        );
    }
    Ok(prev)
}

fn main() -> Result<()> {
    let a = parse()?;
    for (flag, path) in [("--out", &a.out), ("--replay", &a.replay)] {
        if let Some(p) = path {
            edf_data::protect::refuse_protected(flag, p)?;
        }
    }
    let params = a.params.clone();
    let noise = DemoNoise::same(a.noise);
    let settings = CalibrationSettings {
        first: a.first,
        episodes: a.episodes,
        controls: a.controls,
        tasks: a.tasks.clone(),
        scenarios: a.scenarios.clone(),
    };
    // Cells whose episodes cannot exist here (a mesh scenario without its asset, or for a
    // task without a mesh asset) are skipped with the reason, decided once at the start.
    let cells: Vec<(Task, Scenario)> = settings
        .cells()
        .into_iter()
        .filter(|&(task, scenario)| match check_available(task, scenario) {
            Ok(()) => true,
            Err(e) => {
                println!("{task:17} {scenario:18} skipped: {e}");
                false
            }
        })
        .collect();
    let fresh = CalibrationReport::new(
        settings,
        params.clone(),
        [a.noise.translation, a.noise.rotation],
    );
    let mut report = start(&a, fresh)?;
    let out = a.out.as_deref();
    let batch = a
        .batch
        .unwrap_or_else(|| 2 * rayon::current_num_threads() as u64)
        .max(1);
    for (k, &(task, scenario)) in cells.iter().enumerate() {
        let ev = Evaluator::new(task, params.clone());
        if let Some(stats) = report.scenarios.get(k) {
            print_cell(stats, None);
            if let Some(dir) = &a.replay
                && !replay_path(dir, task, scenario, a.first).exists()
            {
                replay(&ev, task, scenario, a.first, &noise, dir)?;
            }
            continue;
        }
        let t = Instant::now();
        let mut cell = report.partial.take().unwrap_or(PartialCell {
            task,
            scenario,
            episodes: Vec::new(),
        });
        while (cell.episodes.len() as u64) < a.episodes {
            let done = cell.episodes.len() as u64;
            let n = batch.min(a.episodes - done);
            let outcomes = calibrate_episodes(&ev, scenario, a.first + done, n, &noise)?;
            cell.episodes
                .extend(outcomes.iter().map(EpisodeSummary::of));
            report.partial = Some(cell);
            save(out, &report)?;
            cell = report.partial.take().expect("just set");
        }
        let stats = ScenarioStats::from_summaries(task, scenario, &cell.episodes);
        print_cell(&stats, Some(t.elapsed().as_secs_f64()));
        if let Some(dir) = &a.replay {
            replay(&ev, task, scenario, a.first, &noise, dir)?;
        }
        report.scenarios.push(stats);
        save(out, &report)?;
    }
    if a.controls > 0 {
        let t = Instant::now();
        for (k, kind) in ControlKind::ALL.into_iter().enumerate() {
            if k >= report.controls.len() {
                let r = negative_controls(&params, &[kind], a.controls, &noise)?;
                report.controls.extend(r);
                save(out, &report)?;
            }
            let c = &report.controls[k];
            println!(
                "control {:18} trials {:3}  physics successes {:3}  expected label ({}) {:3} ({} after unstable)  z-drop successes {:3}/{:3}  {:?}",
                c.kind.name(),
                c.trials,
                c.successes,
                c.kind.expected().unwrap_or("any failure"),
                c.expected_label,
                c.expected_after_unstable,
                c.zdrop_successes,
                c.placed,
                c.labels
            );
        }
        println!("controls: {:.1} s", t.elapsed().as_secs_f64());
    }
    if !report.complete {
        report.complete = true;
        save(out, &report)?;
    }
    Ok(())
}
