//! `edf eval --shard I/N` and `edf merge-reports` on a tiny untrained run evaluated with the
//! scripted oracle (`--policy oracle`: no sampling, so each episode costs its physics alone):
//! a 2-way sharded evaluation of three episodes, merged, is the unsharded evaluation's report
//! apart from the timing fields; an interrupted shard resumes; the merge refuses shards that
//! do not belong together, naming the file and the field.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{tiny_run, untimed};

use edf_cli::eval::merge::merge_reports;
use edf_cli::eval::policies::PolicyKind;
use edf_cli::eval::report::{REPORT_CSV, REPORT_JSON, REPORT_MD, Report};
use edf_cli::eval::{EvalArgs, run};
use serde_json::Value;

const EDF: &str = env!("CARGO_BIN_EXE_edf");

/// Episodes 3, 4 and 5 of the default scenario with the oracle; MCAP logs, no PNGs.
fn oracle(run: &Path, out: &Path, shard: Option<&str>) -> EvalArgs {
    EvalArgs {
        run: Some(run.to_owned()),
        out: Some(out.to_owned()),
        first_episode: 3,
        episodes: 3,
        shard: shard.map(|s| s.parse().unwrap()),
        policy: PolicyKind::Oracle,
        pick_samples: 3,
        place_samples: 3,
        drop_lowest: Some(1),
        drop_highest: Some(1),
        no_png: true,
        quiet: true,
        ..EvalArgs::defaults()
    }
}

fn read(dir: &Path) -> Report {
    serde_json::from_slice(&std::fs::read(dir.join(REPORT_JSON)).unwrap()).unwrap()
}

fn json(dir: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join(REPORT_JSON)).unwrap()).unwrap()
}

fn untimed_value<T: serde::Serialize>(t: &T) -> Value {
    let mut v = serde_json::to_value(t).unwrap();
    untimed(&mut v);
    v
}

/// The CSV without its `*_s_per_episode` columns.
fn untimed_csv(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join(REPORT_CSV)).unwrap();
    let rows: Vec<Vec<&str>> = text.lines().map(|l| l.split(',').collect()).collect();
    let keep: Vec<bool> = rows[0]
        .iter()
        .map(|h| !h.ends_with("_s_per_episode"))
        .collect();
    assert_eq!(keep.iter().filter(|k| !**k).count(), 3, "{text}");
    rows.iter()
        .map(|r| {
            r.iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(c, _)| (*c).to_owned())
                .collect()
        })
        .collect()
}

/// The markdown with the two timing cells of each row of the table cut off.
fn untimed_md(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join(REPORT_MD)).unwrap();
    let mut rows = 0;
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            if l.starts_with("| default | ") {
                rows += 1;
                let cells: Vec<&str> = l.split('|').collect();
                cells[..cells.len() - 3].join("|")
            } else {
                l.to_owned()
            }
        })
        .collect();
    assert_eq!(rows, 1, "{text}");
    out.join("\n")
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    v.sort();
    v
}

fn indices(r: &Report) -> Vec<u64> {
    r.episodes[0].iter().map(|e| e.result.index).collect()
}

/// A copy of the report of `from` in `to`, edited by `edit`.
fn edited(from: &Path, to: &Path, edit: impl FnOnce(&mut Value)) -> PathBuf {
    let mut v = json(from);
    edit(&mut v);
    std::fs::create_dir_all(to).unwrap();
    std::fs::write(to.join(REPORT_JSON), serde_json::to_vec(&v).unwrap()).unwrap();
    to.to_owned()
}

fn merge_err(dirs: &[PathBuf]) -> String {
    format!("{:#}", merge_reports(dirs).unwrap_err())
}

