//! Scene specs: determinism, seeds, train/unseen disjointness, geometry sanity.

use edf_sim::camera::{CameraRig, RenderConfig};
use edf_sim::geometry::Shape;
use edf_sim::objects::InstanceBox;
use edf_sim::objects::bottle::BottleParams;
use edf_sim::objects::bowl::BowlParams;
use edf_sim::objects::dish::DishParams;
use edf_sim::objects::hanger::HangerParams;
use edf_sim::objects::mug::MugParams;
use edf_sim::objects::shelf::ShelfParams;
use edf_sim::scene::Scene;
use edf_sim::spec::{
    BodyKind, EpisodeId, EpisodeSpec, MAX_EVAL_INDEX, ObjectKind, Role, Scenario, Split, Task,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn spec(task: Task, scenario: Scenario, split: Split, index: u64) -> EpisodeSpec {
    EpisodeSpec::generate(EpisodeId::try_new(task, scenario, split, index).unwrap()).unwrap()
}

fn small() -> RenderConfig {
    RenderConfig {
        width: 64,
        height: 48,
        ..RenderConfig::default()
    }
}

fn cloud_bytes(c: &edf_data::PointCloud) -> Vec<u8> {
    let mut b = Vec::new();
    for p in c.points() {
        for v in [p.x, p.y, p.z] {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    for col in c.colors() {
        for v in col {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b
}

#[test]
fn same_spec_gives_byte_identical_cloud() {
    for task in Task::ALL {
        let a = spec(task, Scenario::Combined, Split::Eval, 3);
        let b = spec(task, Scenario::Combined, Split::Eval, 3);
        assert_eq!(a, b);
        // A spec that went through JSON builds the same scene.
        let json = serde_json::to_string(&a).unwrap();
        let c: EpisodeSpec = serde_json::from_str(&json).unwrap();
        let cfg = RenderConfig {
            noise_seed: Some(7),
            ..small()
        };
        let rig = CameraRig::ceiling(cfg.width, cfg.height);
        let ca = rig.scene_cloud(&Scene::build(&a), &cfg, &[]).unwrap();
        let cc = rig.scene_cloud(&Scene::build(&c), &cfg, &[]).unwrap();
        assert!(ca.len() > 1000, "{task}: {} points", ca.len());
        assert_eq!(cloud_bytes(&ca), cloud_bytes(&cc), "{task}");
    }
}

#[test]
fn different_indices_differ_and_demo_pairs_share_instances() {
    let a = spec(Task::MugOnHanger, Scenario::Default, Split::Demo, 0);
    let b = spec(Task::MugOnHanger, Scenario::Default, Split::Demo, 1);
    let c = spec(Task::MugOnHanger, Scenario::Default, Split::Demo, 2);
    let mug = |s: &EpisodeSpec| s.objects[s.find("mug").unwrap()].clone();
    assert_eq!(mug(&a).kind, mug(&b).kind, "demos 0 and 1 share instance 0");
    assert_ne!(mug(&a).pose, mug(&b).pose, "but not the pose");
    assert_ne!(mug(&a).kind, mug(&c).kind, "demo 2 is instance 1");
}

#[test]
fn demo_and_eval_seeds_never_overlap() {
    assert!(EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Demo, 10_000).is_err());
    // The last evaluation index has seed u64::MAX; the next would wrap into the demo seeds.
    let last = EpisodeId::try_new(
        Task::MugOnHanger,
        Scenario::Default,
        Split::Eval,
        MAX_EVAL_INDEX,
    )
    .unwrap();
    assert_eq!(last.seed(), u64::MAX);
    for index in [MAX_EVAL_INDEX + 1, u64::MAX] {
        let e = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, index)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&index.to_string()) && e.contains("out of range"),
            "{e}"
        );
    }
    // A serialized id is checked the same way when it is read.
    for (split, index) in [("demo", 10_000u64), ("eval", u64::MAX)] {
        let json = format!(
            r#"{{"task":"mug-on-hanger","scenario":"default","split":"{split}","index":{index}}}"#
        );
        let e = serde_json::from_str::<EpisodeId>(&json)
            .unwrap_err()
            .to_string();
        assert!(e.contains("out of range"), "{split} {index}: {e}");
    }
    let ok = r#"{"task":"mug-on-hanger","scenario":"default","split":"eval","index":3}"#;
    assert_eq!(
        serde_json::from_str::<EpisodeId>(ok).unwrap(),
        EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 3).unwrap()
    );
    let demo: Vec<u64> = (0..10_000)
        .step_by(97)
        .map(|i| {
            EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Demo, i)
                .unwrap()
                .seed()
        })
        .collect();
    let eval_min = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 0)
        .unwrap()
        .seed();
    assert!(demo.iter().all(|&s| s < eval_min));
    // Eval instances differ from every demo instance.
    let d = spec(Task::BottlesOnShelf, Scenario::Default, Split::Demo, 0);
    let e = spec(Task::BottlesOnShelf, Scenario::Default, Split::Eval, 0);
    assert_ne!(
        d.objects[d.find("bottle").unwrap()].kind,
        e.objects[e.find("bottle").unwrap()].kind
    );
}

