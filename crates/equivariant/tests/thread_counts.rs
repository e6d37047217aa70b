//! The kernels give the same bits at any thread count: every fused op and a whole Equiformer
//! block, forward (with gradients and in inference mode) and backward (the gradient of every
//! input and parameter), in f32 and f64, run on local rayon pools of 1, 2 and 3 threads in one
//! process. The kernels split their work into a fixed number of chunks (not one per thread) and
//! add the chunks' partial sums in chunk order, so the result cannot depend on the pool; this
//! test is what holds them to it (bitwise, no tolerance).

#![cfg(feature = "nn")]

mod common;

use std::sync::Arc;

use candle_core::{DType, Tensor, Var};
use common::{DEV, ir, unit_cube_points};
use edf_equivariant::nn::kernels::attn::{
    alpha_logits, gather_add, head_aggregate, head_select, head_sums,
};
use edf_equivariant::nn::kernels::{EdgeIndex, segment_softmax};
use edf_equivariant::nn::{
    DepthwiseTp, EdgeGraph, EquiformerBlock, EquiformerBlockConfig, EquivariantLayerNorm,
    EquivariantLinear, FullyConnectedTp, Gate, GaussianRadialBasis, RadialBasisConfig, RadialMlp,
    SeededVarMap, TpWeights, edge_geometry, no_grad,
};
use edf_equivariant::pointcloud::{Edges, radius_graph};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::ThreadPoolBuilder;

const DTYPES: [DType; 2] = [DType::F32, DType::F64];

/// The bits of every entry of `t` (f32 widened bit for bit, not by value).
fn bits(t: &Tensor) -> Vec<u64> {
    let t = t.flatten_all().unwrap();
    match t.dtype() {
        DType::F32 => t
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| u64::from(v.to_bits()))
            .collect(),
        DType::F64 => t
            .to_vec1::<f64>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect(),
        d => panic!("unexpected dtype {d:?}"),
    }
}

/// A fixed cotangent of `y`'s shape and dtype.
fn cotangent(y: &Tensor) -> Tensor {
    let n = y.elem_count();
    let v: Vec<f64> = (0..n).map(|i| (0.37 * i as f64 + 0.1).sin()).collect();
    Tensor::from_vec(v, y.dims(), &DEV)
        .unwrap()
        .to_dtype(y.dtype())
        .unwrap()
}

fn var(rng: &mut impl Rng, shape: &[usize], scale: f64, dtype: DType) -> Var {
    let n: usize = shape.iter().product();
    let v: Vec<f64> = (0..n)
        .map(|_| scale * (rng.random::<f64>() * 2.0 - 1.0))
        .collect();
    let t = Tensor::from_vec(v, shape, &DEV)
        .unwrap()
        .to_dtype(dtype)
        .unwrap();
    Var::from_tensor(&t).unwrap()
}

/// The outputs of `forward`, the gradient of `Σ_k Σ y_k · r_k` for each of `vars`, and the
/// outputs in inference mode, as bits.
fn evaluate(forward: &(dyn Fn() -> Vec<Tensor> + Sync), vars: &[Var]) -> Vec<Vec<u64>> {
    let ys = forward();
    let mut loss: Option<Tensor> = None;
    for y in &ys {
        let l = (y * cotangent(y)).unwrap().sum_all().unwrap();
        loss = Some(match loss {
            None => l,
            Some(acc) => (acc + l).unwrap(),
        });
    }
    let grads = loss.expect("an output").backward().unwrap();
    let mut out: Vec<Vec<u64>> = ys.iter().map(bits).collect();
    for v in vars {
        out.push(grads.get(v.as_tensor()).map_or_else(Vec::new, bits));
    }
    out.extend(no_grad(forward).iter().map(bits));
    out
}

