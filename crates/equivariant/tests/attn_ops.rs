//! The fused attention glue (`kernels::attn`) against the same maps composed from candle ops in
//! f64 (values and every gradient), central differences of the fused backward, and the f32
//! kernels against the f64 ones.

#![cfg(feature = "nn")]

use candle_core::{DType, Device, Tensor, Var};
use edf_equivariant::nn::kernels::EdgeIndex;
use edf_equivariant::nn::kernels::attn::{
    alpha_logits, gather_add, head_aggregate, head_select, head_sums,
};
use edf_equivariant::nn::smooth_leaky_relu;
use edf_equivariant::pointcloud::Edges;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

const DEV: Device = Device::Cpu;

fn randn(rng: &mut impl Rng, shape: &[usize]) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect();
    Tensor::from_vec(v, shape, &DEV).unwrap()
}

fn to_vec(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

/// A random graph with repeated sources and destinations and a destination without edges.
fn graph(rng: &mut impl Rng, n_src: usize, n_dst: usize, e: usize) -> EdgeIndex {
    let src = (0..e).map(|_| rng.random_range(0..n_src) as u32).collect();
    let dst = (0..e)
        .map(|_| rng.random_range(0..n_dst - 1) as u32)
        .collect();
    EdgeIndex::new(&Edges { src, dst }, n_src, n_dst).unwrap()
}

/// Checks `fused` against `composed` (f64 values and gradients of `Σ y·r` to 1e-12), central
/// differences of the fused gradients on a few entries, and the fused op in f32 against f64.
fn check(
    what: &str,
    inputs: &[Tensor],
    fused: &dyn Fn(&[Tensor]) -> Tensor,
    composed: &dyn Fn(&[Tensor]) -> Tensor,
    rng: &mut impl Rng,
) {
    let vars: Vec<Var> = inputs
        .iter()
        .map(|t| Var::from_tensor(t).unwrap())
        .collect();
    let ts = |vs: &[Var]| -> Vec<Tensor> { vs.iter().map(|v| v.as_tensor().clone()).collect() };
    let yf = fused(&ts(&vars));
    let yc = composed(&ts(&vars));
    assert_eq!(yf.dims(), yc.dims(), "{what}: shapes");
    let r = randn(rng, yf.dims());
    let close = |a: &[f64], b: &[f64], tol: f64, msg: &str| {
        assert_eq!(a.len(), b.len(), "{msg}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * (1.0 + y.abs()),
                "{msg}[{i}]: {x} vs {y}"
            );
        }
    };
    close(
        &to_vec(&yf),
        &to_vec(&yc),
        1e-12,
        &format!("{what} forward"),
    );
    let loss = |f: &dyn Fn(&[Tensor]) -> Tensor, vs: &[Var]| -> Tensor {
        (f(&ts(vs)) * &r).unwrap().sum_all().unwrap()
    };
    let gf = loss(fused, &vars).backward().unwrap();
    let gc = loss(composed, &vars).backward().unwrap();
    for (n, v) in vars.iter().enumerate() {
        let a = to_vec(gf.get(v.as_tensor()).expect("fused gradient"));
        let b = to_vec(gc.get(v.as_tensor()).expect("composed gradient"));
        close(&a, &b, 1e-12, &format!("{what} d/dinput{n}"));
        let base = to_vec(v.as_tensor());
        for k in [0, base.len() / 3, base.len() / 2, base.len() - 1] {
            let h = 1e-6;
            let at = |delta: f64| -> f64 {
                let mut p = base.clone();
                p[k] += delta;
                v.set(&Tensor::from_vec(p, v.shape(), &DEV).unwrap())
                    .unwrap();
                loss(fused, &vars).to_scalar::<f64>().unwrap()
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            v.set(&Tensor::from_vec(base.clone(), v.shape(), &DEV).unwrap())
                .unwrap();
            assert!(
                (fd - a[k]).abs() <= 1e-7 * (1.0 + fd.abs()),
                "{what} d/dinput{n}[{k}]: analytic {} vs central {fd}",
                a[k]
            );
        }
    }
    // f32 against f64.
    let vars32: Vec<Var> = inputs
        .iter()
        .map(|t| Var::from_tensor(&t.to_dtype(DType::F32).unwrap()).unwrap())
        .collect();
    let r32 = r.to_dtype(DType::F32).unwrap();
    let y32 = fused(&ts(&vars32));
    close(
        &to_vec(&y32),
        &to_vec(&yf),
        1e-5,
        &format!("{what} f32 forward"),
    );
    let g32 = (y32 * &r32).unwrap().sum_all().unwrap().backward().unwrap();
    for (n, (v32, v64)) in vars32.iter().zip(&vars).enumerate() {
        let a = to_vec(g32.get(v32.as_tensor()).unwrap());
        let b = to_vec(gf.get(v64.as_tensor()).unwrap());
        close(&a, &b, 1e-5, &format!("{what} f32 d/dinput{n}"));
    }
}

#[test]
fn gather_add_matches_composed_ops() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for (ns, nd, e, d) in [(9, 6, 40, 7), (3, 3, 1, 30), (50, 20, 300, 11)] {
        let idx = graph(&mut rng, ns, nd, e);
        let a = randn(&mut rng, &[ns, d]);
        let b = randn(&mut rng, &[nd, d]);
        let i2 = idx.clone();
        let i3 = idx.clone();
        check(
            &format!("gather_add {ns}→{nd}, {e} edges, {d} columns"),
            &[a, b],
            &move |t| gather_add(&t[0], &t[1], &i2).unwrap(),
            &move |t| {
                let s = Tensor::from_slice(i3.src(), i3.n_edges(), &DEV).unwrap();
                let dd = Tensor::from_slice(i3.dst(), i3.n_edges(), &DEV).unwrap();
                (t[0].index_select(&s, 0).unwrap() + t[1].index_select(&dd, 0).unwrap()).unwrap()
            },
            &mut rng,
        );
    }
}

