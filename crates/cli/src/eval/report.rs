//! The evaluation report: a Table-1-style markdown table, a CSV and a JSON file, each written
//! atomically.
//!
//! `report.json` holds everything (settings, per-scenario summaries, every episode with its
//! per-step outcomes); `report.csv` has one row per scenario; `report.md` is the table a
//! reader looks at, with the failure labels counted below it.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::episode::EpisodeRecord;
use super::shard::Shard;
use super::stats::{Rate, ScenarioSummary};
use edf_data::atomic::write_file;

/// File names inside the report directory.
pub const REPORT_JSON: &str = "report.json";
/// See [`REPORT_JSON`].
pub const REPORT_CSV: &str = "report.csv";
/// See [`REPORT_JSON`].
pub const REPORT_MD: &str = "report.md";

/// The start height of reports written before `--initial-height` existed (the reference's
/// simulation seed, 0.8 m).
fn legacy_initial_height() -> f64 {
    0.8
}

fn trained() -> String {
    "trained".to_owned()
}

fn is_trained(p: &str) -> bool {
    p == "trained"
}

/// How the poses were sampled and ranked (recorded with the results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSettings {
    /// Benchmark task.
    pub task: String,
    /// The run (or shipped checkpoint) directory.
    pub run: String,
    /// Model preset of the run.
    pub preset: String,
    /// Optimizer steps of the pick score models, and of the place ones when `place_steps` is
    /// absent (from `run.json`).
    pub score_steps: u64,
    /// Optimizer steps of the place score models (from `run.json`; absent for runs that
    /// trained them `score_steps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_steps: Option<u64>,
    /// Width multiplier of the place score models (from `run.json`; absent for the preset's
    /// own widths).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_width: Option<usize>,
    /// Scale augmentation of the place score models' training (from `run.json`; absent for
    /// none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_scale_augment: Option<[f64; 2]>,
    /// Decay of the parameters' moving average the models run on (from `run.json`; absent for
    /// none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema: Option<f64>,
    /// Optimizer steps of the critics (from `run.json`).
    pub critic_steps: u64,
    /// Sampler schedule preset name.
    pub schedule: String,
    /// Langevin steps per episode step and stage (pick or place), both cascade stages.
    pub langevin_steps: usize,
    /// Height above the table of the pose every sample starts from (metres). Reports written
    /// before the option existed started at the reference's 0.8 m.
    #[serde(default = "legacy_initial_height")]
    pub initial_height_m: f64,
    /// Pick poses sampled per step.
    pub pick_samples: usize,
    /// Place poses sampled per step.
    pub place_samples: usize,
    /// Lowest-energy samples dropped by the critic ranking.
    pub drop_lowest: usize,
    /// Highest-energy samples dropped by the critic ranking.
    pub drop_highest: usize,
    /// Radius (mm) of the observed collision check of the place samples; 0: none (reports
    /// written before the check existed).
    #[serde(default)]
    pub collision_radius_mm: f64,
    /// The largest push-out of the chosen place pose (mm); 0: none.
    #[serde(default)]
    pub push_out_mm: f64,
    /// Seed of the sampler streams.
    pub seed: u64,
    /// First evaluated episode index.
    pub first_episode: u64,
    /// Episodes per scenario: the requested range `first_episode..first_episode + episodes`
    /// (a shard runs part of it, see [`EvalSettings::shard`]).
    pub episodes: u64,
    /// The shard of the range this report holds (`--shard I/N`: the episodes at positions
    /// `k % N == I` of the range); absent for the whole range, and in reports written before
    /// the option existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<Shard>,
    /// Worker threads of the score evaluation (rayon); 0 in a merged report whose shards ran
    /// on different machines or thread counts (then [`EvalSettings::hardware`] lists each
    /// shard's).
    pub threads: usize,
    /// The picks were the scripted oracle's, not sampled (`--scripted-pick`).
    pub scripted_pick: bool,
    /// The policy that ran (`--policy`; absent in reports of the trained policy, the
    /// default).
    #[serde(default = "trained", skip_serializing_if = "is_trained")]
    pub policy: String,
    /// SE(3)-DiF: whether the models saw only the target object's points (absent for the
    /// other policies).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmentation: Option<bool>,
    /// Arm mode (`--arm`): the planner and the base `X,Y,YAW` (absent without an arm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm: Option<String>,
    /// Camera resolution of the observations (the run's).
    pub camera: [usize; 2],
    /// The machine: CPU model and logical cores (Linux `/proc/cpuinfo`; `unknown` elsewhere).
    pub hardware: String,
}

