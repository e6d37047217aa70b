//! Shared helpers of the integration tests.
#![allow(dead_code)]

use edf_lie::{Se3, Se3Kernel, So3};
use edf_sampler::{SamplerConfig, ScoreField};
use nalgebra::{Unit, Vector3};

/// The reference kernel in metres: L = 0.15 m, A = 2.5.
pub fn kernel_m() -> Se3Kernel {
    Se3Kernel::new(0.15, 2.5).expect("valid kernel")
}

/// A pose from an axis, an angle (rad) and a translation (m).
pub fn pose(axis: [f64; 3], angle: f64, p: [f64; 3]) -> Se3 {
    Se3::new(
        So3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle),
        Vector3::from(p),
    )
}

/// Errors of the sample mean about a reference pose `mu`: the norm of the mean translation
/// offset (m) and the norm of the mean rotation offset `mean_i log(μ_Rᵀ R_i)` (rad).
pub fn mean_errors(samples: &[Se3], mu: &Se3) -> (f64, f64) {
    assert!(!samples.is_empty(), "no samples for this mode");
    let n = samples.len() as f64;
    let mut dp = Vector3::zeros();
    let mut dr = Vector3::zeros();
    for g in samples {
        dp += g.translation() - mu.translation();
        dr += (mu.rotation().inverse() * *g.rotation()).log();
    }
    ((dp / n).norm(), (dr / n).norm())
}

/// Per-axis sample mean and standard deviation of the translations.
pub fn translation_moments(samples: &[Se3]) -> (Vector3<f64>, Vector3<f64>) {
    let n = samples.len() as f64;
    let mean = samples
        .iter()
        .fold(Vector3::zeros(), |a, g| a + g.translation())
        / n;
    let var = samples.iter().fold(Vector3::zeros(), |a, g| {
        let d = g.translation() - mean;
        a + d.component_mul(&d)
    }) / (n - 1.0);
    (mean, var.map(f64::sqrt))
}

/// Runs a one-stage sampler on `field`.
pub fn run_single<F: ScoreField>(
    config: SamplerConfig,
    field: &mut F,
    n: usize,
    seed: u64,
) -> Vec<Se3> {
    use rand::SeedableRng;
    let sampler = edf_sampler::Sampler::new(config).expect("valid config");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    sampler
        .sample(&mut [field as &mut dyn ScoreField], n, &mut rng)
        .expect("sampling")
        .poses
}
