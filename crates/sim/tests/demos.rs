//! Scripted demonstrations: records are complete and the oracle's poses satisfy the task
//! relations geometrically (the physics check comes with the evaluator).

use edf_sim::camera::{CropBox, RenderConfig};
use edf_sim::demo::{DemoConfig, DemoFilter, DemoNoise, PoseNoise, episode_demos, script_step};
use edf_sim::gripper::Gripper;
use edf_sim::objects::Semantics;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use nalgebra::{Point2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn tiny() -> DemoConfig {
    let r = RenderConfig {
        width: 40,
        height: 30,
        ..RenderConfig::default()
    };
    DemoConfig {
        scene: r.clone(),
        grasp: RenderConfig {
            crop: Some(CropBox::cube(0.2)),
            ..r
        },
        noise: DemoNoise::default(),
        filter: DemoFilter::Geometric,
    }
}

fn spec(task: Task, scenario: Scenario, split: Split, i: u64) -> EpisodeSpec {
    EpisodeSpec::generate(EpisodeId::try_new(task, scenario, split, i).unwrap()).unwrap()
}

fn inside(poly: &[Point2<f64>], p: Point2<f64>) -> bool {
    let mut c = false;
    let n = poly.len();
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            c = !c;
        }
    }
    c
}

#[test]
fn demonstrations_are_complete_and_deterministic() {
    let g = Gripper::franka();
    for task in Task::ALL {
        let s = spec(task, Scenario::Default, Split::Demo, 0);
        let a = episode_demos(&s, &g, &tiny()).unwrap();
        let b = episode_demos(&s, &g, &tiny()).unwrap();
        assert_eq!(a, b, "{task}");
        // With depth noise: still deterministic, and different from the perfect clouds.
        let mut noisy = tiny();
        noisy.scene.noise_seed = Some(5);
        let n1 = episode_demos(&s, &g, &noisy).unwrap();
        assert_eq!(n1, episode_demos(&s, &g, &noisy).unwrap());
        assert_ne!(n1[0].pick.scene_cloud(), a[0].pick.scene_cloud());
        assert_eq!(a.len(), if task == Task::BowlsOnDishes { 3 } else { 1 });
        for d in &a {
            assert!(d.pick.scene_cloud().len() > 100);
            assert!(
                d.place.grasp_cloud().len() > d.pick.grasp_cloud().len(),
                "{task}: place grasp cloud holds the object"
            );
            assert_eq!(d.pick.modes().len(), 1);
        }
        if task == Task::BowlsOnDishes {
            let order: Vec<&str> = a.iter().map(|d| d.meta.extra["object"].as_str()).collect();
            assert_eq!(order, ["bowl_red", "bowl_green", "bowl_blue"]);
        }
    }
}

