//! The guards of the commands' outputs and arguments: `fixtures/` is never written (a
//! symbolic link does not get around it), an export never goes into its own run, an existing
//! evaluation report is not replaced without `--force`, and the integer and size limits of
//! the arguments are argument errors naming the argument and the limit.

use std::path::{Path, PathBuf};

use clap::Parser;
use edf_cli::eval::{EvalArgs, run as eval};
use edf_cli::run::{ModelId, PresetName, RunDir, RunInfo};
use edf_cli::train::{ExportArgs, TrainArgs, export_run, run as train};
use edf_model::Trainer;
use edf_sim::spec::Task;

mod common;
use common::tiny_info as info;

/// A run whose six untrained checkpoints claim to be finished (enough for export and eval).
fn finished_run(root: &Path) -> RunDir {
    let run = RunDir::new(root);
    run.write_info(&info()).unwrap();
    for id in ModelId::all() {
        let (m, t) = edf_cli::train::model_configs(&info(), id, 1);
        let dir = run.model_dir(id);
        Trainer::new(&m, t).unwrap().save_checkpoint(&dir).unwrap();
        let p = dir.join("checkpoint.json");
        let mut j: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
        j["step"] = 1.into();
        std::fs::write(&p, serde_json::to_vec_pretty(&j).unwrap()).unwrap();
    }
    run
}

/// `tmp/fixtures/checkpoints` and a symbolic link `tmp/link` to it.
fn fixtures_link(tmp: &Path) -> (PathBuf, PathBuf) {
    let fixtures = tmp.join("fixtures/checkpoints");
    std::fs::create_dir_all(&fixtures).unwrap();
    let link = tmp.join("link");
    std::os::unix::fs::symlink(&fixtures, &link).unwrap();
    (fixtures, link)
}

fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(snapshot(&p));
        } else {
            out.push((p.clone(), std::fs::read(&p).unwrap()));
        }
    }
    out.sort();
    out
}

fn train_args(out: &Path) -> TrainArgs {
    TrainArgs {
        task: Task::MugOnHanger,
        preset: PresetName::Cpu,
        out: Some(out.to_owned()),
        seed: 0,
        demos: Some(1),
        steps: Some(1),
        place_steps: None,
        place_width: None,
        place_scale_augment: None,
        ema: None,
        critic_steps: Some(1),
        only: Vec::new(),
        jobs: Some(1),
        lr: None,
        origins: None,
        place_origins: None,
        checkpoint_every: 1,
        camera: Some([64, 48]),
        quiet: true,
        model: edf_cli::run::ModelKind::Edf,
        segmentation: None,
    }
}

fn quick(run: &Path, out: &Path) -> EvalArgs {
    EvalArgs {
        no_mcap: true,
        no_png: true,
        ..common::quick_eval(run, out)
    }
}

#[test]
fn export_is_refused_into_its_own_run_and_into_fixtures_without_force() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    finished_run(&run_dir);
    let before = snapshot(&run_dir);
    let export = |out: PathBuf, force: bool| {
        export_run(&ExportArgs {
            run: run_dir.clone(),
            out,
            force,
        })
    };
    for out in [
        run_dir.clone(),
        run_dir.join("."),
        run_dir.join("models"),
        tmp.path().join("run/../run"),
        tmp.path().to_path_buf(),
    ] {
        let e = format!("{:#}", export(out.clone(), false).unwrap_err());
        assert!(
            e.contains("--out") && e.contains("run being exported"),
            "{}: {e}",
            out.display()
        );
    }
    // Through a symbolic link to the run as well.
    std::os::unix::fs::symlink(&run_dir, tmp.path().join("run-link")).unwrap();
    let e = format!(
        "{:#}",
        export(tmp.path().join("run-link"), false).unwrap_err()
    );
    assert!(e.contains("run being exported"), "{e}");
    assert_eq!(snapshot(&run_dir), before, "the run was not touched");

    let (fixtures, link) = fixtures_link(tmp.path());
    let e = format!("{:#}", export(link.join("shipped"), false).unwrap_err());
    assert!(e.contains("fixtures") && e.contains("--force"), "{e}");
    assert!(!fixtures.join("shipped").exists());
    export(link.join("shipped"), true).expect("--force replaces the shipped checkpoint");
    assert!(fixtures.join("shipped/run.json").exists());
    export(tmp.path().join("elsewhere"), false).expect("an ordinary directory");
}