#[test]
fn alpha_logits_match_composed_ops() {
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    for (e, h, k) in [(37, 2, 4), (5, 1, 3), (600, 4, 8)] {
        let x = (randn(&mut rng, &[e, h * k]) * 3.0).unwrap();
        let w = randn(&mut rng, &[1, h, k]);
        check(
            &format!("alpha_logits {e} edges, {h} heads × {k}"),
            &[x, w],
            &move |t| alpha_logits(&t[0], &t[1], h, 0.2).unwrap(),
            &move |t| {
                let la = t[0].reshape((e, h, k)).unwrap();
                smooth_leaky_relu(&la, 0.2)
                    .unwrap()
                    .broadcast_mul(&t[1])
                    .unwrap()
                    .sum(2)
                    .unwrap()
            },
            &mut rng,
        );
    }
}

#[test]
fn head_aggregate_matches_composed_ops() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    for (ns, nd, e, heads) in [
        (9, 6, 40, vec![0u32, 0, 1, 1, 0, 1, 1]),
        (4, 2, 1, vec![0; 5]),
    ] {
        let h = *heads.iter().max().unwrap() as usize + 1;
        let d = heads.len();
        let idx = graph(&mut rng, ns, nd, e);
        let v = randn(&mut rng, &[e, d]);
        let a = randn(&mut rng, &[e, h]);
        let hc = Arc::new(heads.clone());
        let hcol = Tensor::from_vec(heads.clone(), d, &DEV).unwrap();
        let i2 = idx.clone();
        let i3 = idx.clone();
        check(
            &format!("head_aggregate {e} edges, {d} columns, {h} heads"),
            &[v, a],
            &move |t| head_aggregate(&t[0], &t[1], &hc, &i2).unwrap(),
            &move |t| {
                let cols = t[1].index_select(&hcol, 1).unwrap();
                let w = (&t[0] * cols).unwrap();
                let dst = Tensor::from_slice(i3.dst(), i3.n_edges(), &DEV).unwrap();
                Tensor::zeros((i3.n_dst(), d), w.dtype(), &DEV)
                    .unwrap()
                    .index_add(&dst, &w, 0)
                    .unwrap()
            },
            &mut rng,
        );
    }
}

#[test]
fn head_sums_match_composed_ops() {
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    for (ns, nd, e, d, h) in [(9, 6, 40, 7, 2), (4, 2, 1, 3, 1), (30, 12, 200, 5, 4)] {
        let idx = graph(&mut rng, ns, nd, e);
        let u = randn(&mut rng, &[e, d]);
        let a = randn(&mut rng, &[e, h]);
        let i2 = idx.clone();
        let i3 = idx.clone();
        check(
            &format!("head_sums {e} edges, {d} columns, {h} heads"),
            &[u, a],
            &move |t| head_sums(&t[0], &t[1], &i2).unwrap(),
            &move |t| {
                let dst = Tensor::from_slice(i3.dst(), i3.n_edges(), &DEV).unwrap();
                let per_head: Vec<Tensor> = (0..h)
                    .map(|k| {
                        let w = t[0].broadcast_mul(&t[1].narrow(1, k, 1).unwrap()).unwrap();
                        Tensor::zeros((i3.n_dst(), d), w.dtype(), &DEV)
                            .unwrap()
                            .index_add(&dst, &w, 0)
                            .unwrap()
                    })
                    .collect();
                Tensor::stack(&per_head, 1)
                    .unwrap()
                    .reshape((i3.n_dst() * h, d))
                    .unwrap()
            },
            &mut rng,
        );
    }
}

#[test]
fn head_select_matches_composed_ops() {
    let mut rng = ChaCha8Rng::seed_from_u64(25);
    for (n, heads) in [
        (5usize, vec![0u32, 0, 1, 1, 0, 1, 1]),
        (3, vec![0; 4]),
        (4, vec![2, 0, 1]),
    ] {
        let h = *heads.iter().max().unwrap() as usize + 1;
        let d = heads.len();
        let y = randn(&mut rng, &[n * h, d]);
        let hc = Arc::new(heads.clone());
        check(
            &format!("head_select {n} rows, {d} columns, {h} heads"),
            &[y],
            &move |t| head_select(&t[0], &hc, h).unwrap(),
            &move |t| {
                let y3 = t[0].reshape((n, h, d)).unwrap();
                let cols: Vec<Tensor> = heads
                    .iter()
                    .enumerate()
                    .map(|(c, &k)| {
                        y3.narrow(1, k as usize, 1)
                            .unwrap()
                            .narrow(2, c, 1)
                            .unwrap()
                            .reshape((n, 1))
                            .unwrap()
                    })
                    .collect();
                Tensor::cat(&cols, 1).unwrap()
            },
            &mut rng,
        );
    }
}