/// `forward` gives the same bits (outputs, gradients of `vars`, inference outputs) on pools of
/// 1, 2 and 3 threads.
fn same_at_any_thread_count(what: &str, vars: &[Var], forward: &(dyn Fn() -> Vec<Tensor> + Sync)) {
    let at = |n: usize| {
        let pool = ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        pool.install(|| evaluate(forward, vars))
    };
    let one = at(1);
    assert!(
        one.iter().skip(1).any(|g| !g.is_empty()) || vars.is_empty(),
        "{what}: no gradient at all"
    );
    for n in [2, 3] {
        let other = at(n);
        assert_eq!(one.len(), other.len());
        for (k, (a, b)) in one.iter().zip(&other).enumerate() {
            let first = a.iter().zip(b).position(|(x, y)| x != y);
            assert!(
                a.len() == b.len() && first.is_none(),
                "{what}: result {k} at {n} threads differs from 1 thread (first at entry {first:?})"
            );
        }
    }
}

/// The parameters of a seeded var map, randomized away from their initial values (biases start
/// at zero), in a fixed order.
fn params(m: &SeededVarMap, rng: &mut impl Rng) -> Vec<Var> {
    let data = m.varmap.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    names
        .into_iter()
        .map(|name| {
            let v = &data[name];
            let vals: Vec<f64> = (0..v.elem_count())
                .map(|_| rng.random::<f64>() - 0.5)
                .collect();
            let t = Tensor::from_vec(vals, v.shape(), &DEV)
                .unwrap()
                .to_dtype(v.dtype())
                .unwrap();
            v.set(&t).unwrap();
            v.clone()
        })
        .collect()
}

fn with_x(x: &Var, mut p: Vec<Var>) -> Vec<Var> {
    p.insert(0, x.clone());
    p
}

/// A radius graph over `n` seeded points: (positions, edge index).
fn graph(rng: &mut impl Rng, n: usize) -> (Vec<[f64; 3]>, EdgeIndex) {
    let pos = unit_cube_points(rng, n);
    let edges = radius_graph(&pos, 0.3, Some(12)).unwrap();
    let index = EdgeIndex::new(&edges, n, n).unwrap();
    assert!(index.n_edges() > 10 * n, "{} edges", index.n_edges());
    (pos, index)
}

