//! The evaluator's input validation, determinism and basic failure labels.

use edf_sim::eval::{EvalError, EvalParams, Evaluator, PickFailure};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use nalgebra::{Isometry3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};

fn spec(task: Task, index: u64) -> EpisodeSpec {
    EpisodeSpec::generate(EpisodeId::try_new(task, Scenario::Default, Split::Eval, index).unwrap())
        .unwrap()
}

/// A top-down TCP pose (approach −z) at `p`.
fn top_down(p: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(p),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

#[test]
fn invalid_inputs_are_errors() {
    let s = spec(Task::MugOnHanger, 0);
    let scene = Scene::build(&s);
    let ev = Evaluator::new(Task::MugOnHanger, EvalParams::default());
    let ok = top_down(Vector3::new(0.0, 0.0, 0.3));
    let mut nan = ok;
    nan.translation.vector.x = f64::NAN;
    assert!(matches!(
        ev.evaluate_step(&s, &scene, 0, &nan, &ok, None),
        Err(EvalError::NonFinitePose {
            what: "pick_tcp",
            ..
        })
    ));
    let skew = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.3),
        Unit::new_unchecked(Quaternion::new(0.9, 0.0, 0.0, 0.0)),
    );
    assert!(matches!(
        ev.evaluate_step(&s, &scene, 0, &ok, &skew, None),
        Err(EvalError::NonUnitQuaternion {
            what: "place_tcp",
            ..
        })
    ));
    assert!(matches!(
        ev.evaluate_step(&s, &scene, 3, &ok, &ok, None),
        Err(EvalError::StepOutOfRange { step: 3, steps: 1 })
    ));
    let other = spec(Task::BottlesOnShelf, 0);
    let other_scene = Scene::build(&other);
    assert!(matches!(
        ev.evaluate_step(&other, &other_scene, 0, &ok, &ok, None),
        Err(EvalError::WrongTask {
            expected: Task::MugOnHanger,
            found: Task::BottlesOnShelf
        })
    ));
    assert!(matches!(
        ev.oracle_episode(&other, &Default::default()),
        Err(EvalError::WrongTask { .. })
    ));
}

#[test]
fn empty_air_and_table_collisions_are_labelled() {
    let s = spec(Task::MugOnHanger, 1);
    let scene = Scene::build(&s);
    let ev = Evaluator::new(Task::MugOnHanger, EvalParams::default());
    // Far from every object: the fingers close on nothing.
    let air = top_down(Vector3::new(-0.45, 0.3, 0.15));
    let (out, _) = ev.evaluate_step(&s, &scene, 0, &air, &air, None).unwrap();
    assert_eq!(out.pick.failure, Some(PickFailure::NoGrasp));
    assert!(out.place.is_none());
    // The TCP 3 cm into the table: the approach must be refused.
    let deep = top_down(Vector3::new(-0.45, 0.3, -0.03));
    let (out, _) = ev.evaluate_step(&s, &scene, 0, &deep, &deep, None).unwrap();
    assert_eq!(out.pick.failure, Some(PickFailure::ApproachCollision));
    assert!(out.pick.approach_penetration > 0.005);
    // Spawning inside the table is a pre-grasp collision.
    let buried = top_down(Vector3::new(-0.45, 0.3, -0.12));
    let (out, _) = ev
        .evaluate_step(&s, &scene, 0, &buried, &buried, None)
        .unwrap();
    assert_eq!(out.pick.failure, Some(PickFailure::PregraspCollision));
}

#[test]
fn outcomes_are_bit_for_bit_deterministic() {
    let s = spec(Task::BottlesOnShelf, 0);
    let ev = Evaluator::new(Task::BottlesOnShelf, EvalParams::default());
    let a = ev.oracle_episode(&s, &Default::default()).unwrap();
    let b = ev.oracle_episode(&s, &Default::default()).unwrap();
    // Serialized floats print in shortest round-trip form: equal strings, equal bits.
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    assert!(a.steps[0].pick.slip_translation.is_finite() || a.steps[0].pick.failure.is_some());
}

