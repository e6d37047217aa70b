//! `edf eval --task all` through the binary, with the scripted oracle (`--policy oracle`: no
//! sampling) on tiny untrained runs standing in for the shipped checkpoints: the command runs
//! from a folder whose `fixtures/checkpoints/TASK-cpu` holds a tiny run for every task of
//! `SHIPPED_TASKS`. Checks: the table's files and rows; each task's merged report equals the
//! unsharded `edf eval` of the same range (timings apart); an interrupted table (a merged report
//! removed, a shard's report cut short) resumes to the same result; a rerun with another seed is
//! refused by the child, naming the task, the shard, the exit status and the log; `--task all
//! --run` and `--jobs` without `--task all` are refused; a task whose checkpoint is absent is
//! not evaluated and listed as such.

use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{tiny_run_of, untimed};

use edf_cli::run::ModelId;

use edf_cli::eval::report::{REPORT_JSON, Report};
use edf_cli::eval::table::{NO_SHIPPED_POLICY, TABLE_JSON, TABLE_MD, Table};
use edf_sim::spec::Task;
use serde_json::Value;

const EDF: &str = env!("CARGO_BIN_EXE_edf");

/// The options of every evaluation here: two default-scenario episodes with the oracle.
const QUICK: [&str; 8] = [
    "--policy",
    "oracle",
    "--episodes",
    "2",
    "--scenario",
    "default",
    "--no-mcap",
    "--no-png",
];

fn edf(cwd: &Path, args: &[&str], out: &Path) -> Output {
    Command::new(EDF)
        .current_dir(cwd)
        .arg("eval")
        .args(args)
        .args(QUICK)
        .arg("--out")
        .arg(out)
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap()
}

fn table(cwd: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["--task", "all", "--jobs", "2"];
    args.extend_from_slice(extra);
    edf(cwd, &args, out)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: &Output) -> String {
    let e = stderr(o);
    assert!(o.status.success(), "{e}");
    e
}

fn json(file: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(file).unwrap()).unwrap()
}

fn untimed_json(file: &Path) -> Value {
    let mut v = json(file);
    untimed(&mut v);
    v
}

fn read_table(out: &Path) -> Table {
    serde_json::from_value(json(&out.join(TABLE_JSON))).unwrap()
}