#[test]
fn train_and_eval_refuse_fixtures_and_out_of_range_arguments() {
    let tmp = tempfile::tempdir().unwrap();
    let (fixtures, link) = fixtures_link(tmp.path());
    let e = format!("{:#}", train(&train_args(&link.join("run"))).unwrap_err());
    assert!(e.contains("--out") && e.contains("fixtures"), "{e}");
    assert_eq!(std::fs::read_dir(&fixtures).unwrap().count(), 0);

    // A run directory of another run: the argument errors come first (else the clash would).
    let other = tmp.path().join("other");
    RunDir::new(&other)
        .write_info(&RunInfo { seed: 99, ..info() })
        .unwrap();
    let mut a = train_args(&other);
    a.checkpoint_every = 0;
    let e = format!("{:#}", train(&a).unwrap_err());
    assert!(e.contains("--checkpoint-every 0"), "{e}");
    let mut a = train_args(&other);
    a.demos = Some(10_001);
    let e = format!("{:#}", train(&a).unwrap_err());
    assert!(e.contains("--demos 10001") && e.contains("10000"), "{e}");

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }
    for cam in ["4096x4096", "2048x2048", "4097x8", "7x100"] {
        let e = Cli::try_parse_from(["edf", "--camera", cam])
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("camera resolution") && (e.contains("at most") || e.contains("8 to 2048")),
            "{cam}: {e}"
        );
    }
    Cli::try_parse_from(["edf", "--camera", "1280x1024"]).unwrap();

    let run_dir = tmp.path().join("run");
    finished_run(&run_dir);
    let e = format!(
        "{:#}",
        eval(&quick(&run_dir, &link.join("report"))).unwrap_err()
    );
    assert!(e.contains("--out") && e.contains("fixtures"), "{e}");
    assert_eq!(std::fs::read_dir(&fixtures).unwrap().count(), 0);
    let out = tmp.path().join("report");
    // The last index past u64, past 2^32 - 1 (the 32-bit stream of episode_rng), and an
    // episode count whose product with the 7 scenarios of `all` passes u64.
    for (first, n) in [
        (u64::MAX, 2),
        (u64::MAX - 5, 10),
        ((1 << 32) - 1, 2),
        (1 << 32, 1),
        (0, u64::MAX),
        (0, u64::MAX / 4),
    ] {
        let mut a = quick(&run_dir, &out);
        (a.first_episode, a.episodes) = (first, n);
        a.scenario = "all".into();
        let e = format!("{:#}", eval(&a).unwrap_err());
        assert!(
            e.contains(&format!("--first-episode {first} --episodes {n}")) && e.contains("2^32"),
            "{e}"
        );
    }
    for (what, samples) in [("--pick-samples", 1001), ("--place-samples", 100_000)] {
        let mut a = quick(&run_dir, &out);
        if what == "--pick-samples" {
            a.pick_samples = samples;
        } else {
            a.place_samples = samples;
        }
        let e = format!("{:#}", eval(&a).unwrap_err());
        assert!(
            e.contains(&format!("{what} {samples}")) && e.contains("at most 1000"),
            "{e}"
        );
    }
    assert!(!out.exists(), "no refused evaluation wrote anything");
    // A run description with an oversized camera is refused when it is read.
    let big = tmp.path().join("big");
    std::fs::create_dir_all(&big).unwrap();
    let mut j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_dir.join("run.json")).unwrap()).unwrap();
    j["camera"] = serde_json::json!([4096, 4096]);
    std::fs::write(big.join("run.json"), j.to_string()).unwrap();
    let e = format!("{:#}", eval(&quick(&big, &out)).unwrap_err());
    assert!(e.contains("run.json") && e.contains("camera"), "{e}");
}

