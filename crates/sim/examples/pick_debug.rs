//! Diagnostic: runs the scripted oracle's first step of a few evaluation episodes with a trace
//! and prints the pick mode, the outcome and, every 4th recorded frame of the lift and the
//! shake, the finger positions in the palm frame `L(x,y,z)R(x,y,z)` (mm), the object's in-hand
//! displacement since the end of the close `(x,y,z)` (mm, palm axes), its rotation vector
//! `[x,y,z]` (degrees) and the pad gap `g` (mm).
//!
//! `cargo run --release -p edf-sim --example pick_debug -- TASK SCENARIO FIRST COUNT [NAME=VALUE ...]`
//!
//! `NAME=VALUE` overrides an `EvalParams` field (JSON value), as `edf-calibrate --param`.

mod common;

use edf_sim::demo::{DemoNoise, script_step};
use edf_sim::eval::{EvalParams, Evaluator, Trace};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Split};

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let (task, sc) = common::task_and_scenario(&a, "bowls-on-dishes", "default");
    let first: u64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let n: u64 = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(5);
    let mut params = serde_json::to_value(EvalParams::default()).expect("json");
    for kv in a.iter().skip(4) {
        let (k, v) = kv.split_once('=').expect("NAME=VALUE");
        params[k] = serde_json::from_str(v).expect("value");
    }
    let ev = Evaluator::new(task, serde_json::from_value(params).expect("params"));
    for i in first..first + n {
        let spec = EpisodeSpec::generate(EpisodeId::try_new(task, sc, Split::Eval, i).expect("id"))
            .expect("spec");
        let scene = Scene::build(&spec);
        let mut rng = spec.id.oracle_rng();
        let s = match script_step(
            &spec,
            &scene,
            0,
            ev.gripper(),
            &DemoNoise::default(),
            &mut rng,
        ) {
            Ok(s) => s,
            Err(e) => {
                println!("ep {i} oracle: {e}");
                continue;
            }
        };
        let mut trace = Trace::default();
        let placed = s.placed_obj;
        let out = ev
            .evaluate_step_with(
                &spec,
                &scene,
                0,
                &s.pick_tcp,
                &|t| placed * t.inverse(),
                Some(&mut trace),
            )
            .expect("eval")
            .0;
        let obj = s.step.object;
        let label = out.failure_label().unwrap_or("ok");
        println!(
            "ep {i} mode {} opening {:.1} mm -> {label} slip {:.1} mm {:.1} deg",
            s.pick_mode,
            1000.0 * s.closed_opening,
            1000.0 * out.pick.slip_translation,
            out.pick.slip_rotation.to_degrees()
        );
        let mut ref_pose = None;
        let mut last_phase = "";
        let mut line = String::new();
        for (k, f) in trace.frames.iter().enumerate() {
            let Some(g) = f.gripper else { continue };
            let inhand = g[0].inverse() * f.objects[obj];
            if f.phase == "close" || f.phase == "lift" {
                ref_pose = Some(inhand);
            }
            if f.phase != last_phase {
                if !line.is_empty() {
                    println!("   {last_phase}: {line}");
                }
                line.clear();
                last_phase = f.phase;
            }
            if k % (if f.phase == "settle" { 8 } else { 1 }) == 0
                && matches!(
                    f.phase,
                    "pregrasp"
                        | "approach"
                        | "close"
                        | "place_approach"
                        | "release"
                        | "retreat"
                        | "settle"
                )
            {
                let o = f.objects[obj];
                let t = o.translation.vector * 1000.0;
                let tilt = (o.rotation * nalgebra::Vector3::z())
                    .z
                    .clamp(-1.0, 1.0)
                    .acos();
                line.push_str(&format!(
                    "({:.1},{:.1},{:.1})/{:.1}° ",
                    t.x,
                    t.y,
                    t.z,
                    tilt.to_degrees()
                ));
                if matches!(f.phase, "close" | "release" | "retreat") {
                    // The object's centre in the palm frame, and the finger pad positions (mm).
                    let c = (g[0].inverse() * o).translation.vector * 1000.0;
                    let l = (g[0].inverse() * g[1]).translation.vector.y * 1000.0;
                    let r = (g[0].inverse() * g[2]).translation.vector.y * 1000.0;
                    line.push_str(&format!(
                        "[c({:.1},{:.1},{:.1}) L{l:.1} R{r:.1}] ",
                        c.x, c.y, c.z
                    ));
                }
            }
            if let Some(r) = ref_pose
                && k % 4 == 0
                && (f.phase == "shake" || f.phase == "lift")
            {
                let d = r.inverse() * inhand;
                let ax = d.rotation.scaled_axis();
                let gap = (g[0].inverse() * g[2]).translation.vector.y
                    - (g[0].inverse() * g[1]).translation.vector.y;
                let t = d.translation.vector * 1000.0;
                let l = (g[0].inverse() * g[1]).translation.vector * 1000.0;
                let r = (g[0].inverse() * g[2]).translation.vector * 1000.0;
                line.push_str(&format!(
                    "L({:.1},{:.1},{:.1})R({:.1},{:.1},{:.1}) ",
                    l.x, l.y, l.z, r.x, r.y, r.z
                ));
                line.push_str(&format!(
                    "({:.0},{:.0},{:.0})/[{:.0},{:.0},{:.0}]/g{:.1} ",
                    t.x,
                    t.y,
                    t.z,
                    ax.x.to_degrees(),
                    ax.y.to_degrees(),
                    ax.z.to_degrees(),
                    1000.0 * gap
                ));
            }
        }
        if !line.is_empty() {
            println!("   {last_phase}: {line}");
        }
        // Largest speeds between recorded frames over the last 0.5 s of the settle.
        let settle: Vec<_> = trace
            .frames
            .iter()
            .filter(|f| f.phase == "settle")
            .collect();
        if let Some(end) = settle.last() {
            let (mut v, mut w) = (0.0f64, 0.0f64);
            for p in settle.windows(2).filter(|p| p[0].time >= end.time - 0.5) {
                let dt = p[1].time - p[0].time;
                let d = p[0].objects[obj].inverse() * p[1].objects[obj];
                v = v.max(
                    (p[1].objects[obj].translation.vector - p[0].objects[obj].translation.vector)
                        .norm()
                        / dt,
                );
                w = w.max(d.rotation.angle() / dt);
            }
            println!(
                "   last 0.5 s of the settle: |v| ≤ {:.1} mm/s, |ω| ≤ {w:.3} rad/s (30 Hz frames)",
                1000.0 * v
            );
        }
    }
}
