//! The runner behind `edf_sim::eval::Policy`: what a policy is shown at each stage, how its
//! errors surface, and that the scripted oracle through the runner is the oracle episode.

use edf_sim::demo::{DemoNoise, ScriptedOracle};
use edf_sim::eval::{
    ArmCapsule, ArmChain, ArmFailure, ArmFrame, ArmJoint, ArmMotion, ArmSweep, Decision, EvalError,
    EvalParams, Evaluator, Policy, PolicyError, RunOptions,
};
use edf_sim::observe::{Observation, Observer};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use nalgebra::{Isometry3, Point3, Unit, Vector3};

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
        Ok(Decision::new(d.tcp, "pick"))
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<&'static str>, PolicyError> {
        let g = obs.grasp().expect("the place is shown the measured grasp");
        self.seen.push((true, g.finger_opening));
        let d = self.oracle.place(obs)?;
        Ok(Decision::new(d.tcp, "place"))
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
        Ok(Decision::new(self.pick, ()))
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

/// The oracle's poses with an arm's motion attached to the pick.
struct WithArm {
    oracle: ScriptedOracle<rand_chacha::ChaCha12Rng>,
    sweep: ArmSweep,
}

impl Policy for WithArm {
    type Record = ();

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        let d = self.oracle.pick(obs)?;
        Ok(Decision {
            arm: Some(self.sweep.clone()),
            ..Decision::new(d.tcp, ())
        })
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        Ok(Decision::new(self.oracle.place(obs)?.tcp, ()))
    }
}

