//! The command-line tools refuse to write into the repository's `fixtures/`, before doing any
//! work, and say which argument and which directory; `edf-calibrate` range-checks its
//! arguments, writes its report as it goes and resumes it (refusing other settings).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("edf-sim-bins-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("fixtures")).unwrap();
    d
}

fn refused(bin: &str, args: &[&str], flag: &str, target: &Path) {
    let out = Command::new(bin).args(args).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{bin} {args:?} succeeded: {err}");
    assert!(
        err.contains(flag) && err.contains("fixtures") && err.contains("never written"),
        "{err}"
    );
    assert!(!target.exists(), "{} was written", target.display());
}

#[test]
fn edf_demos_refuses_an_output_inside_fixtures() {
    let d = scratch("demos");
    let out = d.join("fixtures/demos");
    let o = out.to_str().unwrap();
    refused(
        env!("CARGO_BIN_EXE_edf-demos"),
        &["--task", "mug-on-hanger", "--out", o, "--episodes", "1"],
        "--out",
        &out,
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn edf_calibrate_refuses_a_report_or_replays_inside_fixtures() {
    let d = scratch("calibrate");
    let report = d.join("fixtures/report.json");
    let replays = d.join("fixtures/replays");
    refused(
        env!("CARGO_BIN_EXE_edf-calibrate"),
        &["--episodes", "1", "--out", report.to_str().unwrap()],
        "--out",
        &report,
    );
    refused(
        env!("CARGO_BIN_EXE_edf-calibrate"),
        &["--episodes", "1", "--replay", replays.to_str().unwrap()],
        "--replay",
        &replays,
    );
    let _ = std::fs::remove_dir_all(&d);
}

const CALIBRATE: &str = env!("CARGO_BIN_EXE_edf-calibrate");

/// `edf-calibrate ARGS` on one rayon thread: (success, stdout, stderr).
fn calibrate(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(CALIBRATE)
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn edf_calibrate_refuses_out_of_range_arguments_naming_the_flag() {
    let d = scratch("calibrate-args");
    let out = d.join("report.json");
    let o = out.to_str().unwrap();
    for (args, needles) in [
        (
            vec!["--episodes", "100001"],
            vec!["--episodes 100001", "at most 100000"],
        ),
        (
            vec!["--episodes", "-1"],
            vec!["--episodes \"-1\"", "whole number"],
        ),
        (vec!["--episodes"], vec!["--episodes needs a value"]),
        (
            vec!["--first", "4294967295", "--episodes", "2"],
            vec!["--first 4294967295 --episodes 2", "2^32"],
        ),
        (
            vec!["--first", "18446744073709551615", "--episodes", "2"],
            vec!["--first 18446744073709551615", "at most 4294967295"],
        ),
        (
            vec!["--controls", "1001"],
            vec!["--controls 1001", "at most 1000"],
        ),
        (vec!["--batch", "0"], vec!["--batch 0", "at least 1"]),
        (
            vec!["--tasks", "mug-on-hanger,"],
            vec!["--tasks", "unknown task \"\""],
        ),
        (
            vec!["--tasks", "mug"],
            vec!["--tasks", "unknown task \"mug\""],
        ),
        (
            vec!["--tasks", "mug-on-hanger,mug-on-hanger"],
            vec!["--tasks", "listed twice"],
        ),
        (
            vec!["--scenarios", "kitchen"],
            vec!["--scenarios", "kitchen"],
        ),
        (
            vec!["--episodes", "0", "--controls", "0"],
            vec!["nothing to run"],
        ),
    ] {
        let mut all = vec!["--out", o];
        all.extend(args.iter().copied());
        let (ok, _, err) = calibrate(&all);
        assert!(!ok, "{all:?} succeeded");
        for n in &needles {
            assert!(err.contains(n), "{all:?}: {n:?} not in {err}");
        }
        assert!(!out.exists(), "{all:?} wrote a report");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// The report at `p` as JSON, once it parses.
fn report(p: &Path) -> Option<serde_json::Value> {
    serde_json::from_slice(&std::fs::read(p).ok()?).ok()
}

/// Episodes finished in the report (finished cells and the cell in progress).
fn episodes_done(r: &serde_json::Value) -> u64 {
    let cells: u64 = r["scenarios"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["episodes"].as_u64().unwrap())
        .sum();
    cells
        + r["partial"]["episodes"]
            .as_array()
            .map_or(0, |e| e.len() as u64)
}

#[test]
fn edf_calibrate_writes_its_report_as_it_goes_and_resumes_it() {
    let d = scratch("calibrate-resume");
    let run = |out: &Path| -> Vec<String> {
        let mut v: Vec<String> = [
            "--tasks",
            "bottles-on-shelf,mug-on-hanger",
            "--scenarios",
            "default",
            "--episodes",
            "3",
            "--controls",
            "1",
            "--batch",
            "1",
            "--out",
        ]
        .map(String::from)
        .to_vec();
        v.push(out.to_str().unwrap().to_owned());
        v
    };
    let reference = d.join("reference.json");
    let (ok, _, err) = calibrate(&strs(&run(&reference)));
    assert!(ok, "{err}");
    let full = std::fs::read(&reference).unwrap();
    let r = report(&reference).unwrap();
    assert_eq!(r["complete"], true);
    assert_eq!(r["scenarios"].as_array().unwrap().len(), 2);
    assert_eq!(r["controls"].as_array().unwrap().len(), 6);
    assert!(r.get("partial").is_none());

    // Killed (SIGKILL) once the report holds a finished episode of the first cell, then of the
    // second: the report on disk is a consistent partial one, and running the same command
    // again completes it to the uninterrupted run's report, byte for byte.
    for (at, name) in [(1, "killed-1.json"), (4, "killed-4.json")] {
        let killed = d.join(name);
        let mut child = Command::new(CALIBRATE)
            .args(run(&killed))
            .env("RAYON_NUM_THREADS", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let start = Instant::now();
        while report(&killed).is_none_or(|r| episodes_done(&r) < at) {
            if let Some(s) = child.try_wait().unwrap() {
                panic!("edf-calibrate ended ({s}) before its report held {at} episodes");
            }
            assert!(start.elapsed() < Duration::from_secs(300), "no report");
            std::thread::sleep(Duration::from_millis(5));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        let partial = report(&killed).unwrap();
        assert_eq!(partial["complete"], false, "the kill came after the end");
        assert!(episodes_done(&partial) < 6);
        if at == 1 {
            refuses_other_settings(&killed, &run);
        }
        let (ok, stdout, err) = calibrate(&strs(&run(&killed)));
        assert!(ok, "{err}");
        assert!(stdout.contains("resuming"), "{stdout}");
        assert_eq!(
            std::fs::read(&killed).unwrap(),
            full,
            "killed at {at}: resumed"
        );
    }
    // Once complete, running it again changes nothing.
    let (ok, stdout, _) = calibrate(&strs(&run(&reference)));
    assert!(ok && stdout.contains("nothing left to run"), "{stdout}");
    assert_eq!(std::fs::read(&reference).unwrap(), full);

    // Cut at the cell boundary, and in the middle of the controls.
    let mut cut = r.clone();
    cut["scenarios"].as_array_mut().unwrap().pop();
    cut["controls"] = serde_json::json!([]);
    cut["complete"] = false.into();
    let mut some_controls = r.clone();
    some_controls["controls"]
        .as_array_mut()
        .unwrap()
        .truncate(2);
    some_controls["complete"] = false.into();
    let mid = d.join("mid.json");
    for c in [cut, some_controls] {
        std::fs::write(&mid, serde_json::to_vec_pretty(&c).unwrap()).unwrap();
        let (ok, _, err) = calibrate(&strs(&run(&mid)));
        assert!(ok, "{err}");
        assert_eq!(std::fs::read(&mid).unwrap(), full);
    }

    // --force replaces a report of other settings; a file that is no report is refused.
    let base = run(&mid);
    let mut args = strs(&base);
    args.extend(["--episodes", "1", "--controls", "0", "--force"]);
    let (ok, _, err) = calibrate(&args);
    assert!(ok, "{err}");
    assert_eq!(report(&mid).unwrap()["scenarios"][0]["episodes"], 1);
    std::fs::write(&mid, b"{ not json").unwrap();
    let (ok, _, err) = calibrate(&strs(&run(&mid)));
    assert!(!ok && err.contains("not a calibration report"), "{err}");
    assert_eq!(std::fs::read(&mid).unwrap(), b"{ not json");
    let _ = std::fs::remove_dir_all(&d);
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// A run of other settings than the partial report at `killed` is refused, naming the setting,
/// and leaves the report as it was.
fn refuses_other_settings(killed: &Path, run: &dyn Fn(&Path) -> Vec<String>) {
    let before = std::fs::read(killed).unwrap();
    let k = killed.to_str().unwrap();
    let base = run(killed);
    for (change, needles) in [
        (
            vec!["--episodes", "4"],
            vec!["--episodes 3", "--episodes 4"],
        ),
        (
            vec!["--param", "finger_force=40"],
            vec!["--param finger_force=", "=40"],
        ),
        (vec!["--noise", "2,5"], vec!["--noise 3,5", "--noise 2,5"]),
        (
            vec!["--controls", "2"],
            vec!["--controls 1", "--controls 2"],
        ),
        (vec!["--first", "1"], vec!["--first 0", "--first 1"]),
        (
            vec!["--tasks", "mug-on-hanger,bottles-on-shelf"],
            vec![
                "--tasks bottles-on-shelf,mug-on-hanger",
                "--tasks mug-on-hanger,bottles-on-shelf",
            ],
        ),
        (
            vec!["--scenarios", "default,combined"],
            vec!["--scenarios default,", "--scenarios default,combined"],
        ),
    ] {
        let mut args = strs(&base);
        args.extend(change.iter().copied());
        let (ok, _, err) = calibrate(&args);
        assert!(!ok, "{change:?} succeeded");
        assert!(err.contains(k) && err.contains("--force"), "{err}");
        for n in &needles {
            assert!(err.contains(n), "{change:?}: {n:?} not in {err}");
        }
        assert_eq!(std::fs::read(killed).unwrap(), before, "{change:?}");
    }
}

/// Without the asset cache, the mesh scenario's rows are skipped with the missing file and the
/// command that fetches it; so is a task that has no mesh asset (no episode runs).
#[test]
fn edf_calibrate_skips_the_mesh_scenario_without_its_asset() {
    let d = scratch("calibrate-no-assets");
    let o = Command::new(CALIBRATE)
        .args([
            "--tasks",
            "mug-on-hanger,bottles-on-shelf",
            "--scenarios",
            "unseen-instances-mesh",
            "--episodes",
            "1",
            "--controls",
            "0",
        ])
        .env("RAYON_NUM_THREADS", "1")
        .env("EDF_ASSETS", d.join("empty-cache"))
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let mug = out
        .lines()
        .find(|l| l.starts_with("mug-on-hanger"))
        .expect("a mug line");
    assert!(
        mug.contains("skipped")
            && mug.contains("empty-cache/pybullet/objects/mug.obj")
            && mug.contains("cargo xtask assets"),
        "{out}"
    );
    let bottle = out
        .lines()
        .find(|l| l.starts_with("bottles-on-shelf"))
        .expect("a bottle line");
    assert!(
        bottle.contains("skipped") && bottle.contains("no mesh asset ships for bottles-on-shelf"),
        "{out}"
    );
    assert!(!out.contains("pick "), "an episode ran: {out}");
    let _ = std::fs::remove_dir_all(&d);
}
