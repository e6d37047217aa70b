//! Kill and resume through the command line: a tiny `edf train --checkpoint-every 1` is
//! killed (SIGKILL) once a checkpoint names step 2, then run again; every model's final
//! tensors and loss history equal those of an uninterrupted run, with one training job and
//! with two. While the first killed run trains, a second `edf train` of the same run is
//! refused, naming the process that holds the model.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use edf_cli::run::{ModelId, RunDir};

const EDF: &str = env!("CARGO_BIN_EXE_edf");

fn train(out: &Path, jobs: usize) -> Command {
    let mut c = Command::new(EDF);
    c.args(["train", "--seed", "3", "--demos", "1", "--steps", "3"])
        .args([
            "--critic-steps",
            "2",
            "--camera",
            "64x48",
            "--checkpoint-every",
            "1",
        ])
        .args(["--quiet", "--jobs", &jobs.to_string(), "--out"])
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

fn run_to_end(out: &Path, jobs: usize) {
    let o = train(out, jobs).output().unwrap();
    assert!(
        o.status.success(),
        "edf train failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The highest step any model's manifest names.
fn max_step(run: &RunDir) -> u64 {
    ModelId::all()
        .into_iter()
        .filter_map(|id| edf_cli::checkpoint::read_manifest(&run.model_dir(id)).ok())
        .map(|m| m.step)
        .max()
        .unwrap_or(0)
}

fn wait_for_step(child: &mut Child, run: &RunDir, step: u64) {
    let start = Instant::now();
    while max_step(run) < step {
        if let Some(s) = child.try_wait().unwrap() {
            panic!("edf train ended ({s}) before a checkpoint named step {step}");
        }
        assert!(start.elapsed() < Duration::from_secs(600), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn tensors(dir: &Path) -> HashMap<String, Vec<u64>> {
    let m = edf_cli::checkpoint::read_manifest(dir).unwrap();
    candle_core::safetensors::load(dir.join(&m.tensors), &Device::Cpu)
        .unwrap()
        .into_iter()
        .map(|(k, t): (String, Tensor)| {
            let t = t.flatten_all().unwrap();
            let bits = match t.dtype() {
                DType::I64 => t
                    .to_vec1::<i64>()
                    .unwrap()
                    .iter()
                    .map(|&v| v as u64)
                    .collect(),
                _ => t
                    .to_dtype(DType::F32)
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
                    .iter()
                    .map(|v| u64::from(v.to_bits()))
                    .collect(),
            };
            (k, bits)
        })
        .collect()
}

/// The loss history without the timing field.
fn history(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("steps_per_second");
            v
        })
        .collect()
}

fn same_models(a: &RunDir, b: &RunDir, what: &str) {
    for id in ModelId::all() {
        let (da, db) = (a.model_dir(id), b.model_dir(id));
        let (ma, mb) = (
            edf_cli::checkpoint::read_manifest(&da).unwrap(),
            edf_cli::checkpoint::read_manifest(&db).unwrap(),
        );
        assert_eq!(ma, mb, "{what}: {id} manifest");
        let (ta, tb) = (tensors(&da), tensors(&db));
        assert_eq!(
            ta.keys().collect::<std::collections::BTreeSet<_>>(),
            tb.keys().collect::<std::collections::BTreeSet<_>>(),
            "{what}: {id} tensor names"
        );
        for (k, v) in &ta {
            assert!(tb[k] == *v, "{what}: {id} tensor {k} differs");
        }
        let (ha, hb) = (history(&da), history(&db));
        assert_eq!(ha.len() as u64, ma.step, "{what}: {id} one line per step");
        assert_eq!(ha, hb, "{what}: {id} metrics.jsonl");
        let leftovers: Vec<PathBuf> = std::fs::read_dir(&db)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().ends_with(".tmp"))
            .collect();
        assert!(leftovers.is_empty(), "{what}: {id} {leftovers:?}");
    }
}

#[test]
fn a_killed_training_resumes_to_the_uninterrupted_result() {
    let tmp = tempfile::tempdir().unwrap();
    let reference = RunDir::new(tmp.path().join("reference"));
    run_to_end(reference.root(), 1);
    for jobs in [1, 2] {
        let killed = RunDir::new(tmp.path().join(format!("killed-{jobs}")));
        // The same dataset (generating it again would give the same file, only slower).
        std::fs::create_dir_all(killed.dataset_path().parent().unwrap()).unwrap();
        std::fs::copy(reference.dataset_path(), killed.dataset_path()).unwrap();
        let mut child = train(killed.root(), jobs).spawn().unwrap();
        if jobs == 1 {
            wait_for_step(&mut child, &killed, 1);
            let o = train(killed.root(), jobs).output().unwrap();
            let e = String::from_utf8_lossy(&o.stderr);
            assert!(
                !o.status.success()
                    && e.contains("train.lock")
                    && e.contains(&format!("process {}", child.id())),
                "a second trainer of the run: {e}"
            );
        }
        wait_for_step(&mut child, &killed, 2);
        child.kill().unwrap();
        child.wait().unwrap();
        let unfinished = ModelId::all().into_iter().any(|id| {
            edf_cli::checkpoint::read_manifest(&killed.model_dir(id))
                .map_or(true, |m| m.step < m.train.steps)
        });
        assert!(unfinished, "--jobs {jobs}: the kill came after the end");
        run_to_end(killed.root(), jobs);
        same_models(&reference, &killed, &format!("--jobs {jobs}"));
    }
}
