//! The synthetic clouds the model's examples and benches time: a 60 × 60 cm table at 1 cm
//! spacing plus a 12 cm box (4176 points, seeded random colours), and a two-finger grasp cloud
//! holding an 8 cm cube (312 points), in the model's internal unit (cm).

use edf_model::Cloud;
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
