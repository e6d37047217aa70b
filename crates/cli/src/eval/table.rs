//! `edf eval --task all`: the whole benchmark table (the paper's Table 1) in one resumable
//! command.
//!
//! Every task of the benchmark ([`SimTask::ALL`]) is evaluated with its shipped checkpoint
//! (`fixtures/checkpoints/TASK-cpu`, [`shipped_run_dir`]); a task whose checkpoint is absent
//! is not, and its rows say "no shipped policy". Each evaluated task runs in `N` pieces (the
//! shards `0/N` … `N-1/N` of the episode range, [`super::shard`]): `--jobs J` child
//! processes of this binary at a time, each `edf eval --task T --shard I/N --resume --quiet
//! --out OUT/T/shard-I` with `RAYON_NUM_THREADS=1` and its stdout and stderr appended to
//! `OUT/T/shard-I.log`. When a task's pieces have all finished, their reports are merged
//! in-process ([`super::merge::merge`]) into `OUT/T/report.{json,md,csv}` with the per-episode
//! files; when every task is merged, `OUT/table.md` and `OUT/table.json` are written
//! atomically: one row per task × scenario with pick, place given pick and total (95 % Wilson
//! intervals), the legacy z-drop total, the failure labels counted, the sampling time per
//! episode and Diffusion-EDFs' total from the paper ([`PAPER_TOTAL`]).
//!
//! The scripted oracle (`--policy oracle`) is no exception: `edf eval` takes the cameras from
//! the run's `run.json` and loads its models for every policy, so a task without a shipped
//! checkpoint has no oracle row either.
//!
//! **Resuming.** Running the same command again continues: each piece is started again with
//! `--resume`, so a finished shard keeps all its episodes (its child only rereads and rewrites
//! its report) and an interrupted one runs only its missing episodes. The child's settings
//! check refuses a report made with other settings (another seed, schedule, sample count …),
//! and the command stops with that piece's error. Keeping `--jobs` (so `N`) across reruns
//! reuses every finished episode; another `N` reruns the episodes the new shards' folders lack.
//!
//! **Failures.** A child that exits unsuccessfully stops the command: the other children are
//! killed (their reports keep every finished episode) and the error names the task, the
//! shard, the exit status, the log file and the child's own error line. On Linux a command
//! killed outright (`kill -9`, the OOM killer) takes its children with it (they get SIGTERM;
//! their finished episodes stay in their reports for the rerun).

use std::ffi::OsString;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::str::FromStr;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use edf_sim::spec::{Scenario, Task as SimTask};
use serde::{Deserialize, Serialize};

use super::merge::{MergeArgs, merge as merge_shards};
use super::policies::PolicyKind;
use super::report::{REPORT_JSON, REPORT_MD, Report};
use super::shard::Shard;
use super::stats::ScenarioSummary;
use super::{EvalArgs, SHIPPED_DIR, check_args, parse_scenarios, shipped_run_dir};

/// Default `--out` of `edf eval --task all` (relative to the current directory).
pub const DEFAULT_TABLE_OUT: &str = "runs/table";

/// The table's markdown file in the output directory.
pub const TABLE_MD: &str = "table.md";

/// The table's JSON file in the output directory.
pub const TABLE_JSON: &str = "table.json";

/// The lock file of the output directory, held while `edf eval --task all` runs there.
pub const TABLE_LOCK: &str = "table.lock";

/// What a task without a shipped checkpoint shows in the table.
pub const NO_SHIPPED_POLICY: &str = "no shipped policy";

/// Where [`PAPER_TOTAL`] comes from.
pub const PAPER_SOURCE: &str = "Ryu et al., Diffusion-EDFs: Bi-equivariant Denoising Generative \
                                Modeling on SE(3) for Visual Robotic Manipulation, CVPR 2024, \
                                Table 1 (Diffusion-EDFs, simulation)";

/// The status of a table row whose scenario's episodes cannot exist on this machine or for its
/// task (followed by `: ` and the reason).
pub const SKIPPED: &str = "skipped";

/// Diffusion-EDFs' total success rate per task and scenario in simulation, from the paper
/// ([`PAPER_SOURCE`]; judged by the z-drop test in SAPIEN, so quoted for scale). The paper's
/// unseen-poses column stands beside our `unseen-poses-pedestal` scenario, the one built like
/// it (objects on a pedestal); our `unseen-poses` (objects lying on their side) is a harder
/// case with no paper number. The paper has no bowls task.
pub const PAPER_TOTAL: [(SimTask, Scenario, f64); 10] = [
    (SimTask::MugOnHanger, Scenario::Default, 0.95),
    (SimTask::MugOnHanger, Scenario::UnseenInstances, 0.92),
    (SimTask::MugOnHanger, Scenario::UnseenPosesPedestal, 0.96),
    (SimTask::MugOnHanger, Scenario::UnseenDistractors, 0.91),
    (SimTask::MugOnHanger, Scenario::Combined, 0.79),
    (SimTask::BottlesOnShelf, Scenario::Default, 0.83),
    (SimTask::BottlesOnShelf, Scenario::UnseenInstances, 0.90),
    (SimTask::BottlesOnShelf, Scenario::UnseenPosesPedestal, 0.79),
    (SimTask::BottlesOnShelf, Scenario::UnseenDistractors, 0.87),
    (SimTask::BottlesOnShelf, Scenario::Combined, 0.87),
];

