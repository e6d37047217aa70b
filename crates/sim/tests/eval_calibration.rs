//! The small, default-suite version of the calibration: a few oracle episodes per task and
//! every negative control (the full run is `edf-calibrate`, docs/BENCHMARK.md); and, ignored
//! by default, the oracle's calibration targets on 100 episodes per task × scenario.

use edf_sim::calibrate::{ControlKind, calibrate_scenario, negative_controls};
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::spec::{Scenario, Task};

#[test]
fn oracle_episodes_run_and_every_failure_is_labelled() {
    for task in Task::ALL {
        let ev = Evaluator::new(task, EvalParams::default());
        let (stats, outcomes) =
            calibrate_scenario(&ev, Scenario::Default, 0, 2, &Default::default()).unwrap();
        assert_eq!(stats.episodes, 2);
        assert!(stats.places <= stats.picks);
        let steps: usize = outcomes.iter().map(|o| o.steps.len()).sum();
        assert_eq!(stats.step_attempts, steps);
        assert!(stats.step_places <= stats.step_picks && stats.step_picks <= steps);
        // An episode that picked and placed every step counts each of its steps.
        let full: usize = outcomes
            .iter()
            .filter(|o| o.place_success())
            .map(|o| o.n_steps)
            .sum();
        assert!(stats.step_places >= full);
        let labelled: usize = stats.labels.values().sum();
        assert_eq!(labelled, 2 - stats.places, "{task}: {:?}", stats.labels);
        for o in &outcomes {
            assert_eq!(o.place_success(), o.failure_label().is_none());
            for s in &o.steps {
                if s.pick.success() {
                    assert!(s.pick.slip_translation < ev.params().max_slip_translation);
                    assert!(s.place.is_some());
                } else {
                    assert!(s.place.is_none());
                }
            }
        }
    }
}

#[test]
fn negative_controls_fail_with_their_labels() {
    let results = negative_controls(
        &EvalParams::default(),
        &ControlKind::ALL,
        2,
        &Default::default(),
    )
    .unwrap();
    assert_eq!(results.len(), ControlKind::ALL.len());
    for r in &results {
        assert!(r.trials > 0, "{:?} found no episode", r.kind);
        assert_eq!(
            r.successes, 0,
            "{:?} passed the physics test: {:?}",
            r.kind, r.labels
        );
    }
    let get = |k: ControlKind| results.iter().find(|r| r.kind == k).unwrap();
    // Object-only controls reach the relation check every time.
    for k in [
        ControlKind::BottleLying,
        ControlKind::BowlUpsideDown,
        ControlKind::MugByRim,
    ] {
        let r = get(k);
        assert_eq!(r.expected_label, r.trials, "{k:?}: {:?}", r.labels);
        // ... and the legacy z-drop test would have counted them as successes.
        assert_eq!(r.zdrop_successes, r.trials, "{k:?}");
    }
    // Gripper-placed controls: every trial whose pick succeeded fails with the expected label.
    for k in [ControlKind::MugIntoHanger, ControlKind::MugBesideHanger] {
        let r = get(k);
        assert_eq!(r.expected_label, r.placed, "{k:?}: {:?}", r.labels);
    }
    assert_eq!(get(ControlKind::MugBesideHanger).zdrop_successes, 0);
}

#[test]
fn the_demo_filter_returns_an_accepted_step() {
    use edf_sim::scene::Scene;
    use edf_sim::spec::{EpisodeId, EpisodeSpec, Split};
    let task = Task::BottlesOnShelf;
    let spec =
        EpisodeSpec::generate(EpisodeId::try_new(task, Scenario::Default, Split::Demo, 0).unwrap())
            .unwrap();
    let scene = Scene::build(&spec);
    let ev = Evaluator::new(task, EvalParams::default());
    let mut rng = spec.id.oracle_rng();
    let (step, outcome, tries) = edf_sim::demo::filter_scripted_step(
        &ev,
        &spec,
        &scene,
        0,
        &Default::default(),
        &mut rng,
        10,
    )
    .unwrap()
    .expect("an accepted demonstration within 10 candidates");
    assert!(outcome.success());
    assert!((1..=10).contains(&tries));
    // The accepted candidate passes again when re-evaluated (determinism).
    let (again, _) = ev
        .evaluate_step(&spec, &scene, 0, &step.pick_tcp, &step.place_tcp, None)
        .unwrap();
    assert_eq!(again, outcome);
}

/// The oracle's calibration targets (docs/BENCHMARK.md, "Calibration"; BENCHMARK_DESIGN.md
/// §3.7): in every task × scenario, at least 97 % of the episodes pick and at least 95 % of the
/// picked ones place, over evaluation episodes 0–99 with the frozen parameters and the default
/// oracle noise. `EDF_CALIBRATION_EPISODES=N` runs N episodes per cell instead (a quick check of
/// the test itself; the targets are only meaningful at 100).
#[test]
#[ignore = "long: run with cargo test --release -- --ignored (1500 oracle episodes)"]
fn the_oracle_meets_its_calibration_targets() {
    let n: u64 = std::env::var("EDF_CALIBRATION_EPISODES").map_or(100, |s| {
        s.parse()
            .expect("EDF_CALIBRATION_EPISODES: a number of episodes")
    });
    assert!(n > 0, "EDF_CALIBRATION_EPISODES=0 checks nothing");
    let mut below = Vec::new();
    for task in Task::ALL {
        let ev = Evaluator::new(task, EvalParams::default());
        for scenario in Scenario::ALL {
            if edf_sim::spec::check_available(task, scenario).is_err() {
                continue;
            }
            let (s, _) = calibrate_scenario(&ev, scenario, 0, n, &Default::default()).unwrap();
            let line = format!(
                "{task} {scenario}: pick {}/{} ({:.1} %), place | pick {}/{} ({:.1} %), failed {:?}",
                s.picks,
                s.episodes,
                100.0 * s.pick_rate(),
                s.places,
                s.picks,
                100.0 * s.place_rate(),
                s.failed
            );
            eprintln!("{line}");
            // In integers: picks / episodes >= 97 %, places / picks >= 95 %.
            if 100 * s.picks < 97 * s.episodes || 100 * s.places < 95 * s.picks {
                below.push(line);
            }
        }
    }
    assert!(
        below.is_empty(),
        "below the targets (pick >= 97 %, place | pick >= 95 %):\n{}",
        below.join("\n")
    );
}
