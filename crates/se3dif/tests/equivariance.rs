//! SO(3) equivariance of the vector-neuron layers and of the encoder latent.

use candle_core::{DType, Device, Tensor};
use edf_lie::So3;
use edf_se3dif::config::EncoderConfig;
use edf_se3dif::encoder::VnPointNet;
use edf_se3dif::params::{ParamStore, standard_normal};
use edf_se3dif::vn::{VnLeakyRelu, VnLinear, VnLinearLeakyRelu, VnResnetBlock};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Random vector features `(n, 3, c)`.
fn features(n: usize, c: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n * 3 * c)
        .map(|_| standard_normal(rng) as f32)
        .collect()
}

/// Rotates the xyz axis of `(n, 3, c)` features.
fn rotate(x: &[f32], n: usize, c: usize, r: &Matrix3<f64>) -> Vec<f32> {
    let mut out = vec![0.0; x.len()];
    for i in 0..n {
        for k in 0..c {
            let v = Vector3::from_fn(|a, _| f64::from(x[(i * 3 + a) * c + k]));
            let w = r * v;
            for a in 0..3 {
                out[(i * 3 + a) * c + k] = w[a] as f32;
            }
        }
    }
    out
}

fn tensor(x: &[f32], n: usize, c: usize) -> Tensor {
    Tensor::from_vec(x.to_vec(), (n, 3, c), &Device::Cpu).unwrap()
}

fn flat(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// Asserts `f(R x) = R f(x)` for random rotations, relative to the output's scale.
fn assert_equivariant(
    f: &dyn Fn(&Tensor) -> Tensor,
    n: usize,
    c_in: usize,
    c_out: usize,
    seed: u64,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for _ in 0..3 {
        let r = So3::sample_uniform(&mut rng).matrix();
        let x = features(n, c_in, &mut rng);
        let fx = flat(&f(&tensor(&x, n, c_in)));
        let f_rx = flat(&f(&tensor(&rotate(&x, n, c_in, &r), n, c_in)));
        let r_fx = rotate(&fx, n, c_out, &r);
        let scale = fx.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(scale > 1e-2, "output is trivially small ({scale})");
        let err = f_rx
            .iter()
            .zip(&r_fx)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            err <= 1e-4 * scale.max(1.0),
            "equivariance error {err} (scale {scale})"
        );
    }
}

/// Overwrites every zero-initialized weight with random values, so no path is trivially zero.
fn randomize_zeros(store: &ParamStore, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for (_, v) in store.named_vars() {
        let t = v.as_tensor();
        let all_zero = t
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            == 0.0;
        if all_zero {
            let vals: Vec<f32> = (0..t.elem_count())
                .map(|_| 0.3 * standard_normal(&mut rng) as f32)
                .collect();
            v.set(&Tensor::from_vec(vals, t.shape(), &Device::Cpu).unwrap())
                .unwrap();
        }
    }
}

#[test]
fn vn_layers_are_so3_equivariant() {
    let store = ParamStore::new(1);
    let vb = store.var_builder(DType::F32, &Device::Cpu);
    let lin = VnLinear::new(6, 5, vb.pp("lin")).unwrap();
    assert_equivariant(&|x| lin.forward(x).unwrap(), 40, 6, 5, 10);
    for (i, slope) in [0.0, 0.2].into_iter().enumerate() {
        let relu = VnLeakyRelu::new(6, slope, vb.pp(format!("relu{i}"))).unwrap();
        assert_equivariant(&|x| relu.forward(x).unwrap(), 40, 6, 6, 11 + i as u64);
        let lr = VnLinearLeakyRelu::new(6, 7, slope, vb.pp(format!("linrelu{i}"))).unwrap();
        assert_equivariant(&|x| lr.forward(x).unwrap(), 40, 6, 7, 13 + i as u64);
    }
    let block = VnResnetBlock::new(8, 4, vb.pp("block")).unwrap();
    randomize_zeros(&store, 2);
    assert_equivariant(&|x| block.forward(x).unwrap(), 40, 8, 4, 15);
}

