//! Helpers shared by the layer tests: irreps parsing, tensor → `Vec<f64>`, seeded uniform
//! tensors.
#![allow(dead_code)]

use candle_core::{DType, Device, Tensor};
use edf_equivariant::Irreps;
use rand::Rng;

/// The device of every test.
pub const DEV: Device = Device::Cpu;

/// Parses irreps (panics on a typo in the test).
pub fn ir(s: &str) -> Irreps {
    s.parse().unwrap()
}

/// All entries as f64, row-major.
pub fn to_vec(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

/// `n` seeded points in the unit cube `[0, 1)³`.
pub fn unit_cube_points(rng: &mut impl Rng, n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| [rng.random(), rng.random(), rng.random()])
        .collect()
}

/// A `shape` tensor of `dtype` with entries uniform in `[-1, 1)` from `rng`.
pub fn randn(rng: &mut impl Rng, shape: (usize, usize), dtype: DType) -> Tensor {
    let v: Vec<f64> = (0..shape.0 * shape.1)
        .map(|_| rng.random::<f64>() * 2.0 - 1.0)
        .collect();
    Tensor::from_vec(v, shape, &DEV)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}
