//! Overfit check (long, ignored by default: `cargo test -p edf-model --test overfit -- --ignored`;
//! `EDF_OVERFIT_STEPS` sets the training steps, default 600): after training on one
//! demonstration, the predicted score at poses perturbed from the demonstrated pose points back
//! towards it.

mod common;

use edf_lie::{Se3, So3};
use edf_model::train::{Trainer, TrainingExample, contact_counts, sample_origins};
use edf_model::{Cloud, Resolution, Task, TrainConfig};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
#[ignore = "long: run with cargo test -- --ignored (600 training steps of a score model)"]
fn overfit_score_points_back_to_the_demonstration() {
    let scene = common::random_cloud(160, 10.0, 1);
    let g = common::random_cloud(40, 2.0, 2);
    let grasp = Cloud::try_new(
        "grasp cloud",
        g.positions()
            .iter()
            .map(|p| [p[0], p[1], p[2] + 10.0])
            .collect(),
        g.colors().to_vec(),
    )
    .unwrap();
    let ex = TrainingExample {
        name: "overfit/0/pick".into(),
        scene,
        grasp,
        targets: vec![Se3::new(
            So3::exp(&Vector3::new(0.3, -0.2, 0.1)),
            Vector3::new(0.0, 0.0, -10.0),
        )],
        raw: None,
    };
    let steps: u64 = std::env::var("EDF_OVERFIT_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600);
    let mut tc = TrainConfig::reference(Resolution::High, steps, 3);
    tc.time_intervals = vec![[0.03, 0.005]];
    tc.contact_radius_m = 0.03;
    tc.adam.lr = 3e-3;
    let mut tr = Trainer::new(&common::tiny(Task::Pick), tc.clone()).unwrap();
    let mut last = 0.0;
    tr.run(std::slice::from_ref(&ex), None, |e| {
        if let edf_model::TrainEvent::Step { step, loss, .. } = e {
            if step % 50 == 0 {
                eprintln!("step {step}: loss {loss:.4}");
            }
            last = *loss;
        }
    })
    .unwrap();
    // Perturbed poses at t = 0.01 and the direction back to the demonstration.
    let m = tr.model();
    let k = m.kernel();
    let t = 0.01;
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let radius = tc.contact_radius_m * 100.0;
    let counts = contact_counts(&ex.scene, &ex.grasp, &ex.targets[0], radius);
    let origins = sample_origins(&ex, &counts, 10, radius, &mut rng).unwrap();
    let at = k.at(t).unwrap();
    let sampler = at.sampler();
    let enc = m.encode_scene(&ex.scene, &mut rng).unwrap();
    let gr = m.encode_grasp(&ex.grasp, &mut rng).unwrap();
    let mut cos = Vec::new();
    for x in &origins {
        let (g, target) = sampler.diffuse(&at, &ex.targets[0], x, &mut rng).unwrap();
        let want = k.to_dimensionless(t, &target).unwrap().to_rot_first();
        let got = m.score_twists(&enc, &gr, &[g], t).unwrap()[0].to_rot_first();
        cos.push(got.dot(&want) / (got.norm() * want.norm()));
    }
    let mean = cos.iter().sum::<f64>() / cos.len() as f64;
    eprintln!("final loss {last:.4}; mean cosine {mean:.3} ({cos:.2?})");
    assert!(mean > 0.9, "mean cosine {mean}");
}
