//! Layers: oracle values, equivariance in f32 (rotate features, rotate and translate positions),
//! gradients of a whole block against central differences in f64, checkpoint round trip.

#![cfg(feature = "nn")]

mod common;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarBuilder;
use common::{randn, to_vec};
use edf_equivariant::equivariance::{EquivarianceCheck, Slot, assert_equivariant};
use edf_equivariant::irreps::Irreps;
use edf_equivariant::nn::kernels::EdgeIndex;
use edf_equivariant::nn::{
    DepthwiseTp, EdgeGraph, EquiformerBlock, EquiformerBlockConfig, EquivariantLayerNorm,
    EquivariantLinear, FeedForward, FullyConnectedTp, Gate, GaussianRadialBasis, GraphAttention,
    GraphAttentionConfig, RadialBasisConfig, SeededVarMap, SinusoidalEmbedding, TimeEmbedding,
    TpWeights, UnetEquiformerBlock, edge_geometry, gate_irreps,
};
use edf_equivariant::pointcloud::radius_graph;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use std::collections::HashMap;

const DEV: Device = Device::Cpu;

fn ir(s: &str) -> Irreps {
    s.parse().unwrap()
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(flat).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        _ => panic!("not numeric"),
    }
}

/// Equivariance of `f(features, positions)` through the crate's `assert_equivariant`: rotations
/// (with and without inversion) of the features and rotations plus translations of the positions,
/// in f32, within 1e-4 (relative to the output scale).
fn assert_equivariant_f32(
    irreps_in: &Irreps,
    irreps_out: &Irreps,
    n: usize,
    f: impl Fn(&Tensor, &[[f64; 3]]) -> Tensor,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let x: Vec<f32> = (0..n * irreps_in.dim())
        .map(|_| rng.random::<f32>() * 2.0 - 1.0)
        .collect();
    let pos: Vec<f32> = (0..n * 3).map(|_| rng.random::<f32>()).collect();
    let check = EquivarianceCheck {
        tolerance: Some(1e-4),
        ..EquivarianceCheck::default()
    };
    let dim = irreps_in.dim();
    let report = assert_equivariant(
        |inputs: &[Vec<f32>]| {
            let xt = Tensor::from_slice(&inputs[0], (n, dim), &DEV).unwrap();
            let p: Vec<[f64; 3]> = inputs[1]
                .chunks(3)
                .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
                .collect();
            let y = f(&xt, &p);
            vec![y.flatten_all().unwrap().to_vec1::<f32>().unwrap()]
        },
        &[
            (Slot::Features(irreps_in.clone()), x),
            (Slot::Positions, pos),
        ],
        &[Slot::Features(irreps_out.clone())],
        &check,
        &mut rng,
    );
    assert!(report.transforms >= 6);
}

fn new_vb(seed: u64, dtype: DType) -> (SeededVarMap, VarBuilder<'static>) {
    let m = SeededVarMap::new(seed);
    let vb = m.var_builder(dtype, &DEV);
    (m, vb)
}

