//! Fused kernels against the oracle fixtures, an f64 reference and central differences.

#![cfg(feature = "nn")]

mod common;

use candle_core::{DType, Device, Tensor, Var};
use common::to_vec;
use edf_equivariant::nn::kernels::{
    EdgeIndex, FusedTp, KernelPath, PathMode, edge_spherical_harmonics, fused_tensor_product,
    segment_softmax, spherical_harmonics_f64,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use std::sync::Arc;

fn fixture(name: &str) -> Value {
    let p = format!(
        "{}/../../fixtures/oracle/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(&p).expect("fixture")).expect("json")
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(flat).collect(),
        Value::Number(n) => vec![n.as_f64().unwrap()],
        _ => panic!("not numeric"),
    }
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// `"4x0e+2x1o"` → `[(4, 0), (2, 1)]`.
fn irreps(s: &str) -> Vec<(usize, usize)> {
    s.split('+')
        .map(|t| {
            let (m, ir) = t.trim().split_once('x').unwrap_or(("1", t.trim()));
            (m.parse().unwrap(), ir[..ir.len() - 1].parse().unwrap())
        })
        .collect()
}

fn cg_table() -> impl Fn(usize, usize, usize) -> Vec<f64> {
    let cg = fixture("cg.json");
    let tensors: Vec<((usize, usize, usize), Vec<f64>)> = cg["tensors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            let l = |k: &str| t[k].as_u64().unwrap() as usize;
            ((l("l1"), l("l2"), l("l3")), flat(&t["C"]))
        })
        .collect();
    move |l1, l2, l3| {
        tensors
            .iter()
            .find(|(k, _)| *k == (l1, l2, l3))
            .unwrap_or_else(|| panic!("no CG for {l1} {l2} {l3}"))
            .1
            .clone()
    }
}

fn plan_of_case(case: &Value) -> FusedTp {
    let paths: Vec<KernelPath> = case["instructions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| KernelPath {
            mode: if i["mode"] == "uvw" {
                PathMode::Uvw
            } else {
                PathMode::Uvu
            },
            i1: i["i_in1"].as_u64().unwrap() as usize,
            i2: i["i_in2"].as_u64().unwrap() as usize,
            i_out: i["i_out"].as_u64().unwrap() as usize,
            path_weight: i["path_weight"].as_f64().unwrap(),
        })
        .collect();
    FusedTp::new(
        &irreps(case["irreps_in1"].as_str().unwrap()),
        &irreps(case["irreps_in2"].as_str().unwrap()),
        &irreps(case["irreps_out"].as_str().unwrap()),
        &paths,
        cg_table(),
    )
    .unwrap()
}

