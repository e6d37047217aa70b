//! `edf merge-reports`: join the reports of a sharded evaluation (`edf eval --shard I/N`, see
//! [`super::shard`]) into the report the unsharded evaluation of the same range writes.
//!
//! The shards must belong together: each folder's `report.json` is a shard's (its
//! `settings.shard` is set) and complete; every setting but the shard, the thread count and the
//! machine is the same in all of them; the scenarios are the same, in the same order; the
//! shards are `0/N` to `N-1/N`, each given once; and each shard holds exactly its episodes of
//! the range. Any other input is refused with the file and the field at fault.
//!
//! The merged report is [`Report::new`] of the shards' episode records, per scenario in index
//! order, with the settings of the whole range (no `shard`), so its `report.{json,md,csv}` equal
//! the unsharded run's apart from the timing fields and the machine: `threads` and `hardware`
//! are the shards' when they agree; otherwise `threads` is 0 and `hardware` lists each shard's.
//! The per-episode files of each shard (`<scenario>/episode_NNNN*.{mcap,png}`) are copied into
//! the merged folder's scenario folders unless `--no-copy` leaves them where they are. Every
//! file is written atomically; the reports are written last.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::episode::EpisodeRecord;
use super::report::{EvalSettings, REPORT_JSON, REPORT_MD, Report};
use super::shard::Shard;

/// Arguments of `edf merge-reports`.
#[derive(Debug, Clone, clap::Args)]
pub struct MergeArgs {
    /// Where to write the merged report (`report.json`, `report.md`, `report.csv` and, unless
    /// --no-copy, the per-episode files). Never one of the shard folders.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the report already in --out (without it, an existing report there is kept and
    /// the merge refused).
    #[arg(long)]
    pub force: bool,
    /// Leave the per-episode MCAP logs and PNG renders in the shard folders instead of copying
    /// them into --out.
    #[arg(long)]
    pub no_copy: bool,
    /// The shards' report folders (the --out of each `edf eval --shard I/N`), in any order.
    #[arg(required = true, value_name = "SHARD_DIR")]
    pub shards: Vec<PathBuf>,
}

/// One shard's report as read.
struct ShardReport {
    /// Its folder.
    dir: PathBuf,
    /// Its `report.json`.
    file: PathBuf,
    report: Report,
    shard: Shard,
}

fn read_shard(dir: &Path) -> Result<ShardReport> {
    let file = dir.join(REPORT_JSON);
    let bytes = std::fs::read(&file).with_context(|| {
        format!(
            "{}: cannot read it (expected the --out folder of an `edf eval --shard I/N` run)",
            file.display()
        )
    })?;
    let report: Report = serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not a report of this version", file.display()))?;
    let Some(shard) = report.settings.shard else {
        bail!(
            "{}: settings.shard is absent: this is the report of an unsharded evaluation, not of \
             `edf eval --shard I/N` (it is a whole report already)",
            file.display()
        );
    };
    Ok(ShardReport {
        dir: dir.to_owned(),
        file,
        report,
        shard,
    })
}

/// The settings that must agree between shards, as JSON fields.
fn comparable(s: &EvalSettings) -> Result<serde_json::Map<String, serde_json::Value>> {
    let serde_json::Value::Object(mut m) =
        serde_json::to_value(s).context("serializing the settings")?
    else {
        bail!("the settings serialize to a JSON object");
    };
    for machine in ["shard", "threads", "hardware"] {
        m.remove(machine);
    }
    Ok(m)
}

fn scenario_names(r: &Report) -> Vec<&str> {
    r.scenarios.iter().map(|s| s.scenario.as_str()).collect()
}

/// Checks that `s` holds exactly its shard's episodes of the range, in every scenario.
fn check_episodes(s: &ShardReport) -> Result<()> {
    let (file, st, sh) = (s.file.display(), &s.report.settings, s.shard);
    if s.report.episodes.len() != s.report.scenarios.len() {
        bail!(
            "{file}: episodes has {} scenario lists but scenarios has {}",
            s.report.episodes.len(),
            s.report.scenarios.len()
        );
    }
    let last = st.first_episode.saturating_add(st.episodes);
    for (k, (sc, recs)) in s
        .report
        .scenarios
        .iter()
        .zip(&s.report.episodes)
        .enumerate()
    {
        let name = &sc.scenario;
        let mut got = BTreeSet::new();
        for r in recs {
            let i = r.result.index;
            if !got.insert(i) {
                bail!("{file}: episodes[{k}] (scenario {name}) holds episode {i} twice");
            }
            if !(st.first_episode..last).contains(&i) || !sh.holds(st.first_episode, i) {
                bail!(
                    "{file}: episodes[{k}] (scenario {name}) holds episode {i}, which is not \
                     shard {sh}'s (the episodes at positions ≡ {} mod {} of {}..{last})",
                    sh.index(),
                    sh.count(),
                    st.first_episode
                );
            }
        }
        if got.len() as u64 != st.episodes_held()
            && let Some(missing) = st.episode_indices().find(|i| !got.contains(i))
        {
            bail!(
                "{file}: episodes[{k}] (scenario {name}) lacks episode {missing} of shard {sh} \
                 (it holds {} of {}), although the report says it is complete",
                got.len(),
                st.episodes_held()
            );
        }
    }
    Ok(())
}

