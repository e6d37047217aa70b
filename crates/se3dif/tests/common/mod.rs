//! Shared test helpers: tiny configurations and a synthetic demonstration.
#![allow(dead_code)]

use edf_lie::{Se3, So3};
use edf_se3dif::TrainingExample;
use edf_se3dif::config::{EncoderConfig, Se3DifConfig};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A very small model (fast in debug builds, f64-friendly).
pub fn tiny(place: bool) -> Se3DifConfig {
    let mut c = Se3DifConfig::cpu(place);
    c.encoder = EncoderConfig {
        k: 8,
        conv_channels: 8,
        hidden: 8,
        blocks: 2,
        latent_channels: 4,
    };
    c.feature.hidden = 48;
    c.feature.layers = 3;
    c.feature.latent_in = 2;
    c.feature.embed_dim = 8;
    c.feature.dropout = 0.0;
    c.feature.latent_dropout = 0.0;
    c.energy.hidden = 16;
    c.queries.count = 6;
    c
}

/// Signed distance (m) to an axis-aligned box of half extents `h` centred at `c`.
pub fn box_sdf(p: &[f32; 3], c: &[f32; 3], h: &[f32; 3]) -> f32 {
    let q: [f32; 3] = std::array::from_fn(|a| (p[a] - c[a]).abs() - h[a]);
    let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f32>().sqrt();
    let inside = q[0].max(q[1]).max(q[2]).min(0.0);
    outside + inside
}

/// A synthetic "bottle": the surface of a 6 × 6 × 14 cm box standing on the table at
/// `(0.5, 0.1)`, `n` surface points; SDF samples in a 12 cm margin; one top-down-ish grasp.
pub fn bottle_example(n: usize, n_sdf: usize, seed: u64) -> TrainingExample {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c = [0.5f32, 0.1, 0.07];
    let h = [0.03f32, 0.03, 0.07];
    let area = [h[1] * h[2], h[0] * h[2], h[0] * h[1]];
    let total: f32 = area.iter().sum();
    let scene = (0..n)
        .map(|_| {
            let mut u: f32 = rng.random::<f32>() * total;
            let mut axis = 0;
            while axis < 2 && u > area[axis] {
                u -= area[axis];
                axis += 1;
            }
            let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
            std::array::from_fn(|a| {
                if a == axis {
                    c[a] + sign * h[a]
                } else {
                    c[a] + h[a] * (2.0 * rng.random::<f32>() - 1.0)
                }
            })
        })
        .collect();
    let sdf_points: Vec<[f32; 3]> = (0..n_sdf)
        .map(|_| std::array::from_fn(|a| c[a] + (h[a] + 0.06) * (2.0 * rng.random::<f32>() - 1.0)))
        .collect();
    let sdf_values = sdf_points.iter().map(|p| box_sdf(p, &c, &h)).collect();
    // Approach along −z from above (TCP +z pointing down), fingers along ±y, TCP 4 cm below
    // the top face, slightly tilted.
    let rot = So3::exp(&Vector3::new(std::f64::consts::PI, 0.0, 0.0))
        * So3::exp(&Vector3::new(0.0, 0.2, 0.3));
    let target = Se3::new(rot, Vector3::new(0.5, 0.1, 0.10));
    TrainingExample {
        scene,
        grasp: None,
        targets: vec![target],
        sdf_points,
        sdf_values,
    }
}

/// A grasp cloud (gripper frame): a small blob between the fingers.
pub fn grasp_cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            std::array::from_fn(|a| [0.02f32, 0.02, 0.05][a] * (2.0 * rng.random::<f32>() - 1.0))
        })
        .collect()
}

/// Rotation angle (rad) and translation distance (m) between two poses.
pub fn pose_error(a: &Se3, b: &Se3) -> (f64, f64) {
    let rel = a.rotation().inverse() * *b.rotation();
    (rel.angle(), (a.translation() - b.translation()).norm())
}
