//! Success rates with 95 % Wilson score intervals, and the per-scenario summary of a report.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The 0.975 quantile of the standard normal distribution (two-sided 95 %).
pub const Z95: f64 = 1.959_963_984_540_054;

/// The Wilson score interval of `k` successes in `n` trials at normal quantile `z`
/// (Wilson 1927): `(p̂ + z²/2n ± z √(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)`. `None` for `n = 0`.
///
/// Unlike the normal-approximation interval it stays inside `[0, 1]` and is not degenerate at
/// `k = 0` or `k = n`, which matters at the benchmark's 50 episodes and rates near 100 %.
pub fn wilson(k: u64, n: u64, z: f64) -> Option<[f64; 2]> {
    if n == 0 {
        return None;
    }
    let (k, n) = (k as f64, n as f64);
    let p = k / n;
    let z2 = z * z;
    let denom = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denom;
    Some([(centre - half).max(0.0), (centre + half).min(1.0)])
}

/// A success rate with its 95 % Wilson interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rate {
    /// Successes.
    pub successes: u64,
    /// Trials.
    pub trials: u64,
    /// `successes / trials` (`None` without trials).
    pub rate: Option<f64>,
    /// 95 % Wilson score interval (`None` without trials).
    pub ci95: Option<[f64; 2]>,
}

impl Rate {
    /// `k` of `n`.
    ///
    /// # Panics
    /// If `k > n` (a caller bug).
    pub fn new(k: u64, n: u64) -> Self {
        assert!(k <= n, "{k} successes in {n} trials");
        Self {
            successes: k,
            trials: n,
            rate: (n > 0).then(|| k as f64 / n as f64),
            ci95: wilson(k, n, Z95),
        }
    }

    /// `85.0 % [72.1, 92.4]` (percent), or `–` without trials.
    pub fn cell(&self) -> String {
        match (self.rate, self.ci95) {
            (Some(r), Some([lo, hi])) => {
                format!("{:.1} % [{:.1}, {:.1}]", 100.0 * r, 100.0 * lo, 100.0 * hi)
            }
            _ => "–".to_owned(),
        }
    }
}

/// What a report needs from one evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// Episode index (eval split).
    pub index: u64,
    /// Every step's pick succeeded.
    pub pick_success: bool,
    /// Every step's pick and place succeeded (the physics test).
    pub success: bool,
    /// Every step's pick succeeded and its place passed the legacy z-drop test.
    pub zdrop_success: bool,
    /// The first failure label (`None` on success).
    pub failure: Option<String>,
    /// What the arm's failure label stands for in this episode (arm mode: the planner's account
    /// of `ik_infeasible`, `arm_collision`, `joint_limit`, or the evaluator's of `arm_contact`,
    /// naming the link, the body, the depth and when).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure_account: Option<String>,
    /// Wall-clock time of the pose sampling (pick and place, all steps; s).
    pub sampling_s: f64,
    /// Wall-clock time of the physics evaluation (all steps; s): the episode's time less the
    /// time spent inside the policy's calls (observing, sampling, ranking, arm planning).
    pub simulation_s: f64,
    /// Wall-clock time of the whole episode, observation, renders and logs included (s).
    pub total_s: f64,
}

/// One scenario's row of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioSummary {
    /// Scenario name.
    pub scenario: String,
    /// Episodes evaluated.
    pub episodes: u64,
    /// Pick success (every step's pick) over all episodes.
    pub pick: Rate,
    /// Place success among the episodes whose picks succeeded.
    pub place_given_pick: Rate,
    /// Pick and place success over all episodes.
    pub total: Rate,
    /// Legacy z-drop place success among the episodes whose picks succeeded.
    pub zdrop_place_given_pick: Rate,
    /// Legacy z-drop total success over all episodes.
    pub zdrop_total: Rate,
    /// First failure label of each failed episode, counted.
    pub failures: BTreeMap<String, u64>,
    /// Mean sampling time per episode (s).
    pub sampling_s_mean: f64,
    /// Mean physics time per episode (s).
    pub simulation_s_mean: f64,
    /// Mean wall-clock time per episode (s).
    pub total_s_mean: f64,
}

