//! Shared fixtures: tiny configurations and synthetic clouds.
#![allow(dead_code)]

use edf_lie::{Se3, So3};
use edf_model::{Cloud, ModelConfig, Preset, QueryConfig, Resolution, Task};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The cpu preset shrunk to 2 scales and the narrowest widths the layers accept.
pub fn tiny(task: Task) -> ModelConfig {
    let mut c = ModelConfig::preset(Preset::Cpu, task, Resolution::Low);
    let shrink = |e: &mut edf_model::EncoderConfig| {
        e.irreps_emb = vec!["4x0e+2x1e+2x2e".into(), "8x0e+4x1e+2x2e".into()];
        e.irreps_out = "8x0e+4x1e+2x2e".into();
        e.pool_ratio = vec![0.5, 0.5];
        e.radius = vec![Some(4.0), None];
        e.n_layers = vec![1, 2];
        e.n_layers_midstream = 1;
        e.fc_neurons = vec![vec![8, 8], vec![8, 8]];
    };
    shrink(&mut c.encoder);
    c.field.r_cluster = vec![Some(6.0), None];
    c.field.irreps_emb = "8x0e+4x1e+2x2e".into();
    c.field.irreps_out = "8x0e+4x1e+2x2e".into();
    c.field.length_emb_dim = 8;
    c.field.fc_hidden = vec![8];
    c.field.time.as_mut().unwrap().widths = vec![8, 8];
    c.head.n_vectors = 4;
    if let QueryConfig::Grasp {
        crop,
        fps_ratio,
        encoder,
        field,
        weight_emb_dim,
    } = &mut c.query
    {
        *crop = None;
        *fps_ratio = 0.1;
        shrink(encoder);
        field.r_cluster = vec![Some(6.0), Some(12.0)];
        field.irreps_emb = "8x0e+4x1e+2x2e".into();
        field.irreps_out = "8x0e+4x1e+2x2e".into();
        field.length_emb_dim = 8;
        field.fc_hidden = vec![8];
        *weight_emb_dim = 4;
    }
    c
}

/// `n` points uniform in the cube `[-h, h]³` (internal units) with random colours.
pub fn random_cloud(n: usize, h: f64, seed: u64) -> Cloud {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let p = (0..n)
        .map(|_| [0; 3].map(|_| rng.random_range(-h..h)))
        .collect();
    let c = (0..n)
        .map(|_| [0; 3].map(|_| rng.random::<f64>()))
        .collect();
    Cloud::try_new("test cloud", p, c).unwrap()
}

/// A random rigid motion with translation in `[-h, h]³`.
pub fn random_pose(rng: &mut impl Rng, h: f64) -> Se3 {
    let t = Vector3::new(
        rng.random_range(-h..h),
        rng.random_range(-h..h),
        rng.random_range(-h..h),
    );
    Se3::new(So3::sample_uniform(rng), t)
}