#[test]
fn noise_free_oracle_poses_satisfy_the_task_relations() {
    let g = Gripper::franka();
    let mut modes = std::collections::BTreeSet::new();
    for task in Task::ALL {
        for i in 0..6 {
            let s = spec(task, Scenario::Default, Split::Demo, i);
            let scene = Scene::build(&s);
            let mut rng = ChaCha8Rng::seed_from_u64(i);
            for k in 0..s.steps.len() {
                let exact = DemoNoise::same(PoseNoise {
                    translation: 0.0,
                    rotation: 0.0,
                });
                let st = script_step(&s, &scene, k, &g, &exact, &mut rng).unwrap();
                modes.insert(format!("{task}:{}:{}", st.pick_mode, st.place_mode));
                let obj = &scene.objects[st.step.object];
                let target = &scene.objects[st.step.target];
                let placed = st.placed_obj;
                // The place TCP holds the object where the oracle put it.
                assert!(
                    ((st.place_tcp * st.tcp_obj).translation.vector - placed.translation.vector)
                        .norm()
                        < 1e-9
                );
                match (obj.semantics(), target.semantics()) {
                    (Semantics::Mug { handle_loop, .. }, Semantics::Hanger { pegs }) => {
                        // Some peg axis pierces the handle-loop polygon.
                        let inv = placed.inverse();
                        let pierced = pegs.iter().any(|p| {
                            let (a, b) = (inv * (target.pose * p.a), inv * (target.pose * p.b));
                            if (a.y > 0.0) == (b.y > 0.0) {
                                return false;
                            }
                            let x = a + (b - a) * (a.y / (a.y - b.y));
                            let poly: Vec<Point2<f64>> =
                                handle_loop.iter().map(|q| Point2::new(q.x, q.z)).collect();
                            inside(&poly, Point2::new(x.x, x.z))
                        });
                        assert!(pierced, "{task} {i}: no peg through the handle loop");
                    }
                    (Semantics::Bowl { .. }, Semantics::Dish { center, normal, .. }) => {
                        let axis = placed.rotation * Vector3::z();
                        assert!(axis.dot(&(target.pose.rotation * normal)) > 0.999);
                        let c = target.pose * center;
                        let off = placed.translation.vector - c.coords;
                        assert!(off.norm() < 0.0125, "bowl {i} off by {}", off.norm());
                    }
                    (Semantics::Bottle { .. }, Semantics::Shelf { boards }) => {
                        let axis = placed.rotation * Vector3::z();
                        assert!(axis.z > 0.999);
                        let base = target.pose.inverse()
                            * nalgebra::Point3::from(placed.translation.vector);
                        assert!(boards.iter().any(|b| {
                            (base.z - b.center.z - 0.005).abs() < 1e-9
                                && (base.x - b.center.x).abs() < b.half_width
                                && (base.y - b.center.y).abs() < b.half_depth
                        }));
                    }
                    other => panic!("unexpected pair {other:?}"),
                }
            }
        }
    }
    // Multimodality shows up across a handful of episodes.
    assert!(
        modes
            .iter()
            .filter(|m| m.starts_with("mug-on-hanger"))
            .count()
            >= 2,
        "{modes:?}"
    );
    assert!(
        modes
            .iter()
            .filter(|m| m.starts_with("bottles-on-shelf"))
            .count()
            >= 2,
        "{modes:?}"
    );
}