impl EvalSettings {
    /// The shard this report holds ([`Shard::WHOLE`] without `--shard`).
    pub fn shard_or_whole(&self) -> Shard {
        self.shard.unwrap_or(Shard::WHOLE)
    }

    /// The episode indices this report holds per scenario, in order.
    pub fn episode_indices(&self) -> impl Iterator<Item = u64> + use<> {
        self.shard_or_whole()
            .indices(self.first_episode, self.episodes)
    }

    /// How many episodes this report holds per scenario when complete.
    pub fn episodes_held(&self) -> u64 {
        self.shard_or_whole().len(self.episodes)
    }
}

/// The CPU model and the number of logical cores, for the report.
pub fn hardware() -> String {
    let cores = std::thread::available_parallelism().map_or(0, usize::from);
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".to_owned());
    format!("{model}, {cores} logical cores")
}

/// One step's rates in [`Report::per_step`].
#[derive(Debug, Clone, PartialEq)]
pub struct StepRates {
    /// Step index (0-based).
    pub step: usize,
    /// The step's object (`bowl_red` …).
    pub object: String,
    /// Episodes that reached the step.
    pub reached: u64,
    /// Of those, the picks of the step's object.
    pub pick: Rate,
    /// Of those, the placements on its target.
    pub place_given_pick: Rate,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Settings.
    pub settings: EvalSettings,
    /// One summary per scenario, in evaluation order.
    pub scenarios: Vec<ScenarioSummary>,
    /// Every episode, per scenario (same order as `scenarios`).
    pub episodes: Vec<Vec<EpisodeRecord>>,
    /// Every requested episode (of the shard, for a shard's report) is in the report
    /// (`false` while the evaluation runs: the report is rewritten after each episode).
    pub complete: bool,
}

impl Report {
    /// Builds the summaries from the episodes.
    pub fn new(settings: EvalSettings, per_scenario: Vec<(String, Vec<EpisodeRecord>)>) -> Self {
        let mut scenarios = Vec::new();
        let mut episodes = Vec::new();
        for (name, eps) in per_scenario {
            let results: Vec<_> = eps.iter().map(|e| e.result.clone()).collect();
            scenarios.push(ScenarioSummary::from_episodes(&name, &results));
            episodes.push(eps);
        }
        let requested = settings.episodes_held();
        let complete = !episodes.is_empty()
            && episodes
                .iter()
                .all(|e: &Vec<EpisodeRecord>| e.len() as u64 == requested);
        Self {
            settings,
            scenarios,
            episodes,
            complete,
        }
    }

