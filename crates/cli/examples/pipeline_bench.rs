//! The real-pipeline bench (`cargo xtask bench`): the training-step time of the six models of a
//! task on its own scripted demonstrations, and the stage times of one evaluation episode of the
//! shipped checkpoint, in the `edf` binary's process setup (mimalloc keeps freed memory, candle's
//! barrier spin limit 50).
//!
//! ```text
//! cargo xtask bench [--task T] [--preset cpu|reference] [--steps N] [--demos D]
//!                   [--models pick-low,…] [--episode E] [--no-episode] [--json FILE]
//! ```
//!
//! Training: `D` demonstrations of the task's default scenario are scripted and filtered in
//! physics as `edf train` does (its cameras, its preprocessing), and each model runs `N` steps
//! of its `edf train` configuration (preset, learning rate, origins, dropout, contact radii).
//! Per model it prints the median wall and CPU time (all threads of the process) of steps 2 to
//! `N` (the first warms the allocator), the medians of their forward (the loss), backward and
//! optimizer-update parts (`Trainer::last_step_timing`), the peak RSS so far, the first step's loss (a fixed seed:
//! equal losses across builds mean equal arithmetic) and the floating-point operations of the
//! fused tensor-product, linear and MLP kernels per step (`edf_equivariant::nn::kernels::flops`:
//! the arithmetic those maps need, a lower bound on a step's work) with the rate they imply
//! against one core's measured peak (an AVX2 FMA loop).
//!
//! Episode: `edf eval` of evaluation episode `E` of the default scenario with the shipped
//! checkpoint and the default sampler settings (20 pick / 10 place samples, 1000 Langevin steps
//! per stage); it prints every step's encoding, sampling and ranking times. Run it with
//! `RAYON_NUM_THREADS=1` for one core's figures.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use edf_cli::eval::{EvalArgs, evaluate, shipped_run_dir};
use edf_cli::run::{ModelId, PresetName, RunDir};
use edf_cli::train::{examples, generate_episodes, model_configs};
use edf_equivariant::nn::kernels::flops::flops;
use edf_model::Trainer;
use edf_sim::spec::Task as SimTask;
use serde_json::json;

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (as the `edf` binary sets it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

#[derive(Parser, Debug)]
#[command(about = "Training-step and sampling times of the real pipeline")]
struct Args {
    /// The task: mug-on-hanger, bowls-on-dishes or bottles-on-shelf.
    #[arg(long, default_value = "mug-on-hanger")]
    task: SimTask,
    /// Model preset of the trained models: cpu or reference.
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// Training steps per model (the median is over steps 2..=N).
    #[arg(long, default_value_t = 20)]
    steps: u64,
    /// Scripted demonstrations in the training set.
    #[arg(long, default_value_t = 2)]
    demos: u64,
    /// Comma list of the models to train (default: all six).
    #[arg(long)]
    models: Option<String>,
    /// Evaluation episode (default scenario) whose stage times are measured.
    #[arg(long, default_value_t = 0)]
    episode: u64,
    /// Skip the episode.
    #[arg(long)]
    no_episode: bool,
    /// Skip the training steps.
    #[arg(long)]
    no_train: bool,
    /// Also write the numbers as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// CPU time of every thread of this process so far, in seconds.
fn cpu_seconds() -> f64 {
    let mut ns = 0u64;
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for t in dir.flatten() {
            if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
                ns += s
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse::<u64>().ok())
                    .unwrap_or(0);
            }
        }
    }
    ns as f64 * 1e-9
}

fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let line = s.lines().find(|l| l.starts_with("VmHWM:"))?.to_owned();
            line.split_whitespace().nth(1)?.parse::<f64>().ok()
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One core's peak f32 rate (FLOP/s), measured: twelve independent AVX2 FMA chains (two FMA
/// units of four-cycle latency stay busy), best of five 50 ms runs.
fn peak_flops_per_core() -> f64 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: AVX2 and FMA were detected just above.
        return (0..5).map(|_| unsafe { fma_rate() }).fold(0.0, f64::max);
    }
    f64::NAN
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_rate() -> f64 {
    use std::arch::x86_64::*;
    const CHAINS: usize = 12;
    let mut acc = [_mm256_set1_ps(0.0); CHAINS];
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    let start = Instant::now();
    let mut iters = 0u64;
    while start.elapsed().as_secs_f64() < 0.05 {
        for _ in 0..10_000 {
            for x in &mut acc {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        iters += 10_000;
    }
    let secs = start.elapsed().as_secs_f64();
    let mut sum = [0f32; 8];
    let total = acc
        .iter()
        .fold(_mm256_set1_ps(0.0), |s, &x| _mm256_add_ps(s, x));
    // SAFETY: `sum` holds 8 floats.
    unsafe { _mm256_storeu_ps(sum.as_mut_ptr(), total) };
    // Keep the chains alive.
    std::hint::black_box(sum);
    (iters * CHAINS as u64 * 8 * 2) as f64 / secs
}

fn main() -> Result<()> {
    // SAFETY: a plain integer allocator option, and the environment before any other thread.
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
        if std::env::var_os("CANDLE_BARRIER_POOL_SPIN_LIMIT").is_none() {
            std::env::set_var("CANDLE_BARRIER_POOL_SPIN_LIMIT", "50");
        }
    }
    let args = Args::parse();
    // On a rayon worker, as the `edf` binary runs its commands (`edf_cli::pool`).
    edf_cli::pool::install(|| bench(&args))
}

fn bench(args: &Args) -> Result<()> {
    if args.steps < 2 {
        bail!(
            "--steps {}: expected at least 2 (step 1 is not timed)",
            args.steps
        );
    }
    let threads = rayon::current_num_threads();
    let peak = peak_flops_per_core();
    println!(
        "{}: {} threads; one core's measured f32 FMA peak {:.1} GFLOP/s",
        args.task.name(),
        threads,
        peak * 1e-9
    );
    let mut out = json!({
        "task": args.task.name(),
        "threads": threads,
        "peak_gflops_per_core": peak * 1e-9,
    });
    if !args.no_train {
        out["train"] = train(args, peak)?;
    }
    if !args.no_episode {
        out["episode"] = episode(args)?;
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&out)?;
        edf_data::atomic::write_file(path, text.as_bytes())
            .with_context(|| format!("--json {}", path.display()))?;
    }
    Ok(())
}

fn train(args: &Args, peak: f64) -> Result<serde_json::Value> {
    let shipped = shipped_run_dir(args.task);
    let mut info = RunDir::new(&shipped)
        .read_info()
        .with_context(|| format!("the shipped run {}", shipped.display()))?;
    info.demos = args.demos;
    info.preset = match args.preset.as_str() {
        "cpu" => PresetName::Cpu,
        "reference" => PresetName::Reference,
        p => bail!("--preset {p}: expected cpu or reference"),
    };
    let ids: Vec<ModelId> = match &args.models {
        None => ModelId::all().to_vec(),
        Some(list) => list
            .split(',')
            .map(|n| {
                ModelId::all()
                    .into_iter()
                    .find(|m| m.name() == n.trim())
                    .with_context(|| format!("--models: `{n}` is not one of the six models"))
            })
            .collect::<Result<_>>()?,
    };
    // The peak is taken over the cores the kernels' threads can use.
    let cores = rayon::current_num_threads()
        .min(std::thread::available_parallelism().map_or(1, |n| n.get()));
    let t0 = Instant::now();
    let ds = generate_episodes(&info, 0..args.demos, false)?;
    println!(
        "{} demonstration episodes ({} records) scripted in {:.1} s; preset {}, {} steps per model",
        args.demos,
        ds.demos.len(),
        t0.elapsed().as_secs_f64(),
        args.preset,
        args.steps
    );
    println!(
        "{:>13} {:>10} {:>10} {:>8} {:>8} {:>8} {:>9} {:>12} {:>11} {:>8} {:>9}",
        "model",
        "wall (s)",
        "CPU (s)",
        "fwd (s)",
        "bwd (s)",
        "upd (s)",
        "RSS (MiB)",
        "first loss",
        "GFLOP/step",
        "GFLOP/s",
        "of peak"
    );
    let mut rows = Vec::new();
    for id in ids {
        let (mcfg, mut tcfg) = model_configs(&info, id, 0);
        tcfg.steps = args.steps;
        let data = examples(&ds, id, &mcfg, tcfg.scale_augment.is_some())?;
        let mut tr = Trainer::new(&mcfg, tcfg)?;
        let (mut wall, mut cpu, mut work) = (Vec::new(), Vec::new(), Vec::new());
        let mut parts: [Vec<f64>; 3] = Default::default();
        let mut first_loss = f64::NAN;
        // The steps `edf train` takes (`Trainer::run`'s example order), one at a time so that
        // each step's forward / backward / update split can be read.
        for k in 0..args.steps {
            let before = (Instant::now(), cpu_seconds(), flops());
            let ex = &data[tr.example_index(data.len(), k)];
            let loss = tr
                .step(ex)
                .with_context(|| format!("training {} (step {k})", id.name()))?;
            if k == 0 {
                first_loss = loss.loss;
                continue;
            }
            wall.push(before.0.elapsed().as_secs_f64());
            cpu.push(cpu_seconds() - before.1);
            work.push((flops() - before.2) as f64);
            let t = tr.last_step_timing();
            for (v, x) in parts
                .iter_mut()
                .zip([t.forward_s, t.backward_s, t.update_s])
            {
                v.push(x);
            }
        }
        let (w, c, f) = (median(&wall), median(&cpu), median(&work));
        let [fw, bw, up] = parts.map(|v| median(&v));
        let rate = f / w;
        let share = rate / (peak * cores as f64);
        println!(
            "{:>13} {:>10.3} {:>10.3} {:>8.3} {:>8.3} {:>8.3} {:>9.0} {:>12.6} {:>11.3} {:>8.2} {:>8.1} %",
            id.name(),
            w,
            c,
            fw,
            bw,
            up,
            peak_rss_mib(),
            first_loss,
            f * 1e-9,
            rate * 1e-9,
            100.0 * share
        );
        rows.push(json!({
            "model": id.name(),
            "median_wall_s": w,
            "median_cpu_s": c,
            "median_forward_s": fw,
            "median_backward_s": bw,
            "median_update_s": up,
            "peak_rss_mib": peak_rss_mib(),
            "first_loss": first_loss,
            "gflop_per_step": f * 1e-9,
            "gflops": rate * 1e-9,
            "share_of_peak": share,
        }));
    }
    Ok(serde_json::Value::Array(rows))
}