/// `threads` and `hardware` of the merged report: the shards' when they agree, else 0 and each
/// shard's (in shard order).
fn machine(shards: &[ShardReport]) -> (usize, String) {
    let first = &shards[0].report.settings;
    if shards.iter().all(|s| {
        s.report.settings.threads == first.threads && s.report.settings.hardware == first.hardware
    }) {
        return (first.threads, first.hardware.clone());
    }
    let each: Vec<String> = shards
        .iter()
        .map(|s| {
            let st = &s.report.settings;
            format!(
                "shard {}: {} threads on {}",
                s.shard, st.threads, st.hardware
            )
        })
        .collect();
    (0, each.join("; "))
}

/// Reads and checks the shards' reports in `dirs` and returns the report of the whole range,
/// with each shard and its folder, in shard order.
///
/// # Errors
/// A folder without a readable `report.json`, an unsharded or incomplete report, settings or
/// scenarios that differ, shards of different counts, a shard given twice, a missing shard, or
/// a shard that does not hold exactly its episodes; each names the file and the field.
pub fn merge_reports(dirs: &[PathBuf]) -> Result<(Report, Vec<(Shard, PathBuf)>)> {
    if dirs.is_empty() {
        bail!("no shard folder given (expected the --out folder of each `edf eval --shard I/N`)");
    }
    let mut shards = dirs
        .iter()
        .map(|d| read_shard(d))
        .collect::<Result<Vec<_>>>()?;
    let first = &shards[0];
    let want = comparable(&first.report.settings)?;
    for s in &shards {
        let file = s.file.display();
        let got = comparable(&s.report.settings)?;
        let keys: BTreeSet<&String> = want.keys().chain(got.keys()).collect();
        let show = |v: Option<&serde_json::Value>| v.map_or("absent".to_owned(), |v| v.to_string());
        if let Some(key) = keys.into_iter().find(|k| want.get(*k) != got.get(*k)) {
            bail!(
                "{file}: settings.{key} is {} but {} has {}: the shards of one evaluation run \
                 with the same options apart from --shard",
                show(got.get(key)),
                first.file.display(),
                show(want.get(key))
            );
        }
        if s.shard.count() != first.shard.count() {
            bail!(
                "{file}: settings.shard is {} but {} is shard {}: the shards of one evaluation \
                 share their count N",
                s.shard,
                first.file.display(),
                first.shard
            );
        }
        let (a, b) = (scenario_names(&s.report), scenario_names(&first.report));
        if a != b {
            bail!(
                "{file}: scenarios are [{}] but {} has [{}]: the shards of one evaluation run \
                 the same --scenario",
                a.join(", "),
                first.file.display(),
                b.join(", ")
            );
        }
    }
    for (k, s) in shards.iter().enumerate() {
        if let Some(other) = shards[..k].iter().find(|o| o.shard == s.shard) {
            bail!(
                "{}: settings.shard is {}, as in {}: overlapping shards (their episodes would \
                 be merged twice); pass each shard's folder once",
                s.file.display(),
                s.shard,
                other.file.display()
            );
        }
    }
    let count = first.shard.count();
    if let Some(missing) = (0..count).find(|&i| !shards.iter().any(|s| s.shard.index() == i)) {
        bail!(
            "shard {missing}/{count} is missing: none of the {} folders given holds it (its \
             episodes would be missing from the report; expected one folder per shard 0/{count} \
             to {}/{count})",
            shards.len(),
            count - 1
        );
    }
    for s in &shards {
        if !s.report.complete {
            let held: usize = s.report.episodes.iter().map(Vec::len).sum();
            bail!(
                "{}: complete is false: shard {} is unfinished ({held} of {} episodes); finish \
                 it with the same `edf eval` options and --resume",
                s.file.display(),
                s.shard,
                s.report.settings.episodes_held() * s.report.scenarios.len() as u64
            );
        }
        check_episodes(s)?;
    }
    shards.sort_by_key(|s| s.shard);
    let (threads, hardware) = machine(&shards);
    let settings = EvalSettings {
        shard: None,
        threads,
        hardware,
        ..shards[0].report.settings.clone()
    };
    let per_scenario = shards[0]
        .report
        .scenarios
        .iter()
        .enumerate()
        .map(|(k, sc)| {
            let mut eps: Vec<EpisodeRecord> = shards
                .iter()
                .flat_map(|s| s.report.episodes[k].iter().cloned())
                .collect();
            eps.sort_by_key(|e| e.result.index);
            (sc.scenario.clone(), eps)
        })
        .collect();
    let report = Report::new(settings, per_scenario);
    if !report.complete {
        bail!("the merged shards do not hold every episode of the range (a bug of the checks)");
    }
    Ok((
        report,
        shards.into_iter().map(|s| (s.shard, s.dir)).collect(),
    ))
}