/// The paper's Diffusion-EDFs total for `task` and `scenario` ([`PAPER_TOTAL`]), if any.
pub fn paper_total(task: SimTask, scenario: Scenario) -> Option<f64> {
    PAPER_TOTAL
        .iter()
        .find(|(t, s, _)| *t == task && *s == scenario)
        .map(|&(_, _, p)| p)
}

/// `--task`: one task, or `all` for the whole table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskChoice {
    /// One task (`edf eval` as before).
    One(SimTask),
    /// Every task of the benchmark ([`run_table`]).
    All,
}

impl FromStr for TaskChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s == "all" {
            return Ok(Self::All);
        }
        s.parse::<SimTask>()
            .map(Self::One)
            .map_err(|e| format!("{e}, or `all` for the whole benchmark table"))
    }
}

/// Arguments of `edf eval`: [`EvalArgs`] with `--task` (one task or `all`) and `--jobs`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalCommand {
    /// The benchmark task: mug-on-hanger, bowls-on-dishes or bottles-on-shelf [default: the
    /// run's task]; or `all`: every task with a shipped checkpoint, in pieces (--jobs), into
    /// OUT/TASK and the table OUT/table.{md,json} [default OUT: runs/table]. Rerunning it
    /// resumes.
    #[arg(long)]
    pub task: Option<TaskChoice>,
    /// The other options of one evaluation.
    #[command(flatten)]
    pub eval: EvalArgs,
    /// With --task all: child processes at a time, and the pieces (shards) of each task's
    /// episode range (at most one per episode) [default: the number of cores: each child runs
    /// one thread on its own episodes, which keeps every core busy without threads waiting on
    /// each other]. Keep it across reruns to reuse every finished episode.
    #[arg(long)]
    pub jobs: Option<usize>,
}

/// Runs `edf eval`: the table for `--task all` ([`run_table`]), else one task
/// ([`super::run`]), whose outputs `--task all` leaves as they were.
///
/// # Errors
/// As [`run_table`] or [`super::evaluate`]; `--jobs` without `--task all`.
pub fn run(cmd: &EvalCommand) -> Result<()> {
    let task = match cmd.task {
        Some(TaskChoice::All) => {
            let table = run_table(&cmd.eval, cmd.jobs)?;
            print!("{}", table.markdown());
            return Ok(());
        }
        Some(TaskChoice::One(t)) => Some(t),
        None => None,
    };
    if let Some(j) = cmd.jobs {
        bail!(
            "--jobs {j}: runs the pieces of `--task all`; for one task run `edf eval --shard I/N` \
             per piece and join them with `edf merge-reports` (README, \"Scale-out\")"
        );
    }
    super::run(&EvalArgs {
        task,
        ..cmd.eval.clone()
    })
}

/// The table's settings (those common to every task).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableSettings {
    /// The policy (`--policy`).
    pub policy: String,
    /// The scenarios, in order.
    pub scenarios: Vec<String>,
    /// First episode index of the eval split.
    pub first_episode: u64,
    /// Episodes per task and scenario.
    pub episodes: u64,
    /// Seed of the sampler streams.
    pub seed: u64,
    /// Pieces (shards) per task.
    pub pieces: u64,
}

/// One row: a task and a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableRow {
    /// Task name.
    pub task: String,
    /// Scenario name.
    pub scenario: String,
    /// `evaluated`, [`NO_SHIPPED_POLICY`], or `skipped: REASON` ([`SKIPPED`]: the scenario's
    /// episodes cannot exist here, e.g. `unseen-instances-mesh` without its asset).
    pub status: String,
    /// The task's merged report, relative to the table's folder (`TASK/report.json`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<String>,
    /// The scenario's summary from that report (absent without a shipped policy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub summary: Option<ScenarioSummary>,
    /// Diffusion-EDFs' total from the paper ([`PAPER_TOTAL`]; absent where it has none).
    pub paper_total: Option<f64>,
}

/// The training time of one task's evaluated checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskTraining {
    /// Task name.
    pub task: String,
    /// Minutes per model (`pick-low` …), the step times its `metrics.jsonl` records, summed
    /// ([`crate::train::training_seconds`]).
    pub models: Vec<(String, f64)>,
}

