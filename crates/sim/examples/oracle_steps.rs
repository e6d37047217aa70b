//! Diagnostic: runs the scripted oracle on evaluation episodes `FIRST..FIRST + COUNT` of one
//! task × scenario (as `edf-calibrate`, in parallel) and prints, for every attempted step, the
//! object's parameters and the step's outcome (`ok` or the first failure label), so failures
//! can be tied to object shapes.
//!
//! `cargo run --release -p edf-sim --example oracle_steps -- TASK SCENARIO FIRST COUNT`, or
//! `-- TASK SCENARIO I,J,K` for a list of episodes.

mod common;

use edf_sim::demo::DemoNoise;
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, ObjectKind, Split};
use rayon::prelude::*;

fn describe(kind: &ObjectKind) -> String {
    match kind {
        ObjectKind::Bowl(b) => {
            let o = b.outer_profile();
            let band = o
                .windows(2)
                .last()
                .map_or(0.0, |w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1));
            let tb = o.windows(2).last().map_or(0.0, |w| {
                (w[1].0 - w[0].0).atan2(w[1].1 - w[0].1).to_degrees()
            });
            format!(
                "bowl {:?} r {:.1} h {:.1} foot {:.2} wall {:.1} m {:.3} top band {:.1} mm at {tb:.0}°",
                b.profile,
                1000.0 * b.rim_radius,
                1000.0 * b.height,
                b.foot_frac,
                1000.0 * b.wall,
                b.mass,
                1000.0 * band
            )
        }
        ObjectKind::Mug(m) => format!(
            "mug r {:.1} h {:.1} wall {:.1} handle r {:.1} clearance {:.1}",
            1000.0 * m.rim_radius,
            1000.0 * m.height,
            1000.0 * m.wall,
            1000.0 * m.handle_radius,
            1000.0 * m.handle_clearance
        ),
        ObjectKind::MeshMug(m) => format!(
            "mesh mug r {:.1} h {:.1} wall {:.1} handle r {:.1} clearance {:.1}",
            1000.0 * m.shape.rim_radius,
            1000.0 * m.shape.height,
            1000.0 * m.shape.wall,
            1000.0 * m.shape.handle_radius,
            1000.0 * m.shape.handle_clearance
        ),
        ObjectKind::Dish(d) => format!(
            "dish R {:.1} h {:.1} rim {:.0}°",
            1000.0 * d.radius,
            1000.0 * d.height,
            d.rim_angle.to_degrees()
        ),
        other => format!("{other:?}"),
    }
}

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let (task, sc) = common::task_and_scenario(&a, "bowls-on-dishes", "default");
    let episodes: Vec<u64> = match a.get(2) {
        Some(l) if l.contains(',') => l.split(',').map(|x| x.parse().expect("episode")).collect(),
        f => {
            let first: u64 = f.and_then(|s| s.parse().ok()).unwrap_or(0);
            let n: u64 = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(10);
            (first..first + n).collect()
        }
    };
    let ev = Evaluator::new(task, EvalParams::default());
    let lines: Vec<String> = episodes
        .into_par_iter()
        .map(|i| {
            let spec =
                EpisodeSpec::generate(EpisodeId::try_new(task, sc, Split::Eval, i).expect("id"))
                    .expect("spec");
            let scene = Scene::build(&spec);
            let out = ev
                .oracle_episode(&spec, &DemoNoise::default())
                .expect("eval");
            let mut s = format!("ep {i}: {}\n", out.failure_label().unwrap_or("ok"));
            for (k, st) in spec.steps.iter().enumerate() {
                let extra = out.steps.get(k).map_or(String::new(), |o| {
                    format!(
                        " | slip {:.1} mm pen {:.1} mm",
                        1000.0 * o.pick.slip_translation,
                        1000.0 * o.place.as_ref().map_or(f64::NAN, |p| p.penetration)
                    )
                });
                let label = match out.steps.get(k) {
                    Some(o) => o.failure_label().unwrap_or("ok"),
                    None if k == out.steps.len() && out.oracle_infeasible => "oracle_no_pose",
                    None => "-",
                };
                s.push_str(&format!(
                    "   step {k} {label:18} {} on {}{extra}\n",
                    describe(&scene.objects[st.object].kind),
                    describe(&scene.objects[st.target].kind)
                ));
            }
            s
        })
        .collect();
    for l in lines {
        print!("{l}");
    }
}