#[test]
fn diagnose_refuses_fixtures_and_too_many_held_out_demonstrations() {
    use edf_cli::diagnose::{DiagnoseArgs, Diagnosis, RecallArgs, SelectionArgs, run};
    let tmp = tempfile::tempdir().unwrap();
    let (fixtures, link) = fixtures_link(tmp.path());
    let run_dir = tmp.path().join("run");
    finished_run(&run_dir);
    let recall = |out: Option<PathBuf>, held_out: u64| DiagnoseArgs {
        what: Diagnosis::Recall(RecallArgs {
            run: run_dir.clone(),
            held_out,
            steps: 1,
            dtau: 0.02,
            only: vec!["pick-low".into()],
            out,
            seed: 0,
        }),
    };
    let e = format!(
        "{:#}",
        run(&recall(Some(link.join("recall.json")), 0)).unwrap_err()
    );
    assert!(e.contains("--out") && e.contains("fixtures"), "{e}");
    let selection = DiagnoseArgs {
        what: Diagnosis::Selection(SelectionArgs {
            eval: tmp.path().join("no-report"),
            out: Some(link.join("selection.json")),
            seed: 0,
            radius_mm: vec![1.5],
            push_out_mm: 0.0,
        }),
    };
    let e = format!("{:#}", run(&selection).unwrap_err());
    assert!(e.contains("--out") && e.contains("fixtures"), "{e}");
    assert_eq!(std::fs::read_dir(&fixtures).unwrap().count(), 0);
    // The run has 1 demonstration: demonstration indices 1..=9999 are left for held-out ones.
    for held_out in [10_000, u64::MAX] {
        let e = format!("{:#}", run(&recall(None, held_out)).unwrap_err());
        assert!(
            e.contains(&format!("--held-out {held_out}")) && e.contains("at most 9999"),
            "{e}"
        );
    }
}

#[test]
fn eval_keeps_an_existing_report_unless_forced() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    finished_run(&run_dir);
    let out = tmp.path().join("report");
    eval(&quick(&run_dir, &out)).unwrap();
    let report = out.join(edf_cli::eval::report::REPORT_JSON);
    let first = std::fs::read(&report).unwrap();
    let mut a = quick(&run_dir, &out);
    a.seed = 1;
    let e = format!("{:#}", eval(&a).unwrap_err());
    assert!(
        e.contains("report.json") && e.contains("--resume") && e.contains("--force"),
        "{e}"
    );
    assert_eq!(
        std::fs::read(&report).unwrap(),
        first,
        "the report was kept"
    );
    a.force = true;
    eval(&a).expect("--force replaces it");
    let replaced: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(replaced["settings"]["seed"], 1);
}

/// `value` without its timing fields (`*_s`), which differ between runs.
fn untimed(mut value: serde_json::Value) -> serde_json::Value {
    match &mut value {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !k.ends_with("_s"));
            for v in m.values_mut() {
                *v = untimed(v.take());
            }
        }
        serde_json::Value::Array(a) => {
            for v in a.iter_mut() {
                *v = untimed(v.take());
            }
        }
        _ => {}
    }
    value
}

#[test]
fn a_resumed_report_keeps_its_episodes_and_adds_fresh_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    finished_run(&run_dir);
    let read = |dir: &Path| -> serde_json::Value {
        serde_json::from_slice(
            &std::fs::read(dir.join(edf_cli::eval::report::REPORT_JSON)).unwrap(),
        )
        .unwrap()
    };
    let out = tmp.path().join("report");
    eval(&quick(&run_dir, &out)).unwrap();
    let first = read(&out)["episodes"][0][0].clone();
    let mut a = quick(&run_dir, &out);
    a.episodes = 2;
    a.resume = true;
    eval(&a).unwrap();
    let resumed = read(&out);
    let eps = resumed["episodes"][0].as_array().unwrap();
    assert_eq!(eps.len(), 2);
    assert_eq!(
        serde_json::to_string(&eps[0]).unwrap(),
        serde_json::to_string(&first).unwrap(),
        "episode 0 kept as it was, timings included"
    );
    let fresh_dir = tmp.path().join("fresh");
    let mut f = quick(&run_dir, &fresh_dir);
    f.first_episode = 1;
    eval(&f).unwrap();
    let fresh = read(&fresh_dir)["episodes"][0][0].clone();
    assert_eq!(fresh["result"]["index"], 1);
    assert_eq!(untimed(eps[1].clone()), untimed(fresh));
}