#[test]
fn unseen_instances_lie_outside_the_train_box() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..300 {
        assert!(MugParams::sample(InstanceBox::Train, &mut rng).in_train_box());
        assert!(!MugParams::sample(InstanceBox::Unseen, &mut rng).in_train_box());
        assert!(HangerParams::sample(InstanceBox::Train, &mut rng).in_train_box());
        assert!(!HangerParams::sample(InstanceBox::Unseen, &mut rng).in_train_box());
        assert!(BowlParams::sample(InstanceBox::Train, &mut rng).in_train_box());
        assert!(!BowlParams::sample(InstanceBox::Unseen, &mut rng).in_train_box());
        assert!(DishParams::sample(InstanceBox::Train, 0.05, &mut rng).in_train_box());
        assert!(!DishParams::sample(InstanceBox::Unseen, 0.05, &mut rng).in_train_box());
        assert!(BottleParams::sample(InstanceBox::Train, &mut rng).in_train_box());
        assert!(!BottleParams::sample(InstanceBox::Unseen, &mut rng).in_train_box());
        assert!(ShelfParams::sample(InstanceBox::Train, 0.25, &mut rng).in_train_box());
        assert!(!ShelfParams::sample(InstanceBox::Unseen, 0.25, &mut rng).in_train_box());
    }
    // And through the scenario layer: every manipulated object and target of an
    // unseen-instance episode is outside the train box.
    for task in Task::ALL {
        for i in 0..10 {
            let s = spec(task, Scenario::UnseenInstances, Split::Eval, i);
            for o in s
                .objects
                .iter()
                .filter(|o| matches!(o.role, Role::Manipulated | Role::Target))
            {
                let inside = match &o.kind {
                    ObjectKind::Mug(p) => p.in_train_box(),
                    ObjectKind::Hanger(p) => p.in_train_box(),
                    ObjectKind::Bowl(p) => p.in_train_box(),
                    ObjectKind::Dish(p) => p.in_train_box(),
                    ObjectKind::Bottle(p) => p.in_train_box(),
                    ObjectKind::Shelf(p) => p.in_train_box(),
                    other => panic!("unexpected {other:?}"),
                };
                assert!(!inside, "{task} {i}: {} inside the train box", o.name);
            }
            let d = spec(task, Scenario::Default, Split::Eval, i);
            for o in d.objects.iter().filter(|o| o.role == Role::Manipulated) {
                if let ObjectKind::Mug(p) = &o.kind {
                    assert!(p.in_train_box());
                }
            }
        }
    }
}

#[test]
fn scenarios_have_their_ingredients() {
    for task in Task::ALL {
        for i in 0..5 {
            let d = spec(task, Scenario::Default, Split::Eval, i);
            assert!(d.objects.iter().all(|o| o.role != Role::Distractor));
            let n_steps = if task == Task::BowlsOnDishes { 3 } else { 1 };
            assert_eq!(d.steps.len(), n_steps);
            let u = spec(task, Scenario::UnseenDistractors, Split::Eval, i);
            let n = u
                .objects
                .iter()
                .filter(|o| o.role == Role::Distractor)
                .count();
            assert!((2..=4).contains(&n), "{task}: {n} distractors");
            let p = spec(task, Scenario::UnseenPoses, Split::Eval, i);
            for o in p.objects.iter().filter(|o| o.role == Role::Manipulated) {
                assert_ne!(o.pose_mode, "upright", "{task} {i}: {}", o.name);
            }
        }
    }
}

