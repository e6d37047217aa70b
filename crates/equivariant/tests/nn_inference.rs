//! Inference mode (`nn::no_grad`): the forward-only fast paths compute the same maps as the
//! training path (f64 to 1e-12, f32 to 1e-5 relative), results inside `no_grad` carry no
//! gradient, and the mode is restored afterwards.

#![cfg(feature = "nn")]

mod common;

use candle_core::{DType, Tensor};
use candle_nn::VarBuilder;
use common::{DEV, ir, randn, to_vec};
use edf_equivariant::nn::inference::{is_no_grad, param};
use edf_equivariant::nn::kernels::EdgeIndex;
use edf_equivariant::nn::{
    EdgeGraph, EquiformerBlock, EquiformerBlockConfig, GaussianRadialBasis, RadialBasisConfig,
    RadialMlp, SeededVarMap, edge_geometry, no_grad,
};
use edf_equivariant::pointcloud::{radius_bipartite, radius_graph};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn new_vb(seed: u64, dtype: DType) -> (SeededVarMap, VarBuilder<'static>) {
    let m = SeededVarMap::new(seed);
    let vb = m.var_builder(dtype, &DEV);
    (m, vb)
}

/// Largest `|a − b|` over the largest `|a|`.
fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-30);
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

fn points(rng: &mut impl Rng, n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| [0; 3].map(|_| rng.random::<f64>() * 2.0 - 1.0))
        .collect()
}

fn pos_tensor(p: &[[f64; 3]], dtype: DType) -> Tensor {
    let flat: Vec<f64> = p.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (p.len(), 3), &DEV)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

#[test]
fn radial_mlp_fast_path_matches_composed_ops() {
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 1e-5)] {
        let (_m, vb) = new_vb(1, dtype);
        let mlp = RadialMlp::new(&[12, 16, 8, 30], vb.pp("rad")).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let x = (randn(&mut rng, (77, 12), dtype) * 3.0).unwrap();
        let train = mlp.forward(&x).unwrap();
        let fast = no_grad(|| mlp.forward(&x)).unwrap();
        assert_eq!(fast.dims(), train.dims());
        let e = rel_err(&to_vec(&train), &to_vec(&fast));
        assert!(e < tol, "{dtype:?}: relative error {e}");
        // Zero rows.
        let empty = Tensor::zeros((0, 12), dtype, &DEV).unwrap();
        let y = no_grad(|| mlp.forward(&empty)).unwrap();
        assert_eq!(y.dims(), &[0, 30]);
    }
}

/// A block over a graph, with and without destination features, a logit bias, a post weight
/// and destinations without edges: inference mode gives the training path's values.
#[test]
fn block_inference_matches_training_path() {
    for (dtype, tol) in [(DType::F64, 1e-12), (DType::F32, 1e-5)] {
        let (vars, vb) = new_vb(7, dtype);
        let rbf = GaussianRadialBasis::new(
            RadialBasisConfig {
                num_basis: 8,
                cutoff: 0.7,
                offset: None,
                upper_cutoff: true,
            },
            vb.pp("rbf"),
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for with_dst in [false, true] {
            let cfg = EquiformerBlockConfig {
                irreps_src: ir("8x0e+4x1e+2x2e"),
                irreps_dst: with_dst.then(|| ir("8x0e+4x1e+2x2e")),
                irreps_edge: ir("1x0e+1x1e+1x2e"),
                irreps_emb: ir("8x0e+4x1e+2x2e"),
                irreps_out: ir("6x0e+2x1e+2x2e"),
                fc_neurons: vec![8, 16],
                num_heads: 2,
                mlp_mid_mul: 2,
            };
            let block = EquiformerBlock::new(&cfg, vb.pp(format!("b{with_dst}"))).unwrap();
            let src = points(&mut rng, 30);
            // Far-away destinations (no edges) among near ones.
            let mut dst = points(&mut rng, 12);
            dst.push([9.0, 9.0, 9.0]);
            dst.push([-9.0, 0.0, 0.0]);
            let edges = if with_dst {
                radius_graph(&src, 0.7, Some(10)).unwrap()
            } else {
                radius_bipartite(&src, &dst, 0.7, Some(10)).unwrap()
            };
            let n_dst = if with_dst { src.len() } else { dst.len() };
            let index = EdgeIndex::new(&edges, src.len(), n_dst).unwrap();
            let ps = pos_tensor(&src, dtype);
            let pd = if with_dst {
                ps.clone()
            } else {
                pos_tensor(&dst, dtype)
            };
            let (len, sh) = edge_geometry(&ps, &pd, &index, 2).unwrap();
            let e = index.n_edges();
            let graph = EdgeGraph {
                index,
                attr: sh,
                scalars: rbf.forward(&len).unwrap(),
                logit_bias: Some(randn(&mut rng, (e, 1), dtype).squeeze(1).unwrap()),
                post_weight: Some(
                    randn(&mut rng, (e, 1), dtype)
                        .squeeze(1)
                        .unwrap()
                        .abs()
                        .unwrap(),
                ),
            };
            let x = randn(&mut rng, (src.len(), cfg.irreps_src.dim()), dtype);
            let d = with_dst.then(|| x.clone());
            let train = block.forward(&x, d.as_ref(), &graph).unwrap();
            let fast = no_grad(|| block.forward(&x, d.as_ref(), &graph)).unwrap();
            let err = rel_err(&to_vec(&train), &to_vec(&fast));
            assert!(err < tol, "{dtype:?}, dst {with_dst}: relative error {err}");
            // The training path is differentiable in the parameters, the inference one is not.
            let grads = train.sqr().unwrap().sum_all().unwrap().backward().unwrap();
            let data = vars.varmap.data().lock().unwrap();
            assert!(data.values().any(|v| grads.get(v.as_tensor()).is_some()));
            assert!(!fast.track_op());
        }
    }
}

#[test]
fn no_grad_is_scoped_and_detaches() {
    assert!(!is_no_grad());
    let v = candle_core::Var::zeros(3, DType::F32, &DEV).unwrap();
    assert!(param(v.as_tensor()).track_op());
    let inner = no_grad(|| {
        assert!(is_no_grad());
        // Nested scopes restore the outer mode.
        no_grad(|| ());
        assert!(is_no_grad());
        param(v.as_tensor()).track_op()
    });
    assert!(!inner);
    assert!(!is_no_grad());
    let caught = std::panic::catch_unwind(|| no_grad(|| panic!("inside")));
    assert!(caught.is_err());
    assert!(!is_no_grad(), "a panic inside no_grad restores the mode");
}