impl TaskTraining {
    /// The training time of the checkpoint in `run` for `task`.
    ///
    /// # Errors
    /// A model's missing or unreadable `metrics.jsonl`, naming the file.
    pub fn of(task: SimTask, run: &crate::run::RunDir) -> Result<Self> {
        let models = crate::run::ModelId::all()
            .into_iter()
            .map(|id| {
                let s = crate::train::training_seconds(&run.model_dir(id))?;
                Ok((id.to_string(), s / 60.0))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            task: task.name().into(),
            models,
        })
    }

    /// The six models' minutes summed.
    pub fn total_minutes(&self) -> f64 {
        self.models.iter().map(|(_, m)| m).sum()
    }
}

/// `OUT/table.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// The settings common to the tasks.
    pub settings: TableSettings,
    /// Task × scenario, tasks in [`SimTask::ALL`] order, scenarios in `--scenario` order.
    pub rows: Vec<TableRow>,
    /// The training time of each evaluated task's checkpoint (absent in older tables).
    #[serde(default)]
    pub training: Vec<TaskTraining>,
    /// Where the paper's numbers come from ([`PAPER_SOURCE`]).
    pub paper_source: String,
}

impl Table {
    /// The markdown table (`OUT/table.md`).
    pub fn markdown(&self) -> String {
        let st = &self.settings;
        let mut s = String::from("# Benchmark table\n\n");
        let _ = writeln!(
            s,
            "Policy `{}` of each task's shipped checkpoint ({SHIPPED_DIR}/TASK-cpu); episodes \
             {}..{} of the eval split per task and scenario; seed {}; {} pieces per task. \
             Success rates with 95 % Wilson intervals; *place | pick* counts the episodes whose \
             picks succeeded; *total* is pick and place under the physics test; the legacy \
             z-drop total judges the same placements by the original benchmark's test. Each \
             task's report (settings, every episode): `TASK/report.md`.\n",
            st.policy,
            st.first_episode,
            st.first_episode + st.episodes,
            st.seed,
            st.pieces,
        );
        s.push_str(
            "| Task | Scenario | Episodes | Pick | Place \\| pick | Total | Diffusion-EDFs \
             total (paper) | z-drop total (legacy) | Failure labels | Sampling s/episode |\n",
        );
        s.push_str("|---|---|---:|---|---|---|---:|---|---|---:|\n");
        let mut lying = false;
        for r in &self.rows {
            let paper = match r.paper_total {
                Some(p) => format!("{p:.2}"),
                None if r.scenario == Scenario::UnseenPoses.name()
                    && r.task != SimTask::BowlsOnDishes.name() =>
                {
                    lying = true;
                    "—¹".to_owned()
                }
                None => "—".to_owned(),
            };
            match &r.summary {
                Some(sc) => {
                    let failures: Vec<String> = sc
                        .failures
                        .iter()
                        .map(|(k, v)| format!("`{k}` {v}"))
                        .collect();
                    let _ = writeln!(
                        s,
                        "| {} | {} | {} | {} | {} | **{}** | {paper} | {} | {} | {:.1} |",
                        r.task,
                        r.scenario,
                        sc.episodes,
                        sc.pick.cell(),
                        sc.place_given_pick.cell(),
                        sc.total.cell(),
                        sc.zdrop_total.cell(),
                        if failures.is_empty() {
                            "none".to_owned()
                        } else {
                            failures.join(", ")
                        },
                        sc.sampling_s_mean,
                    );
                }
                None if r.status.starts_with(SKIPPED) => {
                    let _ = writeln!(
                        s,
                        "| {} | {} | {SKIPPED}² | — | — | — | {paper} | — | — | — |",
                        r.task, r.scenario
                    );
                }
                None => {
                    let _ = writeln!(
                        s,
                        "| {} | {} | {NO_SHIPPED_POLICY} | — | — | — | {paper} | — | — | — |",
                        r.task, r.scenario
                    );
                }
            }
        }
        let _ = writeln!(s, "\nPaper: {}.", self.paper_source);
        s.push_str(
            "Its numbers are judged by the z-drop test in SAPIEN and quoted for scale; its \
             unseen-poses column stands beside our `unseen-poses-pedestal` rows (objects on a \
             pedestal, the case built like the paper's), and it has no bowls task.\n",
        );
        if lying {
            s.push_str(
                "\n¹ `unseen-poses` is our harder case, objects lying on their side \
                 (docs/BENCHMARK.md, \"The two kinds of unseen pose\"); the paper has no \
                 number for it.\n",
            );
        }
        if !self.training.is_empty() {
            s.push_str(
                "\nTraining time of each checkpoint: the step times each model's \
                 `metrics.jsonl` records, summed (compute under the load it trained beside; \
                 `edf train` runs the models two at a time on two cores), in minutes:\n\n",
            );
            for t in &self.training {
                let per: Vec<String> = t
                    .models
                    .iter()
                    .map(|(m, min)| format!("{m} {min:.1}"))
                    .collect();
                let _ = writeln!(
                    s,
                    "* {}: {:.1} ({})",
                    t.task,
                    t.total_minutes(),
                    per.join(", ")
                );
            }
        }
        let skipped: Vec<String> = self
            .rows
            .iter()
            .filter_map(|r| r.status.strip_prefix(SKIPPED))
            .map(|why| format!("* {}", why.trim_start_matches(':').trim()))
            .collect();
        if !skipped.is_empty() {
            let _ = writeln!(
                s,
                "\n² not evaluated, its episodes cannot exist here:\n{}",
                skipped.join("\n")
            );
        }
        if self
            .rows
            .iter()
            .any(|r| r.summary.is_none() && r.status == NO_SHIPPED_POLICY)
        {
            let _ = writeln!(
                s,
                "\n*{NO_SHIPPED_POLICY}*: the task's checkpoint {SHIPPED_DIR}/TASK-cpu was \
                 absent (restore it from git, or train one with `cargo xtask train --task TASK` \
                 and evaluate it with `cargo xtask eval --run DIR`)."
            );
        }
        s
    }

