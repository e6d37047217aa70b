//! The reference's real-robot schedule (`RealServer` preset: a low-resolution and a
//! high-resolution stage, 900 steps) run on a closed-form two-mode target, then ranked by a
//! closed-form critic with the notebooks' drops.
//!
//! `cargo run -p edf-sampler --example cascade_mixture --release`

use edf_lie::{Se3, Se3Kernel, So3};
use edf_sampler::closed_form::{Component, DiffusedMixture};
use edf_sampler::{RankConfig, Sampler, SamplerConfig, SchedulePreset, ScoreField, rank_by_energy};
use nalgebra::{Unit, Vector3};
use rand::SeedableRng;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Two grasp poses in metres; the reference kernel scaled to metres (L = 0.15 m, A = 2.5).
    let a = Se3::new(
        So3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 0.0, 0.0)), 3.0),
        Vector3::new(0.05, 0.0, 0.12),
    );
    let b = Se3::new(
        So3::from_axis_angle(&Vector3::z_axis(), 1.2),
        Vector3::new(-0.04, 0.03, 0.10),
    );
    let components = vec![Component::new(0.5, a), Component::new(0.5, b)];
    // Stand-ins for the low- and high-resolution models: the same exact target.
    let mut low = DiffusedMixture::new(Se3Kernel::new(0.15, 2.5)?, components.clone())?;
    let mut high = DiffusedMixture::new(Se3Kernel::new(0.15, 2.5)?, components)?;

    let sampler = Sampler::new(SamplerConfig::preset(SchedulePreset::RealServer))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2024);
    let out = sampler.sample(
        &mut [
            &mut low as &mut dyn ScoreField,
            &mut high as &mut dyn ScoreField,
        ],
        20,
        &mut rng,
    )?;
    println!(
        "{} steps for {} samples in {:.1} ms ({:.1}% outside the score field)",
        out.stats.steps,
        out.poses.len(),
        out.stats.total_time.as_secs_f64() * 1e3,
        100.0 * out.stats.overhead_share()
    );

    let mut critic = high.energy_at(0.03)?;
    for r in rank_by_energy(&out.poses, &mut critic, &RankConfig::default())? {
        let nearest = [a, b]
            .iter()
            .map(|m| (m.translation() - r.pose.translation()).norm())
            .fold(f64::INFINITY, f64::min);
        println!(
            "sample {:2}: energy {:9.3}, {:.2} mm from the nearest mode",
            r.index,
            r.energy,
            nearest * 1e3
        );
    }
    Ok(())
}