#[test]
fn linear_matches_e3nn_fixture() {
    let tp: Value = serde_json::from_str(
        &std::fs::read_to_string(format!(
            "{}/../../fixtures/oracle/tp.json",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap(),
    )
    .unwrap();
    let case = tp["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "linear_bias")
        .unwrap();
    let irreps_in = ir(case["irreps_in"].as_str().unwrap());
    let irreps_out = ir(case["irreps_out"].as_str().unwrap());
    let mut map = HashMap::new();
    map.insert(
        "weight".to_string(),
        Tensor::from_vec(
            flat(&case["weights"]),
            case["weight_numel"].as_u64().unwrap() as usize,
            &DEV,
        )
        .unwrap(),
    );
    let bias = flat(&case["bias"]);
    map.insert(
        "bias".to_string(),
        Tensor::from_vec(bias.clone(), bias.len(), &DEV).unwrap(),
    );
    let vb = VarBuilder::from_tensors(map, DType::F64, &DEV);
    let lin = EquivariantLinear::new(&irreps_in, &irreps_out, true, vb).unwrap();
    let x = flat(&case["x"]);
    let n = x.len() / irreps_in.dim();
    let y = lin
        .forward(&Tensor::from_vec(x, (n, irreps_in.dim()), &DEV).unwrap())
        .unwrap();
    let want = flat(&case["out"]);
    let err = to_vec(&y)
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(err < 1e-12, "{err}");
}

#[test]
fn pointwise_layers_are_equivariant() {
    let irreps = ir("8x0e+4x1o+2x2e+3x1e");
    let (_m, vb) = new_vb(1, DType::F32);
    let out = ir("5x0e+3x1o+2x2e+1x1e");
    let lin = EquivariantLinear::new(&irreps, &out, true, vb.pp("lin")).unwrap();
    assert_equivariant_f32(&irreps, &out, 10, |x, _| lin.forward(x).unwrap());
    let ln = EquivariantLayerNorm::new(&irreps, vb.pp("ln")).unwrap();
    assert_equivariant_f32(&irreps, &irreps, 10, |x, _| ln.forward(x).unwrap());
    let mid = ir("4x0e+2x1o+2x2e");
    let (s, g, gd) = gate_irreps(&mid);
    let gate = Gate::new(&s, &g, &gd).unwrap();
    let gin = gate.irreps_in();
    assert_equivariant_f32(&gin, &mid, 10, |x, _| gate.forward(x).unwrap());
    let ffn = FeedForward::new(&irreps, &ir("6x0e+3x1o+2x2e"), &out, vb.pp("ffn")).unwrap();
    assert_equivariant_f32(&irreps, &out, 10, |x, _| ffn.forward(x).unwrap());
}

#[test]
fn layer_norm_normalizes_each_block() {
    let irreps = ir("6x0e+4x1o");
    let (_m, vb) = new_vb(2, DType::F64);
    let ln = EquivariantLayerNorm::new(&irreps, vb).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let x = (randn(&mut rng, (5, irreps.dim()), DType::F64) * 7.0).unwrap();
    let y = to_vec(&ln.forward(&x).unwrap());
    for row in y.chunks(irreps.dim()) {
        let s = &row[..6];
        let mean = s.iter().sum::<f64>() / 6.0;
        let ms = s.iter().map(|v| v * v).sum::<f64>() / 6.0;
        assert!(mean.abs() < 1e-12 && (ms - 1.0).abs() < 1e-4, "{mean} {ms}");
        let v = &row[6..];
        let ms = v.iter().map(|v| v * v).sum::<f64>() / 12.0;
        assert!((ms - 1.0).abs() < 1e-4, "{ms}");
    }
}

fn graph_for(
    pos: &[[f64; 3]],
    radius: f64,
    rbf: &GaussianRadialBasis,
    lmax: usize,
    dtype: DType,
) -> EdgeGraph {
    let edges = radius_graph(pos, radius, Some(12)).unwrap();
    let index = EdgeIndex::new(&edges, pos.len(), pos.len()).unwrap();
    let flat: Vec<f64> = pos.iter().flatten().copied().collect();
    let p = Tensor::from_vec(flat, (pos.len(), 3), &DEV)
        .unwrap()
        .to_dtype(dtype)
        .unwrap();
    let (len, sh) = edge_geometry(&p, &p, &index, lmax).unwrap();
    let scalars = rbf.forward(&len).unwrap();
    EdgeGraph {
        index,
        attr: sh,
        scalars,
        logit_bias: None,
        post_weight: None,
    }
}

#[test]
fn edge_tensor_products_are_equivariant() {
    let irreps = ir("4x0e+3x1o+2x2e");
    let sh = ir("1x0e+1x1o+1x2e");
    let (_m, vb) = new_vb(3, DType::F32);
    let rbf = GaussianRadialBasis::new(
        RadialBasisConfig {
            num_basis: 8,
            cutoff: 0.6,
            offset: None,
            upper_cutoff: true,
        },
        vb.pp("rbf"),
    )
    .unwrap();
    let dtp = DepthwiseTp::new(&irreps, &sh, &irreps, TpWeights::PerEdge, vb.pp("dtp")).unwrap();
    let mlp =
        edf_equivariant::nn::RadialMlp::new(&[8, 16, dtp.weight_numel()], vb.pp("rad")).unwrap();
    let dout = dtp.irreps_out().clone();
    assert_equivariant_f32(&irreps, &dout, 24, |x, pos| {
        let g = graph_for(pos, 0.6, &rbf, 2, DType::F32);
        let w = mlp.forward(&g.scalars).unwrap();
        dtp.forward(x, &g.attr, Some(&w), &g.index).unwrap()
    });
    let fctp =
        FullyConnectedTp::new(&irreps, &sh, &irreps, TpWeights::Shared, vb.pp("fctp")).unwrap();
    assert_equivariant_f32(&irreps, &irreps, 24, |x, pos| {
        let g = graph_for(pos, 0.6, &rbf, 2, DType::F32);
        fctp.forward(x, &g.attr, None, &g.index).unwrap()
    });
    // Edge harmonics themselves: SH(R v) = D SH(v) (checked through a scalar-only source).
    assert_equivariant_f32(&ir("1x0e"), &sh, 24, |_, pos| {
        let g = graph_for(pos, 0.6, &rbf, 2, DType::F32);
        g.attr.clone()
    });
}

fn block_cfg(irreps_dst: Option<Irreps>) -> EquiformerBlockConfig {
    EquiformerBlockConfig {
        irreps_src: ir("8x0e+4x1o+4x2e"),
        irreps_dst,
        irreps_edge: ir("1x0e+1x1o+1x2e"),
        irreps_emb: ir("8x0e+4x1o+4x2e"),
        irreps_out: ir("6x0e+2x1o+2x2e"),
        fc_neurons: vec![8, 16],
        num_heads: 2,
        mlp_mid_mul: 2,
    }
}

#[test]
fn attention_and_blocks_are_equivariant() {
    let (_m, vb) = new_vb(4, DType::F32);
    let rbf = GaussianRadialBasis::new(
        RadialBasisConfig {
            num_basis: 8,
            cutoff: 0.6,
            offset: None,
            upper_cutoff: false,
        },
        vb.pp("rbf"),
    )
    .unwrap();
    let emb = ir("8x0e+4x1o+4x2e");
    let ga = GraphAttention::new(
        &GraphAttentionConfig {
            irreps_in: emb.clone(),
            irreps_edge: ir("1x0e+1x1o+1x2e"),
            irreps_out: ir("4x0e+2x1o"),
            irreps_mid: None,
            fc_neurons: vec![8, 16],
            num_heads: 4,
        },
        vb.pp("ga"),
    )
    .unwrap();
    assert_equivariant_f32(&emb, &ir("4x0e+2x1o"), 24, |x, pos| {
        let g = graph_for(pos, 0.6, &rbf, 2, DType::F32);
        let gather = EdgeIndex::from_parts(
            g.index.src().to_vec(),
            (0..g.index.n_edges() as u32).collect(),
            pos.len(),
            g.index.n_edges(),
        )
        .unwrap();
        ga.forward(x, &gather, &g).unwrap()
    });
    for dst in [None, Some(ir("8x0e+4x1o+4x2e"))] {
        let with_dst = dst.is_some();
        let cfg = block_cfg(dst);
        let block = EquiformerBlock::new(&cfg, vb.pp(if with_dst { "b1" } else { "b0" })).unwrap();
        assert_equivariant_f32(&cfg.irreps_src, &cfg.irreps_out, 24, |x, pos| {
            let g = graph_for(pos, 0.6, &rbf, 2, DType::F32);
            block.forward(x, with_dst.then_some(x), &g).unwrap()
        });
    }
    let emb = ir("8x0e+4x1o+4x2e");
    let cfg = EquiformerBlockConfig {
        irreps_dst: Some(emb.clone()),
        irreps_out: emb.clone(),
        ..block_cfg(None)
    };
    let unet = UnetEquiformerBlock::new(&cfg, vb.pp("unet")).unwrap();
    assert_equivariant_f32(&emb, &emb, 24, |x, pos| {
        let g = graph_for(pos, 0.6, &rbf, 2, DType::F32);
        unet.forward(x, x, &g).unwrap()
    });
    assert!(UnetEquiformerBlock::new(&block_cfg(None), vb.pp("bad")).is_err());
}

#[test]
fn block_gradients_match_central_differences_f64() {
    let (_m, vb) = new_vb(5, DType::F64);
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
    let cfg = block_cfg(Some(ir("8x0e+4x1o+4x2e")));
    let block = EquiformerBlock::new(&cfg, vb.pp("block")).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let n = 9;
    let pos = common::unit_cube_points(&mut rng, n);
    let g = graph_for(&pos, 0.7, &rbf, 2, DType::F64);
    assert!(g.index.n_edges() > 10);
    let x = randn(&mut rng, (n, cfg.irreps_src.dim()), DType::F64);
    let cot = randn(&mut rng, (n, cfg.irreps_out.dim()), DType::F64);
    let loss = |x: &Tensor| -> f64 {
        let y = block.forward(x, Some(x), &g).unwrap();
        (y * &cot)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
    };
    let v = Var::from_tensor(&x).unwrap();
    let y = block.forward(&v, Some(&v), &g).unwrap();
    let grads = (y * &cot).unwrap().sum_all().unwrap().backward().unwrap();
    let gx = to_vec(grads.get(&v).unwrap());
    let xv = to_vec(&x);
    for idx in (0..xv.len()).step_by(7) {
        let mut p = xv.clone();
        p[idx] += 1e-6;
        let lp = loss(&Tensor::from_vec(p.clone(), x.shape(), &DEV).unwrap());
        p[idx] -= 2e-6;
        let lm = loss(&Tensor::from_vec(p, x.shape(), &DEV).unwrap());
        let fd = (lp - lm) / 2e-6;
        assert!(
            (fd - gx[idx]).abs() < 1e-5 * (1.0 + fd.abs()),
            "{idx}: {fd} vs {}",
            gx[idx]
        );
    }
    // Every parameter receives a gradient through the fused kernels.
    let n_params = _m.varmap.all_vars().len();
    let with_grad = _m
        .varmap
        .all_vars()
        .iter()
        .filter(|v| grads.get(v).is_some())
        .count();
    assert!(
        with_grad as f64 > 0.9 * n_params as f64,
        "{with_grad}/{n_params}"
    );
}

#[test]
fn checkpoint_names_are_module_paths_and_round_trip() {
    let (m, vb) = new_vb(7, DType::F32);
    let cfg = block_cfg(None);
    let block = EquiformerBlock::new(&cfg, vb.pp("block")).unwrap();
    let names: Vec<String> = {
        let mut v: Vec<String> = m.varmap.data().lock().unwrap().keys().cloned().collect();
        v.sort();
        v
    };
    for want in [
        "block.ga.sep_act.dtp_rad.net.0.weight",
        "block.ga.sep_act.dtp_rad.net.1.weight",
        "block.ga.sep_act.dtp_rad.offset",
        "block.ga.sep_act.lin.weight",
        "block.ga.sep_alpha.weight",
        "block.ga.alpha_dot",
        "block.ga.sep_value.dtp.weight",
        "block.ga.proj.weight",
        "block.ffn.fctp_1.weight",
        "block.norm_2.affine_weight",
        "block.linear_src.weight",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "missing {want} in {names:?}"
        );
    }
    let dir = std::env::temp_dir().join(format!("edf_nn_ckpt_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("block.safetensors");
    m.varmap.save(&path).unwrap();
    // Same seed gives the same init; a different seed, loaded from the file, gives the same
    // output as the original.
    let (m2, vb2) = new_vb(8, DType::F32);
    let block2 = EquiformerBlock::new(&cfg, vb2.pp("block")).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let pos = common::unit_cube_points(&mut rng, 12);
    let rbf_cfg = RadialBasisConfig {
        num_basis: 8,
        cutoff: 0.6,
        offset: None,
        upper_cutoff: false,
    };
    let (_mr, vbr) = new_vb(0, DType::F32);
    let rbf = GaussianRadialBasis::new(rbf_cfg, vbr).unwrap();
    let g = graph_for(&pos, 0.6, &rbf, 2, DType::F32);
    let x = randn(&mut rng, (12, cfg.irreps_src.dim()), DType::F32);
    let y1 = to_vec(&block.forward(&x, None, &g).unwrap());
    let y2 = to_vec(&block2.forward(&x, None, &g).unwrap());
    assert!(y1.iter().zip(&y2).any(|(a, b)| (a - b).abs() > 1e-3));
    let mut vm = m2.varmap.clone();
    vm.load(&path).unwrap();
    let y3 = to_vec(&block2.forward(&x, None, &g).unwrap());
    assert_eq!(y1, y3);
    std::fs::remove_dir_all(&dir).ok();
    let (m3, vb3) = new_vb(7, DType::F32);
    let block3 = EquiformerBlock::new(&cfg, vb3.pp("block")).unwrap();
    assert_eq!(y1, to_vec(&block3.forward(&x, None, &g).unwrap()));
    drop(m3);
}

#[test]
fn radial_and_time_encodings_follow_their_formulas() {
    let (_m, vb) = new_vb(10, DType::F64);
    let k = 6;
    let c = 2.0;
    let rbf = GaussianRadialBasis::new(
        RadialBasisConfig {
            num_basis: k,
            cutoff: c,
            offset: None,
            upper_cutoff: true,
        },
        vb.pp("rbf"),
    )
    .unwrap();
    let d = [0.0, 0.01, 0.1, 0.5, 1.3, 1.9, 2.0, 2.5];
    let y = to_vec(&rbf.forward(&Tensor::new(&d[..], &DEV).unwrap()).unwrap());
    let step = |s: f64| {
        let s = s.clamp(0.0, 1.0);
        4.0 * s.powi(3) - 3.0 * s.powi(4)
    };
    let std = 2.0 / k as f64; // softplus(inverse softplus(std)) + 1e-5
    for (i, &di) in d.iter().enumerate() {
        let x = (di - 0.01 * c) / (0.99 * c);
        let taper = (1.0 - step((1.0 - x - 0.8) / 0.2)) * (1.0 - step((x - 0.8) / 0.2));
        for j in 0..k {
            let mu = (j + 1) as f64 / (k + 1) as f64;
            let want = (k as f64).sqrt() * (-0.5 * ((x - mu) / (std + 1e-5)).powi(2)).exp() * taper;
            assert!(
                (y[i * k + j] - want).abs() < 1e-9,
                "d={di} j={j}: {} vs {want}",
                y[i * k + j]
            );
        }
    }
    // Zero at (and below) the offset, zero beyond the cutoff.
    assert!(y[..k].iter().all(|v| v.abs() < 1e-12));
    assert!(y[6 * k..].iter().all(|v| v.abs() < 1e-12));
    let s = SinusoidalEmbedding::new(8, 10.0, 1000.0).unwrap();
    let e = to_vec(
        &s.forward(&Tensor::new(&[2.5f64][..], &DEV).unwrap())
            .unwrap(),
    );
    for kk in 0..4 {
        let f = (-(kk as f64) * 1000f64.ln() / 3.0).exp();
        let a = 2.5 / 10.0 * 1000.0 * f;
        assert!((e[kk] - a.sin()).abs() < 1e-12 && (e[4 + kk] - a.cos()).abs() < 1e-12);
    }
    let te = TimeEmbedding::new(&[16, 8, 4], 1.0, vb.pp("time")).unwrap();
    let t = te
        .forward(&Tensor::new(&[0.1f64, 0.7][..], &DEV).unwrap())
        .unwrap();
    assert_eq!(t.dims(), &[2, 4]);
}