#[test]
fn fused_tp_matches_e3nn_fixtures_forward_and_gradients() {
    let tp = fixture("tp.json");
    let dev = Device::Cpu;
    for name in [
        "fctp_shared",
        "fctp_shared_norm_path",
        "fctp_per_sample",
        "uvu_per_sample",
    ] {
        let case = tp["cases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == name)
            .unwrap();
        let plan = Arc::new(plan_of_case(case));
        assert_eq!(
            plan.weight_numel() as u64,
            case["weight_numel"].as_u64().unwrap()
        );
        let n = case["x1"].as_array().unwrap().len();
        let shared = case["shared_weights"].as_bool().unwrap();
        for dtype in [DType::F64, DType::F32] {
            let tol = if dtype == DType::F64 { 1e-12 } else { 2e-5 };
            let mk = |k: &str, shape: &[usize]| {
                Var::from_tensor(
                    &Tensor::from_vec(flat(&case[k]), shape, &dev)
                        .unwrap()
                        .to_dtype(dtype)
                        .unwrap(),
                )
                .unwrap()
            };
            let x1 = mk("x1", &[n, plan.dim1()]);
            let x2 = mk("x2", &[n, plan.dim2()]);
            let wshape: Vec<usize> = if shared {
                vec![plan.weight_numel()]
            } else {
                vec![n, plan.weight_numel()]
            };
            let w = mk("weights", &wshape);
            let edges = EdgeIndex::identity(n);
            let out = fused_tensor_product(&x1, &x2, &w, &plan, &edges).unwrap();
            let scale = flat(&case["out"])
                .iter()
                .fold(1.0f64, |m, v| m.max(v.abs()));
            assert!(
                max_abs_diff(&to_vec(&out), &flat(&case["out"])) < tol * scale,
                "{name} {dtype:?} forward"
            );
            let cot = Tensor::from_vec(flat(&case["grad_cotangent"]), out.shape(), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap();
            let grads = (out * cot).unwrap().sum_all().unwrap().backward().unwrap();
            for (v, k) in [(&x1, "grad_x1"), (&x2, "grad_x2"), (&w, "grad_weights")] {
                let g = to_vec(grads.get(v).unwrap());
                let want = flat(&case[k]);
                let scale = want.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                assert!(
                    max_abs_diff(&g, &want) < tol * scale,
                    "{name} {dtype:?} {k}: {}",
                    max_abs_diff(&g, &want)
                );
            }
        }
    }
}

/// A random conv-style plan: FCTP-like uvw paths and uvu paths, multiplicities > 1 on input 2.
/// Every `uvw` path `ir1 ⊗ ir2 → out` the triangle rule allows, path weight `pw(i_out)`.
fn uvw_paths(
    ir1: &[(usize, usize)],
    ir2: &[(usize, usize)],
    out: &[(usize, usize)],
    pw: impl Fn(usize) -> f64,
) -> Vec<KernelPath> {
    let mut paths = Vec::new();
    for (a, &(_, l1)) in ir1.iter().enumerate() {
        for (b, &(_, l2)) in ir2.iter().enumerate() {
            for (c, &(_, lo)) in out.iter().enumerate() {
                if lo >= l1.abs_diff(l2) && lo <= l1 + l2 {
                    paths.push(KernelPath {
                        mode: PathMode::Uvw,
                        i1: a,
                        i2: b,
                        i_out: c,
                        path_weight: pw(c),
                    });
                }
            }
        }
    }
    paths
}

/// Every `uvu` path `ir1 ⊗ ir2 → l_out ≤ max_l`, each into an output block of its own; returns
/// the paths and the output irreps.
fn uvu_paths(
    ir1: &[(usize, usize)],
    ir2: &[(usize, usize)],
    max_l: usize,
    path_weight: f64,
) -> (Vec<KernelPath>, Vec<(usize, usize)>) {
    let (mut paths, mut out) = (Vec::new(), Vec::new());
    for (a, &(m1, l1)) in ir1.iter().enumerate() {
        for (b, &(_, l2)) in ir2.iter().enumerate() {
            for lo in l1.abs_diff(l2)..=(l1 + l2).min(max_l) {
                paths.push(KernelPath {
                    mode: PathMode::Uvu,
                    i1: a,
                    i2: b,
                    i_out: out.len(),
                    path_weight,
                });
                out.push((m1, lo));
            }
        }
    }
    (paths, out)
}

fn random_plans() -> Vec<FusedTp> {
    let ir1: Vec<(usize, usize)> = vec![(3, 0), (2, 1), (2, 2)];
    let ir2: Vec<(usize, usize)> = vec![(2, 0), (1, 1), (2, 2)];
    let cg = cg_table();
    let out_uvw = vec![(2, 0), (3, 1), (1, 2)];
    let uvw = uvw_paths(&ir1, &ir2, &out_uvw, |c| 0.7 + 0.1 * c as f64);
    let (uvu, out_uvu) = uvu_paths(&ir1, &ir2, 2, 1.3);
    // Output multiplicities 8, 16, 32 and 64 take the register-blocked contraction.
    let wide1: Vec<(usize, usize)> = vec![(8, 0), (3, 1)];
    let wide_out: Vec<(usize, usize)> = vec![(8, 0), (16, 1), (32, 0), (64, 1)];
    let wide = uvw_paths(&wide1, &ir2, &wide_out, |_| 0.3);
    // e3nn's FullyConnectedTensorProduct shape (`mul2 = 1`, output multiplicities multiples of
    // 8): the hand-vectorized f32 contraction, every output degree up to 3 (2l+1 = 1, 3, 5, 7)
    // and channel counts that are 8, 16 and 16 + 8 wide.
    let fc1: Vec<(usize, usize)> = vec![(8, 0), (16, 1), (8, 2), (3, 3)];
    let fc2: Vec<(usize, usize)> = vec![(1, 0), (1, 1), (1, 2), (1, 3)];
    let fc_out: Vec<(usize, usize)> = vec![(8, 0), (24, 1), (16, 2), (8, 3)];
    let fc = uvw_paths(&fc1, &fc2, &fc_out, |_| 0.5);
    // Depthwise paths with `mul2 = 1` and 4, 8 and 12 channels: the vectorized f32 `uvu` path
    // (8-wide chunks and a 4-wide tail).
    let dw1: Vec<(usize, usize)> = vec![(8, 0), (4, 1), (12, 2)];
    let dw2: Vec<(usize, usize)> = vec![(1, 0), (1, 1), (1, 2)];
    let (dw, dw_out) = uvu_paths(&dw1, &dw2, 3, 0.9);
    vec![
        FusedTp::new(&dw1, &dw2, &dw_out, &dw, &cg).unwrap(),
        FusedTp::new(&ir1, &ir2, &out_uvw, &uvw, &cg).unwrap(),
        FusedTp::new(&ir1, &ir2, &out_uvu, &uvu, &cg).unwrap(),
        FusedTp::new(&wide1, &ir2, &wide_out, &wide, &cg).unwrap(),
        FusedTp::new(&fc1, &fc2, &fc_out, &fc, &cg).unwrap(),
    ]
}

/// The autodiff gradient of `x ↦ Σ f(x)·cot` at `x` (shape `shape`, f64) against central
/// differences, entry by entry, within `tol(fd)`.
fn assert_vjp_matches_central_differences(
    f: impl Fn(&Tensor) -> Tensor,
    x: &[f64],
    shape: (usize, usize),
    cot: &[f64],
    tol: impl Fn(f64) -> f64,
) {
    let dev = Device::Cpu;
    let loss = |x: &[f64]| -> f64 {
        let y = f(&Tensor::from_slice(x, shape, &dev).unwrap());
        to_vec(&y).iter().zip(cot).map(|(a, b)| a * b).sum()
    };
    let var = Var::from_slice(x, shape, &dev).unwrap();
    let y = f(&var);
    let ct = Tensor::from_slice(cot, y.shape(), &dev).unwrap();
    let backward = (y * ct).unwrap().sum_all().unwrap().backward().unwrap();
    let g = to_vec(backward.get(&var).unwrap());
    for i in 0..x.len() {
        let mut p = x.to_vec();
        p[i] += 1e-6;
        let lp = loss(&p);
        p[i] -= 2e-6;
        let fd = (lp - loss(&p)) / 2e-6;
        assert!((fd - g[i]).abs() < tol(fd), "entry {i}: {fd} vs {}", g[i]);
    }
}

fn randn(rng: &mut impl Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect()
}

fn random_edges(rng: &mut impl Rng, n_src: usize, n_dst: usize, n_edges: usize) -> EdgeIndex {
    let src = (0..n_edges)
        .map(|_| rng.random_range(0..n_src as u32))
        .collect();
    let dst = (0..n_edges)
        .map(|_| rng.random_range(0..n_dst as u32))
        .collect();
    EdgeIndex::from_parts(src, dst, n_src, n_dst).unwrap()
}

#[test]
fn fused_tp_on_graph_matches_reference_and_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let dev = Device::Cpu;
    let (n_src, n_dst, n_e) = (7, 5, 23); // node 6 may have no edges; several edges per dst
    let edges = random_edges(&mut rng, n_src, n_dst, n_e);
    for plan in random_plans() {
        let plan = Arc::new(plan);
        for shared in [true, false] {
            let x1 = randn(&mut rng, n_src * plan.dim1());
            let x2 = randn(&mut rng, n_e * plan.dim2());
            let nw = plan.weight_numel();
            let w = randn(&mut rng, if shared { nw } else { n_e * nw });
            let wshape = if shared { vec![nw] } else { vec![n_e, nw] };
            // f64 reference: sum of per-edge reference products.
            let mut want = vec![0.0; n_dst * plan.dim_out()];
            for e in 0..n_e {
                let (s, d) = (edges.src()[e] as usize, edges.dst()[e] as usize);
                let we = if shared {
                    &w[..]
                } else {
                    &w[e * nw..(e + 1) * nw]
                };
                plan.reference_f64(
                    &x1[s * plan.dim1()..(s + 1) * plan.dim1()],
                    &x2[e * plan.dim2()..(e + 1) * plan.dim2()],
                    we,
                    &mut want[d * plan.dim_out()..(d + 1) * plan.dim_out()],
                );
            }
            let f = |x1: &[f64], x2: &[f64], w: &[f64]| -> Tensor {
                fused_tensor_product(
                    &Tensor::from_slice(x1, (n_src, plan.dim1()), &dev).unwrap(),
                    &Tensor::from_slice(x2, (n_e, plan.dim2()), &dev).unwrap(),
                    &Tensor::from_slice(w, wshape.as_slice(), &dev).unwrap(),
                    &plan,
                    &edges,
                )
                .unwrap()
            };
            assert!(max_abs_diff(&to_vec(&f(&x1, &x2, &w)), &want) < 1e-12);
            // f32 forward agrees too.
            let f32out = fused_tensor_product(
                &Tensor::from_slice(&x1, (n_src, plan.dim1()), &dev)
                    .unwrap()
                    .to_dtype(DType::F32)
                    .unwrap(),
                &Tensor::from_slice(&x2, (n_e, plan.dim2()), &dev)
                    .unwrap()
                    .to_dtype(DType::F32)
                    .unwrap(),
                &Tensor::from_slice(&w, wshape.as_slice(), &dev)
                    .unwrap()
                    .to_dtype(DType::F32)
                    .unwrap(),
                &plan,
                &edges,
            )
            .unwrap();
            assert!(max_abs_diff(&to_vec(&f32out), &want) < 1e-4);
            // Gradients against central differences of L = Σ out · cot.
            let cot = randn(&mut rng, n_dst * plan.dim_out());
            let loss = |x1: &[f64], x2: &[f64], w: &[f64]| -> f64 {
                to_vec(&f(x1, x2, w))
                    .iter()
                    .zip(&cot)
                    .map(|(a, b)| a * b)
                    .sum()
            };
            let v1 = Var::from_slice(&x1, (n_src, plan.dim1()), &dev).unwrap();
            let v2 = Var::from_slice(&x2, (n_e, plan.dim2()), &dev).unwrap();
            let v3 = Var::from_slice(&w, wshape.as_slice(), &dev).unwrap();
            let out = fused_tensor_product(&v1, &v2, &v3, &plan, &edges).unwrap();
            let ct = Tensor::from_slice(&cot, out.shape(), &dev).unwrap();
            let grads = (out * &ct).unwrap().sum_all().unwrap().backward().unwrap();
            // The f32 backward (hand-vectorized where the path allows) agrees with the f64 one.
            let f32v = |x: &[f64], shape: &[usize]| {
                Var::from_tensor(
                    &Tensor::from_slice(x, shape, &dev)
                        .unwrap()
                        .to_dtype(DType::F32)
                        .unwrap(),
                )
                .unwrap()
            };
            let u1 = f32v(&x1, &[n_src, plan.dim1()]);
            let u2 = f32v(&x2, &[n_e, plan.dim2()]);
            let u3 = f32v(&w, &wshape);
            let out32 = fused_tensor_product(&u1, &u2, &u3, &plan, &edges).unwrap();
            let ct32 = ct.to_dtype(DType::F32).unwrap();
            let g32 = (out32 * ct32)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for (v64, v32) in [(&v1, &u1), (&v2, &u2), (&v3, &u3)] {
                let (a, b) = (
                    to_vec(grads.get(v64).unwrap()),
                    to_vec(g32.get(v32).unwrap()),
                );
                let scale = a.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                assert!(
                    max_abs_diff(&a, &b) < 1e-5 * scale,
                    "f32 gradient, shared={shared}"
                );
            }
            // With constant edge attributes (the score models' harmonics) the backward skips
            // their gradient: the other two come out bitwise the same, in f64 and in f32.
            for (x1v, x2c, wv, with_x2) in [
                (&v1, v2.as_tensor().detach(), &v3, &grads),
                (&u1, u2.as_tensor().detach(), &u3, &g32),
            ] {
                let out = fused_tensor_product(x1v, &x2c, wv, &plan, &edges).unwrap();
                let ct = ct.to_dtype(out.dtype()).unwrap();
                let g = (out * ct).unwrap().sum_all().unwrap().backward().unwrap();
                assert!(g.get(&x2c).is_none(), "constant attributes got a gradient");
                for v in [x1v, wv] {
                    assert_eq!(
                        to_vec(g.get(v).unwrap()),
                        to_vec(with_x2.get(v).unwrap()),
                        "shared={shared}: gradient changed without the attributes' one"
                    );
                }
            }
            let h = 1e-6;
            for which in 0..3 {
                let g = to_vec(grads.get([&v1, &v2, &v3][which]).unwrap());
                let base = [&x1, &x2, &w][which];
                for idx in (0..base.len()).step_by((base.len() / 60).max(1)) {
                    let mut p = [x1.clone(), x2.clone(), w.clone()];
                    p[which][idx] += h;
                    let lp = loss(&p[0], &p[1], &p[2]);
                    p[which][idx] -= 2.0 * h;
                    let lm = loss(&p[0], &p[1], &p[2]);
                    let fd = (lp - lm) / (2.0 * h);
                    assert!(
                        (fd - g[idx]).abs() < 1e-6 * (1.0 + fd.abs()),
                        "shared={shared} arg {which} idx {idx}: fd {fd} vs {}",
                        g[idx]
                    );
                }
            }
        }
    }
}

#[test]
fn edge_harmonics_match_fixture_and_gradient() {
    let sh = fixture("sh.json");
    let dev = Device::Cpu;
    let vecs = flat(&sh["random"]["vectors"]);
    let n = vecs.len() / 3;
    let want: Vec<f64> = flat(&sh["random"]["component"])
        .chunks(25)
        .flat_map(|r| r[..16].to_vec())
        .collect();
    // Scale the inputs: normalization must remove the length.
    let scaled: Vec<f64> = vecs
        .iter()
        .enumerate()
        .map(|(i, v)| v * (0.5 + (i / 3) as f64 * 0.1))
        .collect();
    let t = Tensor::from_slice(&scaled, (n, 3), &dev).unwrap();
    let got = to_vec(&edge_spherical_harmonics(&t, 3).unwrap());
    assert!(max_abs_diff(&got, &want) < 1e-12);
    let got32 = to_vec(&edge_spherical_harmonics(&t.to_dtype(DType::F32).unwrap(), 3).unwrap());
    assert!(max_abs_diff(&got32, &want) < 1e-5);
    // lmax 2 is a prefix; the f64 helper agrees.
    let got2 = to_vec(&edge_spherical_harmonics(&t, 2).unwrap());
    let mut one = [0.0; 9];
    spherical_harmonics_f64([scaled[0], scaled[1], scaled[2]], 2, &mut one);
    assert!(max_abs_diff(&got2[..9], &one) < 1e-14);
    assert!(max_abs_diff(&got2[..9], &want[..9]) < 1e-12);
    // Zero vector: Y0 = 1, the rest 0, zero gradient, no NaN.
    let z = Var::from_slice(&[0.0f64, 0.0, 0.0], (1, 3), &dev).unwrap();
    let y = edge_spherical_harmonics(&z, 3).unwrap();
    let yv = to_vec(&y);
    assert_eq!(yv[0], 1.0);
    assert!(yv[1..].iter().all(|&v| v == 0.0));
    let g = y.sum_all().unwrap().backward().unwrap();
    assert!(to_vec(g.get(&z).unwrap()).iter().all(|&v| v == 0.0));
    // Blocks of 8 rows with a partial last block, zero vectors inside and at the end of a
    // block, a NaN row: f32 (vectorized where the CPU allows) against f64, values and gradients.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let m = 37;
    let mut v: Vec<f64> = randn(&mut rng, m * 3);
    for r in [9, 15, 36] {
        v[3 * r..3 * r + 3].fill(0.0);
    }
    v[3 * 20 + 1] = f64::NAN;
    for lmax in 0..=3usize {
        let d = (lmax + 1) * (lmax + 1);
        let cot = randn(&mut rng, m * d);
        let (mut vals, mut grads) = (Vec::new(), Vec::new());
        for dt in [DType::F64, DType::F32] {
            let x = Var::from_tensor(
                &Tensor::from_slice(&v, (m, 3), &dev)
                    .unwrap()
                    .to_dtype(dt)
                    .unwrap(),
            )
            .unwrap();
            let y = edge_spherical_harmonics(&x, lmax).unwrap();
            let c = Tensor::from_slice(&cot, (m, d), &dev)
                .unwrap()
                .to_dtype(dt)
                .unwrap();
            let g = (&y * &c).unwrap().sum_all().unwrap().backward().unwrap();
            vals.push(to_vec(&y));
            grads.push(to_vec(g.get(&x).unwrap()));
        }
        for (a, b) in [(&vals[0], &vals[1]), (&grads[0], &grads[1])] {
            assert_eq!(a.len(), b.len());
            for (i, (p, q)) in a.iter().zip(b).enumerate() {
                assert_eq!(p.is_nan(), q.is_nan(), "lmax {lmax} element {i}");
                if !p.is_nan() {
                    let tol = 1e-5 * (1.0 + p.abs());
                    assert!((p - q).abs() <= tol, "lmax {lmax} element {i}: {p} vs {q}");
                }
            }
        }
        // The NaN input is not hidden: its harmonics above l = 0 and its gradient are NaN.
        if lmax > 0 {
            assert!(vals[1][20 * d + 1..21 * d].iter().all(|y| y.is_nan()));
            assert!(grads[1][60..63].iter().all(|g| g.is_nan()));
        }
        for r in [9, 15, 36] {
            assert_eq!(vals[1][r * d], 1.0);
            assert!(vals[1][r * d + 1..(r + 1) * d].iter().all(|&y| y == 0.0));
            assert!(grads[1][3 * r..3 * r + 3].iter().all(|&g| g == 0.0));
        }
    }
    // Gradient vs central differences, for every lmax.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let m = 12;
    for lmax in 0..=3usize {
        let d = (lmax + 1) * (lmax + 1);
        let v: Vec<f64> = randn(&mut rng, m * 3);
        let cot = randn(&mut rng, m * d);
        let f = |x: &Tensor| edge_spherical_harmonics(x, lmax).unwrap();
        assert_vjp_matches_central_differences(f, &v, (m, 3), &cot, |fd| 1e-6 * (1.0 + fd.abs()));
    }
}

#[test]
fn segment_softmax_matches_brute_force_and_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let dev = Device::Cpu;
    let (n_dst, n_e, h) = (6, 30, 3);
    let edges = random_edges(&mut rng, 4, n_dst, n_e);
    let z: Vec<f64> = randn(&mut rng, n_e * h).iter().map(|v| 30.0 * v).collect();
    let zt = Tensor::from_slice(&z, (n_e, h), &dev).unwrap();
    let a = to_vec(&segment_softmax(&zt, &edges).unwrap());
    for d in 0..n_dst as u32 {
        for k in 0..h {
            let es: Vec<usize> = (0..n_e).filter(|&e| edges.dst()[e] == d).collect();
            let m = es
                .iter()
                .map(|&e| z[e * h + k])
                .fold(f64::NEG_INFINITY, f64::max);
            let s: f64 = es.iter().map(|&e| (z[e * h + k] - m).exp()).sum();
            for &e in &es {
                assert!((a[e * h + k] - (z[e * h + k] - m).exp() / s).abs() < 1e-14);
            }
        }
    }
    // f32 with large logits stays finite.
    let a32 = to_vec(
        &segment_softmax(&(zt.to_dtype(DType::F32).unwrap() * 100.0).unwrap(), &edges).unwrap(),
    );
    assert!(a32.iter().all(|v| v.is_finite()));
    // All −∞ in a segment gives zeros, not NaN.
    let one = EdgeIndex::from_parts(vec![0, 0], vec![0, 0], 1, 1).unwrap();
    let ninf = Tensor::from_slice(&[f64::NEG_INFINITY, f64::NEG_INFINITY], 2, &dev).unwrap();
    assert_eq!(
        to_vec(&segment_softmax(&ninf, &one).unwrap()),
        vec![0.0, 0.0]
    );
    // Gradient.
    let z: Vec<f64> = randn(&mut rng, n_e * h);
    let cot = randn(&mut rng, n_e * h);
    let f = |x: &Tensor| segment_softmax(x, &edges).unwrap();
    assert_vjp_matches_central_differences(f, &z, (n_e, h), &cot, |_| 1e-7);
}