#[test]
fn the_whole_table_in_pieces_resumes_and_matches_one_process() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    // Bowls-on-dishes' checkpoint is absent here: its rows must say so.
    let shipped = [Task::MugOnHanger, Task::BottlesOnShelf];
    for task in shipped {
        let run = tiny_run_of(
            &root.join(format!("fixtures/checkpoints/{}-cpu", task.name())),
            task,
        );
        // Two logged steps of 3 s per model: the table's training time reads them.
        for id in ModelId::all() {
            let line = |step| {
                format!(
                    "{{\"step\":{step},\"example\":0,\"loss\":1.0,\"angular\":0.5,\"linear\":0.5,\"steps_per_second\":{}}}\n",
                    1.0 / 3.0
                )
            };
            std::fs::write(run.model_dir(id).join("metrics.jsonl"), line(0) + &line(1)).unwrap();
        }
    }
    let out = root.join("table");

    // Refused before anything runs: --run with --task all, --jobs with one task.
    let o = table(root, &out, &["--run", "some/run"]);
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("--task all --run some/run") && e.contains("drop --task"),
        "{e}"
    );
    let o = edf(
        root,
        &["--task", "mug-on-hanger", "--jobs", "2"],
        &root.join("one"),
    );
    let e = stderr(&o);
    assert!(
        !o.status.success() && e.contains("--jobs 2") && e.contains("--task all"),
        "{e}"
    );
    assert!(!out.exists() && !root.join("one").exists());

    let e = ok(&table(root, &out, &[]));
    for task in Task::ALL {
        let line = format!("{task}: {NO_SHIPPED_POLICY}");
        assert_eq!(e.contains(&line), !shipped.contains(&task), "{task}: {e}");
    }
    for task in &shipped {
        for i in 0..2 {
            assert!(e.contains(&format!("{task} shard {i}/2: done")), "{e}");
        }
        assert!(
            e.contains(&format!("{task}: done (2 pieces merged)")),
            "{e}"
        );
    }
    let t1 = read_table(&out);
    let md = std::fs::read_to_string(out.join(TABLE_MD)).unwrap();
    assert_eq!(md, t1.markdown());
    assert_eq!(t1.rows.len(), 3);
    assert_eq!(t1.settings.pieces, 2);
    for (row, task) in t1.rows.iter().zip(Task::ALL) {
        assert_eq!(
            (row.task.as_str(), row.scenario.as_str()),
            (task.name(), "default")
        );
        if shipped.contains(&task) {
            let sc = row.summary.as_ref().unwrap();
            assert_eq!((row.status.as_str(), sc.episodes), ("evaluated", 2));
            assert_eq!(row.report.as_deref(), Some(&*format!("{task}/report.json")));
            let line = format!("| {task} | default | 2 | {} |", sc.pick.cell());
            assert!(md.contains(&line), "{line}\n{md}");
        } else {
            assert_eq!(row.status, NO_SHIPPED_POLICY);
            assert!(row.summary.is_none() && row.report.is_none());
            let line = format!("| {task} | default | {NO_SHIPPED_POLICY} | — | — | — | — |");
            assert!(md.contains(&line), "{line}\n{md}");
        }
    }
    // Each evaluated task's training time: six models of 6 s, 0.1 min each.
    assert_eq!(
        t1.training
            .iter()
            .map(|t| t.task.as_str())
            .collect::<Vec<_>>(),
        shipped.map(|t| t.name())
    );
    for t in &t1.training {
        assert!((t.total_minutes() - 0.6).abs() < 1e-9, "{t:?}");
        let line = format!("* {}: 0.6 (pick-low 0.1, ", t.task);
        assert!(md.contains(&line), "{line}\n{md}");
    }
    // The paper's numbers beside the rows: 0.95 for the mug's default, none for bowls.
    assert_eq!(t1.rows[0].paper_total, Some(0.95));
    assert_eq!(t1.rows[1].paper_total, None);
    assert_eq!(t1.rows[2].paper_total, Some(0.83));
    assert!(md.contains("CVPR 2024, Table 1"), "{md}");

    // Each task's merged report is one unsharded process's, timings apart.
    for task in &shipped {
        let whole = root.join(format!("whole-{task}"));
        ok(&edf(root, &["--task", task.name()], &whole));
        let merged = out.join(task.name());
        let mut m = json(&merged.join(REPORT_JSON));
        let mut w = json(&whole.join(REPORT_JSON));
        assert!(untimed(&mut m) > 3 && untimed(&mut w) > 3);
        assert_eq!(m, w, "{task}: merged report.json without timings");
        assert!(m["settings"].get("shard").is_none());
        assert_eq!(m["settings"]["threads"], 1);
    }

    // Interrupted: one task's merged report gone, a shard of another cut to no episode.
    let first = shipped[0];
    let last = *shipped.last().unwrap();
    let before: Vec<Value> = shipped
        .iter()
        .map(|t| untimed_json(&out.join(t.name()).join(REPORT_JSON)))
        .collect();
    std::fs::remove_file(out.join(first.name()).join(REPORT_JSON)).unwrap();
    let cut = out.join(last.name()).join("shard-1");
    let r: Report = serde_json::from_value(json(&cut.join(REPORT_JSON))).unwrap();
    let kept = r.episodes[0].clone();
    Report::new(r.settings.clone(), vec![("default".into(), Vec::new())])
        .write(&cut)
        .unwrap();
    std::fs::remove_file(out.join(TABLE_MD)).unwrap();
    ok(&table(root, &out, &[]));
    for (t, b) in shipped.iter().zip(&before) {
        assert_eq!(
            &untimed_json(&out.join(t.name()).join(REPORT_JSON)),
            b,
            "{t}"
        );
    }
    let r: Report = serde_json::from_value(json(&cut.join(REPORT_JSON))).unwrap();
    assert!(r.complete);
    assert_eq!(
        serde_json::to_value(&r.episodes[0][0].steps).unwrap(),
        serde_json::to_value(&kept[0].steps).unwrap()
    );
    let t2 = read_table(&out);
    let strip = |t: &Table| {
        let mut v = serde_json::to_value(t).unwrap();
        untimed(&mut v);
        v
    };
    assert_eq!(strip(&t2), strip(&t1));
    assert!(out.join(TABLE_MD).exists());
    // Each run appended its child's command line to the piece's log.
    let log = std::fs::read_to_string(out.join(last.name()).join("shard-1.log")).unwrap();
    assert_eq!(log.matches("== RAYON_NUM_THREADS=1 ").count(), 2, "{log}");
    assert!(
        log.contains("--shard 1/2") && log.contains("--resume"),
        "{log}"
    );

    // Another seed on a rerun: the child refuses its shard's report, the command names it.
    let shard_before = json(&out.join(first.name()).join("shard-0").join(REPORT_JSON));
    let o = table(root, &out, &["--seed", "1"]);
    let e = stderr(&o);
    assert!(!o.status.success(), "{e}");
    assert!(
        e.contains(&format!("{first} shard "))
            && e.contains("failed (exit status: 1)")
            && e.contains(&format!("{}", out.join(first.name()).display()))
            && e.contains(".log: error: --resume: ")
            && e.contains("was made with other settings"),
        "{e}"
    );
    assert_eq!(
        json(&out.join(first.name()).join("shard-0").join(REPORT_JSON)),
        shard_before
    );
    assert_eq!(strip(&read_table(&out)), strip(&t1));
}

