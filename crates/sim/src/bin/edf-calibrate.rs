//! `edf-calibrate`: the scripted oracle's success rates under the rapier evaluator, and the
//! negative controls, for every task × scenario (docs/BENCHMARK_DESIGN.md §3.7).
//!
//! ```text
//! cargo run --release -p edf-sim --bin edf-calibrate -- [--episodes 100] [--first 0] [--controls 10] \
//!     [--tasks all|mug-on-hanger,...] [--scenarios all|default,...] [--out report.json] \
//!     [--replay DIR] [--param NAME=VALUE ...] [--noise MM,DEG]
//! ```
//!
//! Prints one line per task × scenario (pick rate, place rate conditional on the pick, legacy
//! z-drop rate, first-failure-label histogram, wall time, then the failed episodes as
//! `index:label`) and one per negative control, and
//! writes the full [`CalibrationReport`] as JSON when `--out` is given. `--replay DIR` writes an
//! MCAP replay (Foxglove) of the run's first episode (`--first`, default 0) of each task ×
//! scenario, every step of it, as `DIR/<task>_<scenario>_<index>.mcap`; so `--first 37
//! --episodes 1 --replay DIR` replays episode 37. Evaluation episodes
//! `first..first + episodes` (seeds from 10 000); rayon runs episodes in parallel (`RAYON_NUM_THREADS`).
//! `--param` overrides one field of the frozen `EvalParams` (for sensitivity runs), e.g.
//! `--param finger_force=40`. `--noise MM,DEG` sets the oracle's pose noise (RMS translation in
//! millimetres, RMS rotation in degrees; default 3,5) for the noise sweep of docs/BENCHMARK_DESIGN.md §3.7.

use anyhow::{Context, Result, bail};
use edf_sim::calibrate::{CalibrationReport, ControlKind, calibrate_scenario, negative_controls};
use edf_sim::camera::{CameraRig, RenderConfig};
use edf_sim::demo::{DemoNoise, PoseNoise};
use edf_sim::eval::replay::write_replay;
use edf_sim::eval::{EvalParams, Evaluator, Trace};
use edf_sim::observe::workspace;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use std::path::PathBuf;
use std::time::Instant;

struct Args {
    episodes: u64,
    first: u64,
    controls: usize,
    tasks: Vec<Task>,
    scenarios: Vec<Scenario>,
    out: Option<PathBuf>,
    replay: Option<PathBuf>,
    params: EvalParams,
    noise: PoseNoise,
}

fn list<T>(s: &str, all: &[T]) -> Result<Vec<T>>
where
    T: Copy + std::str::FromStr,
    T::Err: std::error::Error + Send + Sync + 'static,
{
    if s == "all" {
        return Ok(all.to_vec());
    }
    s.split(',')
        .map(|x| x.parse::<T>().map_err(anyhow::Error::from))
        .collect()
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
        replay: None,
        params: EvalParams::default(),
        noise: PoseNoise::default(),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().with_context(|| format!("{k} needs a value"));
        match k.as_str() {
            "--episodes" => a.episodes = val()?.parse()?,
            "--first" => a.first = val()?.parse()?,
            "--controls" => a.controls = val()?.parse()?,
            "--tasks" => a.tasks = list(&val()?, &Task::ALL)?,
            "--scenarios" => a.scenarios = list(&val()?, &Scenario::ALL)?,
            "--out" => a.out = Some(PathBuf::from(val()?)),
            "--replay" => a.replay = Some(PathBuf::from(val()?)),
            "--param" => a.params = with_param(&a.params, &val()?)?,
            "--noise" => a.noise = noise(&val()?)?,
            other => bail!(
                "unknown argument {other:?} (expected --episodes, --first, --controls, --tasks, --scenarios, --out, --replay, --param NAME=VALUE, --noise MM,DEG)"
            ),
        }
    }
    Ok(a)
}

fn replay(
    ev: &Evaluator,
    task: Task,
    scenario: Scenario,
    index: u64,
    noise: &DemoNoise,
    dir: &std::path::Path,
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
    let path = dir.join(format!("{task}_{scenario}_{index}.mcap"));
    write_replay(&path, &scene, &cloud, &trace)?;
    println!("replay: {}", path.display());
    Ok(())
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
    let mut report = CalibrationReport {
        params: params.clone(),
        noise: [a.noise.translation, a.noise.rotation],
        scenarios: Vec::new(),
        controls: Vec::new(),
    };
    for &task in &a.tasks {
        let ev = Evaluator::new(task, params.clone());
        for &scenario in &a.scenarios {
            let t = Instant::now();
            let (stats, outcomes) = calibrate_scenario(&ev, scenario, a.first, a.episodes, &noise)?;
            println!(
                "{task:17} {scenario:18} pick {:5.1}%  place|pick {:5.1}%  per step {:5.1}% / {:5.1}% of {}  z-drop {:5.1}%  slip {:.1} mm  {:6.1} s  {:?}",
                100.0 * stats.pick_rate(),
                100.0 * stats.place_rate(),
                100.0 * stats.step_pick_rate(),
                100.0 * stats.step_place_rate(),
                stats.step_attempts,
                100.0 * stats.zdrop as f64 / stats.episodes.max(1) as f64,
                1000.0 * stats.median_slip,
                t.elapsed().as_secs_f64(),
                stats.labels
            );
            // Which episodes failed, and how (for `pick_debug`).
            let failed: Vec<String> = outcomes
                .iter()
                .filter_map(|o| o.failure_label().map(|l| format!("{}:{l}", o.index)))
                .collect();
            if !failed.is_empty() {
                println!("  failed episodes: {}", failed.join(" "));
            }
            report.scenarios.push(stats);
            if let Some(dir) = &a.replay {
                replay(&ev, task, scenario, a.first, &noise, dir)?;
            }
        }
    }
    if a.controls > 0 {
        let t = Instant::now();
        report.controls = negative_controls(&params, &ControlKind::ALL, a.controls, &noise)?;
        for c in &report.controls {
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
    if let Some(out) = &a.out {
        edf_data::atomic::write_file(out, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    Ok(())
}
