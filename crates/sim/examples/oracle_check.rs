//! Counts how often the scripted oracle finds interference-free poses per task and scenario,
//! and how often each pick/place mode is chosen.
//!
//! `cargo run --release -p edf-sim --example oracle_check -- [EPISODES]`

use edf_sim::demo::{DemoNoise, script_step};
use edf_sim::gripper::Gripper;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};

fn main() {
    let n: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(20);
    let g = Gripper::franka();
    for task in Task::ALL {
        for sc in Scenario::ALL {
            if let Err(e) = edf_sim::spec::check_available(task, sc) {
                println!("{task} {sc}: skipped: {e}");
                continue;
            }
            let (mut ok, mut total) = (0, 0);
            let mut fails = std::collections::BTreeMap::new();
            let mut modes = std::collections::BTreeMap::new();
            for i in 0..n {
                let id = EpisodeId::try_new(task, sc, Split::Eval, i).expect("valid id");
                let spec = EpisodeSpec::generate(id).expect("layout");
                let mut scene = Scene::build(&spec);
                let mut rng = spec.id.pose_rng();
                for k in 0..spec.steps.len() {
                    total += 1;
                    match script_step(&spec, &scene, k, &g, &DemoNoise::default(), &mut rng) {
                        Ok(s) => {
                            ok += 1;
                            let place = s.place_mode.trim_end_matches(char::is_numeric).to_owned();
                            *modes.entry(format!("{}/{place}", s.pick_mode)).or_insert(0) += 1;
                            scene.objects[s.step.object].pose = s.placed_obj;
                        }
                        Err(e) => {
                            let key = format!(
                                "{} {}",
                                spec.objects[spec.steps[k].object].pose_mode,
                                e.to_string().split(':').next_back().unwrap_or("")
                            );
                            *fails.entry(key).or_insert(0) += 1;
                        }
                    }
                }
            }
            println!("{task:18} {sc:20} {ok}/{total} modes {modes:?} failures {fails:?}");
        }
    }
}