fn positions(pos: &[[f64; 3]], dtype: DType) -> Tensor {
    let flat: Vec<f64> = pos.iter().flatten().copied().collect();
    Tensor::from_vec(flat, (pos.len(), 3), &DEV)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

#[test]
fn node_layers_are_bitwise_equal_at_1_2_and_3_threads() {
    let rows = 1500;
    for dt in DTYPES {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        for (si, so, bias) in [
            ("16x0e+8x1o+4x2e", "16x0e+8x1o+4x2e", true),
            ("6x0e+2x1o", "5x0e+3x1o", false),
        ] {
            let m = SeededVarMap::new(1);
            let (a, b) = (ir(si), ir(so));
            let lin = EquivariantLinear::new(&a, &b, bias, m.var_builder(dt, &DEV)).unwrap();
            let x = var(&mut rng, &[rows, a.dim()], 1.0, dt);
            let vars = with_x(&x, params(&m, &mut rng));
            same_at_any_thread_count(&format!("linear {si} -> {so} {dt:?}"), &vars, &|| {
                vec![lin.forward(x.as_tensor()).unwrap()]
            });
        }
        let gate = Gate::new(&ir("8x0e"), &ir("4x0e"), &ir("2x1o+2x2e")).unwrap();
        let x = var(&mut rng, &[rows, gate.irreps_in().dim()], 3.0, dt);
        same_at_any_thread_count(&format!("gate {dt:?}"), std::slice::from_ref(&x), &|| {
            vec![gate.forward(x.as_tensor()).unwrap()]
        });
        let m = SeededVarMap::new(2);
        let irreps = ir("8x0e+4x1o+1x0o+2x2e");
        let norm = EquivariantLayerNorm::new(&irreps, m.var_builder(dt, &DEV)).unwrap();
        let x = var(&mut rng, &[rows, irreps.dim()], 1.0, dt);
        let vars = with_x(&x, params(&m, &mut rng));
        same_at_any_thread_count(&format!("layer norm {dt:?}"), &vars, &|| {
            vec![norm.forward(x.as_tensor()).unwrap()]
        });
        let m = SeededVarMap::new(3);
        let mlp = RadialMlp::new(&[8, 16, 16, 40], m.var_builder(dt, &DEV)).unwrap();
        let x = var(&mut rng, &[2 * rows, 8], 2.0, dt);
        let vars = with_x(&x, params(&m, &mut rng));
        same_at_any_thread_count(&format!("radial MLP {dt:?}"), &vars, &|| {
            vec![mlp.forward(x.as_tensor()).unwrap()]
        });
        let m = SeededVarMap::new(4);
        let rbf = GaussianRadialBasis::new(
            RadialBasisConfig {
                num_basis: 16,
                cutoff: 3.0,
                offset: None,
                upper_cutoff: true,
            },
            m.var_builder(dt, &DEV),
        )
        .unwrap();
        let d: Vec<f64> = (0..2 * rows).map(|_| 3.3 * rng.random::<f64>()).collect();
        let x = Var::from_tensor(
            &Tensor::from_vec(d, 2 * rows, &DEV)
                .unwrap()
                .to_dtype(dt)
                .unwrap(),
        )
        .unwrap();
        let vars = with_x(&x, params(&m, &mut rng));
        same_at_any_thread_count(&format!("radial basis {dt:?}"), &vars, &|| {
            vec![rbf.forward(x.as_tensor()).unwrap()]
        });
    }
}

#[test]
fn edge_kernels_are_bitwise_equal_at_1_2_and_3_threads() {
    for dt in DTYPES {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let n = 400;
        let (pos, idx) = graph(&mut rng, n);
        let e = idx.n_edges();
        // Edge geometry: lengths and the fused edge harmonics (lmax 3), by the positions.
        let p = Var::from_tensor(&positions(&pos, dt)).unwrap();
        same_at_any_thread_count(
            &format!("edge geometry {dt:?}"),
            std::slice::from_ref(&p),
            &|| {
                let (len, sh) = edge_geometry(p.as_tensor(), p.as_tensor(), &idx, 3).unwrap();
                vec![len, sh]
            },
        );
        // The attention glue and the segment softmax.
        let (d, h, k) = (24, 4, 8);
        let a = var(&mut rng, &[n, d], 1.0, dt);
        let b = var(&mut rng, &[n, d], 1.0, dt);
        same_at_any_thread_count(
            &format!("gather_add {dt:?}"),
            &[a.clone(), b.clone()],
            &|| vec![gather_add(a.as_tensor(), b.as_tensor(), &idx).unwrap()],
        );
        let x = var(&mut rng, &[e, h * k], 3.0, dt);
        let w = var(&mut rng, &[1, h, k], 1.0, dt);
        same_at_any_thread_count(
            &format!("alpha_logits {dt:?}"),
            &[x.clone(), w.clone()],
            &|| vec![alpha_logits(x.as_tensor(), w.as_tensor(), h, 0.2).unwrap()],
        );
        let logits = var(&mut rng, &[e, h], 3.0, dt);
        same_at_any_thread_count(
            &format!("segment_softmax {dt:?}"),
            std::slice::from_ref(&logits),
            &|| vec![segment_softmax(logits.as_tensor(), &idx).unwrap()],
        );
        let heads: Vec<u32> = (0..d as u32).map(|c| c % h as u32).collect();
        let hc = Arc::new(heads);
        let v = var(&mut rng, &[e, d], 1.0, dt);
        let al = var(&mut rng, &[e, h], 1.0, dt);
        same_at_any_thread_count(
            &format!("head_aggregate {dt:?}"),
            &[v.clone(), al.clone()],
            &|| vec![head_aggregate(v.as_tensor(), al.as_tensor(), &hc, &idx).unwrap()],
        );
        same_at_any_thread_count(
            &format!("head_sums {dt:?}"),
            &[v.clone(), al.clone()],
            &|| vec![head_sums(v.as_tensor(), al.as_tensor(), &idx).unwrap()],
        );
        let y = var(&mut rng, &[n * h, d], 1.0, dt);
        same_at_any_thread_count(
            &format!("head_select {dt:?}"),
            std::slice::from_ref(&y),
            &|| vec![head_select(y.as_tensor(), &hc, h).unwrap()],
        );
        // The fused tensor products: depthwise with per-edge weights from a radial MLP, and
        // fully connected with shared weights.
        let irreps = ir("8x0e+4x1o+4x2e");
        let sh = ir("1x0e+1x1o+1x2e");
        let m = SeededVarMap::new(5);
        let vb = m.var_builder(dt, &DEV);
        let dtp =
            DepthwiseTp::new(&irreps, &sh, &irreps, TpWeights::PerEdge, vb.pp("dtp")).unwrap();
        let fctp =
            FullyConnectedTp::new(&irreps, &sh, &irreps, TpWeights::Shared, vb.pp("fctp")).unwrap();
        let wdim = dtp.weight_numel();
        let x = var(&mut rng, &[n, irreps.dim()], 1.0, dt);
        let attr = var(&mut rng, &[e, sh.dim()], 1.0, dt);
        let wts = var(&mut rng, &[e, wdim], 1.0, dt);
        let mut vars = vec![x.clone(), attr.clone(), wts.clone()];
        vars.extend(params(&m, &mut rng));
        same_at_any_thread_count(&format!("tensor products {dt:?}"), &vars, &|| {
            vec![
                dtp.forward(x.as_tensor(), attr.as_tensor(), Some(wts.as_tensor()), &idx)
                    .unwrap(),
                fctp.forward(x.as_tensor(), attr.as_tensor(), None, &idx)
                    .unwrap(),
            ]
        });
    }
}

#[test]
fn an_equiformer_block_is_bitwise_equal_at_1_2_and_3_threads() {
    for dt in DTYPES {
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        let n = 300;
        let (pos, index) = graph(&mut rng, n);
        let m = SeededVarMap::new(6);
        let vb = m.var_builder(dt, &DEV);
        let rbf = GaussianRadialBasis::new(
            RadialBasisConfig {
                num_basis: 8,
                cutoff: 0.3,
                offset: None,
                upper_cutoff: true,
            },
            vb.pp("rbf"),
        )
        .unwrap();
        let cfg = EquiformerBlockConfig {
            irreps_src: ir("8x0e+4x1o+4x2e"),
            irreps_dst: Some(ir("8x0e+4x1o+4x2e")),
            irreps_edge: ir("1x0e+1x1o+1x2e"),
            irreps_emb: ir("8x0e+4x1o+4x2e"),
            irreps_out: ir("6x0e+2x1o+2x2e"),
            fc_neurons: vec![8, 16],
            num_heads: 2,
            mlp_mid_mul: 2,
        };
        let block = EquiformerBlock::new(&cfg, vb.pp("block")).unwrap();
        let p = Var::from_tensor(&positions(&pos, dt)).unwrap();
        let x = var(&mut rng, &[n, cfg.irreps_src.dim()], 1.0, dt);
        let mut vars = vec![x.clone(), p.clone()];
        vars.extend(params(&m, &mut rng));
        same_at_any_thread_count(&format!("Equiformer block {dt:?}"), &vars, &|| {
            let (len, attr) = edge_geometry(p.as_tensor(), p.as_tensor(), &index, 2).unwrap();
            let g = EdgeGraph {
                index: index.clone(),
                attr,
                scalars: rbf.forward(&len).unwrap(),
                logit_bias: None,
                post_weight: None,
            };
            vec![
                block
                    .forward(x.as_tensor(), Some(x.as_tensor()), &g)
                    .unwrap(),
            ]
        });
    }
}

#[test]
fn the_edge_index_of_a_graph_does_not_depend_on_the_pool() {
    // `radius_graph` itself runs in parallel: the same edges, in the same order.
    let mut rng = ChaCha8Rng::seed_from_u64(44);
    let pos = unit_cube_points(&mut rng, 2000);
    let at = |n: usize| -> Edges {
        let pool = ThreadPoolBuilder::new().num_threads(n).build().unwrap();
        pool.install(|| radius_graph(&pos, 0.1, Some(16)).unwrap())
    };
    let one = at(1);
    assert!(one.src.len() > 2000);
    for n in [2, 3] {
        let other = at(n);
        assert!(one.src == other.src && one.dst == other.dst, "{n} threads");
    }
}