#[test]
fn dynamic_objects_are_convex_compounds_resting_on_the_table() {
    for task in Task::ALL {
        for sc in Scenario::ALL {
            // The mesh scenario needs its asset (and exists for the mug task only).
            if edf_sim::spec::check_available(task, sc).is_err() {
                continue;
            }
            let s = spec(task, sc, Split::Eval, 1);
            let scene = Scene::build(&s);
            for o in &scene.objects {
                if let BodyKind::Dynamic { mass } = o.body {
                    assert!(mass > 0.0);
                    assert!(
                        o.geometry
                            .collision
                            .iter()
                            .all(|p| !matches!(p.shape, Shape::TriMesh { .. })),
                        "{}: dynamic trimesh",
                        o.name
                    );
                    let z = edf_sim::geometry::min_z(&o.geometry.collision, &o.pose);
                    assert!(
                        z > -1e-9 && z < 0.08,
                        "{task}/{sc} {}: lowest point at {z}",
                        o.name
                    );
                }
            }
            // Every collision part converts to a parry shape (what the evaluator builds).
            scene.static_world(&[]).unwrap();
        }
    }
}

/// The peg-fits-the-loop rejection of mug-on-hanger instances never binds in the train boxes,
/// so default-scenario episodes are drawn exactly as before it existed.
#[test]
fn train_pegs_always_fit_train_handles() {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha12Rng::seed_from_u64(7);
    for _ in 0..2000 {
        let m = MugParams::sample(InstanceBox::Train, &mut rng);
        let h = HangerParams::sample(InstanceBox::Train, &mut rng);
        assert!(2.0 * h.peg_radius + edf_sim::spec::PEG_LOOP_MARGIN <= m.handle_clearance);
    }
}

/// Neither does the mug-can-hang rejection: every train mug hangs from every train hanger
/// (`spec::mug_can_hang`), while some unseen pairs cannot (tall mugs on short, steep or low
/// pegs), which the sampler redraws.
#[test]
fn train_mugs_can_hang_from_train_hangers() {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha12Rng::seed_from_u64(8);
    for _ in 0..200 {
        let m = MugParams::sample(InstanceBox::Train, &mut rng);
        let h = HangerParams::sample(InstanceBox::Train, &mut rng);
        assert!(edf_sim::spec::mug_can_hang(&m, &h), "{m:?} {h:?}");
    }
    let unseen = (0..200)
        .filter(|_| {
            let m = MugParams::sample(InstanceBox::Unseen, &mut rng);
            let h = HangerParams::sample(InstanceBox::Unseen, &mut rng);
            !edf_sim::spec::mug_can_hang(&m, &h)
        })
        .count();
    assert!(unseen > 0, "no unseen mug–hanger pair is infeasible");
}

/// A lying mug is pinched through its opening with the hand 10 cm back along its axis, so its
/// opening never faces the hanger (`spec::LYING_MUG_MAX_FACING` from the hanger's nominal
/// position; the hanger itself is jittered by up to 10 cm, hence the looser bound here).
/// Before the rule, 4 of 100 combined-scenario episodes had no pick at all.
#[test]
fn lying_mugs_do_not_open_toward_the_hanger() {
    let mut lying = 0;
    for scenario in [Scenario::UnseenPoses, Scenario::Combined] {
        for i in 0..100 {
            let s = spec(Task::MugOnHanger, scenario, Split::Eval, i);
            let mug = &s.objects[s.steps[0].object];
            if mug.pose_mode != "lying" {
                continue;
            }
            lying += 1;
            let hanger = &s.objects[s.steps[0].target];
            let m = mug.pose;
            let h = hanger.pose;
            let axis = (m.rotation * nalgebra::Vector3::z()).xy().normalize();
            let to = (h.translation.vector - m.translation.vector)
                .xy()
                .normalize();
            let angle = axis.dot(&to).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(
                angle > 30.0,
                "{scenario:?} episode {i}: opening {angle:.0}° from the hanger"
            );
        }
    }
    assert!(lying > 100, "only {lying} lying mugs");
}