/// The unseen-pose scenarios' lying mugs and bottles are rest poses: left alone in the physics
/// for the 3 s settle, they stay put (the only failure is `fell`: they touch the table or
/// their pedestal). Mugs once lay with the handle up and rolled away before the gripper came.
#[test]
fn lying_objects_are_at_rest() {
    for task in [Task::MugOnHanger, Task::BottlesOnShelf] {
        let ev = Evaluator::new(task, EvalParams::default());
        for i in 0..4 {
            let id = EpisodeId::try_new(task, Scenario::UnseenPoses, Split::Eval, i).unwrap();
            let s = EpisodeSpec::generate(id).unwrap();
            let scene = Scene::build(&s);
            let obj = s.steps[0].object;
            assert_eq!(s.objects[obj].pose_mode, "lying");
            let start = scene.objects[obj].pose;
            let out = ev.evaluate_object_place(&s, &scene, 0, &start).unwrap();
            assert_eq!(
                out.failure.map(|f| f.label()),
                Some("fell"),
                "{task} episode {i}"
            );
            let end = edf_data::pose::try_from_vec7(out.final_pose).expect("final pose");
            let moved = (end.translation.vector - start.translation.vector).norm();
            assert!(moved < 0.01, "{task} episode {i}: moved {moved} m");
        }
    }
}

/// The scripted oracle on bowls episode 70 (unseen instances) succeeds: its second bowl, 93.7 mm
/// wide, is set 2 mm above an 85.6 mm dish. It used to hop and rock on the dish rim through
/// the settle (`unstable`): after the release, parry's cached convex–convex manifolds reported
/// 3–25 mm contacts with rim staves the bowl was 4–16 mm away from (a fresh query of the same
/// pair finds nothing), and the solver pushed the bowl out of them. The evaluator's contact
/// guard (`EvalParams::contact_guard_depth`) drops such contacts; with it off, the old failure
/// comes back.
#[test]
fn phantom_contacts_do_not_rock_a_placed_bowl() {
    let id = EpisodeId::try_new(
        Task::BowlsOnDishes,
        Scenario::UnseenInstances,
        Split::Eval,
        70,
    )
    .unwrap();
    let s = EpisodeSpec::generate(id).unwrap();
    let labels = |guard: f64| {
        let ev = Evaluator::new(
            Task::BowlsOnDishes,
            EvalParams {
                contact_guard_depth: guard,
                ..EvalParams::default()
            },
        );
        let out = ev.oracle_episode(&s, &Default::default()).unwrap();
        out.steps
            .iter()
            .map(|st| st.failure_label().unwrap_or("ok"))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        labels(EvalParams::default().contact_guard_depth),
        ["ok", "ok", "ok"]
    );
    assert_eq!(labels(0.0), ["ok", "unstable"]);
}

/// The static place gate: clear at the oracle's hang pose, deep when that pose is pushed 3 cm
/// down into the hanger (the `mug_into_hanger` control), and an error for a bad object index.
#[test]
fn static_place_penetration_separates_the_oracle_from_the_control() {
    use edf_sim::demo::{DemoNoise, PoseNoise, script_step};
    use edf_sim::observe::closed_opening;
    let task = Task::MugOnHanger;
    let ev = Evaluator::new(task, EvalParams::default());
    let mut checked = 0;
    for index in 0..3 {
        let s = spec(task, index);
        let scene = Scene::build(&s);
        let mut rng = s.id.oracle_rng();
        let exact = DemoNoise::same(PoseNoise {
            translation: 0.0,
            rotation: 0.0,
        });
        let st = script_step(&s, &scene, 0, ev.gripper(), &exact, &mut rng).unwrap();
        let obj = st.step.object;
        let opening = closed_opening(ev.gripper(), &scene.objects[obj], &st.tcp_obj).unwrap();
        let down = Isometry3::translation(0.0, 0.0, -0.03) * st.place_tcp;
        let d = ev
            .static_place_penetration(&scene, obj, &st.tcp_obj, opening, &[st.place_tcp, down])
            .unwrap();
        let gate = EvalParams::default().max_penetration;
        assert!(d[0] <= gate, "episode {index}: oracle pose {} m deep", d[0]);
        assert!(
            d[1] > gate,
            "episode {index}: 3 cm into the hanger only {} m",
            d[1]
        );
        checked += 1;
    }
    assert_eq!(checked, 3);
    let s = spec(task, 0);
    let scene = Scene::build(&s);
    assert!(matches!(
        ev.static_place_penetration(&scene, 99, &Isometry3::identity(), 0.05, &[]),
        Err(EvalError::ObjectOutOfRange { index: 99, .. })
    ));
}
