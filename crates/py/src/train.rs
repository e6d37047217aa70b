//! `diffusion_edfs.train`: `edf train` on an MCAP dataset file
//! (`edf_cli::train::run_on_dataset`), with the GIL released while the models train and taken
//! back for each call of the progress callback; Ctrl-C stops it.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use edf_cli::run::{ModelId, PresetName};
use edf_cli::train::TrainArgs;
use edf_sim::spec::Task as SimTask;
use pyo3::prelude::*;

use crate::errors::{Kind, from_anyhow, input};

/// Trains the six models of a run in `out` on the demonstrations of the MCAP file `dataset`;
/// returns the run directory. `progress(model, step, total, loss)` is called after every
/// optimizer step; an exception it raises stops the training and is re-raised, as is Ctrl-C
/// (`KeyboardInterrupt`, checked every 50 ms whatever `jobs` is).
#[pyfunction]
#[pyo3(signature = (
    dataset, out, *, task = None, preset = "cpu", seed = 0, steps = None, place_steps = None,
    place_width = None, place_scale_augment = None, ema = None, critic_steps = None, lr = None, origins = None, place_origins = None, checkpoint_every = 25, only = None,
    jobs = None, progress = None, verbose = false
))]
pub fn train(
    py: Python<'_>,
    dataset: PathBuf,
    out: PathBuf,
    task: Option<&str>,
    preset: &str,
    seed: u64,
    steps: Option<u64>,
    place_steps: Option<u64>,
    place_width: Option<usize>,
    place_scale_augment: Option<(f64, f64)>,
    ema: Option<f64>,
    critic_steps: Option<u64>,
    lr: Option<f64>,
    origins: Option<usize>,
    place_origins: Option<usize>,
    checkpoint_every: u64,
    only: Option<Vec<String>>,
    jobs: Option<usize>,
    progress: Option<Py<PyAny>>,
    verbose: bool,
) -> PyResult<PathBuf> {
    let preset: PresetName = preset
        .parse()
        .map_err(|e: anyhow::Error| input(format!("preset: {e:#}")))?;
    for (name, v) in [
        ("steps", steps),
        ("place_steps", place_steps),
        ("critic_steps", critic_steps),
        ("checkpoint_every", Some(checkpoint_every)),
    ] {
        if v == Some(0) {
            return Err(input(format!("{name}: expected at least 1, got 0")));
        }
    }
    if let Some(lr) = lr
        && !(lr.is_finite() && lr > 0.0 && lr < 1.0)
    {
        return Err(input(format!(
            "lr: expected a learning rate in (0, 1), got {lr}"
        )));
    }
    if let Some(d) = ema
        && !(d > 0.0 && d < 1.0)
    {
        return Err(input(format!(
            "ema: expected a decay in (0, 1), for example 0.99, got {d}"
        )));
    }
    if place_width == Some(0) {
        return Err(input("place_width: expected at least 1, got 0"));
    }
    if jobs == Some(0) {
        return Err(input("jobs: expected at least 1, got 0"));
    }
    if let Some(cb) = &progress
        && !cb.bind(py).is_callable()
    {
        return Err(input(
            "progress: expected a callable progress(model, step, total, loss)",
        ));
    }
    let task = match task {
        Some(t) => t
            .parse::<SimTask>()
            .map_err(|e| input(format!("task: {e}")))?,
        None => infer_task(py, &dataset)?,
    };
    let args = TrainArgs {
        task,
        preset,
        out: Some(out),
        seed,
        demos: None,
        steps,
        place_steps,
        place_width,
        place_scale_augment: place_scale_augment.map(|(lo, hi)| vec![lo, hi]),
        ema,
        critic_steps,
        only: only.unwrap_or_default(),
        jobs,
        lr,
        origins,
        place_origins,
        checkpoint_every,
        camera: None,
        quiet: !verbose,
        // The Python API trains the Diffusion-EDFs models (the SE(3)-DiF baseline through
        // `edf train --model se3dif`).
        model: edf_cli::run::ModelKind::Edf,
        segmentation: None,
    };
    // The callback's own exception, or the main thread's KeyboardInterrupt, re-raised as it is.
    let raised: Mutex<Option<PyErr>> = Mutex::new(None);
    let interrupted = AtomicBool::new(false);
    let hook = |id: ModelId, step: u64, total: u64, loss: f64| -> anyhow::Result<()> {
        if interrupted.load(Ordering::SeqCst) {
            anyhow::bail!("interrupted");
        }
        let Some(cb) = &progress else {
            return Ok(());
        };
        Python::attach(|py| {
            cb.call1(py, (id.name(), step, total, loss))
                .map(drop)
                .map_err(|e| {
                    let text = e.to_string();
                    *raised.lock().expect("callback error lock") = Some(e);
                    anyhow::anyhow!("the progress callback raised {text}")
                })
        })
    };
    // The models train on a pool worker (`edf_cli::pool`) of a thread of their own, whatever
    // `jobs` is; this (Python's) thread waits with the GIL released and checks for signals
    // every 50 ms, which only the main thread can, so that Ctrl-C stops the training at the
    // next step of each model (each keeps its last checkpoint) and raises KeyboardInterrupt.
    let done = AtomicBool::new(false);
    let res = std::thread::scope(|scope| {
        let worker = scope.spawn(|| {
            let r = edf_cli::pool::install(|| {
                edf_cli::train::run_on_dataset(&args, &dataset, Some(&hook))
            });
            done.store(true, Ordering::SeqCst);
            r
        });
        while !py.detach(|| wait_for(&done, Duration::from_millis(50))) {
            if let Err(e) = py.check_signals() {
                interrupted.store(true, Ordering::SeqCst);
                raised.lock().expect("callback error lock").get_or_insert(e);
            }
        }
        worker
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the training thread panicked")))
    });
    if let Some(e) = raised.lock().expect("callback error lock").take() {
        return Err(e);
    }
    let run = res.map_err(|e| from_anyhow(Kind::Training, &e))?;
    Ok(run.root().to_path_buf())
}

/// Whether `flag` was set within `timeout` (polled every 5 ms).
fn wait_for(flag: &AtomicBool, timeout: Duration) -> bool {
    let start = Instant::now();
    while !flag.load(Ordering::SeqCst) {
        if start.elapsed() >= timeout {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    true
}

/// The benchmark task of the first demonstration of `dataset` whose task name is one.
fn infer_task(py: Python<'_>, dataset: &std::path::Path) -> PyResult<SimTask> {
    let ds = py
        .detach(|| edf_data::read_dataset(dataset))
        .map_err(|e| from_anyhow(Kind::Io, &anyhow::Error::new(e)))?;
    ds.demos
        .iter()
        .find_map(|d| d.meta.task.parse::<SimTask>().ok())
        .ok_or_else(|| {
            input(format!(
                "task: {} names no benchmark task (mug-on-hanger, bowls-on-dishes or \
                 bottles-on-shelf) in its demonstrations; pass task=",
                dataset.display()
            ))
        })
}
