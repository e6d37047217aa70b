//! The synthetic clouds the model's examples and benches time: a 60 × 60 cm table at 1 cm
//! spacing plus a 12 cm box (4176 points, seeded random colours), and a two-finger grasp cloud
//! holding an 8 cm cube (312 points), in the model's internal unit (cm).

// Each example compiles this module on its own and uses what it needs of it.
#![allow(dead_code)]

use edf_lie::{Se3, So3};
use edf_model::Cloud;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The table and the box, ≈4100 points at 1 cm spacing.
pub fn scene() -> Cloud {
    let mut p = Vec::new();
    for i in -30..30 {
        for j in -30..30 {
            p.push([i as f64 + 0.5, j as f64 + 0.5, 0.0]);
        }
    }
    for a in -6..6 {
        for b in 0..12 {
            let (x, z) = (a as f64 + 0.5, b as f64 + 0.5);
            p.extend([[x, -6.0, z], [x, 6.0, z], [-6.0, x, z], [6.0, x, z]]);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let c = p
        .iter()
        .map(|_| [0; 3].map(|_| rng.random::<f64>()))
        .collect();
    Cloud::try_new("scene cloud", p, c).expect("valid cloud")
}

/// Gripper fingers around `z ∈ [0, 10]` cm and a held 8 cm cube below `z ∈ [10, 18]`.
pub fn grasp() -> Cloud {
    let mut p = Vec::new();
    for k in 0..10 {
        for s in [-4.0, 4.0] {
            p.extend([[s, 0.0, k as f64], [s, 1.0, k as f64]]);
        }
    }
    for a in 0..8 {
        for b in 0..8 {
            let (x, y) = (a as f64 - 3.5, b as f64 - 3.5);
            p.extend([
                [x, y, 10.5],
                [x, y, 17.5],
                [x, -3.5, 10.5 + b as f64],
                [x, 3.5, 10.5 + b as f64],
            ]);
        }
    }
    let c = vec![[0.5; 3]; p.len()];
    Cloud::try_new("grasp cloud", p, c).expect("valid cloud")
}

/// `n` gripper poses pointing down (z flipped) with a random tilt and yaw, 20 cm above the
/// table at random x, y within ±10 cm: the queries (z ∈ [10, 18] cm in the gripper frame for
/// place, 10.5 cm for pick) sit 2–10 cm above the table.
pub fn poses_above_table(n: usize, rng: &mut impl Rng) -> Vec<Se3> {
    let down = So3::exp(&Vector3::new(std::f64::consts::PI, 0.0, 0.0));
    (0..n)
        .map(|_| {
            let tilt = So3::exp(&Vector3::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(-3.0..3.0),
            ));
            let t = Vector3::new(
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
                20.0,
            );
            Se3::new(down * tilt, t)
        })
        .collect()
}