    /// Writes `table.json` and `table.md` into `dir`, each atomically.
    ///
    /// # Errors
    /// On I/O failure, naming the file.
    pub fn write(&self, dir: &Path) -> Result<()> {
        let json = serde_json::to_vec_pretty(self).context("serializing the table")?;
        edf_data::atomic::write_file(&dir.join(TABLE_JSON), &json)?;
        edf_data::atomic::write_file(&dir.join(TABLE_MD), self.markdown().as_bytes())?;
        Ok(())
    }
}

/// The command line of one piece's child (`edf` and its arguments after the binary): every
/// option of `args` spelled out, the task, the shard, `--resume --quiet` and `--out dir`.
pub fn child_args(args: &EvalArgs, task: SimTask, shard: Shard, dir: &Path) -> Vec<OsString> {
    // Exhaustive, so a new option of `edf eval` cannot be left out of the children silently.
    let EvalArgs {
        task: _,
        scenario,
        episodes,
        first_episode,
        shard: _,
        run: _,
        out: _,
        seed,
        schedule,
        langevin_steps,
        refine_steps,
        initial_height,
        pick_samples,
        place_samples,
        drop_lowest,
        drop_highest,
        collision_radius_mm,
        push_out_mm,
        record_every,
        scripted_pick,
        policy,
        arm,
        arm_base,
        arm_trust_mm,
        arm_through,
        resume: _,
        force: _,
        no_mcap,
        no_png,
        quiet: _,
    } = args;
    let mut v: Vec<String> = vec![
        "eval".into(),
        "--task".into(),
        task.name().into(),
        "--shard".into(),
        shard.to_string(),
        "--scenario".into(),
        scenario.clone(),
        "--episodes".into(),
        episodes.to_string(),
        "--first-episode".into(),
        first_episode.to_string(),
        "--seed".into(),
        seed.to_string(),
        "--schedule".into(),
        schedule.clone(),
        "--refine-steps".into(),
        refine_steps.to_string(),
        "--initial-height".into(),
        initial_height.to_string(),
        "--pick-samples".into(),
        pick_samples.to_string(),
        "--place-samples".into(),
        place_samples.to_string(),
        "--collision-radius-mm".into(),
        collision_radius_mm.to_string(),
        "--push-out-mm".into(),
        push_out_mm.to_string(),
        "--record-every".into(),
        record_every.to_string(),
    ];
    // `--policy` conflicts with `--scripted-pick` (which runs the trained policy's place), so
    // the default policy is left implicit.
    if *policy != PolicyKind::Trained {
        v.extend(["--policy".to_owned(), policy.name().to_owned()]);
    }
    if let Some(planner) = arm {
        v.extend([
            "--arm".to_owned(),
            planner.name().to_owned(),
            "--arm-base".to_owned(),
            format!("{},{},{}", arm_base[0], arm_base[1], arm_base[2]),
        ]);
    }
    if let Some(mm) = arm_trust_mm {
        v.extend(["--arm-trust-mm".to_owned(), mm.to_string()]);
    }
    if arm.is_some() {
        v.extend(["--arm-through".to_owned(), arm_through.name().to_owned()]);
    }
    for (flag, value) in [
        ("--langevin-steps", langevin_steps),
        ("--drop-lowest", drop_lowest),
        ("--drop-highest", drop_highest),
    ] {
        if let Some(n) = value {
            v.extend([flag.to_owned(), n.to_string()]);
        }
    }
    for (flag, on) in [
        ("--scripted-pick", *scripted_pick),
        ("--no-mcap", *no_mcap),
        ("--no-png", *no_png),
        ("--resume", true),
        ("--quiet", true),
    ] {
        if on {
            v.push(flag.to_owned());
        }
    }
    let mut out: Vec<OsString> = v.into_iter().map(OsString::from).collect();
    out.push("--out".into());
    out.push(dir.as_os_str().to_owned());
    out
}

