//! Diagnostic: replays the scripted oracle on one evaluation episode up to step `STEP` (as
//! `Evaluator::oracle_episode`: each step placed from the measured in-hand transform, later
//! steps in the scene the earlier ones left) and prints, for that step, the planned and the
//! measured in-hand transform, what the gripper and the held object hit at the place pose (the
//! oracle's static interference test, with the planned and with the measured in-hand
//! transform), the lowest gripper point and the outcome.
//!
//! `cargo run --release -p edf-sim --example place_debug -- TASK SCENARIO EPISODE STEP`

mod common;

use edf_sim::demo::{DemoNoise, script_step};
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::geometry::Part;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Split};
use nalgebra::Isometry3;
use std::cell::Cell;

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let (task, sc) = common::task_and_scenario(&a, "bowls-on-dishes", "default");
    let ep: u64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let want: usize = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(0);
    let ev = Evaluator::new(task, EvalParams::default());
    let spec = EpisodeSpec::generate(EpisodeId::try_new(task, sc, Split::Eval, ep).expect("id"))
        .expect("spec");
    let mut scene = Scene::build(&spec);
    let mut rng = spec.id.oracle_rng();
    let g = ev.gripper();
    for k in 0..=want.min(spec.steps.len() - 1) {
        let s = match script_step(&spec, &scene, k, g, &DemoNoise::default(), &mut rng) {
            Ok(s) => s,
            Err(e) => {
                println!("step {k}: oracle: {e}");
                return;
            }
        };
        let placed = s.placed_obj;
        let measured = Cell::new(None::<Isometry3<f64>>);
        let mut trace = edf_sim::eval::Trace::default();
        let (out, poses) = ev
            .evaluate_step_with(
                &spec,
                &scene,
                k,
                &s.pick_tcp,
                &|t| {
                    measured.set(Some(*t));
                    placed * t.inverse()
                },
                if k == want { Some(&mut trace) } else { None },
            )
            .expect("eval");
        let label = out.failure_label().unwrap_or("ok");
        println!(
            "step {k}: {label}  pick {} place {}  slip {:.1} mm {:.1}°  pen {:.1} mm",
            s.pick_mode,
            s.place_mode,
            1000.0 * out.pick.slip_translation,
            out.pick.slip_rotation.to_degrees(),
            1000.0 * out.place.as_ref().map_or(f64::NAN, |p| p.penetration)
        );
        if k == want {
            let obj = s.step.object;
            let others = scene.static_world(&[obj]).expect("world");
            let name = |i: Option<usize>| {
                i.map_or("nothing".to_owned(), |i| scene.objects[i].name.clone())
            };
            let check = |label: &str, tcp_obj: &Isometry3<f64>| {
                let tcp = placed * tcp_obj.inverse();
                let grip: Vec<Part> = g
                    .collision_parts(s.closed_opening)
                    .into_iter()
                    .map(|(_, p)| Part {
                        shape: p.shape,
                        pose: tcp * p.pose,
                    })
                    .collect();
                let held =
                    edf_sim::geometry::placed(&scene.objects[obj].geometry.collision, &placed);
                let parts: Vec<Part> = g
                    .collision_parts(s.closed_opening)
                    .into_iter()
                    .map(|(_, p)| p)
                    .collect();
                let lowest = edf_sim::geometry::min_z(&parts, &tcp);
                println!(
                    "  {label}: gripper hits {}, object hits {}; lowest gripper point z {:.1} mm; TCP z {:.1} mm, approach z {:.2}",
                    name(others.first_hit(&grip).expect("hit")),
                    name(others.first_hit(&held).expect("hit")),
                    1000.0 * lowest,
                    1000.0 * tcp.translation.vector.z,
                    (tcp.rotation * nalgebra::Vector3::z()).z
                );
            };
            check("planned in-hand", &s.tcp_obj);
            if let Some(m) = measured.get() {
                let d = s.tcp_obj.inverse() * m;
                println!(
                    "  measured in-hand vs planned: {:.1} mm, {:.1}° ({:.1?} mm)",
                    1000.0 * d.translation.vector.norm(),
                    d.rotation.angle().to_degrees(),
                    d.translation.vector * 1000.0
                );
                check("measured in-hand", &m);
            }
            // What each finger overlaps (static test on the recorded poses) through the
            // release and the retreat, with the object's tilt and position.
            for f in trace
                .frames
                .iter()
                .filter(|f| matches!(f.phase, "place_approach" | "release" | "retreat"))
            {
                let Some(gp) = f.gripper else { continue };
                let mut sc = scene.clone();
                for (o, p) in sc.objects.iter_mut().zip(&f.objects) {
                    o.pose = *p;
                }
                let world = sc.static_world(&[]).expect("world");
                let hits = |fi: &edf_sim::gripper::Finger, pose: &Isometry3<f64>| {
                    name(
                        world
                            .first_hit(&edf_sim::geometry::placed(&fi.collision, pose))
                            .expect("hit"),
                    )
                };
                let o = f.objects[obj];
                let tilt = (o.rotation * nalgebra::Vector3::z())
                    .z
                    .clamp(-1.0, 1.0)
                    .acos();
                let c = (gp[0].inverse() * o).translation.vector * 1000.0;
                let ly = (gp[0].inverse() * gp[1]).translation.vector.y * 1000.0;
                let ry = (gp[0].inverse() * gp[2]).translation.vector.y * 1000.0;
                println!(
                    "  {:.3} {:14} obj ({:.1},{:.1},{:.1}) tilt {:.1}° palm c ({:.1},{:.1},{:.1}) L {ly:.1} {} R {ry:.1} {}",
                    f.time,
                    f.phase,
                    1000.0 * o.translation.vector.x,
                    1000.0 * o.translation.vector.y,
                    1000.0 * o.translation.vector.z,
                    tilt.to_degrees(),
                    c.x,
                    c.y,
                    c.z,
                    hits(&g.left, &gp[1]),
                    hits(&g.right, &gp[2])
                );
            }
        }
        if !out.success() {
            return;
        }
        scene.objects[s.step.object].pose = poses[s.step.object];
    }
}