#[test]
fn vn_leaky_relu_is_not_the_identity() {
    // The equivariance test above would pass for a layer that ignored its nonlinearity; check
    // that some channels are actually projected.
    let store = ParamStore::new(3);
    let relu = VnLeakyRelu::new(6, 0.0, store.var_builder(DType::F32, &Device::Cpu)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let x = tensor(&features(30, 6, &mut rng), 30, 6);
    let y = relu.forward(&x).unwrap();
    let diff = (y - &x).unwrap().abs().unwrap().max_all().unwrap();
    assert!(diff.to_scalar::<f32>().unwrap() > 1e-3);
}

#[test]
fn encoder_latent_is_so3_equivariant() {
    let cfg = EncoderConfig {
        k: 10,
        conv_channels: 16,
        hidden: 16,
        blocks: 3,
        latent_channels: 6,
    };
    let store = ParamStore::new(5);
    let enc = VnPointNet::new(&cfg, store.var_builder(DType::F32, &Device::Cpu)).unwrap();
    randomize_zeros(&store, 6);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    // An asymmetric cloud (a centred symmetric one has a near-zero mean of odd features).
    let mut pts: Vec<[f64; 3]> = (0..150)
        .map(|_| {
            let a = standard_normal(&mut rng);
            [
                0.5 * a * a,
                standard_normal(&mut rng) + 0.5 * a,
                0.3 * standard_normal(&mut rng).exp(),
            ]
        })
        .collect();
    let mean = pts
        .iter()
        .fold([0.0; 3], |m, p| [m[0] + p[0], m[1] + p[1], m[2] + p[2]]);
    for p in &mut pts {
        for a in 0..3 {
            p[a] -= mean[a] / 150.0;
        }
    }
    let latent = |p: &[[f64; 3]]| -> Vec<[f64; 3]> {
        let t = enc.forward_vectors(p, DType::F32, &Device::Cpu).unwrap();
        t.to_dtype(DType::F64)
            .unwrap()
            .to_vec2::<f64>()
            .unwrap()
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect()
    };
    let z = latent(&pts);
    assert_eq!(z.len(), 6);
    let scale = z.iter().flatten().fold(0f64, |m, v| m.max(v.abs()));
    assert!(scale > 1e-6, "latent is trivially small ({scale})");
    for _ in 0..3 {
        let r = So3::sample_uniform(&mut rng).matrix();
        let rp: Vec<[f64; 3]> = pts
            .iter()
            .map(|p| {
                let v = r * Vector3::new(p[0], p[1], p[2]);
                [v[0], v[1], v[2]]
            })
            .collect();
        let zr = latent(&rp);
        for (a, b) in z.iter().zip(&zr) {
            let ra = r * Vector3::new(a[0], a[1], a[2]);
            for k in 0..3 {
                assert!(
                    (ra[k] - b[k]).abs() <= 1e-4 * scale,
                    "latent not equivariant: {} vs {}",
                    ra[k],
                    b[k]
                );
            }
        }
    }
}

#[test]
fn encoder_latent_is_not_rotation_invariant() {
    // Equivariant, not invariant: rotating the cloud must change the latent (else the test
    // above could pass with a constant map).
    let cfg = EncoderConfig {
        k: 8,
        conv_channels: 8,
        hidden: 8,
        blocks: 2,
        latent_channels: 4,
    };
    let store = ParamStore::new(8);
    let enc = VnPointNet::new(&cfg, store.var_builder(DType::F64, &Device::Cpu)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let pts: Vec<[f64; 3]> = (0..60)
        .map(|_| std::array::from_fn(|_| standard_normal(&mut rng)))
        .collect();
    let r = So3::exp(&Vector3::new(0.0, 0.0, 1.0)).matrix();
    let rp: Vec<[f64; 3]> = pts
        .iter()
        .map(|p| {
            let v = r * Vector3::new(p[0], p[1], p[2]);
            [v[0], v[1], v[2]]
        })
        .collect();
    let a = enc.forward(&pts, DType::F64, &Device::Cpu).unwrap();
    let b = enc.forward(&rp, DType::F64, &Device::Cpu).unwrap();
    let d = (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f64>()
        .unwrap();
    assert!(d > 1e-3);
}

#[test]
fn fused_edge_layer_equals_the_tensor_layers() {
    // forward_edges_mean = mean over k of forward, in value and in weight gradients, for both
    // slopes (the projected branch is exercised: random weights make ⟨p, d⟩ < 0 for about
    // half the entries).
    for slope in [0.0, 0.2] {
        let store = ParamStore::new(21);
        let layer =
            VnLinearLeakyRelu::new(3, 5, slope, store.var_builder(DType::F64, &Device::Cpu))
                .unwrap();
        let (n, k) = (7, 4);
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let x: Vec<f64> = (0..n * k * 9).map(|_| standard_normal(&mut rng)).collect();
        let x = Tensor::from_vec(x, (n * k, 3, 3), &Device::Cpu).unwrap();
        let w = Tensor::from_vec(
            (0..n * 15)
                .map(|_| standard_normal(&mut rng))
                .collect::<Vec<f64>>(),
            (n, 3, 5),
            &Device::Cpu,
        )
        .unwrap();
        let fused = layer.forward_edges_mean(&x, k).unwrap();
        let plain = layer
            .forward(&x)
            .unwrap()
            .reshape((n, k, 3, 5))
            .unwrap()
            .mean(1)
            .unwrap();
        let d = (&fused - &plain)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap();
        assert!(d < 1e-12, "forward differs by {d}");
        let gf = (&fused * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gp = (&plain * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for (name, v) in store.named_vars() {
            let a = gf.get(v.as_tensor()).unwrap();
            let b = gp.get(v.as_tensor()).unwrap();
            let d = (a - b)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f64>()
                .unwrap();
            assert!(d < 1e-10, "{name}: gradients differ by {d}");
        }
    }
}
