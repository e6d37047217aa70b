//! `edf eval` without the asset cache: the `unseen-instances-mesh` row is skipped with the
//! missing file and the command that fetches it, and the other scenarios run as usual.

use std::process::Command;

mod common;
use common::tiny_run;

use edf_cli::eval::report::{REPORT_JSON, Report};

#[test]
fn the_mesh_scenario_is_skipped_without_its_asset() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    tiny_run(&run);
    let out = tmp.path().join("report");
    let o = Command::new(env!("CARGO_BIN_EXE_edf"))
        .arg("eval")
        .arg("--run")
        .arg(&run)
        .args([
            "--policy",
            "oracle",
            "--episodes",
            "1",
            "--scenario",
            "unseen-instances-mesh,default",
            "--no-mcap",
            "--no-png",
            "--quiet",
        ])
        .arg("--out")
        .arg(&out)
        .env("RAYON_NUM_THREADS", "1")
        .env("EDF_ASSETS", tmp.path().join("empty-cache"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("mug-on-hanger unseen-instances-mesh: skipped")
            && e.contains("empty-cache/pybullet/objects/mug.obj")
            && e.contains("cargo xtask assets"),
        "{e}"
    );
    let report: Report =
        serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap();
    let names: Vec<&str> = report
        .scenarios
        .iter()
        .map(|s| s.scenario.as_str())
        .collect();
    assert_eq!(names, ["default"]);
}
