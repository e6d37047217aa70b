//! The sampler against targets whose diffused score is known exactly (no network).
//!
//! Units: metres, with the reference kernel scaled to metres (L = 0.15 m, A = 2.5).

mod common;

use common::{kernel_m, mean_errors, pose, run_single, translation_moments};
use edf_lie::Se3;
use edf_sampler::closed_form::{Component, DiffusedMixture};
use edf_sampler::{InitialPoses, Piece, SamplerConfig, StageSchedule, TranslationPrior};
use nalgebra::Vector3;

const MM: f64 = 1e-3;
const HALF_DEGREE: f64 = 0.5 * std::f64::consts::PI / 180.0;

fn two_modes() -> (DiffusedMixture, [Se3; 2], [f64; 2]) {
    let a = pose([1.0, 1.0, 0.0], 0.8, [0.06, 0.0, 0.3]);
    let b = pose([0.0, 0.0, 1.0], 1.6, [-0.06, 0.02, 0.28]);
    let w = [0.3, 0.7];
    let mix = DiffusedMixture::new(
        kernel_m(),
        vec![Component::new(w[0], a), Component::new(w[1], b)],
    )
    .expect("valid mixture");
    (mix, [a, b], w)
}

/// `[1 → 0.1] × n_high`, `[0.1 → t_end] × n_low` at `Δτ = dtau`, then a noise-free
/// refinement at `t_end`.
fn schedule(n_high: usize, n_low: usize, dtau: f64, t_end: f64, refine: usize) -> SamplerConfig {
    let mut pieces = vec![
        Piece::new(1.0, 0.1, n_high, dtau, 1.0),
        Piece::new(0.1, t_end, n_low, dtau, 1.0),
    ];
    if refine > 0 {
        pieces.push(Piece::refinement(t_end, refine, dtau));
    }
    SamplerConfig::new(vec![StageSchedule::new("closed_form", pieces)])
}

/// Splits samples by the component with the larger posterior probability at `t`.
fn split_by_mode(mix: &DiffusedMixture, samples: &[Se3], t: f64) -> [Vec<Se3>; 2] {
    let mut out = [Vec::new(), Vec::new()];
    for g in samples {
        let r = mix.responsibilities(g, t).expect("valid t");
        out[usize::from(r[1] > r[0])].push(*g);
    }
    out
}

fn check_two_modes(n_samples: usize, n_high: usize, n_low: usize, seed: u64) {
    let (mut mix, modes, w) = two_modes();
    let t_end = 0.005;
    let mut config = schedule(n_high, n_low, 0.05, t_end, 50);
    // k2 = 0: the sampler tracks p_t itself (at k2 = 1 it tracks p_t^{1/t}, see below).
    config.k2 = 0.0;
    let samples = run_single(config, &mut mix, n_samples, seed);
    let split = split_by_mode(&mix, &samples, t_end);
    for k in 0..2 {
        let share = split[k].len() as f64 / n_samples as f64;
        assert!(
            (share - w[k]).abs() < 0.05,
            "mode {k}: share {share} vs weight {}",
            w[k]
        );
        let (dp, dr) = mean_errors(&split[k], &modes[k]);
        assert!(dp < MM, "mode {k}: mean translation off by {dp} m");
        assert!(dr < HALF_DEGREE, "mode {k}: mean rotation off by {dr} rad");
    }
}

#[test]
fn two_mode_mixture_recovers_weights_and_means() {
    check_two_modes(1000, 200, 600, 11);
}

#[test]
#[ignore = "long: run with cargo test -- --ignored (three seeds of 4000 samples)"]
fn two_mode_mixture_recovers_weights_and_means_long() {
    for seed in [1, 2, 3] {
        check_two_modes(4000, 300, 900, seed);
    }
}

/// With the reference's `k2 = 1` the step at time `t` is stationary for `p_t^{1/t}`: the
/// heavier mode gains weight once the modes separate. The means are still exact. This pins
/// the behaviour down (it is a property of the reference sampler, not an error).
#[test]
fn reference_temperature_sharpens_mode_weights() {
    let (mut mix, modes, w) = two_modes();
    let t_end = 0.005;
    let config = schedule(100, 300, 0.05, t_end, 50);
    assert_eq!(config.k2, 1.0);
    let samples = run_single(config, &mut mix, 1000, 11);
    let split = split_by_mode(&mix, &samples, t_end);
    let heavy_share = split[1].len() as f64 / samples.len() as f64;
    assert!(
        heavy_share > w[1] + 0.05,
        "expected sharpening beyond {}: got {heavy_share}",
        w[1]
    );
    for k in 0..2 {
        let (dp, dr) = mean_errors(&split[k], &modes[k]);
        assert!(dp < MM && dr < HALF_DEGREE, "mode {k}: {dp} m, {dr} rad");
    }
}

