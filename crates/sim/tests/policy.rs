//! The runner behind `edf_sim::eval::Policy`: what a policy is shown at each stage, how its
//! errors surface, and that the scripted oracle through the runner is the oracle episode.

use edf_sim::demo::{DemoNoise, ScriptedOracle};
use edf_sim::eval::{Decision, EvalError, EvalParams, Evaluator, Policy, PolicyError, RunOptions};
use edf_sim::observe::{Observation, Observer};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use nalgebra::Isometry3;

fn spec(task: Task, index: u64) -> EpisodeSpec {
    EpisodeSpec::generate(EpisodeId::try_new(task, Scenario::Default, Split::Eval, index).unwrap())
        .unwrap()
}

/// The oracle, noting what each stage was shown.
struct Watching {
    oracle: ScriptedOracle<rand_chacha::ChaCha12Rng>,
    seen: Vec<(bool, Option<f64>)>,
}

impl Policy for Watching {
    type Record = &'static str;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<&'static str>, PolicyError> {
        self.seen.push((obs.grasp().is_some(), None));
        let d = self.oracle.pick(obs)?;
        Ok(Decision {
            tcp: d.tcp,
            record: "pick",
        })
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<&'static str>, PolicyError> {
        let g = obs.grasp().expect("the place is shown the measured grasp");
        self.seen.push((true, g.finger_opening));
        let d = self.oracle.place(obs)?;
        Ok(Decision {
            tcp: d.tcp,
            record: "place",
        })
    }
}

#[test]
fn the_oracle_through_the_runner_is_the_oracle_episode_and_sees_the_measured_grasp() {
    let task = Task::MugOnHanger;
    let s = spec(task, 0);
    let ev = Evaluator::new(task, EvalParams::default());
    let mut p = Watching {
        oracle: ScriptedOracle::for_episode(&s, DemoNoise::default()),
        seen: Vec::new(),
    };
    let run = ev
        .run_episode(
            &s,
            &Observer::demonstrations(task),
            &mut p,
            &RunOptions::default(),
        )
        .unwrap();
    assert_eq!(
        run.outcome(),
        ev.oracle_episode(&s, &DemoNoise::default()).unwrap()
    );
    let step = &run.steps[0];
    assert_eq!(step.pick.record, "pick");
    assert!(run.outcome().pick_success(), "{:?}", run.outcome());
    let place = step.place.as_ref().expect("the pick held the mug");
    assert_eq!(place.record, "place");
    // The pick is shown no grasp; the place the one the evaluator measured, with the finger
    // joints' opening between fully closed and fully open.
    assert!(!p.seen[0].0);
    let opening = p.seen[1].1.expect("measured in physics");
    let g = ev.gripper();
    assert!(
        opening > g.left.limits.0 + g.right.limits.0 && opening < g.max_opening(),
        "{opening}"
    );
    assert_eq!(place.grasp.finger_opening, Some(opening));
    // Nothing was rendered for a policy that never asked, and nothing was kept.
    assert!(place.grasp_opening.is_none() && step.observed.is_none() && step.trace.is_none());
}

/// Fails at the place, or has no pose at the pick.
struct Failing {
    pick: Isometry3<f64>,
    no_pose: bool,
}

impl Policy for Failing {
    type Record = ();

    fn pick(&mut self, _: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        if self.no_pose {
            return Err(PolicyError::NoPose("nothing fits".into()));
        }
        Ok(Decision {
            tcp: self.pick,
            record: (),
        })
    }

    fn place(&mut self, _: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        Err(PolicyError::failed("the place model failed"))
    }
}

#[test]
fn a_policy_error_is_an_error_and_no_pose_an_outcome() {
    let task = Task::MugOnHanger;
    let s = spec(task, 0);
    let scene = Scene::build(&s);
    let ev = Evaluator::new(task, EvalParams::default());
    let observer = Observer::demonstrations(task);
    // The oracle's pick holds the mug, so the place is asked for and fails.
    let mut rng = s.id.oracle_rng();
    let planned =
        edf_sim::demo::script_step(&s, &scene, 0, ev.gripper(), &DemoNoise::default(), &mut rng)
            .unwrap();
    let mut failing = Failing {
        pick: planned.pick_tcp,
        no_pose: false,
    };
    let err = ev
        .run_step(
            &observer,
            &s,
            &scene,
            0,
            &mut failing,
            &RunOptions::default(),
        )
        .unwrap_err();
    assert!(
        matches!(err, EvalError::Policy(PolicyError::Failed(_))),
        "{err:?}"
    );
    assert_eq!(err.to_string(), "the place model failed");
    // No pose at the pick: the episode ends there, labelled as the oracle's.
    failing.no_pose = true;
    let run = ev
        .run_episode(&s, &observer, &mut failing, &RunOptions::default())
        .unwrap();
    assert!(run.no_pose && run.steps.is_empty());
    assert_eq!(run.outcome().failure_label(), Some("oracle_no_pose"));
}

/// With `keep_observations`, the runner hands back the clouds a policy would have been shown,
/// rendered as the demonstrations render them.
#[test]
fn kept_observations_are_the_demonstrations_observations() {
    use edf_sim::camera::RenderConfig;
    use edf_sim::observe::{grasp_render_config, place_observation};
    let task = Task::MugOnHanger;
    let s = spec(task, 1);
    let scene = Scene::build(&s);
    let ev = Evaluator::new(task, EvalParams::default());
    let small = |c: RenderConfig| RenderConfig {
        width: 48,
        height: 36,
        ..c
    };
    let grasp_cfg = small(grasp_render_config());
    let observer = Observer::new(task, &small(RenderConfig::default()), &grasp_cfg);
    let mut oracle = ScriptedOracle::for_episode(&s, DemoNoise::default());
    let opts = RunOptions {
        trace: true,
        keep_observations: true,
    };
    let run = ev
        .run_step(&observer, &s, &scene, 0, &mut oracle, &opts)
        .unwrap();
    let seen = run.observed.as_ref().unwrap();
    assert!(run.trace.is_some_and(|t| !t.frames.is_empty()));
    assert_eq!(seen.pick.opening, ev.gripper().max_opening());
    assert!(!seen.pick.scene.is_empty() && !seen.place_scene.is_empty());
    let place = run.place.as_ref().expect("held");
    let clouds = seen.place.as_ref().expect("observed");
    let (cloud, opening) = place_observation(
        ev.gripper(),
        &scene.objects[s.steps[0].object],
        &place.grasp.tcp_obj,
        &grasp_cfg,
    )
    .unwrap();
    assert_eq!(clouds.grasp, cloud);
    assert_eq!(clouds.opening, opening);
    assert_eq!(place.grasp_opening, Some(opening));
    assert_eq!(clouds.scene, seen.place_scene);
}