/// One piece: a task's shard, its report folder and its log.
#[derive(Debug, Clone)]
struct Piece {
    task: SimTask,
    shard: Shard,
    dir: PathBuf,
    log: PathBuf,
}

/// A running child.
struct Running {
    piece: usize,
    child: Child,
    started: Instant,
}

/// The running children, killed (and reaped) when dropped: an error or a panic of the command
/// never leaves a child running.
struct Pool(Vec<Running>);

impl Drop for Pool {
    fn drop(&mut self) {
        for r in &mut self.0 {
            let _ = r.child.kill();
            let _ = r.child.wait();
        }
    }
}

/// The last `error:` line of a log (what `edf` prints when it fails), else its last line.
fn last_error(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    lines
        .iter()
        .rev()
        .find(|l| l.starts_with("error:"))
        .or(lines.last())
        .map_or_else(|| "(the log is empty)".to_owned(), |l| (*l).to_owned())
}

fn start(exe: &Path, args: &EvalArgs, p: &Piece) -> Result<Child> {
    std::fs::create_dir_all(&p.dir).with_context(|| format!("creating {}", p.dir.display()))?;
    let argv = child_args(args, p.task, p.shard, &p.dir);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&p.log)
        .with_context(|| format!("opening the log {}", p.log.display()))?;
    let shown: Vec<String> = argv
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    writeln!(
        log,
        "== RAYON_NUM_THREADS=1 {} {}",
        exe.display(),
        shown.join(" ")
    )
    .with_context(|| format!("writing the log {}", p.log.display()))?;
    let err = log
        .try_clone()
        .with_context(|| format!("opening the log {}", p.log.display()))?;
    let mut cmd = Command::new(exe);
    cmd.args(&argv)
        .env("RAYON_NUM_THREADS", "1")
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err);
    die_with_parent(&mut cmd);
    cmd.spawn()
        .with_context(|| format!("{} shard {}: starting {}", p.task, p.shard, exe.display()))
}

/// Makes the child get SIGTERM when this process dies (Linux's parent-death signal), so a parent
/// killed outright (`kill -9`, the OOM killer) leaves no evaluation running without it; the
/// children's reports keep every finished episode and a rerun resumes them. The signal follows
/// the thread that spawned the child: the table spawns every piece from the thread that waits for
/// them all. Elsewhere a no-op.
fn die_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: getpid is async-signal-safe and runs before the fork.
        let parent = unsafe { libc::getpid() };
        // SAFETY: the closure runs in the forked child before exec and calls only prctl,
        // getppid and _exit, which are async-signal-safe; it allocates nothing.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) == -1 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent may have died before the prctl took effect.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}

fn failed(p: &Piece, status: ExitStatus, stopped: &[String]) -> anyhow::Error {
    anyhow::anyhow!(
        "{} shard {} failed ({status}); its log {}: {}{}; rerun the same command to resume",
        p.task,
        p.shard,
        p.log.display(),
        last_error(&p.log),
        if stopped.is_empty() {
            String::new()
        } else {
            format!(" (stopped the running pieces {})", stopped.join(", "))
        }
    )
}

/// Holds `OUT/table.lock` while the table runs, so two commands never write one folder.
struct TableLock {
    _file: std::fs::File,
}

impl TableLock {
    fn acquire(out: &Path) -> Result<Self> {
        let file = crate::run::pid_lock(out, TABLE_LOCK, |path, holder| {
            format!(
                "--out {}: {} is locked by process {holder}, which is evaluating the table in \
                 this folder; wait for it (or stop it), or choose another --out",
                out.display(),
                path.display(),
            )
        })?;
        Ok(Self { _file: file })
    }
}

