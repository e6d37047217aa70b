//! Diagnostic: samples the scripted oracle's pick candidates for step 0 of one evaluation
//! episode (as `demo::script_step` does, with the pose noise) and counts, over `N`
//! candidates, what each gripper link (palm, left finger, right finger) hits in the scene at
//! the pick pose and at the pre-grasp pose 10 cm back: the reason the oracle finds no
//! interference-free pick (`oracle_no_pose`). For every free pick it also tries the oracle's
//! place candidates and counts what the closed gripper and the held object hit there.
//!
//! `cargo run --release -p edf-sim --example pick_hits -- TASK SCENARIO EPISODE [N]`

mod common;

use edf_sim::demo::{APPROACH, PLACE_TRIES, PoseNoise, plan_grasp, plan_place};
use edf_sim::geometry::Part;
use edf_sim::gripper::Gripper;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Split};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::collections::BTreeMap;

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let (task, sc) = common::task_and_scenario(&a, "mug-on-hanger", "combined");
    let ep: u64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let n: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(100);
    let spec = EpisodeSpec::generate(EpisodeId::try_new(task, sc, Split::Eval, ep).expect("id"))
        .expect("spec");
    let scene = Scene::build(&spec);
    let g = Gripper::franka();
    let step = spec.steps[0];
    let obj = &scene.objects[step.object];
    let world = scene.static_world(&[]).expect("world");
    let mut rng = spec.id.oracle_rng();
    let up = obj.pose.rotation.inverse() * Vector3::z();
    println!(
        "object {} up (object frame) ({:.2},{:.2},{:.2}), origin z {:.1} mm, {:?}",
        obj.name,
        up.x,
        up.y,
        up.z,
        1000.0 * obj.pose.translation.vector.z,
        obj.kind
    );
    let back = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, -APPROACH),
        UnitQuaternion::identity(),
    );
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    let mut free = 0;
    for _ in 0..n {
        let plan = plan_grasp(&obj.kind, &up, &mut rng).expect("grasp");
        let tcp = PoseNoise::default().apply(&(obj.pose * plan.obj_tcp), &mut rng);
        let mut clear = true;
        for (what, t) in [("pick", tcp), ("pre-grasp", tcp * back)] {
            for (link, p) in g.collision_parts(g.max_opening()) {
                let part = Part {
                    shape: p.shape,
                    pose: t * p.pose,
                };
                if let Some(i) = world.first_hit(&[part]).expect("hit") {
                    clear = false;
                    *counts
                        .entry(format!("{what} {link:?} -> {}", scene.objects[i].name))
                        .or_insert(0) += 1;
                }
            }
        }
        if !clear {
            continue;
        }
        free += 1;
        let tcp_obj = tcp.inverse() * obj.pose;
        let obj_tcp = tcp_obj.inverse();
        let others = scene.static_world(&[step.object]).expect("world");
        for _ in 0..PLACE_TRIES {
            let (_, placed) =
                plan_place(&obj.kind, &scene.objects[step.target], &obj_tcp, &mut rng)
                    .expect("place");
            let place_tcp = PoseNoise::default().apply(&(placed * obj_tcp), &mut rng);
            let held = place_tcp * tcp_obj;
            let mut ok = true;
            for (link, p) in g.collision_parts(plan.closed_opening) {
                let part = Part {
                    shape: p.shape,
                    pose: place_tcp * p.pose,
                };
                if let Some(i) = others.first_hit(&[part]).expect("hit") {
                    ok = false;
                    *counts
                        .entry(format!("place {link:?} -> {}", scene.objects[i].name))
                        .or_insert(0) += 1;
                }
            }
            if let Some(i) = others
                .first_hit(&edf_sim::geometry::placed(&obj.geometry.collision, &held))
                .expect("hit")
            {
                ok = false;
                *counts
                    .entry(format!("place object -> {}", scene.objects[i].name))
                    .or_insert(0) += 1;
            }
            if ok {
                *counts.entry("place free".to_owned()).or_insert(0) += 1;
            }
        }
    }
    println!("{free} of {n} candidates free");
    for (k, v) in counts {
        println!("  {k}: {v}");
    }
}