    /// The CSV: one row per scenario; rates as fractions, intervals as two columns each.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "scenario,episodes,pick,pick_lo,pick_hi,place_given_pick,place_given_pick_lo,\
             place_given_pick_hi,total,total_lo,total_hi,zdrop_place_given_pick,\
             zdrop_place_given_pick_lo,zdrop_place_given_pick_hi,zdrop_total,zdrop_total_lo,\
             zdrop_total_hi,sampling_s_per_episode,simulation_s_per_episode,\
             total_s_per_episode,failures\n",
        );
        let rate = |r: &Rate| match (r.rate, r.ci95) {
            (Some(p), Some([lo, hi])) => format!("{p:.4},{lo:.4},{hi:.4}"),
            _ => ",,".to_owned(),
        };
        for sc in &self.scenarios {
            let failures: Vec<String> = sc
                .failures
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{}",
                sc.scenario,
                sc.episodes,
                rate(&sc.pick),
                rate(&sc.place_given_pick),
                rate(&sc.total),
                rate(&sc.zdrop_place_given_pick),
                rate(&sc.zdrop_total),
                sc.sampling_s_mean,
                sc.simulation_s_mean,
                sc.total_s_mean,
                failures.join(";")
            );
        }
        s
    }

    /// Per scenario and step of a multi-step task (bowls-on-dishes): the episodes that reached
    /// the step, how many of them picked the step's object and how many of those placed it
    /// (physics test). Empty when no episode has more than one step.
    pub fn per_step(&self) -> Vec<(String, Vec<StepRates>)> {
        if !self.episodes.iter().flatten().any(|e| e.steps.len() > 1) {
            return Vec::new();
        }
        self.scenarios
            .iter()
            .zip(&self.episodes)
            .map(|(sc, eps)| {
                let n = eps.iter().map(|e| e.steps.len()).max().unwrap_or(0);
                let rates = (0..n)
                    .map(|k| {
                        let steps: Vec<_> = eps.iter().filter_map(|e| e.steps.get(k)).collect();
                        let picked: Vec<_> =
                            steps.iter().filter(|st| st.outcome.pick_success).collect();
                        let placed = picked
                            .iter()
                            .filter(|st| st.outcome.place_success == Some(true))
                            .count();
                        StepRates {
                            step: k,
                            object: steps
                                .first()
                                .map(|st| st.object.clone())
                                .unwrap_or_default(),
                            reached: steps.len() as u64,
                            pick: Rate::new(picked.len() as u64, steps.len() as u64),
                            place_given_pick: Rate::new(placed as u64, picked.len() as u64),
                        }
                    })
                    .collect();
                (sc.scenario.clone(), rates)
            })
            .collect()
    }

    fn per_step_markdown(&self) -> String {
        let per = self.per_step();
        if per.is_empty() {
            return String::new();
        }
        let mut s = String::from(
            "\n## Per step\n\nThe episodes that reached each step (a failed step ends its \
             episode), how many picked the step's object, and how many of those placed it on its \
             target under the physics test.\n\n| Scenario | Step | Object | Reached | Pick | \
             Place \\| pick |\n|---|---:|---|---:|---|---|\n",
        );
        for (scenario, rates) in per {
            for r in rates {
                let _ = writeln!(
                    s,
                    "| {scenario} | {} | {} | {} | {} ({}) | {} ({}) |",
                    r.step,
                    r.object,
                    r.reached,
                    r.pick.cell(),
                    r.pick.successes,
                    r.place_given_pick.cell(),
                    r.place_given_pick.successes,
                );
            }
        }
        s
    }

    /// The markdown report: settings, the Table-1-style table, failure labels.
    pub fn markdown(&self) -> String {
        let st = &self.settings;
        let mut s = String::new();
        let _ = writeln!(s, "# Evaluation: {}\n", st.task);
        if !self.complete {
            let done: usize = self.episodes.iter().map(Vec::len).sum();
            let _ = writeln!(
                s,
                "**Partial report** ({done} episodes so far; the evaluation is running or was \
                 interrupted).\n"
            );
        }
        let sampling = if st.policy == "se3dif" {
            // SE(3)-DiF: one model per stage, its own annealed Langevin, no critic.
            format!(
                "sampler: SE(3)-DiF's annealed Langevin ({} steps per pick or place, annealed \
                 then noise-free, 2 updates each, from the scene centroid), {} pick / {} place \
                 samples, the lowest energy executed",
                st.langevin_steps, st.pick_samples, st.place_samples,
            )
        } else {
            format!(
                "sampler `{}` ({} Langevin steps per pick or place, both cascade stages, from {} \
                 m above the table), {} pick / {} place samples, critic ranking drops the {} \
                 lowest and {} highest",
                st.schedule,
                st.langevin_steps,
                st.initial_height_m,
                st.pick_samples,
                st.place_samples,
                st.drop_lowest,
                st.drop_highest,
            )
        };
        let _ = writeln!(
            s,
            "Run `{}` ({} preset, {} pick / {} place score-model steps, {} critic steps); \
             {sampling}; seed {}, episodes {}..{} of the eval split; cameras {}×{}; {}.\n",
            st.run,
            st.preset,
            st.score_steps,
            st.place_steps.unwrap_or(st.score_steps),
            st.critic_steps,
            st.seed,
            st.first_episode,
            st.first_episode + st.episodes,
            st.camera[0],
            st.camera[1],
            if st.threads > 0 {
                format!("{} threads on {}", st.threads, st.hardware)
            } else {
                st.hardware.clone()
            },
        );
        if let Some(sh) = st.shard {
            let _ = writeln!(
                s,
                "**Shard {sh}** (`--shard {sh}`): the episodes at positions {i}, {i} + {n}, \
                 {i} + 2·{n}, … of the range, {} per scenario; `edf merge-reports` joins the \
                 shards into the report of the whole range.\n",
                self.settings.episodes_held(),
                i = sh.index(),
                n = sh.count(),
            );
        }
        if st.policy == "se3dif" {
            let _ = writeln!(
                s,
                "**The policy is the SE(3)-DiF baseline** (`edf train --model se3dif`, \
                 segmentation {}): the run's score and place steps are its pick and place \
                 models'; per stage the lowest-energy sample of the annealed Langevin sampler \
                 is executed, with no critic ranking, collision check or push-out.\n",
                if st.segmentation == Some(true) {
                    "on"
                } else {
                    "off"
                }
            );
        } else if st.policy != "trained" {
            s.push_str(&format!(
                "**The policy is the {} (`--policy {}`)**, not the trained models.\n\n",
                if st.policy == "oracle" {
                    "scripted oracle"
                } else {
                    st.policy.as_str()
                },
                st.policy
            ));
        }
        if st.collision_radius_mm > 0.0 {
            let _ = writeln!(
                s,
                "Place: the first kept sample in critic order whose grasp cloud keeps {} mm from \
                 the observed scene cloud is executed (else the one with the fewest points \
                 closer).\n",
                st.collision_radius_mm
            );
        } else if st.policy != "se3dif" {
            s.push_str("Place: the critic's first choice is executed (no collision check).\n\n");
        }
        if st.push_out_mm > 0.0 {
            let _ = writeln!(
                s,
                "The chosen place pose is then pushed out of the observed scene cloud by \
                 translation, at most {} mm.\n",
                st.push_out_mm
            );
        }
        if st.scripted_pick {
            s.push_str(
                "**The picks are the scripted oracle's** (`--scripted-pick`): this evaluates \
                 the place models alone.\n\n",
            );
        }
        s.push_str(
            "Success rates with 95 % Wilson intervals. *Place | pick* counts the episodes whose \
             picks succeeded; *total* is pick and place under the physics test. The legacy \
             z-drop columns judge the same placements by the original benchmark's test.\n\n",
        );
        s.push_str(
            "| Scenario | Episodes | Pick | Place \\| pick | Total | z-drop place \\| pick \
             (legacy) | z-drop total (legacy) | Sampling s/episode | Physics s/episode |\n",
        );
        s.push_str("|---|---:|---|---|---|---|---|---:|---:|\n");
        for sc in &self.scenarios {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.1} |",
                sc.scenario,
                sc.episodes,
                sc.pick.cell(),
                sc.place_given_pick.cell(),
                sc.total.cell(),
                sc.zdrop_place_given_pick.cell(),
                sc.zdrop_total.cell(),
                sc.sampling_s_mean,
                sc.simulation_s_mean,
            );
        }
        s.push_str(&self.per_step_markdown());
        s.push_str("\n## Failure labels (first failure of each episode)\n\n");
        let mut labels: Vec<&String> = self
            .scenarios
            .iter()
            .flat_map(|sc| sc.failures.keys())
            .collect();
        labels.sort();
        labels.dedup();
        if labels.is_empty() {
            s.push_str("No failures.\n");
        } else {
            s.push_str("| Label |");
            for sc in &self.scenarios {
                let _ = write!(s, " {} |", sc.scenario);
            }
            s.push_str("\n|---|");
            for _ in &self.scenarios {
                s.push_str("---:|");
            }
            s.push('\n');
            for l in labels {
                let _ = write!(s, "| `{l}` |");
                for sc in &self.scenarios {
                    let _ = write!(s, " {} |", sc.failures.get(l).copied().unwrap_or(0));
                }
                s.push('\n');
            }
        }
        s.push_str(
            "\nPer episode: `<scenario>/episode_NNNN.mcap` (scene cloud, sampled poses, \
             denoising trajectories, physics replay; open in Foxglove) and \
             `<scenario>/episode_NNNN_step_K_{pick,place}.png` (sampled poses over the scene: \
             the chosen pose green, the other kept samples orange, the dropped ones grey; the close-up shows the chosen pose alone).\n",
        );
        s
    }

    /// Writes `report.json`, `report.csv` and `report.md` into `dir`, each atomically.
    ///
    /// # Errors
    /// On I/O failure, naming the file.
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let json = serde_json::to_vec_pretty(self).context("serializing the report")?;
        write_file(&dir.join(REPORT_JSON), &json)?;
        write_file(&dir.join(REPORT_CSV), self.csv().as_bytes())?;
        write_file(&dir.join(REPORT_MD), self.markdown().as_bytes())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::stats::EpisodeResult;

    fn settings() -> EvalSettings {
        EvalSettings {
            task: "mug-on-hanger".into(),
            run: "runs/x".into(),
            preset: "cpu".into(),
            score_steps: 10,
            place_steps: Some(20),
            place_width: None,
            place_scale_augment: None,
            ema: None,
            critic_steps: 5,
            schedule: "simulation".into(),
            langevin_steps: 1000,
            initial_height_m: 0.3,
            pick_samples: 20,
            place_samples: 10,
            drop_lowest: 2,
            drop_highest: 3,
            collision_radius_mm: 1.5,
            push_out_mm: 0.0,
            seed: 0,
            first_episode: 0,
            episodes: 2,
            shard: None,
            threads: 2,
            scripted_pick: false,
            policy: "trained".into(),
            segmentation: None,
            arm: None,
            camera: [320, 240],
            hardware: "test machine".into(),
        }
    }

    fn record(index: u64, ok: bool) -> EpisodeRecord {
        EpisodeRecord {
            result: EpisodeResult {
                index,
                pick_success: true,
                success: ok,
                zdrop_success: true,
                failure: (!ok).then(|| "not_by_handle".to_owned()),
                failure_account: None,
                sampling_s: 3.0,
                simulation_s: 1.0,
                total_s: 5.0,
            },
            seed: 10_000 + index,
            steps: Vec::new(),
        }
    }

    #[test]
    fn report_files_round_trip_and_show_the_rates() {
        let r = Report::new(
            settings(),
            vec![
                ("default".into(), vec![record(0, true), record(1, false)]),
                ("combined".into(), vec![record(0, false), record(1, false)]),
            ],
        );
        assert!(r.complete);
        assert!(!r.markdown().contains("Partial"));
        let partial = Report::new(settings(), vec![("default".into(), vec![record(0, true)])]);
        assert!(!partial.complete);
        assert!(partial.markdown().contains("Partial report** (1 episodes"));
        let dir = tempfile::tempdir().unwrap();
        r.write(dir.path()).unwrap();
        let back: Report =
            serde_json::from_slice(&std::fs::read(dir.path().join(REPORT_JSON)).unwrap()).unwrap();
        assert_eq!(back, r);
        let csv = std::fs::read_to_string(dir.path().join(REPORT_CSV)).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        let header = lines[0].split(',').count();
        assert!(
            lines.iter().all(|l| l.split(',').count() == header),
            "{csv}"
        );
        assert!(lines[1].starts_with("default,2,1.0000,"), "{}", lines[1]);
        assert!(lines[2].contains("not_by_handle=2"), "{}", lines[2]);
        let md = std::fs::read_to_string(dir.path().join(REPORT_MD)).unwrap();
        assert!(
            md.contains("| default | 2 | 100.0 % [34.2, 100.0] | 50.0 % [9.5, 90.5]"),
            "{md}"
        );
        assert!(md.contains("| `not_by_handle` | 1 | 2 |"), "{md}");
        // No temporary file is left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        assert_eq!(names.len(), 3, "{names:?}");
    }

    fn step(k: usize, pick: bool, place: Option<bool>) -> super::super::episode::StepRecord {
        use super::super::episode::{StageRecord, StepRecord, StepVerdict};
        let stage = StageRecord {
            source: "policy".into(),
            chosen: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            energy: Some(1.0),
            collisions: Vec::new(),
            pushed_m: None,
            samples: Vec::new(),
            kept: Vec::new(),
            encode_s: 0.0,
            sample_s: 0.0,
            rank_s: 0.0,
            arm: None,
        };
        StepRecord {
            step: k,
            object: ["bowl_red", "bowl_green", "bowl_blue"][k].into(),
            target: "dish".into(),
            pick: stage.clone(),
            place: place.map(|_| stage),
            in_hand: None,
            grasp_opening: None,
            outcome: StepVerdict {
                pick_success: pick,
                pick_failure: (!pick).then(|| "wrong_object".into()),
                pregrasp_penetration: None,
                approach_penetration: None,
                slip_translation: None,
                slip_rotation: None,
                place_success: place,
                place_failure: (place == Some(false)).then(|| "wrong_support".into()),
                place_penetration: None,
                no_free_approach: None,
                final_pose: None,
                zdrop_success: place,
                zdrop_final_z: None,
                arm_clearance: None,
                arm_tracking: None,
            },
        }
    }

    #[test]
    fn multi_step_reports_count_each_step() {
        // One-step episodes have no per-step section.
        let one = Report::new(settings(), vec![("default".into(), vec![record(0, true)])]);
        assert!(one.per_step().is_empty() && !one.markdown().contains("## Per step"));
        // Episode 0 completes three steps; 1 fails the first pick; 2 fails the first place;
        // 3 fails the second pick.
        let eps = [
            vec![
                step(0, true, Some(true)),
                step(1, true, Some(true)),
                step(2, true, Some(true)),
            ],
            vec![step(0, false, None)],
            vec![step(0, true, Some(false))],
            vec![step(0, true, Some(true)), step(1, false, None)],
        ];
        let recs = eps
            .into_iter()
            .enumerate()
            .map(|(i, steps)| EpisodeRecord {
                steps,
                ..record(i as u64, i == 0)
            })
            .collect();
        let r = Report::new(settings(), vec![("default".into(), recs)]);
        let per = r.per_step();
        assert_eq!(per.len(), 1);
        let got: Vec<_> = per[0]
            .1
            .iter()
            .map(|s| {
                (
                    s.object.as_str(),
                    s.reached,
                    s.pick.successes,
                    s.place_given_pick.successes,
                    s.place_given_pick.trials,
                )
            })
            .collect();
        assert_eq!(
            got,
            [
                ("bowl_red", 4, 3, 2, 3),
                ("bowl_green", 2, 1, 1, 1),
                ("bowl_blue", 1, 1, 1, 1)
            ]
        );
        let md = r.markdown();
        assert!(
            md.contains(
                "| default | 0 | bowl_red | 4 | 75.0 % [30.1, 95.4] (3) | 66.7 % [20.8, 93.9] (2) |"
            ),
            "{md}"
        );
    }

    #[test]
    fn a_shard_is_complete_with_its_own_episodes() {
        let mut st = settings();
        st.first_episode = 4;
        st.episodes = 5;
        st.shard = Some("1/2".parse().unwrap());
        assert_eq!(st.episode_indices().collect::<Vec<_>>(), vec![5, 7]);
        let r = Report::new(
            st.clone(),
            vec![("default".into(), vec![record(5, true), record(7, false)])],
        );
        assert!(r.complete);
        let md = r.markdown();
        assert!(
            md.contains("**Shard 1/2** (`--shard 1/2`): the episodes at positions 1, 1 + 2,")
                && md.contains("2 per scenario"),
            "{md}"
        );
        let partial = Report::new(st, vec![("default".into(), vec![record(5, true)])]);
        assert!(!partial.complete);
        // The shard is recorded as its text; a report without one reads as the whole range.
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["settings"]["shard"], "1/2");
        let whole = serde_json::to_value(Report::new(settings(), Vec::new())).unwrap();
        assert!(whole["settings"].get("shard").is_none());
        let back: Report = serde_json::from_value(whole).unwrap();
        assert_eq!(back.settings.shard, None);
        assert_eq!(back.settings.shard_or_whole(), Shard::WHOLE);
    }
}