#[test]
fn a_dataset_round_trips_through_mcap() {
    let g = Gripper::franka();
    let s = spec(Task::BowlsOnDishes, Scenario::Default, Split::Demo, 1);
    let demos = episode_demos(&s, &g, &tiny()).unwrap();
    let dataset = edf_data::Dataset {
        meta: edf_data::DatasetMeta {
            name: "test".into(),
            extra: Default::default(),
        },
        demos,
    };
    let dir = std::env::temp_dir().join(format!("edf-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("demos.mcap");
    edf_data::write_dataset(&path, &dataset, &edf_data::WriteOptions::default()).unwrap();
    let back = edf_data::read_dataset(&path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(back, dataset);
}

/// With the physics filter (the default), every kept demonstration passes the rapier
/// evaluator's pick and place tests, and the choice is deterministic.
#[test]
fn physics_filtered_demos_pass_the_evaluator() {
    use edf_sim::eval::Evaluator;
    let g = Gripper::franka();
    let cfg = DemoConfig {
        filter: DemoFilter::physics(),
        ..tiny()
    };
    let s = spec(Task::MugOnHanger, Scenario::Default, Split::Demo, 0);
    let demos = episode_demos(&s, &g, &cfg).unwrap();
    assert_eq!(demos, episode_demos(&s, &g, &cfg).unwrap());
    let scene = Scene::build(&s);
    let ev = Evaluator::new(Task::MugOnHanger, Default::default());
    for (k, d) in demos.iter().enumerate() {
        assert!(d.meta.extra["filter"].contains("rapier evaluator"));
        let (out, _) = ev
            .evaluate_step(
                &s,
                &scene,
                k,
                &d.pick.target_poses()[0],
                &d.place.target_poses()[0],
                None,
            )
            .unwrap();
        assert!(
            out.success(),
            "kept demonstration {k} fails the evaluator: {out:?}"
        );
    }
}

#[test]
fn closed_opening_is_the_contact_width_across_the_pads() {
    use edf_sim::observe::closed_opening;
    use nalgebra::Isometry3;
    let gripper = Gripper::franka();
    let mut checked = 0;
    for (task, index) in [
        (Task::MugOnHanger, 0),
        (Task::MugOnHanger, 1),
        (Task::MugOnHanger, 2),
        (Task::BowlsOnDishes, 0),
        (Task::BottlesOnShelf, 0),
        (Task::BottlesOnShelf, 1),
    ] {
        let spec = spec(task, Scenario::Default, Split::Demo, index);
        let scene = Scene::build(&spec);
        let mut rng = spec.id.oracle_rng();
        let s = script_step(&spec, &scene, 0, &gripper, &DemoNoise::default(), &mut rng).unwrap();
        let o = closed_opening(&gripper, &scene.objects[s.step.object], &s.tcp_obj).unwrap();
        // Flat 21 × 54 mm pads close to the widest cut of the collision hull across the
        // pad area: wider than a curved, tapering wall's thickness (mug and bowl rims),
        // narrower than the nominal diameter of a faceted bottle hull (flat to flat).
        assert!(
            o > s.closed_opening - 3e-3 && o < s.closed_opening + 5e-3,
            "{task} {index} {}: estimated {o}, planned {}",
            s.pick_mode,
            s.closed_opening
        );
        checked += 1;
    }
    assert_eq!(checked, 6);
    // Nothing between the pads: fully closed.
    let spec = spec(Task::MugOnHanger, Scenario::Default, Split::Demo, 0);
    let scene = Scene::build(&spec);
    let far = Isometry3::translation(1.0, 0.0, 0.0);
    let mug = &scene.objects[spec.steps[0].object];
    let o = closed_opening(&gripper, mug, &far).unwrap();
    assert_eq!(o, gripper.left.limits.0 + gripper.right.limits.0);
}

/// A physics-filtered demonstration records the place observation the evaluator gives the
/// policy: the grasp cloud at the in-hand transform measured after executing the recorded
/// pick, and a place target that puts the object where the plan did from that transform.
#[test]
fn a_demonstration_sees_the_place_observation_of_the_evaluator() {
    use edf_sim::eval::{EvalParams, Evaluator};
    use edf_sim::observe::place_observation;
    use std::cell::Cell;
    let task = Task::MugOnHanger;
    let cfg = DemoConfig {
        filter: DemoFilter::physics(),
        ..tiny()
    };
    let mut checked = 0;
    for index in 0..2 {
        let spec = spec(task, Scenario::Default, Split::Demo, index);
        let demos = episode_demos(&spec, &Gripper::franka(), &cfg).unwrap();
        let d = &demos[0];
        let scene = Scene::build(&spec);
        let ev = Evaluator::new(task, EvalParams::default());
        let measured = Cell::new(None);
        let place_tcp = d.place.target_poses()[0];
        let (out, _) = ev
            .evaluate_step_with(
                &spec,
                &scene,
                0,
                &d.pick.target_poses()[0],
                &|tcp_obj| {
                    measured.set(Some(*tcp_obj));
                    place_tcp
                },
                None,
            )
            .unwrap();
        assert!(
            out.success(),
            "episode {index}: the recorded demo passes again"
        );
        let tcp_obj = measured.get().expect("the pick held the mug");
        let object = &scene.objects[spec.steps[0].object];
        let (cloud, _) = place_observation(ev.gripper(), object, &tcp_obj, &cfg.grasp).unwrap();
        assert_eq!(
            cloud.points(),
            d.place.grasp_cloud().points(),
            "episode {index}: the demo's grasp cloud is the evaluator's observation"
        );
        checked += 1;
    }
    assert_eq!(checked, 2);
}
