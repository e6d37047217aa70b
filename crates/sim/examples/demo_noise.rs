//! Label noise of the physics-filtered demonstrations: how many scripted candidates the filter
//! tries before one passes, and how deep the accepted ones penetrate at the place pose.
//!
//! ```sh
//! cargo run --release -p edf-sim --example demo_noise -- [TASK] [EPISODES] [MM] [DEG] [PLACE_MM] [PLACE_DEG]
//! # defaults: mug-on-hanger 10 3 5 3 5 (the pick and place noise of DemoConfig::default)
//! ```
//!
//! Episodes are the demo split's first `EPISODES` of the default scenario, as `edf train`
//! generates them. The accepted demonstrations' place penetration is the label noise the place
//! models learn: a demonstration that passes the 5 mm gate by a millimetre teaches a mode a
//! millimetre from failing.

use edf_sim::demo::filter_scripted_step;
use edf_sim::demo::{DemoNoise, PoseNoise};
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use rayon::prelude::*;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let task: Task = args
        .first()
        .map_or("mug-on-hanger", |s| s)
        .parse()
        .expect("task");
    let num = |i: usize, default: f64| -> f64 {
        args.get(i)
            .map_or(default, |s| s.parse().expect("a number"))
    };
    let episodes = num(1, 10.0) as u64;
    let pick = PoseNoise {
        translation: num(2, 3.0) * 1e-3,
        rotation: num(3, 5.0).to_radians(),
    };
    let place = PoseNoise {
        translation: num(4, pick.translation * 1e3) * 1e-3,
        rotation: num(5, pick.rotation.to_degrees()).to_radians(),
    };
    let noise = DemoNoise { pick, place };
    let ev = Evaluator::new(task, EvalParams::default());
    let rows: Vec<_> = (0..episodes)
        .into_par_iter()
        .map(|i| {
            let id = EpisodeId::try_new(task, Scenario::Default, Split::Demo, i).expect("id");
            let spec = EpisodeSpec::generate(id).expect("spec");
            let scene = Scene::build(&spec);
            let mut rng = spec.id.oracle_rng();
            let r = filter_scripted_step(&ev, &spec, &scene, 0, &noise, &mut rng, 100)
                .expect("evaluator");
            (i, r)
        })
        .collect();
    println!(
        "{task}: pick noise {:.1} mm / {:.1}°, place noise {:.1} mm / {:.1}° (RMS about the TCP)",
        pick.translation * 1e3,
        pick.rotation.to_degrees(),
        place.translation * 1e3,
        place.rotation.to_degrees()
    );
    println!("episode  tries  place penetration (mm)");
    let mut pens = Vec::new();
    let mut tries = 0;
    for (i, r) in &rows {
        match r {
            Some((_, out, k)) => {
                let pen = out.place.as_ref().map_or(f64::NAN, |p| p.penetration) * 1e3;
                println!("{i:7}  {k:5}  {pen:.2}");
                pens.push(pen);
                tries += k;
            }
            None => println!("{i:7}  none passed in 100 tries"),
        }
    }
    pens.sort_by(f64::total_cmp);
    if !pens.is_empty() {
        println!(
            "accepted {} of {}; candidates per accepted demo {:.2}; penetration median {:.2} mm, max {:.2} mm",
            pens.len(),
            rows.len(),
            tries as f64 / pens.len() as f64,
            pens[pens.len() / 2],
            pens[pens.len() - 1]
        );
    }
}