fn episode(args: &Args) -> Result<serde_json::Value> {
    let dir = tempfile::tempdir()?;
    let eval = EvalArgs {
        task: Some(args.task),
        run: Some(shipped_run_dir(args.task)),
        out: Some(dir.path().to_owned()),
        episodes: 1,
        first_episode: args.episode,
        no_mcap: true,
        no_png: true,
        quiet: true,
        ..EvalArgs::defaults()
    };
    let t0 = Instant::now();
    let c0 = cpu_seconds();
    let (report, _) = evaluate(&eval).context("evaluating the shipped checkpoint")?;
    let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_seconds() - c0);
    let ep = report
        .episodes
        .first()
        .and_then(|s| s.first())
        .context("the evaluation recorded no episode")?;
    println!(
        "episode {} (default scenario, shipped checkpoint, 20/10 samples, 1000 Langevin steps per stage): {}",
        args.episode,
        if ep.result.success {
            "success"
        } else {
            "failure"
        }
    );
    println!(
        "{:>5} {:>6} {:>11} {:>11} {:>9}",
        "step", "stage", "encode (s)", "sample (s)", "rank (s)"
    );
    let mut steps = Vec::new();
    let mut sampling = 0.0;
    for s in &ep.steps {
        for (name, st) in [("pick", Some(&s.pick)), ("place", s.place.as_ref())] {
            let Some(st) = st else { continue };
            println!(
                "{:>5} {:>6} {:>11.2} {:>11.2} {:>9.3}",
                s.step, name, st.encode_s, st.sample_s, st.rank_s
            );
            sampling += st.encode_s + st.sample_s + st.rank_s;
            steps.push(json!({
                "step": s.step,
                "stage": name,
                "encode_s": st.encode_s,
                "sample_s": st.sample_s,
                "rank_s": st.rank_s,
            }));
        }
    }
    println!(
        "sampling (encode + sample + rank) {sampling:.2} s; the whole episode {wall:.1} s wall, {cpu:.1} s CPU (physics included)"
    );
    Ok(json!({
        "episode": args.episode,
        "success": ep.result.success,
        "stages": steps,
        "sampling_s": sampling,
        "wall_s": wall,
        "cpu_s": cpu,
    }))
}