#[test]
fn two_shards_merge_into_the_unsharded_report() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let run_dir = t.join("run");
    tiny_run(&run_dir);
    let (whole, s0, s1) = (t.join("whole"), t.join("shard0"), t.join("shard1"));
    run(&oracle(&run_dir, &whole, None)).unwrap();
    run(&oracle(&run_dir, &s0, Some("0/2"))).unwrap();
    run(&oracle(&run_dir, &s1, Some("1/2"))).unwrap();
    let (rw, r0, r1) = (read(&whole), read(&s0), read(&s1));
    assert_eq!(indices(&rw), vec![3, 4, 5]);
    assert_eq!((indices(&r0), indices(&r1)), (vec![3, 5], vec![4]));
    assert!(rw.complete && r0.complete && r1.complete);
    assert_eq!(r1.settings.shard.unwrap().to_string(), "1/2");
    assert_eq!((r1.settings.first_episode, r1.settings.episodes), (3, 3));
    assert!(json(&whole)["settings"].get("shard").is_none());
    assert_eq!(json(&s0)["settings"]["shard"], "0/2");
    // A shard's episodes are the unsharded run's, timings apart.
    for r in [&r0, &r1] {
        for e in &r.episodes[0] {
            let same = rw.episodes[0]
                .iter()
                .find(|w| w.result.index == e.result.index)
                .unwrap();
            assert_eq!(untimed_value(e), untimed_value(same), "{}", e.result.index);
        }
    }

    // An interrupted shard (its last episode not yet written) is refused by the merge, and
    // `--resume` finishes it: the episode that was there is kept as it was.
    Report::new(
        r0.settings.clone(),
        vec![("default".into(), r0.episodes[0][..1].to_vec())],
    )
    .write(&s0)
    .unwrap();
    let e = merge_err(&[s0.clone(), s1.clone()]);
    assert!(
        e.contains(&s0.join(REPORT_JSON).display().to_string())
            && e.contains("complete is false")
            && e.contains("shard 0/2 is unfinished (1 of 2 episodes)")
            && e.contains("--resume"),
        "{e}"
    );
    let mut resume = oracle(&run_dir, &s0, Some("0/2"));
    resume.resume = true;
    run(&resume).unwrap();
    let r0b = read(&s0);
    assert!(r0b.complete);
    assert_eq!(
        r0b.episodes[0][0], r0.episodes[0][0],
        "kept, timings included"
    );
    assert_eq!(untimed_value(&r0b), untimed_value(&r0));
    // Resuming a complete shard runs nothing.
    run(&resume).unwrap();
    assert_eq!(read(&s0), r0b);

    // The merge, through the binary, with the shards in any order.
    let merged = t.join("merged");
    let merge = |out: &Path, extra: &[&str]| {
        let o = Command::new(EDF)
            .arg("merge-reports")
            .arg("--out")
            .arg(out)
            .args(extra)
            .arg(&s1)
            .arg(&s0)
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (ok, stderr) = merge(&merged, &[]);
    assert!(ok, "{stderr}");
    let mut m = json(&merged);
    let mut w = json(&whole);
    assert!(untimed(&mut m) > 9 && untimed(&mut w) > 9);
    assert_eq!(m, w, "merged report.json without timings");
    let rm = read(&merged);
    assert!(rm.complete && rm.settings.shard.is_none());
    assert_eq!(indices(&rm), vec![3, 4, 5]);
    assert_eq!(rm.scenarios[0].total, rw.scenarios[0].total);
    assert_eq!(rm.scenarios[0].pick.ci95, rw.scenarios[0].pick.ci95);
    assert_eq!(untimed_csv(&merged), untimed_csv(&whole));
    assert_eq!(untimed_md(&merged), untimed_md(&whole));
    // The episodes' MCAP logs were copied beside the merged report, byte for byte.
    let files = names(&merged.join("default"));
    assert_eq!(files, names(&whole.join("default")));
    assert_eq!(
        files,
        [
            "episode_0003.mcap",
            "episode_0004.mcap",
            "episode_0005.mcap"
        ]
    );
    assert_eq!(
        std::fs::read(merged.join("default/episode_0004.mcap")).unwrap(),
        std::fs::read(s1.join("default/episode_0004.mcap")).unwrap()
    );
    assert_eq!(names(&merged), names(&whole));

    // An existing report is kept without --force; a shard folder is never the output.
    let (ok, stderr) = merge(&merged, &[]);
    assert!(
        !ok && stderr.contains("already holds a report") && stderr.contains("--force"),
        "{stderr}"
    );
    let (ok, stderr) = merge(&merged, &["--force", "--no-copy"]);
    assert!(ok, "{stderr}");
    let (ok, stderr) = merge(&s0, &["--force"]);
    assert!(!ok && stderr.contains("is the shard folder"), "{stderr}");
    assert_eq!(read(&s0), r0b);
    let o = Command::new(EDF)
        .args(["merge-reports", "--out"])
        .arg(t.join("none"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("SHARD_DIR"),
        "{stderr}"
    );

    // Refusals, each naming the file and the field.
    let file = |d: &Path| d.join(REPORT_JSON).display().to_string();
    // The same shard twice.
    let dup = edited(&s0, &t.join("dup"), |_| {});
    let e = merge_err(&[s0.clone(), s1.clone(), dup.clone()]);
    assert!(
        e.contains(&file(&dup)) && e.contains(&file(&s0)) && e.contains("overlapping shards"),
        "{e}"
    );
    // A missing shard.
    let e = merge_err(std::slice::from_ref(&s0));
    assert!(
        e.contains("shard 1/2 is missing") && e.contains("0/2 to 1/2"),
        "{e}"
    );
    // Other settings.
    let seed = edited(&s1, &t.join("seed"), |v| v["settings"]["seed"] = 9.into());
    let e = merge_err(&[s0.clone(), seed.clone()]);
    assert!(
        e.contains(&file(&seed)) && e.contains("settings.seed is 9") && e.contains(&file(&s0)),
        "{e}"
    );
    let steps = edited(&s1, &t.join("steps"), |v| {
        v["settings"]["langevin_steps"] = 7.into()
    });
    let e = merge_err(&[steps, s0.clone()]);
    assert!(
        e.contains(&file(&s0)) && e.contains("settings.langevin_steps is ") && e.contains("has 7"),
        "{e}"
    );
    // Shards of another split.
    let thirds = edited(&s1, &t.join("thirds"), |v| {
        v["settings"]["shard"] = "1/3".into()
    });
    let e = merge_err(&[s0.clone(), thirds.clone()]);
    assert!(
        e.contains(&file(&thirds)) && e.contains("settings.shard is 1/3") && e.contains("0/2"),
        "{e}"
    );
    // Other scenarios.
    let other = edited(&s1, &t.join("other"), |v| {
        v["scenarios"][0]["scenario"] = "combined".into()
    });
    let e = merge_err(&[s0.clone(), other]);
    assert!(e.contains("scenarios are [combined]"), "{e}");
    // A report that says it is complete but lacks an episode, or holds another shard's.
    let lacking = edited(&s0, &t.join("lacking"), |v| {
        v["episodes"][0].as_array_mut().unwrap().pop();
    });
    let e = merge_err(&[lacking.clone(), s1.clone()]);
    assert!(
        e.contains(&file(&lacking))
            && e.contains("episodes[0] (scenario default) lacks episode 5 of shard 0/2"),
        "{e}"
    );
    let foreign = edited(&s0, &t.join("foreign"), |v| {
        v["episodes"][0][1]["result"]["index"] = 4.into()
    });
    let e = merge_err(&[foreign, s1.clone()]);
    assert!(
        e.contains("holds episode 4, which is not shard 0/2's"),
        "{e}"
    );
    // An unsharded report, and a folder without one.
    let e = merge_err(std::slice::from_ref(&whole));
    assert!(
        e.contains(&file(&whole)) && e.contains("settings.shard is absent"),
        "{e}"
    );
    let e = merge_err(&[t.join("nothing")]);
    assert!(
        e.contains(&file(&t.join("nothing"))) && e.contains("cannot read"),
        "{e}"
    );
    // Shards on different machines merge; the report says which machine ran which shard.
    let elsewhere = edited(&s1, &t.join("elsewhere"), |v| {
        v["settings"]["hardware"] = "another machine".into()
    });
    let (r, _) = merge_reports(&[elsewhere, s0.clone()]).unwrap();
    assert_eq!(r.settings.threads, 0);
    let tail = format!(
        "; shard 1/2: {} threads on another machine",
        r1.settings.threads
    );
    assert!(
        r.settings.hardware.starts_with("shard 0/2: ") && r.settings.hardware.ends_with(&tail),
        "{}",
        r.settings.hardware
    );
    assert!(r.markdown().contains("shard 1/2: "));
    assert_eq!(untimed_value(&r.episodes), untimed_value(&rw.episodes));
}
