//! The command-line tools refuse to write into the repository's `fixtures/`, before doing any
//! work, and say which argument and which directory.

use std::path::PathBuf;
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("edf-sim-bins-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("fixtures")).unwrap();
    d
}

fn refused(bin: &str, args: &[&str], flag: &str, target: &std::path::Path) {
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
