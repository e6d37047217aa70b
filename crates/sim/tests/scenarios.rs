//! The scenario set: stable stream ids and names, the episodes of the original five scenarios
//! pinned by digest, and the pedestal kind of unseen pose.

use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::geometry::min_z;
use edf_sim::scene::Scene;
use edf_sim::spec::{
    EpisodeId, EpisodeSpec, ObjectKind, PEDESTAL_MAX_RAISE, PEDESTAL_MAX_TILT, PEDESTAL_MIN_HEIGHT,
    Scenario, Split, Task, pedestal_max_tilt,
};
use nalgebra::Vector3;

fn spec(task: Task, scenario: Scenario, split: Split, index: u64) -> EpisodeSpec {
    EpisodeSpec::generate(EpisodeId::try_new(task, scenario, split, index).unwrap()).unwrap()
}

/// FNV-1a, 64 bit: a digest that does not depend on the Rust release.
fn fnv1a(bytes: &[u8], mut h: u64) -> u64 {
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The specs (serde JSON; floats print in shortest round-trip form, so equal strings are equal
/// bits) of demonstration episodes 0–3 and evaluation episodes 0–11 of every task in one of
/// the five original scenarios, digested. The digests were computed with the code before the
/// pedestal scenario existed: adding a scenario must not change any other scenario's episode.
fn digest(scenario: Scenario) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325;
    for task in Task::ALL {
        for (split, n) in [(Split::Demo, 4), (Split::Eval, 12)] {
            for i in 0..n {
                let json = serde_json::to_string(&spec(task, scenario, split, i)).unwrap();
                h = fnv1a(json.as_bytes(), h);
            }
        }
    }
    h
}

#[test]
fn the_original_scenarios_episodes_are_unchanged() {
    let pinned = [
        (Scenario::Default, 0x78fe_35ff_a4cf_c418u64),
        (Scenario::UnseenInstances, 0xde3d_fa88_c30d_9ca2),
        (Scenario::UnseenPoses, 0x05f7_e015_a8cc_216f),
        (Scenario::UnseenDistractors, 0x2c7c_8b20_8801_efc9),
        (Scenario::Combined, 0x5307_3109_ac9b_0abf),
    ];
    let got: Vec<String> = pinned
        .iter()
        .map(|(sc, _)| format!("{sc}: {:#018x}", digest(*sc)))
        .collect();
    for (sc, want) in pinned {
        assert_eq!(
            digest(sc),
            want,
            "{sc} changed; digests now:\n{}",
            got.join("\n")
        );
    }
}

#[test]
fn scenario_ids_are_stable_and_names_parse() {
    let ids = Scenario::ALL.map(Scenario::id);
    // Report order puts the mesh instances beside the procedural unseen ones and the pedestal
    // kind beside the lying one; the ids keep the original five.
    assert_eq!(ids, [0, 1, 6, 2, 5, 3, 4]);
    for sc in Scenario::ALL {
        assert_eq!(sc.name().parse::<Scenario>().unwrap(), sc);
        let json = serde_json::to_string(&sc).unwrap();
        assert_eq!(json, format!("\"{}\"", sc.name()));
        assert_eq!(serde_json::from_str::<Scenario>(&json).unwrap(), sc);
    }
    assert_eq!(
        "unseen-poses-lying".parse::<Scenario>().unwrap(),
        Scenario::UnseenPoses
    );
    assert_eq!(
        serde_json::from_str::<Scenario>("\"unseen-poses-lying\"").unwrap(),
        Scenario::UnseenPoses
    );
    let e = "unseen-pose".parse::<Scenario>().unwrap_err().to_string();
    assert!(
        e.contains("unseen-poses-pedestal") && e.contains("unseen-poses-lying"),
        "{e}"
    );
}

/// Every manipulated object of the pedestal scenario stands on its own inclined pedestal: its
/// axis tilted by the pedestal's tilt (at most 45° and within its tipping bound), its base on
/// the pedestal's top plane, nothing of it below that plane, its lowest point 0–7 cm above the
/// table (higher only where the pedestal's minimum height lifted it).
#[test]
fn pedestal_objects_stand_tilted_on_their_inclined_pedestals() {
    for task in Task::ALL {
        let mut largest = 0.0f64;
        for i in 0..25 {
            let s = spec(task, Scenario::UnseenPosesPedestal, Split::Eval, i);
            for step in &s.steps {
                let o = &s.objects[step.object];
                assert_eq!(o.pose_mode, "tilted_pedestal", "{task} {i}");
                let name = format!("pedestal_{}", o.name);
                let ped = &s.objects[s.find(&name).expect("the object's pedestal")];
                let ObjectKind::TiltedPedestal {
                    half_extents,
                    height,
                    tilt,
                    azimuth,
                } = ped.kind
                else {
                    panic!("{task} {i}: {name} is {:?}", ped.kind);
                };
                assert_eq!(half_extents, [0.075, 0.075]);
                let parts = o.geometry().collision;
                let bound = pedestal_max_tilt(&parts).unwrap();
                assert!(bound <= PEDESTAL_MAX_TILT + 1e-12);
                assert!((0.0..=bound).contains(&tilt), "{task} {i}: tilt {tilt}");
                largest = largest.max(tilt);
                let axis = o.pose.rotation * Vector3::z();
                assert!((axis.z.acos() - tilt).abs() < 1e-9, "{task} {i}");
                let n = Vector3::new(
                    tilt.sin() * azimuth.cos(),
                    tilt.sin() * azimuth.sin(),
                    tilt.cos(),
                );
                assert!(
                    (axis - n).norm() < 1e-9,
                    "{task} {i}: axis {axis:?} normal {n:?}"
                );
                // Signed heights above the top plane of every hull point of the object.
                let c = ped.pose.translation.vector + Vector3::new(0.0, 0.0, height);
                let above = parts
                    .iter()
                    .flat_map(|p| {
                        let at = o.pose * p.pose;
                        p.hull_points()
                            .unwrap()
                            .into_iter()
                            .map(move |q| n.dot(&((at * q).coords - c)))
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!(above.abs() < 1e-9, "{task} {i}: {above} m above the top");
                let low = min_z(&parts, &o.pose);
                assert!(low >= -1e-9, "{task} {i}: lowest point {low}");
                assert!(
                    low <= PEDESTAL_MAX_RAISE + 1e-9 || (height - PEDESTAL_MIN_HEIGHT).abs() < 1e-9,
                    "{task} {i}: lowest point {low}"
                );
            }
            // The inclined pedestals convert to parry shapes (the hull is not degenerate).
            Scene::build(&s).static_world(&[]).unwrap();
        }
        // The tilts are real: some object of each task leans by more than 10°.
        assert!(
            largest > 10f64.to_radians(),
            "{task}: largest tilt {largest}"
        );
    }
}

/// The pedestal scenario's tilted objects are rest poses: left alone for the 3 s settle, they
/// stay put on their inclined pedestal (the only failure is `fell`: they touch the pedestal).
#[test]
fn tilted_objects_are_at_rest() {
    for task in Task::ALL {
        let ev = Evaluator::new(task, EvalParams::default());
        for i in 0..3 {
            let s = spec(task, Scenario::UnseenPosesPedestal, Split::Eval, i);
            let scene = Scene::build(&s);
            for (k, step) in s.steps.iter().enumerate() {
                let start = scene.objects[step.object].pose;
                let out = ev.evaluate_object_place(&s, &scene, k, &start).unwrap();
                assert_eq!(
                    out.failure.map(|f| f.label()),
                    Some("fell"),
                    "{task} episode {i} step {k}"
                );
                let end = edf_data::pose::try_from_vec7(out.final_pose).expect("final pose");
                let moved = (end.translation.vector - start.translation.vector).norm();
                let turned = end.rotation.angle_to(&start.rotation);
                assert!(
                    moved < 0.005 && turned < 1f64.to_radians(),
                    "{task} episode {i} step {k}: moved {moved} m, turned {turned} rad"
                );
            }
        }
    }
}

/// Without the inclined pedestal's grip (its friction no higher than the objects' own 0.7,
/// which holds up to 35°), the bowls tilted by more than 38° slide off: the pedestal's friction
/// is what holds them, so the rest test above checks it.
#[test]
fn steep_bowls_need_the_pedestal_friction() {
    let task = Task::BowlsOnDishes;
    let slippery = EvalParams {
        support_friction: 0.3,
        ..EvalParams::default()
    };
    let ev = Evaluator::new(task, slippery);
    let mut slid = 0;
    let mut steep = 0;
    for i in 0..25 {
        let s = spec(task, Scenario::UnseenPosesPedestal, Split::Eval, i);
        let scene = Scene::build(&s);
        for (k, step) in s.steps.iter().enumerate() {
            let o = &s.objects[step.object];
            let ped = &s.objects[s.find(&format!("pedestal_{}", o.name)).unwrap()];
            let ObjectKind::TiltedPedestal { tilt, .. } = ped.kind else {
                panic!("not an inclined pedestal");
            };
            if tilt < 38f64.to_radians() {
                continue;
            }
            steep += 1;
            let start = scene.objects[step.object].pose;
            let out = ev.evaluate_object_place(&s, &scene, k, &start).unwrap();
            let end = edf_data::pose::try_from_vec7(out.final_pose).expect("final pose");
            if (end.translation.vector - start.translation.vector).norm() > 0.01 {
                slid += 1;
            }
        }
    }
    assert!(steep > 0, "no bowl tilted by 38° or more in episodes 0-24");
    assert_eq!(
        slid, steep,
        "{slid} of {steep} steep bowls slid on a slippery pedestal"
    );
}