impl ScenarioSummary {
    /// Aggregates the episodes of one scenario.
    pub fn from_episodes(scenario: &str, eps: &[EpisodeResult]) -> Self {
        let n = eps.len() as u64;
        let count = |f: &dyn Fn(&EpisodeResult) -> bool| eps.iter().filter(|e| f(e)).count() as u64;
        let picks = count(&|e| e.pick_success);
        let total = count(&|e| e.pick_success && e.success);
        let zdrop = count(&|e| e.pick_success && e.zdrop_success);
        let mut failures = BTreeMap::new();
        for e in eps {
            if let Some(f) = &e.failure {
                *failures.entry(f.clone()).or_insert(0) += 1;
            }
        }
        let mean = |f: &dyn Fn(&EpisodeResult) -> f64| {
            if eps.is_empty() {
                0.0
            } else {
                eps.iter().map(f).sum::<f64>() / eps.len() as f64
            }
        };
        Self {
            scenario: scenario.to_owned(),
            episodes: n,
            pick: Rate::new(picks, n),
            place_given_pick: Rate::new(total, picks),
            total: Rate::new(total, n),
            zdrop_place_given_pick: Rate::new(zdrop, picks),
            zdrop_total: Rate::new(zdrop, n),
            failures,
            sampling_s_mean: mean(&|e| e.sampling_s),
            simulation_s_mean: mean(&|e| e.simulation_s),
            total_s_mean: mean(&|e| e.total_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values() {
        // Reference values from the closed form (e.g. Newcombe 1998, Table I: 81/263 →
        // [0.2553, 0.3662]; 15/148 → [0.0624, 0.1605]).
        let [lo, hi] = wilson(81, 263, Z95).unwrap();
        assert!(
            (lo - 0.2553).abs() < 1e-4 && (hi - 0.3662).abs() < 1e-4,
            "{lo} {hi}"
        );
        let [lo, hi] = wilson(15, 148, Z95).unwrap();
        assert!(
            (lo - 0.0624).abs() < 1e-4 && (hi - 0.1605).abs() < 1e-4,
            "{lo} {hi}"
        );
        // All successes: the upper end is 1, the lower end n/(n + z²).
        let [lo, hi] = wilson(50, 50, Z95).unwrap();
        assert_eq!(hi, 1.0);
        assert!((lo - 50.0 / (50.0 + Z95 * Z95)).abs() < 1e-12);
        let [lo, _] = wilson(0, 10, Z95).unwrap();
        assert_eq!(lo, 0.0);
        assert!(wilson(0, 0, Z95).is_none());
    }

    #[test]
    fn interval_contains_the_rate_and_shrinks_with_n() {
        for n in [1u64, 5, 20, 100] {
            for k in 0..=n {
                let r = Rate::new(k, n);
                let [lo, hi] = r.ci95.unwrap();
                let p = r.rate.unwrap();
                assert!(lo <= p + 1e-12 && p <= hi + 1e-12 && (0.0..=1.0).contains(&lo));
            }
        }
        let w = |n: u64| {
            let [lo, hi] = wilson(n / 2, n, Z95).unwrap();
            hi - lo
        };
        assert!(w(10) > w(40) && w(40) > w(160));
        assert_eq!(Rate::new(0, 0).cell(), "–");
        assert_eq!(Rate::new(1, 2).cell(), "50.0 % [9.5, 90.5]");
    }

    #[test]
    fn summary_conditions_place_on_pick() {
        let ep = |pick, success, zdrop, failure: Option<&str>| EpisodeResult {
            index: 0,
            pick_success: pick,
            success,
            zdrop_success: zdrop,
            failure: failure.map(str::to_owned),
            failure_account: None,
            sampling_s: 2.0,
            simulation_s: 1.0,
            total_s: 4.0,
        };
        let eps = vec![
            ep(true, true, true, None),
            ep(true, false, true, Some("not_by_handle")),
            ep(true, false, false, Some("fell")),
            ep(false, false, false, Some("no_grasp")),
            ep(false, false, false, Some("no_grasp")),
        ];
        let s = ScenarioSummary::from_episodes("default", &eps);
        assert_eq!(s.episodes, 5);
        assert_eq!((s.pick.successes, s.pick.trials), (3, 5));
        assert_eq!(
            (s.place_given_pick.successes, s.place_given_pick.trials),
            (1, 3)
        );
        assert_eq!((s.total.successes, s.total.trials), (1, 5));
        assert_eq!(
            (s.zdrop_place_given_pick.successes, s.zdrop_total.successes),
            (2, 2)
        );
        assert_eq!(s.failures["no_grasp"], 2);
        assert_eq!(s.failures.len(), 3);
        assert_eq!(s.sampling_s_mean, 2.0);
        let empty = ScenarioSummary::from_episodes("combined", &[]);
        assert_eq!(empty.total.rate, None);
    }
}