#[test]
fn kernels_reject_bad_shapes() {
    let dev = Device::Cpu;
    let plan = Arc::new(random_plans().remove(0));
    let edges = EdgeIndex::identity(2);
    let x1 = Tensor::zeros((2, plan.dim1() + 1), DType::F32, &dev).unwrap();
    let x2 = Tensor::zeros((2, plan.dim2()), DType::F32, &dev).unwrap();
    let w = Tensor::zeros(plan.weight_numel(), DType::F32, &dev).unwrap();
    let err = fused_tensor_product(&x1, &x2, &w, &plan, &edges).unwrap_err();
    assert!(err.to_string().contains("x1"), "{err}");
    let v = Tensor::zeros((3, 2), DType::F32, &dev).unwrap();
    assert!(edge_spherical_harmonics(&v, 2).is_err());
    assert!(
        edge_spherical_harmonics(&Tensor::zeros((3, 3), DType::F32, &dev).unwrap(), 4).is_err()
    );
    assert!(segment_softmax(&Tensor::zeros(5, DType::F32, &dev).unwrap(), &edges).is_err());
    assert!(EdgeIndex::from_parts(vec![0], vec![3], 1, 2).is_err());
}

#[test]
fn fused_tp_matches_the_f64_plan_reference_of_crate_tp() {
    use edf_equivariant::irreps::Irreps;
    use edf_equivariant::tp::{TensorProductPlan, TpNormalization, Weights};
    let ir = |s: &str| -> Irreps { s.parse().unwrap() };
    let (a, b) = (ir("3x0e+2x1o+2x2e+1x1e"), ir("1x0e+1x1o+2x2e"));
    let plans = [
        TensorProductPlan::fully_connected(
            &a,
            &b,
            &ir("2x0e+3x1o+2x2e+1x1e"),
            TpNormalization::default(),
        ),
        TensorProductPlan::depthwise(&a, &b, |_| true, TpNormalization::default()),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let dev = Device::Cpu;
    let (n_src, n_dst, n_e) = (6, 4, 17);
    let edges = random_edges(&mut rng, n_src, n_dst, n_e);
    for plan in &plans {
        let fused = Arc::new(FusedTp::from_plan(plan).unwrap());
        let (d1, d2, dout, nw) = (
            a.dim(),
            b.dim(),
            plan.irreps_out().dim(),
            plan.weight_numel(),
        );
        assert_eq!(fused.weight_numel(), nw);
        let x1 = randn(&mut rng, n_src * d1);
        let x2 = randn(&mut rng, n_e * d2);
        let w = randn(&mut rng, n_e * nw);
        let g = randn(&mut rng, n_dst * dout);
        // Reference: gather per edge, the plan's f64 forward/backward, scatter.
        let xg: Vec<f64> = (0..n_e)
            .flat_map(|e| x1[edges.src()[e] as usize * d1..][..d1].to_vec())
            .collect();
        let mut per_edge = vec![0.0; n_e * dout];
        plan.forward(&xg, &x2, Weights::PerSample(&w), &mut per_edge)
            .unwrap();
        let mut want = vec![0.0; n_dst * dout];
        let mut ge = vec![0.0; n_e * dout];
        for e in 0..n_e {
            let d = edges.dst()[e] as usize;
            for c in 0..dout {
                want[d * dout + c] += per_edge[e * dout + c];
                ge[e * dout + c] = g[d * dout + c];
            }
        }
        let (mut gx, mut g2, mut gw) = (
            vec![0.0; n_e * d1],
            vec![0.0; n_e * d2],
            vec![0.0; n_e * nw],
        );
        plan.backward(
            &xg,
            &x2,
            Weights::PerSample(&w),
            &ge,
            &mut gx,
            &mut g2,
            &mut gw,
        )
        .unwrap();
        let mut g1 = vec![0.0; n_src * d1];
        for e in 0..n_e {
            let s = edges.src()[e] as usize;
            for c in 0..d1 {
                g1[s * d1 + c] += gx[e * d1 + c];
            }
        }
        let v1 = Var::from_slice(&x1, (n_src, d1), &dev).unwrap();
        let v2 = Var::from_slice(&x2, (n_e, d2), &dev).unwrap();
        let v3 = Var::from_slice(&w, (n_e, nw), &dev).unwrap();
        let out = fused_tensor_product(&v1, &v2, &v3, &fused, &edges).unwrap();
        assert!(max_abs_diff(&to_vec(&out), &want) < 1e-12);
        let gt = Tensor::from_slice(&g, (n_dst, dout), &dev).unwrap();
        let grads = (out * gt).unwrap().sum_all().unwrap().backward().unwrap();
        assert!(max_abs_diff(&to_vec(grads.get(&v1).unwrap()), &g1) < 1e-12);
        assert!(max_abs_diff(&to_vec(grads.get(&v2).unwrap()), &g2) < 1e-12);
        assert!(max_abs_diff(&to_vec(grads.get(&v3).unwrap()), &gw) < 1e-12);
    }
}