/// Evaluates the whole table as `edf eval --task all` does (progress on stderr) and returns
/// it, written into `--out` (default [`DEFAULT_TABLE_OUT`]).
///
/// # Errors
/// `--run`, `--shard` or `--force` (the table evaluates the shipped checkpoints, shards and
/// resumes by itself); `--jobs 0`; the arguments [`check_args`] refuses; an `--out` inside
/// `fixtures/` or locked by another table; a child that fails (naming the task, the shard,
/// the exit status and the log); a merge that fails; I/O.
pub fn run_table(args: &EvalArgs, jobs: Option<usize>) -> Result<Table> {
    if let Some(run) = &args.run {
        bail!(
            "--task all --run {}: the table evaluates each task's shipped checkpoint \
             ({SHIPPED_DIR}/TASK-cpu); to evaluate a run, drop --task all (`edf eval --run DIR` \
             evaluates its task)",
            run.display()
        );
    }
    if let Some(sh) = args.shard {
        bail!(
            "--task all --shard {sh}: the table splits each task into --jobs pieces itself; \
             drop --shard"
        );
    }
    if args.force {
        bail!(
            "--task all --force: the table always resumes what its --out folder holds; to start \
             over, delete that folder or choose another --out"
        );
    }
    if jobs == Some(0) {
        bail!("--jobs 0: expected at least 1 child process");
    }
    check_args(args)?;
    let scenarios = parse_scenarios(&args.scenario)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(DEFAULT_TABLE_OUT));
    crate::run::refuse_protected("--out", &out)?;
    let exe = std::env::current_exe().context("finding this program (for the child processes)")?;
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let jobs = jobs.unwrap_or(cores);
    let pieces = args.episodes.min(jobs as u64);
    let _lock = TableLock::acquire(&out)?;

    let mut evaluated = Vec::new();
    for task in SimTask::ALL {
        let dir = shipped_run_dir(task);
        if dir.join(crate::run::RUN_INFO).exists() {
            evaluated.push(task);
        } else {
            eprintln!(
                "{task}: {NO_SHIPPED_POLICY} (its checkpoint {} is absent): not evaluated; the \
                 table lists it as \"{NO_SHIPPED_POLICY}\"",
                dir.display()
            );
        }
    }
    let all: Vec<Piece> = evaluated
        .iter()
        .flat_map(|&task| {
            let dir = out.join(task.name());
            (0..pieces).map(move |i| Piece {
                task,
                shard: Shard::new(i, pieces).expect("i < pieces, pieces >= 1"),
                dir: dir.join(format!("shard-{i}")),
                log: dir.join(format!("shard-{i}.log")),
            })
        })
        .collect();
    eprintln!(
        "table: {} tasks × {} scenarios × {} episodes ({}..{}), {pieces} pieces per task, {jobs} \
         at a time (one thread each); logs OUT/TASK/shard-I.log; out {}",
        evaluated.len(),
        scenarios.len(),
        args.episodes,
        args.first_episode,
        args.first_episode + args.episodes,
        out.display()
    );

    for task in SimTask::ALL {
        for &scenario in &scenarios {
            if let Err(e) = edf_sim::spec::check_available(task, scenario) {
                eprintln!("{task} {scenario}: {SKIPPED}: {e}");
            }
        }
    }
    let started = Instant::now();
    let mut left: Vec<u64> = vec![pieces; evaluated.len()];
    let mut reports: Vec<Option<Report>> = vec![None; evaluated.len()];
    let mut queue = 0..all.len();
    let mut pool = Pool(Vec::new());
    loop {
        while pool.0.len() < jobs
            && let Some(k) = queue.next()
        {
            let child = start(&exe, args, &all[k])?;
            pool.0.push(Running {
                piece: k,
                child,
                started: Instant::now(),
            });
        }
        if pool.0.is_empty() {
            break;
        }
        let mut i = 0;
        while i < pool.0.len() {
            let status = pool.0[i].child.try_wait();
            let status = match status {
                Ok(None) => {
                    i += 1;
                    continue;
                }
                Ok(Some(s)) => s,
                Err(e) => {
                    let p = &all[pool.0[i].piece];
                    return Err(e)
                        .with_context(|| format!("{} shard {}: waiting for it", p.task, p.shard));
                }
            };
            let done = pool.0.swap_remove(i);
            let p = &all[done.piece];
            if !status.success() {
                let stopped: Vec<String> = pool
                    .0
                    .iter()
                    .map(|r| {
                        let q = &all[r.piece];
                        format!("{} shard {}", q.task, q.shard)
                    })
                    .collect();
                return Err(failed(p, status, &stopped));
            }
            eprintln!(
                "{} shard {}: done in {:.1} min ({})",
                p.task,
                p.shard,
                done.started.elapsed().as_secs_f64() / 60.0,
                p.log.display()
            );
            let t = evaluated
                .iter()
                .position(|&t| t == p.task)
                .expect("a piece's task is evaluated");
            left[t] -= 1;
            if left[t] == 0 {
                let dir = out.join(p.task.name());
                let shards = all
                    .iter()
                    .filter(|q| q.task == p.task)
                    .map(|q| q.dir.clone())
                    .collect();
                let report = merge_shards(&MergeArgs {
                    out: dir.clone(),
                    force: true,
                    no_copy: false,
                    shards,
                })
                .with_context(|| {
                    format!("{}: merging its pieces into {}", p.task, dir.display())
                })?;
                eprintln!(
                    "{}: done ({} pieces merged): {}",
                    p.task,
                    pieces,
                    dir.join(REPORT_MD).display()
                );
                reports[t] = Some(report);
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }

    let mut rows = Vec::new();
    for task in SimTask::ALL {
        let report = evaluated
            .iter()
            .position(|&t| t == task)
            .map(|t| reports[t].as_ref().expect("every evaluated task is merged"));
        for &scenario in &scenarios {
            // The children skipped it too (`evaluate`), so their reports have no row for it.
            if let Err(e) = edf_sim::spec::check_available(task, scenario) {
                rows.push(TableRow {
                    task: task.name().into(),
                    scenario: scenario.name().into(),
                    status: format!("{SKIPPED}: {e}"),
                    report: None,
                    summary: None,
                    paper_total: paper_total(task, scenario),
                });
                continue;
            }
            let summary = report.map(|r| {
                r.scenarios
                    .iter()
                    .find(|s| s.scenario == scenario.name())
                    .cloned()
                    .expect("a merged report has every scenario of --scenario")
            });
            rows.push(TableRow {
                task: task.name().into(),
                scenario: scenario.name().into(),
                status: if report.is_some() {
                    "evaluated".into()
                } else {
                    NO_SHIPPED_POLICY.into()
                },
                report: report.map(|_| format!("{}/{REPORT_JSON}", task.name())),
                summary,
                paper_total: paper_total(task, scenario),
            });
        }
    }
    let training = evaluated
        .iter()
        .map(|&task| {
            let run = crate::run::RunDir::new(shipped_run_dir(task));
            TaskTraining::of(task, &run).with_context(|| format!("{task}: training time"))
        })
        .collect::<Result<Vec<_>>>()?;
    let table = Table {
        settings: TableSettings {
            policy: args.policy.name().into(),
            scenarios: scenarios.iter().map(|s| s.name().to_owned()).collect(),
            first_episode: args.first_episode,
            episodes: args.episodes,
            seed: args.seed,
            pieces,
        },
        rows,
        training,
        paper_source: PAPER_SOURCE.into(),
    };
    table.write(&out)?;
    eprintln!(
        "table done in {:.1} min: {}",
        started.elapsed().as_secs_f64() / 60.0,
        out.join(TABLE_MD).display()
    );
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        eval: EvalCommand,
    }

    fn parse(argv: &[&str]) -> Result<EvalCommand, clap::Error> {
        Cli::try_parse_from(std::iter::once("edf").chain(argv.iter().copied())).map(|c| c.eval)
    }

    #[test]
    fn task_is_one_task_or_all() {
        let c = parse(&[]).unwrap();
        assert_eq!((c.task, c.jobs), (None, None));
        assert_eq!(
            format!("{:?}", c.eval),
            format!("{:?}", EvalArgs::defaults())
        );
        let c = parse(&["--task", "all", "--jobs", "3"]).unwrap();
        assert_eq!((c.task, c.jobs), (Some(TaskChoice::All), Some(3)));
        let c = parse(&["--task", "bottles-on-shelf"]).unwrap();
        assert_eq!(c.task, Some(TaskChoice::One(SimTask::BottlesOnShelf)));
        let e = parse(&["--task", "kitchen"]).err().unwrap().to_string();
        assert!(
            e.contains("--task") && e.contains("kitchen") && e.contains("mug-on-hanger"),
            "{e}"
        );
        assert!(e.contains("`all`"), "{e}");
    }

    #[test]
    fn a_child_gets_every_option() {
        let mut a = EvalArgs::defaults();
        a.scenario = "default,combined".into();
        a.episodes = 7;
        a.first_episode = 3;
        a.seed = 11;
        a.schedule = "real-mug".into();
        a.langevin_steps = Some(4);
        a.refine_steps = 2;
        a.initial_height = 0.1 + 0.2;
        a.pick_samples = 9;
        a.place_samples = 8;
        a.drop_lowest = Some(1);
        a.drop_highest = Some(0);
        a.collision_radius_mm = 2.25;
        a.push_out_mm = 0.0;
        a.record_every = 5;
        a.scripted_pick = true;
        a.no_mcap = true;
        a.no_png = true;
        let shard = Shard::new(1, 3).unwrap();
        let dir = Path::new("runs/t/mug-on-hanger/shard-1");
        let argv = child_args(&a, SimTask::MugOnHanger, shard, dir);
        assert_eq!(argv[0], "eval");
        let strs: Vec<&str> = argv[1..].iter().map(|s| s.to_str().unwrap()).collect();
        let c = parse(&strs).unwrap();
        assert_eq!(c.task, Some(TaskChoice::One(SimTask::MugOnHanger)));
        let want = EvalArgs {
            shard: Some(shard),
            out: Some(dir.to_owned()),
            resume: true,
            quiet: true,
            ..a.clone()
        };
        // Every value, the floats bit for bit, comes back as it was.
        assert_eq!(format!("{:?}", c.eval), format!("{want:?}"));
        assert_eq!(c.eval.initial_height.to_bits(), a.initial_height.to_bits());
        // The oracle, with the defaults.
        let o = EvalArgs {
            policy: PolicyKind::Oracle,
            ..EvalArgs::defaults()
        };
        let argv = child_args(&o, SimTask::BottlesOnShelf, Shard::WHOLE, dir);
        let strs: Vec<&str> = argv[1..].iter().map(|s| s.to_str().unwrap()).collect();
        let c = parse(&strs).unwrap();
        let want = EvalArgs {
            shard: Some(Shard::WHOLE),
            out: Some(dir.to_owned()),
            resume: true,
            quiet: true,
            ..o
        };
        assert_eq!(format!("{:?}", c.eval), format!("{want:?}"));
    }

    #[test]
    fn paper_numbers_stand_beside_the_comparable_rows() {
        assert_eq!(
            paper_total(SimTask::MugOnHanger, Scenario::UnseenPosesPedestal),
            Some(0.96)
        );
        assert_eq!(
            paper_total(SimTask::BottlesOnShelf, Scenario::Combined),
            Some(0.87)
        );
        assert_eq!(
            paper_total(SimTask::MugOnHanger, Scenario::UnseenPoses),
            None
        );
        for sc in Scenario::ALL {
            assert_eq!(paper_total(SimTask::BowlsOnDishes, sc), None);
        }
        // Each task × scenario at most once.
        for (k, (t, s, _)) in PAPER_TOTAL.iter().enumerate() {
            assert!(
                !PAPER_TOTAL[..k]
                    .iter()
                    .any(|(t2, s2, _)| t2 == t && s2 == s)
            );
        }
        let row = |task: SimTask, scenario: Scenario| TableRow {
            task: task.name().into(),
            scenario: scenario.name().into(),
            status: NO_SHIPPED_POLICY.into(),
            report: None,
            summary: None,
            paper_total: paper_total(task, scenario),
        };
        let t = Table {
            settings: TableSettings {
                policy: "trained".into(),
                scenarios: vec!["unseen-poses".into(), "unseen-poses-pedestal".into()],
                first_episode: 0,
                episodes: 50,
                seed: 0,
                pieces: 2,
            },
            rows: vec![
                row(SimTask::MugOnHanger, Scenario::UnseenPoses),
                row(SimTask::MugOnHanger, Scenario::UnseenPosesPedestal),
                row(SimTask::BowlsOnDishes, Scenario::UnseenPoses),
            ],
            training: Vec::new(),
            paper_source: PAPER_SOURCE.into(),
        };
        let md = t.markdown();
        assert!(
            md.contains("| mug-on-hanger | unseen-poses | no shipped policy | — | — | — | —¹ |"),
            "{md}"
        );
        assert!(md.contains("| unseen-poses-pedestal | no shipped policy | — | — | — | 0.96 |"));
        assert!(
            md.contains("| bowls-on-dishes | unseen-poses | no shipped policy | — | — | — | — |")
        );
        assert!(md.contains("¹ `unseen-poses` is our harder case") && md.contains("CVPR 2024"));
    }

    /// A row whose scenario cannot run here says so and why, below the table; the footnote
    /// about missing checkpoints is only for rows without one.
    #[test]
    fn skipped_rows_name_their_reason() {
        let e = edf_sim::spec::SpecError::MissingAsset {
            scenario: Scenario::UnseenInstancesMesh.name().into(),
            reason: "asset /c/pybullet/objects/mug.obj is missing (run `cargo xtask assets` to \
                     fetch it, or set EDF_ASSETS)"
                .into(),
        };
        let t = Table {
            settings: TableSettings {
                policy: "trained".into(),
                scenarios: vec!["unseen-instances-mesh".into()],
                first_episode: 0,
                episodes: 50,
                seed: 0,
                pieces: 2,
            },
            rows: vec![TableRow {
                task: SimTask::MugOnHanger.name().into(),
                scenario: Scenario::UnseenInstancesMesh.name().into(),
                status: format!("{SKIPPED}: {e}"),
                report: None,
                summary: None,
                paper_total: None,
            }],
            training: Vec::new(),
            paper_source: PAPER_SOURCE.into(),
        };
        let md = t.markdown();
        assert!(
            md.contains("| mug-on-hanger | unseen-instances-mesh | skipped² | — |"),
            "{md}"
        );
        assert!(
            md.contains("* unseen-instances-mesh: asset /c/pybullet/objects/mug.obj is missing")
                && md.contains("cargo xtask assets"),
            "{md}"
        );
        assert!(!md.contains("no checkpoint ships"), "{md}");
    }
}
