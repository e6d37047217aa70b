//! Synthetic grasps, scenes and energies for the planners' tests, examples and benchmarks.

use std::f64::consts::TAU;

use edf_lie::{Se3, So3};
use nalgebra::{Matrix3, Vector3};

use crate::energy::PoseSetEnergy;

/// A top-down grasp: the TCP at `p` with its z axis pointing down and its y axis (the axis the
/// fingers open along) at `yaw` about the world z axis.
pub fn top_down(p: Vector3<f64>, yaw: f64) -> Se3 {
    let y = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let z = Vector3::new(0.0, 0.0, -1.0);
    let r = So3::try_from_matrix(&Matrix3::from_columns(&[y.cross(&z), y, z]))
        .expect("an orthonormal right-handed frame");
    Se3::new(r, p)
}

/// Points of the horizontal rectangle `x.0..=x.1` × `y.0..=y.1` at height `z`, `step` apart.
pub fn plane(x: (f64, f64), y: (f64, f64), z: f64, step: f64) -> Vec<[f64; 3]> {
    let nx = ((x.1 - x.0) / step).round() as usize;
    let ny = ((y.1 - y.0) / step).round() as usize;
    let mut out = Vec::with_capacity((nx + 1) * (ny + 1));
    for i in 0..=nx {
        for j in 0..=ny {
            out.push([x.0 + i as f64 * step, y.0 + j as f64 * step, z]);
        }
    }
    out
}

/// `n` points spread evenly over the sphere of `radius` around `centre` (a Fibonacci lattice).
pub fn sphere(centre: Vector3<f64>, radius: f64, n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let phi = i as f64 * 2.399_963_229_728_653;
            [
                centre.x + radius * r * phi.cos(),
                centre.y + radius * y,
                centre.z + radius * r * phi.sin(),
            ]
        })
        .collect()
}

/// The top-down grasp at angle `theta` on a horizontal rim of `radius` around `centre`, the
/// fingers across the rim.
pub fn rim_grasp(centre: Vector3<f64>, radius: f64, theta: f64) -> Se3 {
    top_down(
        centre + Vector3::new(radius * theta.cos(), radius * theta.sin(), 0.0),
        theta,
    )
}

/// An energy whose minima are `n` equally good grasps around a rim (a large bowl's): the soft
/// minimum over [`rim_grasp`]s (2 cm and 0.3 rad scales, temperature 0.5).
pub fn rim_energy(centre: Vector3<f64>, radius: f64, n: usize) -> PoseSetEnergy {
    let poses = (0..n)
        .map(|k| rim_grasp(centre, radius, TAU * k as f64 / n as f64))
        .collect();
    PoseSetEnergy {
        poses,
        translation_scale: 0.02,
        rotation_scale: 0.3,
        temperature: 0.5,
    }
}

/// The energy of one grasp pose (its minimum there), at the scales of [`rim_energy`].
pub fn single_grasp_energy(grasp: Se3) -> PoseSetEnergy {
    PoseSetEnergy {
        poses: vec![grasp],
        translation_scale: 0.02,
        rotation_scale: 0.3,
        temperature: 0.5,
    }
}