/// `err` ends the episode as `arm_contact` with a message starting `prefix`.
fn assert_arm_contact(err: &EvalError, prefix: &str) {
    assert!(
        matches!(
            err,
            EvalError::Policy(PolicyError::Arm {
                failure: ArmFailure::ArmContact,
                ..
            })
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(msg.starts_with(prefix), "{msg}");
}

fn capsule(a: [f64; 3], b: [f64; 3], radius: f64) -> ArmCapsule {
    ArmCapsule {
        link: "panda_link4".into(),
        a: Point3::from(a),
        b: Point3::from(b),
        radius,
    }
}

/// An arm's motion is measured against the scene's true shapes: a clear one gives its exact
/// clearance and the pick runs; one through the table ends the episode as `arm_contact`,
/// naming the link, the body and the depth.
#[test]
fn an_arm_sweep_is_measured_against_the_true_scene() {
    let task = Task::MugOnHanger;
    let s = spec(task, 0);
    let ev = Evaluator::new(task, EvalParams::default());
    let observer = Observer::demonstrations(task);
    // Beside the table (y half-width 0.4 m, top at z = 0, 5 cm thick) and below its top: the
    // closest body is the table's lower edge, sqrt(0.15² + 0.15²) − 0.02 m away.
    let clear = ArmSweep {
        motion: None,
        samples: vec![
            vec![capsule([-0.1, -0.55, -0.2], [0.1, -0.55, -0.2], 0.02)],
            vec![capsule([-0.1, -0.7, -0.2], [0.1, -0.7, -0.2], 0.02)],
        ],
    };
    let mut p = WithArm {
        oracle: ScriptedOracle::for_episode(&s, DemoNoise::default()),
        sweep: clear,
    };
    let run = ev
        .run_episode(&s, &observer, &mut p, &RunOptions::default())
        .unwrap();
    assert_eq!(run.arm_failure, None);
    let pick = &run.steps[0].outcome.pick;
    let c = pick
        .arm_clearance
        .expect("an arm-mode pick records its clearance");
    let want = (2.0f64 * 0.15 * 0.15).sqrt() - 0.02;
    assert!((c - want).abs() < 1e-4, "clearance {c}, expected {want}");
    // The same episode as the oracle's alone: the check moves nothing.
    assert_eq!(
        run.outcome().steps[0].place,
        ev.oracle_episode(&s, &DemoNoise::default()).unwrap().steps[0].place
    );

    // Through the table, 2 cm under its top: 3 cm deep with the 1 cm radius.
    p.oracle = ScriptedOracle::for_episode(&s, DemoNoise::default());
    p.sweep = ArmSweep {
        motion: None,
        samples: vec![
            vec![capsule([-0.1, -0.55, -0.2], [0.1, -0.55, -0.2], 0.02)],
            vec![capsule([-0.1, -0.3, -0.02], [0.1, -0.3, -0.02], 0.01)],
        ],
    };
    let scene = Scene::build(&s);
    let err = ev
        .run_step(&observer, &s, &scene, 0, &mut p, &RunOptions::default())
        .unwrap_err();
    assert_arm_contact(
        &err,
        "arm_contact: the arm's panda_link4 penetrates table by 30.0 mm at sample 2 of 2",
    );
    p.oracle = ScriptedOracle::for_episode(&s, DemoNoise::default());
    let run = ev
        .run_episode(&s, &observer, &mut p, &RunOptions::default())
        .unwrap();
    assert!(run.steps.is_empty());
    assert_eq!(run.outcome().failure_label(), Some("arm_contact"));
}

/// The oracle's poses with a simulated arm's motion to the pick's pre-grasp, built from the
/// pick pose by `motion_of`.
struct SimulatedArm {
    oracle: ScriptedOracle<rand_chacha::ChaCha12Rng>,
    motion_of: fn(&Isometry3<f64>) -> ArmMotion,
}

impl Policy for SimulatedArm {
    type Record = ();

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        let d = self.oracle.pick(obs)?;
        Ok(Decision {
            arm: Some(ArmSweep {
                samples: Vec::new(),
                motion: Some((self.motion_of)(&d.tcp)),
            }),
            ..Decision::new(d.tcp, ())
        })
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        Ok(Decision::new(self.oracle.place(obs)?.tcp, ()))
    }
}

fn revolute(name: &str, origin: Isometry3<f64>, axis: Vector3<f64>) -> ArmJoint {
    ArmJoint {
        name: name.into(),
        origin,
        axis: Unit::new_normalize(axis),
        lower: -3.0,
        upper: 3.0,
        velocity: 2.0,
        effort: 50.0,
    }
}

/// A two-joint arm on a post at `base`: a vertical axis, then a horizontal one (about the
/// first frame's y) 0.1 m up, and a 0.3 m link along the second frame's x. Its TCP is placed so
/// that at `q_end` it is exactly `pre`.
fn two_joint_arm(base: Isometry3<f64>, q_end: &[f64], pre: &Isometry3<f64>) -> ArmChain {
    let link = |name: &str, mass: f64, caps: Vec<ArmCapsule>| ArmFrame {
        mass,
        capsules: caps
            .into_iter()
            .map(|c| ArmCapsule {
                link: name.into(),
                ..c
            })
            .collect(),
    };
    let mut chain = ArmChain {
        base,
        joints: vec![
            revolute("j1", Isometry3::identity(), Vector3::z()),
            revolute("j2", Isometry3::translation(0.0, 0.0, 0.1), Vector3::y()),
        ],
        frames: vec![
            link("base", 0.0, vec![]),
            link("post", 1.0, vec![]),
            link(
                "boom",
                1.0,
                vec![capsule([0.05, 0.0, 0.0], [0.3, 0.0, 0.0], 0.01)],
            ),
        ],
        tcp: Isometry3::identity(),
        hand: Vec::new(),
    };
    let tip = *chain.frames_at(q_end).last().unwrap();
    chain.tcp = tip.inverse() * pre;
    chain
}

fn pregrasp(tcp: &Isometry3<f64>) -> Isometry3<f64> {
    tcp * Isometry3::translation(0.0, 0.0, -EvalParams::default().approach)
}

/// A simulated arm that swings clear of the scene follows its trajectory, records its
/// tracking, and the pick runs from where it stopped; one whose boom swings through the mug
/// ends the episode as `arm_contact`, named by link and body; a trajectory that does not end at
/// the pre-grasp is refused.
#[test]
fn a_simulated_arm_tracks_its_trajectory_and_its_contacts_end_the_episode() {
    let task = Task::MugOnHanger;
    let s = spec(task, 0);
    let ev = Evaluator::new(task, EvalParams::default());
    let observer = Observer::demonstrations(task);
    let scene = Scene::build(&s);

    // High above the table (post top at 0.45 m), turning 0.6 rad and lifting the boom.
    fn clear(tcp: &Isometry3<f64>) -> ArmMotion {
        let waypoints = vec![vec![0.0, 0.0], vec![0.3, -0.2], vec![0.6, -0.4]];
        let base = Isometry3::translation(-0.3, -0.5, 0.35);
        ArmMotion {
            chain: two_joint_arm(base, &waypoints[2], &pregrasp(tcp)),
            waypoints,
            segment_time: 0.4,
            through_pick: false,
        }
    }
    let mut p = SimulatedArm {
        oracle: ScriptedOracle::for_episode(&s, DemoNoise::default()),
        motion_of: clear,
    };
    let run = ev
        .run_episode(&s, &observer, &mut p, &RunOptions::default())
        .unwrap();
    assert_eq!(run.arm_failure, None);
    let pick = &run.steps[0].outcome.pick;
    let t = pick
        .arm_tracking
        .expect("a simulated arm records its tracking");
    assert!(pick.success(), "{pick:?}");
    eprintln!("tracking {t:?}");
    // It moved (the boom's tip travels about 0.2 m) and followed within a few millimetres,
    // settling at the pre-grasp during the hold.
    assert!(t.max_position > 1e-5 && t.max_position < 0.01, "{t:?}");
    assert!(t.end_position < 5e-4 && t.end_rotation < 5e-3, "{t:?}");
    assert!((t.duration - 1.0).abs() < 0.01, "{t:?}");

    // A boom at the mug's height, on a post 0.25 m behind it, swinging from sideways to
    // straight through it.
    fn through_the_mug(tcp: &Isometry3<f64>) -> ArmMotion {
        let s = spec(Task::MugOnHanger, 0);
        let scene = Scene::build(&s);
        let m = scene.objects[s.steps[0].object].pose.translation.vector;
        // The mug's origin is its base on the table: the boom passes 3 cm above it.
        let base = Isometry3::translation(m.x - 0.25, m.y, m.z - 0.07);
        let waypoints = vec![vec![1.5, 0.0], vec![0.0, 0.0]];
        ArmMotion {
            chain: two_joint_arm(base, &waypoints[1], &pregrasp(tcp)),
            waypoints,
            segment_time: 0.5,
            through_pick: false,
        }
    }
    p.oracle = ScriptedOracle::for_episode(&s, DemoNoise::default());
    p.motion_of = through_the_mug;
    let err = ev
        .run_step(&observer, &s, &scene, 0, &mut p, &RunOptions::default())
        .unwrap_err();
    assert_arm_contact(&err, "arm_contact: the simulated arm's boom touches mug");

    // A trajectory that stops 5 cm short of the pre-grasp.
    fn short(tcp: &Isometry3<f64>) -> ArmMotion {
        let mut m = clear(tcp);
        m.chain.tcp *= Isometry3::translation(0.05, 0.0, 0.0);
        m
    }
    p.oracle = ScriptedOracle::for_episode(&s, DemoNoise::default());
    p.motion_of = short;
    let err = ev
        .run_step(&observer, &s, &scene, 0, &mut p, &RunOptions::default())
        .unwrap_err();
    assert!(
        matches!(err, EvalError::Arm(ref m) if m.contains("ends 50.0 mm")),
        "{err}"
    );
}

/// A six-joint arm with a spherical wrist on the table top at `base`: a vertical axis, a
/// shoulder 0.35 m up, a 0.35 m upper arm and a 0.3 m forearm (pitch axes), then roll, pitch,
/// roll at the wrist and the TCP 0.1 m beyond it, its z axis along the last link. It carries
/// a forearm capsule, a `hand` capsule reaching the TCP (the floating gripper stands for it
/// through the pick) and a `probe` sphere riding with the hand at `probe` (in the last
/// frame), if given.
fn six_joint_arm(base: Isometry3<f64>, probe: Option<Point3<f64>>) -> ArmChain {
    let j = |name: &str, at: [f64; 3], axis: Vector3<f64>| ArmJoint {
        velocity: 3.0,
        ..revolute(name, Isometry3::translation(at[0], at[1], at[2]), axis)
    };
    let cap = |link: &str, a: [f64; 3], b: [f64; 3], radius: f64| ArmCapsule {
        link: link.into(),
        ..capsule(a, b, radius)
    };
    let frame = |capsules: Vec<ArmCapsule>| ArmFrame {
        mass: 1.0,
        capsules,
    };
    let mut hand = vec![cap("hand", [0.0, 0.0, 0.0], [0.1, 0.0, 0.0], 0.02)];
    if let Some(p) = probe {
        hand.push(ArmCapsule {
            link: "probe".into(),
            a: p,
            b: p,
            radius: 0.005,
        });
    }
    ArmChain {
        base,
        joints: vec![
            j("j1", [0.0, 0.0, 0.0], Vector3::z()),
            j("j2", [0.0, 0.0, 0.35], Vector3::y()),
            j("j3", [0.35, 0.0, 0.0], Vector3::y()),
            j("j4", [0.3, 0.0, 0.0], Vector3::x()),
            j("j5", [0.0, 0.0, 0.0], Vector3::y()),
            j("j6", [0.0, 0.0, 0.0], Vector3::x()),
        ],
        frames: vec![
            frame(vec![]),
            frame(vec![]),
            frame(vec![]),
            frame(vec![cap(
                "forearm",
                [0.05, 0.0, 0.0],
                [0.22, 0.0, 0.0],
                0.03,
            )]),
            frame(vec![]),
            frame(vec![]),
            frame(hand),
        ],
        tcp: Isometry3::from_parts(
            nalgebra::Translation3::new(0.1, 0.0, 0.0),
            nalgebra::UnitQuaternion::from_axis_angle(
                &Vector3::y_axis(),
                std::f64::consts::FRAC_PI_2,
            ),
        ),
        hand: vec!["hand".into()],
    }
}

/// The oracle's poses with `chain` solved to the pick's pre-grasp (IK from `seed`) and held
/// there, then carrying the hand as `through_pick` says; `probe_drop` puts a probe sphere on
/// the hand, 12 cm to the side of the pre-grasp TCP and `probe_drop` above the table.
struct FollowingArm {
    oracle: ScriptedOracle<rand_chacha::ChaCha12Rng>,
    chain: ArmChain,
    through_pick: bool,
    probe_drop: Option<f64>,
    /// Joint limits this close around the pre-grasp solution, if given (rad).
    limits_around: Option<f64>,
}

impl Policy for FollowingArm {
    type Record = ();

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        let d = self.oracle.pick(obs)?;
        let pre = pregrasp(&d.tcp);
        let seed = [0.0, -0.3, 1.2, 0.0, 0.6, 0.0];
        let (q, err) = self.chain.inverse_kinematics(&seed, &pre, 2000);
        assert!(err.0 < 1e-6 && err.1 < 1e-6, "IK to the pre-grasp: {err:?}");
        let mut chain = self.chain.clone();
        if let Some(drop) = self.probe_drop {
            let hand = *chain.frames_at(&q).last().unwrap();
            let at = Point3::new(pre.translation.x, pre.translation.y + 0.12, drop + 0.005);
            let probe = hand.inverse_transform_point(&at);
            chain = six_joint_arm(chain.base, Some(probe));
        }
        if let Some(w) = self.limits_around {
            for (jt, v) in chain.joints.iter_mut().zip(&q) {
                (jt.lower, jt.upper) = (v - w, v + w);
            }
        }
        Ok(Decision {
            arm: Some(ArmSweep {
                samples: Vec::new(),
                motion: Some(ArmMotion {
                    chain,
                    waypoints: vec![q.clone(), q],
                    segment_time: 0.1,
                    through_pick: self.through_pick,
                }),
            }),
            ..Decision::new(d.tcp, ())
        })
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<()>, PolicyError> {
        Ok(Decision::new(self.oracle.place(obs)?.tcp, ()))
    }
}

/// An arm carried through the pick follows the hand through the approach, the closing, the
/// lift and the shake (its hand capsule standing down for the floating gripper), stays in the
/// replay until the pick ends and leaves before the place; a probe on its hand that the
/// approach drives into the table ends the episode as `arm_contact`; joint limits the lift
/// cannot stay within end it as `joint_limit`; without its hand named, the hand capsule
/// touches the mug it grasps.
#[test]
fn an_arm_carried_through_the_pick_follows_the_hand_and_its_limits_and_contacts_end_it() {
    let task = Task::MugOnHanger;
    let s = spec(task, 0);
    let ev = Evaluator::new(task, EvalParams::default());
    let observer = Observer::demonstrations(task);
    let scene = Scene::build(&s);
    let m = scene.objects[s.steps[0].object].pose.translation.vector;
    let arm = || FollowingArm {
        oracle: ScriptedOracle::for_episode(&s, DemoNoise::default()),
        chain: six_joint_arm(Isometry3::translation(m.x - 0.45, m.y, 0.0), None),
        through_pick: true,
        probe_drop: None,
        limits_around: None,
    };

    let mut p = arm();
    let run = ev
        .run_step(
            &observer,
            &s,
            &scene,
            0,
            &mut p,
            &RunOptions {
                trace: true,
                ..RunOptions::default()
            },
        )
        .unwrap();
    let pick = &run.outcome.pick;
    assert!(pick.success(), "{pick:?}");
    let t = pick.arm_tracking.expect("the simulated arm's tracking");
    let (lag, turn) = (t.pick_max_position.unwrap(), t.pick_max_rotation.unwrap());
    eprintln!("following: {t:?}");
    // Within its limits the kinematic links are where the IK put them, on the hand's TCP.
    assert!(lag < 1e-5 && turn < 1e-4, "{t:?}");
    assert!(t.pick_max_speed.unwrap() > 0.05, "{t:?}");
    let frames = &run.trace.expect("traced").frames;
    for phase in ["approach", "close", "lift", "shake"] {
        assert!(
            frames.iter().any(|f| f.phase == phase && f.arm.is_some()),
            "the arm is in the replay in the {phase} phase"
        );
    }
    assert!(
        frames
            .iter()
            .filter(|f| f.phase.starts_with("place") || f.phase == "carry")
            .all(|f| f.arm.is_none())
    );
    // The same pick with the arm leaving at the pre-grasp: no following measured.
    let mut p = FollowingArm {
        through_pick: false,
        ..arm()
    };
    let run = ev
        .run_step(&observer, &s, &scene, 0, &mut p, &RunOptions::default())
        .unwrap();
    let t = run.outcome.pick.arm_tracking.unwrap();
    assert_eq!(t.pick_max_position, None);

    // A probe riding with the hand 1 cm above the table at the pre-grasp: the approach
    // presses it into the table.
    let mut p = FollowingArm {
        probe_drop: Some(0.01),
        ..arm()
    };
    let err = ev
        .run_step(&observer, &s, &scene, 0, &mut p, &RunOptions::default())
        .unwrap_err();
    assert_arm_contact(&err, "arm_contact: the simulated arm's probe touches table");
    assert!(err.to_string().contains("into the pick"), "{err}");

    // Joints that may move only 0.02 rad from the pre-grasp solution.
    let mut p = FollowingArm {
        limits_around: Some(0.02),
        ..arm()
    };
    let err = ev
        .run_step(&observer, &s, &scene, 0, &mut p, &RunOptions::default())
        .unwrap_err();
    assert!(
        matches!(
            err,
            EvalError::Policy(PolicyError::Arm {
                failure: ArmFailure::JointLimit,
                ..
            })
        ),
        "{err}"
    );
    assert!(
        err.to_string().contains("leaves the simulated arm's reach"),
        "{err}"
    );

    // The hand capsule not named as the hand: it is in the mug the fingers close on.
    let mut p = arm();
    p.chain.hand.clear();
    let err = ev
        .run_step(&observer, &s, &scene, 0, &mut p, &RunOptions::default())
        .unwrap_err();
    assert_arm_contact(&err, "arm_contact: the simulated arm's hand touches");
}