/// The processes whose parent is `pid` (Linux: `/proc/*/stat`, field 4), zombies left out.
#[cfg(target_os = "linux")]
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(child) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else {
            continue;
        };
        // `pid (comm) state ppid …`; comm may hold spaces, so split after its last ')'.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let mut f = rest.split_whitespace();
        let state = f.next();
        if f.next().and_then(|p| p.parse::<u32>().ok()) == Some(pid) && state != Some("Z") {
            out.push(child);
        }
    }
    out
}

/// Whether process `pid` still runs (not gone, not a zombie).
#[cfg(target_os = "linux")]
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            s.rsplit_once(')')
                .and_then(|(_, r)| r.split_whitespace().next().map(|st| st != "Z"))
        })
        .unwrap_or(false)
}

#[test]
#[cfg(target_os = "linux")]
fn a_table_killed_outright_leaves_no_evaluation_running() {
    use std::time::{Duration, Instant};
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    tiny_run_of(
        &root.join("fixtures/checkpoints/mug-on-hanger-cpu"),
        Task::MugOnHanger,
    );
    let out = root.join("table");
    // Enough episodes that the children outlive the parent by far.
    let mut parent = Command::new(EDF)
        .current_dir(root)
        .args(["eval", "--task", "all", "--jobs", "2", "--policy", "oracle"])
        .args([
            "--episodes",
            "400",
            "--scenario",
            "default",
            "--no-mcap",
            "--no-png",
        ])
        .arg("--out")
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let mut kids = Vec::new();
    while kids.len() < 2 && start.elapsed() < Duration::from_secs(120) {
        std::thread::sleep(Duration::from_millis(50));
        kids = children_of(parent.id());
        if let Some(status) = parent.try_wait().unwrap() {
            panic!("the table ended before its two children started: {status}");
        }
    }
    assert_eq!(kids.len(), 2, "children of the table: {kids:?}");
    parent.kill().unwrap();
    parent.wait().unwrap();
    let killed = Instant::now();
    while kids.iter().any(|&k| running(k)) && killed.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let left: Vec<u32> = kids.iter().copied().filter(|&k| running(k)).collect();
    for &k in &left {
        // Do not leave them behind when the check fails.
        let _ = Command::new("kill").arg("-9").arg(k.to_string()).status();
    }
    assert!(
        left.is_empty(),
        "children still running after the table was killed: {left:?}"
    );
}