/// One mode with a world-frame Gaussian translation spread of a different std per axis,
/// convolved with the kernel: `p ~ N(m, diag(s² + σ_t²))`, `R_mᵀ R ~ IGSO(3)(ε_t)`.
#[test]
fn anisotropic_translation_mode() {
    let mu = pose([0.2, -1.0, 0.4], 1.1, [0.02, -0.05, 0.35]);
    let s = Vector3::new(0.03, 0.005, 0.015);
    let mut mix = DiffusedMixture::new(
        kernel_m(),
        vec![Component::new(1.0, mu).with_translation_std(s)],
    )
    .expect("valid mixture");
    let t_end = 0.01;
    let kt = kernel_m().at(t_end).expect("valid t");
    let exact_std = s.map(|si| (si * si + kt.sigma() * kt.sigma()).sqrt());
    let exact_angle = kt.igso3().mean_angle();
    let n = 1000;

    // Equilibrate at t_end (T = 1) without refinement, for k2 = 0 (p_t) and the reference's
    // k2 = 1 (p_t^{1/Temp}, Temp = t_end: every spread shrinks by √t_end).
    for (k2, shrink) in [(0.0, 1.0), (1.0, t_end.sqrt())] {
        let mut config = schedule(60, 60, 0.02, t_end, 0);
        config.stages[0]
            .pieces
            .push(Piece::new(t_end, t_end, 600, 0.01, 1.0));
        config.k2 = k2;
        let samples = run_single(config, &mut mix, n, 5);
        let (mean, std) = translation_moments(&samples);
        for i in 0..3 {
            let want = exact_std[i] * shrink;
            assert!(
                (std[i] / want - 1.0).abs() < 0.08,
                "k2={k2} axis {i}: std {} vs exact {want}",
                std[i]
            );
            let se = want / (n as f64).sqrt();
            let off = (mean[i] - mu.translation()[i]).abs();
            assert!(
                off < 4.0 * se,
                "k2={k2} axis {i}: mean off by {off} (se {se})"
            );
        }
        if k2 == 0.0 {
            let angle = samples
                .iter()
                .map(|g| (mu.rotation().inverse() * *g.rotation()).angle())
                .sum::<f64>()
                / n as f64;
            assert!(
                (angle / exact_angle - 1.0).abs() < 0.06,
                "mean rotation angle {angle} vs exact {exact_angle}"
            );
        }
    }

    // With the noise-free refinement every sample converges to the mode.
    let mut config = schedule(60, 120, 0.02, t_end, 0);
    config.stages[0]
        .pieces
        .push(Piece::refinement(t_end, 300, 0.05));
    let samples = run_single(config, &mut mix, n, 6);
    let (dp, dr) = mean_errors(&samples, &mu);
    assert!(dp < MM && dr < HALF_DEGREE, "{dp} m, {dr} rad");
}

/// A mode whose rotation is within 0.01 rad of π, started from the identity (the far side of
/// SO(3)) and from a broad prior draw.
#[test]
fn mode_near_rotation_of_pi() {
    let mu = pose(
        [1.0, 2.0, 3.0],
        std::f64::consts::PI - 0.01,
        [0.05, -0.03, 0.35],
    );
    let mut mix =
        DiffusedMixture::new(kernel_m(), vec![Component::new(1.0, mu)]).expect("valid mixture");
    let starts = [
        InitialPoses::reference_real(),
        InitialPoses::Prior {
            centre: [0.0, 0.0, 0.3],
            translation: TranslationPrior::Box {
                half_extents: [0.2, 0.2, 0.1],
            },
        },
    ];
    for initial in starts {
        let mut config = schedule(60, 120, 0.05, 0.005, 50);
        config.initial = initial;
        let samples = run_single(config, &mut mix, 1000, 9);
        let (dp, dr) = mean_errors(&samples, &mu);
        assert!(dp < MM && dr < HALF_DEGREE, "{initial:?}: {dp} m, {dr} rad");
        let worst = samples
            .iter()
            .map(|g| (mu.rotation().inverse() * *g.rotation()).angle())
            .fold(0.0, f64::max);
        assert!(worst < HALF_DEGREE, "{initial:?}: worst sample {worst} rad");
    }
}