/// The episode index a per-episode file name starts with (`episode_0042.mcap`,
/// `episode_0042_step_0_pick.png`).
fn episode_of(name: &str) -> Option<u64> {
    let rest = name.strip_prefix("episode_")?;
    let end = rest.find(|c: char| !c.is_ascii_digit())?;
    matches!(rest.as_bytes()[end], b'.' | b'_')
        .then(|| rest[..end].parse().ok())
        .flatten()
}

/// Copies each shard's per-episode files of its own episodes into `out/<scenario>/`.
fn copy_episode_files(report: &Report, shards: &[(Shard, PathBuf)], out: &Path) -> Result<usize> {
    let mut copied = 0;
    let first = report.settings.first_episode;
    for (sc, eps) in report.scenarios.iter().zip(&report.episodes) {
        let dest_dir = out.join(&sc.scenario);
        std::fs::create_dir_all(&dest_dir)
            .with_context(|| format!("creating {}", dest_dir.display()))?;
        let held: BTreeSet<u64> = eps.iter().map(|e| e.result.index).collect();
        for (shard, dir) in shards {
            let src_dir = dir.join(&sc.scenario);
            let Ok(entries) = std::fs::read_dir(&src_dir) else {
                continue;
            };
            for e in entries {
                let e = e.with_context(|| format!("listing {}", src_dir.display()))?;
                let name = e.file_name().to_string_lossy().into_owned();
                let Some(index) = episode_of(&name) else {
                    continue;
                };
                if !e.file_type().is_ok_and(|t| t.is_file())
                    || !held.contains(&index)
                    || !shard.holds(first, index)
                {
                    continue;
                }
                let (src, dest) = (e.path(), dest_dir.join(&name));
                edf_data::atomic::write_via_path(&dest, |tmp| std::fs::copy(&src, tmp).map(drop))
                    .with_context(|| format!("copying {} to {}", src.display(), dest.display()))?;
                copied += 1;
            }
        }
    }
    Ok(copied)
}

/// Runs `edf merge-reports`: [`merge`], then the merged report's table on stdout.
///
/// # Errors
/// As [`merge`].
pub fn run(args: &MergeArgs) -> Result<()> {
    let report = merge(args)?;
    print!("{}", report.markdown());
    Ok(())
}

/// Merges the shards as `edf merge-reports` does ([`merge_reports`], then the files written
/// into `--out`, a summary line on stderr) and returns the merged report.
///
/// # Errors
/// The checks of [`merge_reports`]; an `--out` inside `fixtures/`, one of the shard folders,
/// or one that holds a report already (without `--force`); I/O, naming the file.
pub fn merge(args: &MergeArgs) -> Result<Report> {
    crate::run::refuse_protected("--out", &args.out)?;
    if let Ok(out) = args.out.canonicalize() {
        for d in &args.shards {
            if d.canonicalize().is_ok_and(|d| d == out) {
                bail!(
                    "--out {}: it is the shard folder {}; write the merged report elsewhere",
                    args.out.display(),
                    d.display()
                );
            }
        }
    }
    let existing = args.out.join(REPORT_JSON);
    if !args.force && existing.exists() {
        bail!(
            "--out {}: {} already holds a report; pass --force to replace it, or choose another \
             --out",
            args.out.display(),
            existing.display()
        );
    }
    let (report, dirs) = merge_reports(&args.shards)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let copied = if args.no_copy {
        for sc in &report.scenarios {
            let d = args.out.join(&sc.scenario);
            std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
        }
        0
    } else {
        copy_episode_files(&report, &dirs, &args.out)?
    };
    report.write(&args.out)?;
    let episodes: usize = report.episodes.iter().map(Vec::len).sum();
    eprintln!(
        "merged {} shards ({episodes} episodes, {copied} per-episode files copied): {}",
        dirs.len(),
        args.out.join(REPORT_MD).display()
    );
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_file_names() {
        assert_eq!(episode_of("episode_0042.mcap"), Some(42));
        assert_eq!(episode_of("episode_12345_step_0_pick.png"), Some(12345));
        assert_eq!(episode_of("episode_0042"), None);
        assert_eq!(episode_of("episode_x.mcap"), None);
        assert_eq!(episode_of("episode_.mcap"), None);
        assert_eq!(episode_of(".episode_0042.mcap.1.0.tmp"), None);
        assert_eq!(episode_of("report.json"), None);
    }
}
