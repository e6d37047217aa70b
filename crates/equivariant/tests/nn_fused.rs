//! The fused layer kernels against the same layers composed from candle ops: forward values and
//! gradients (input and every parameter) in f64, and central differences of the fused backward.

#![cfg(feature = "nn")]

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use edf_equivariant::irreps::Irreps;
use edf_equivariant::nn::{
    EquivariantLayerNorm, EquivariantLinear, Gate, GaussianRadialBasis, RadialBasisConfig,
    RadialMlp,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DEV: Device = Device::Cpu;

fn randn(rng: &mut impl Rng, shape: (usize, usize)) -> Tensor {
    let v: Vec<f64> = (0..shape.0 * shape.1)
        .map(|_| rng.random::<f64>() * 2.0 - 1.0)
        .collect();
    Tensor::from_vec(v, shape, &DEV).unwrap()
}

fn to_vec(t: &Tensor) -> Vec<f64> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

/// Randomizes every variable of `vm` (biases start at 0, which would hide bias bugs).
fn randomize(vm: &VarMap, rng: &mut impl Rng) {
    let data = vm.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let v = &data[name];
        let n = v.elem_count();
        let vals: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect();
        v.set(&Tensor::from_vec(vals, v.shape(), &DEV).unwrap())
            .unwrap();
    }
}

/// Sets every variable of `dst` (an f32 copy of the same layer) to `src`'s value.
fn copy_as_f32(src: &VarMap, dst: &VarMap) {
    let src = src.data().lock().unwrap();
    let dst = dst.data().lock().unwrap();
    for (k, v) in src.iter() {
        dst[k]
            .set(&v.as_tensor().to_dtype(DType::F32).unwrap())
            .unwrap();
    }
}

fn sorted_vars(vm: &VarMap) -> Vec<(String, Var)> {
    let data = vm.data().lock().unwrap();
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn fused_linear_matches_composed_ops_and_central_differences() {
    let cases = [
        ("4x0e+3x1o+2x0e+2x2e", "3x0e+2x1o+1x1e+2x0e+1x2e", true),
        ("4x0e+3x1o+2x0e+2x2e", "3x0e+2x1o+1x1e+2x0e+1x2e", false),
        ("2x1o+3x0e", "5x0e+2x1o+4x1o", true),
        ("1x2e", "3x0e", true),
        // Scalar outputs of a multiplicity without a compile-time kernel (the scratch-buffer
        // path), alone and beside a smaller vector path.
        ("6x0e", "5x0e", true),
        ("3x0e+1x1o", "7x0e+2x1o", false),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (si, so, bias) in cases {
        let (irreps_in, irreps_out): (Irreps, Irreps) = (si.parse().unwrap(), so.parse().unwrap());
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F64, &DEV);
        let lin = EquivariantLinear::new(&irreps_in, &irreps_out, bias, vb).unwrap();
        randomize(&vm, &mut rng);
        let vars = sorted_vars(&vm);
        let x = Var::from_tensor(&randn(&mut rng, (7, irreps_in.dim()))).unwrap();
        let r = randn(&mut rng, (7, irreps_out.dim()));
        let loss = |fused: bool| -> Tensor {
            let y = if fused {
                lin.forward(x.as_tensor()).unwrap()
            } else {
                lin.forward_composed(x.as_tensor()).unwrap()
            };
            (y * &r).unwrap().sum_all().unwrap()
        };
        let what = format!("{si} -> {so} (bias {bias})");
        let yf = lin.forward(x.as_tensor()).unwrap();
        let yc = lin.forward_composed(x.as_tensor()).unwrap();
        assert_eq!(yf.dims(), yc.dims());
        assert_close(
            &to_vec(&yf),
            &to_vec(&yc),
            1e-12,
            &format!("{what} forward"),
        );
        let gf = loss(true).backward().unwrap();
        let gc = loss(false).backward().unwrap();
        let mut tensors: Vec<(String, Tensor)> = vec![("x".into(), x.as_tensor().clone())];
        tensors.extend(vars.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())));
        assert!(vars.iter().any(|(k, _)| k == "weight"));
        assert_eq!(vars.iter().any(|(k, _)| k == "bias"), bias);
        for (name, t) in &tensors {
            let a = to_vec(gf.get(t).expect("fused gradient"));
            // The composed map has no gradient for a tensor it does not use (no paths): zero.
            let b = gc.get(t).map_or_else(|| vec![0.0; a.len()], to_vec);
            assert_close(&a, &b, 1e-12, &format!("{what} d/d{name}"));
        }
        // Central differences of the fused op on a few entries of every tensor.
        let all: Vec<(String, Var)> = std::iter::once(("x".to_string(), x.clone()))
            .chain(vars.iter().cloned())
            .collect();
        for (name, v) in &all {
            let g = to_vec(gf.get(v.as_tensor()).unwrap());
            let base = to_vec(v.as_tensor());
            if base.is_empty() {
                continue;
            }
            for k in [0, base.len() / 2, base.len() - 1] {
                let h = 1e-6;
                let at = |delta: f64| -> f64 {
                    let mut p = base.clone();
                    p[k] += delta;
                    v.set(&Tensor::from_vec(p, v.shape(), &DEV).unwrap())
                        .unwrap();
                    loss(true).to_scalar::<f64>().unwrap()
                };
                let fd = (at(h) - at(-h)) / (2.0 * h);
                v.set(&Tensor::from_vec(base.clone(), v.shape(), &DEV).unwrap())
                    .unwrap();
                assert!(
                    (fd - g[k]).abs() <= 1e-7 * (1.0 + fd.abs()),
                    "{what} d/d{name}[{k}]: analytic {} vs central {fd}",
                    g[k]
                );
            }
        }
    }
}

/// The f32 kernel (the AVX2 build where available) against the f64 map: forward and the input
/// and weight gradients, on row counts that leave partial row chunks.
#[test]
fn fused_linear_rows_together_equal_rows_alone_bitwise() {
    // Output multiplicities 2 … 32 (the fixed-width paths, four rows or two at a time) and 5
    // (the generic path); 11 rows = two blocks of four and three rows alone. In f32 and f64 the
    // forward and the input gradient (the transposed plan's forward) of all rows at once are
    // bitwise those of each row on its own.
    let irreps_in: Irreps = "6x0e+3x1e+2x2e".parse().unwrap();
    let irreps_out: Irreps = "2x0e+4x1e+8x0e+12x2e+16x0e+24x1e+28x0e+32x0e+5x1e"
        .parse()
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for dtype in [DType::F64, DType::F32] {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F64, &DEV);
        let lin64 = EquivariantLinear::new(&irreps_in, &irreps_out, true, vb).unwrap();
        randomize(&vm, &mut rng);
        let vm32 = VarMap::new();
        let lin = if dtype == DType::F32 {
            let vb = VarBuilder::from_varmap(&vm32, DType::F32, &DEV);
            let l = EquivariantLinear::new(&irreps_in, &irreps_out, true, vb).unwrap();
            copy_as_f32(&vm, &vm32);
            l
        } else {
            lin64
        };
        // f32 values widen to f64 exactly, so comparing them as f64 is still bitwise.
        let exact = |t: &Tensor| to_vec(&t.to_dtype(DType::F64).unwrap());
        let rows = 11;
        let x = randn(&mut rng, (rows, irreps_in.dim()))
            .to_dtype(dtype)
            .unwrap();
        let xv = Var::from_tensor(&x).unwrap();
        let g = randn(&mut rng, (rows, irreps_out.dim()))
            .to_dtype(dtype)
            .unwrap();
        let y = lin.forward(xv.as_tensor()).unwrap();
        let gx = (&y * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let (y, gx) = (exact(&y), exact(gx.get(xv.as_tensor()).unwrap()));
        let (dout, din) = (irreps_out.dim(), irreps_in.dim());
        for r in 0..rows {
            let xr = Var::from_tensor(&x.narrow(0, r, 1).unwrap()).unwrap();
            let yr = lin.forward(xr.as_tensor()).unwrap();
            let gr = (&yr * g.narrow(0, r, 1).unwrap())
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            assert_eq!(
                exact(&yr),
                y[r * dout..(r + 1) * dout],
                "{dtype:?} row {r}: forward"
            );
            assert_eq!(
                exact(gr.get(xr.as_tensor()).unwrap()),
                gx[r * din..(r + 1) * din],
                "{dtype:?} row {r}: input gradient"
            );
        }
    }
}

#[test]
fn fused_linear_f32_matches_f64() {
    let cases = [
        ("16x0e+8x1e+4x2e", "16x0e+8x1e+4x2e", true),
        ("8x0e+16x1o+3x2e", "24x0e+8x1o+5x2e", false),
        ("32x0e+8x1e", "16x0e+16x1e", true),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for (si, so, bias) in cases {
        let (irreps_in, irreps_out): (Irreps, Irreps) = (si.parse().unwrap(), so.parse().unwrap());
        let vm = VarMap::new();
        let lin = EquivariantLinear::new(
            &irreps_in,
            &irreps_out,
            bias,
            VarBuilder::from_varmap(&vm, DType::F64, &DEV),
        )
        .unwrap();
        randomize(&vm, &mut rng);
        let vm32 = VarMap::new();
        let lin32 = EquivariantLinear::new(
            &irreps_in,
            &irreps_out,
            bias,
            VarBuilder::from_varmap(&vm32, DType::F32, &DEV),
        )
        .unwrap();
        copy_as_f32(&vm, &vm32);
        for rows in [1, 5, 7, 37] {
            let what = format!("{si} -> {so} (bias {bias}), {rows} rows");
            let x = Var::from_tensor(&randn(&mut rng, (rows, irreps_in.dim()))).unwrap();
            let r = randn(&mut rng, (rows, irreps_out.dim()));
            let y = lin.forward(x.as_tensor()).unwrap();
            let x32 = Var::from_tensor(&x.as_tensor().to_dtype(DType::F32).unwrap()).unwrap();
            let y32 = lin32.forward(x32.as_tensor()).unwrap();
            let up = |t: &Tensor| to_vec(&t.to_dtype(DType::F64).unwrap());
            assert_close(&up(&y32), &to_vec(&y), 1e-5, &format!("{what} forward"));
            let g = (y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let g32 = (y32 * r.to_dtype(DType::F32).unwrap())
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let a = up(g32.get(x32.as_tensor()).unwrap());
            let b = to_vec(g.get(x.as_tensor()).unwrap());
            assert_close(&a, &b, 1e-5, &format!("{what} d/dx"));
            for ((name, v32), (_, v64)) in sorted_vars(&vm32).iter().zip(&sorted_vars(&vm)) {
                let a = up(g32.get(v32.as_tensor()).unwrap());
                let b = to_vec(g.get(v64.as_tensor()).unwrap());
                let scale = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
                for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                    assert!(
                        (p - q).abs() <= 1e-5 * scale,
                        "{what} d/d{name}[{i}]: {p} vs {q}"
                    );
                }
            }
        }
    }
}

#[test]
fn fused_gate_matches_composed_ops_and_central_differences() {
    let cases = [
        ("3x0e", "2x0e+1x0o", "1x1o+1x2e+1x1e"),
        ("0x0e", "3x0e", "2x1o+1x2e"),
        ("4x0e", "", ""),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for (ss, sg, sz) in cases {
        let p = |s: &str| -> Irreps { s.parse().unwrap() };
        let gate = Gate::new(&p(ss), &p(sg), &p(sz)).unwrap();
        let (din, dout) = (gate.irreps_in().dim(), gate.irreps_out().dim());
        let what = format!("Gate({ss}; {sg}; {sz})");
        let x = Var::from_tensor(&(randn(&mut rng, (6, din)) * 3.0).unwrap()).unwrap();
        let r = randn(&mut rng, (6, dout));
        let loss = |fused: bool| -> Tensor {
            let y = if fused {
                gate.forward(x.as_tensor()).unwrap()
            } else {
                gate.forward_composed(x.as_tensor()).unwrap()
            };
            (y * &r).unwrap().sum_all().unwrap()
        };
        let yf = gate.forward(x.as_tensor()).unwrap();
        let yc = gate.forward_composed(x.as_tensor()).unwrap();
        assert_eq!(yf.dims(), yc.dims());
        assert_close(
            &to_vec(&yf),
            &to_vec(&yc),
            1e-12,
            &format!("{what} forward"),
        );
        let gf = to_vec(loss(true).backward().unwrap().get(&x).unwrap());
        let gc = to_vec(loss(false).backward().unwrap().get(&x).unwrap());
        assert_close(&gf, &gc, 1e-12, &format!("{what} d/dx"));
        let base = to_vec(x.as_tensor());
        for k in 0..base.len() {
            let h = 1e-6;
            let at = |delta: f64| -> f64 {
                let mut v = base.clone();
                v[k] += delta;
                x.set(&Tensor::from_vec(v, (6, din), &DEV).unwrap())
                    .unwrap();
                loss(true).to_scalar::<f64>().unwrap()
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            x.set(&Tensor::from_vec(base.clone(), (6, din), &DEV).unwrap())
                .unwrap();
            assert!(
                (fd - gf[k]).abs() <= 1e-7 * (1.0 + fd.abs()),
                "{what} d/dx[{k}]: analytic {} vs central {fd}",
                gf[k]
            );
        }
    }
}

#[test]
fn fused_layer_norm_matches_composed_ops_and_central_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for s in ["3x0e+2x1o+1x0o+2x2e+2x0e", "2x1o+1x2e"] {
        let irreps: Irreps = s.parse().unwrap();
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F64, &DEV);
        let norm = EquivariantLayerNorm::new(&irreps, vb).unwrap();
        randomize(&vm, &mut rng);
        let vars = sorted_vars(&vm);
        let dim = irreps.dim();
        let x = Var::from_tensor(&randn(&mut rng, (5, dim))).unwrap();
        let r = randn(&mut rng, (5, dim));
        let loss = |fused: bool| -> Tensor {
            let y = if fused {
                norm.forward(x.as_tensor()).unwrap()
            } else {
                norm.forward_composed(x.as_tensor()).unwrap()
            };
            (y * &r).unwrap().sum_all().unwrap()
        };
        let what = format!("LayerNorm({s})");
        let yf = norm.forward(x.as_tensor()).unwrap();
        let yc = norm.forward_composed(x.as_tensor()).unwrap();
        assert_close(
            &to_vec(&yf),
            &to_vec(&yc),
            1e-12,
            &format!("{what} forward"),
        );
        let gf = loss(true).backward().unwrap();
        let gc = loss(false).backward().unwrap();
        let all: Vec<(String, Var)> = std::iter::once(("x".to_string(), x.clone()))
            .chain(vars.iter().cloned())
            .collect();
        assert_eq!(all.len(), if s.contains("0e") { 3 } else { 2 });
        for (name, v) in &all {
            let a = to_vec(gf.get(v.as_tensor()).unwrap());
            let b = to_vec(gc.get(v.as_tensor()).unwrap());
            assert_close(&a, &b, 1e-10, &format!("{what} d/d{name}"));
            let base = to_vec(v.as_tensor());
            for k in 0..base.len() {
                let h = 1e-6;
                let at = |delta: f64| -> f64 {
                    let mut p = base.clone();
                    p[k] += delta;
                    v.set(&Tensor::from_vec(p, v.shape(), &DEV).unwrap())
                        .unwrap();
                    loss(true).to_scalar::<f64>().unwrap()
                };
                let fd = (at(h) - at(-h)) / (2.0 * h);
                v.set(&Tensor::from_vec(base.clone(), v.shape(), &DEV).unwrap())
                    .unwrap();
                assert!(
                    (fd - a[k]).abs() <= 1e-7 * (1.0 + fd.abs()),
                    "{what} d/d{name}[{k}]: analytic {} vs central {fd}",
                    a[k]
                );
            }
        }
    }
}

#[test]
fn fused_radial_mlp_matches_composed_ops_central_differences_and_f32() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    // Two hidden layers, one, none; a row count that is no multiple of the kernels' blocks.
    for (dims, rows) in [
        (vec![12usize, 16, 8, 30], 37usize),
        (vec![5, 7, 3], 70),
        (vec![4, 6], 3),
    ] {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F64, &DEV);
        let mlp = RadialMlp::new(&dims, vb).unwrap();
        randomize(&vm, &mut rng);
        let vars = sorted_vars(&vm);
        let x = Var::from_tensor(&(randn(&mut rng, (rows, dims[0])) * 2.0).unwrap()).unwrap();
        let r = randn(&mut rng, (rows, *dims.last().unwrap()));
        let loss = |fused: bool| -> Tensor {
            let y = if fused {
                mlp.forward(x.as_tensor()).unwrap()
            } else {
                mlp.forward_composed(x.as_tensor()).unwrap()
            };
            (y * &r).unwrap().sum_all().unwrap()
        };
        let what = format!("RadialMlp({dims:?})");
        let yf = mlp.forward(x.as_tensor()).unwrap();
        let yc = mlp.forward_composed(x.as_tensor()).unwrap();
        assert_close(
            &to_vec(&yf),
            &to_vec(&yc),
            1e-12,
            &format!("{what} forward"),
        );
        let gf = loss(true).backward().unwrap();
        let gc = loss(false).backward().unwrap();
        let all: Vec<(String, Var)> = std::iter::once(("x".to_string(), x.clone()))
            .chain(vars.iter().cloned())
            .collect();
        assert_eq!(all.len(), 1 + 4 * (dims.len() - 2) + 2);
        for (name, v) in &all {
            let a = to_vec(gf.get(v.as_tensor()).unwrap());
            let b = to_vec(gc.get(v.as_tensor()).unwrap());
            assert_close(&a, &b, 1e-10, &format!("{what} d/d{name}"));
            let base = to_vec(v.as_tensor());
            for k in [0, base.len() / 3, base.len() / 2, base.len() - 1] {
                let h = 1e-6;
                let at = |delta: f64| -> f64 {
                    let mut p = base.clone();
                    p[k] += delta;
                    v.set(&Tensor::from_vec(p, v.shape(), &DEV).unwrap())
                        .unwrap();
                    loss(true).to_scalar::<f64>().unwrap()
                };
                let fd = (at(h) - at(-h)) / (2.0 * h);
                v.set(&Tensor::from_vec(base.clone(), v.shape(), &DEV).unwrap())
                    .unwrap();
                assert!(
                    (fd - a[k]).abs() <= 1e-7 * (1.0 + fd.abs()),
                    "{what} d/d{name}[{k}]: analytic {} vs central {fd}",
                    a[k]
                );
            }
        }
        // The f32 kernel (the AVX2 build where available) against the f64 one.
        let vm32 = VarMap::new();
        let vb32 = VarBuilder::from_varmap(&vm32, DType::F32, &DEV);
        let mlp32 = RadialMlp::new(&dims, vb32).unwrap();
        copy_as_f32(&vm, &vm32);
        let x32 = Var::from_tensor(&x.as_tensor().to_dtype(DType::F32).unwrap()).unwrap();
        let r32 = r.to_dtype(DType::F32).unwrap();
        let y32 = mlp32.forward(x32.as_tensor()).unwrap();
        let up = |t: &Tensor| to_vec(&t.to_dtype(DType::F64).unwrap());
        assert_close(
            &up(&y32),
            &to_vec(&yf),
            1e-4,
            &format!("{what} f32 forward"),
        );
        let g32 = (y32 * &r32).unwrap().sum_all().unwrap().backward().unwrap();
        let vars32 = sorted_vars(&vm32);
        let all32: Vec<(String, Var)> = std::iter::once(("x".to_string(), x32.clone()))
            .chain(vars32.iter().cloned())
            .collect();
        for ((name, v32), (_, v64)) in all32.iter().zip(&all) {
            let a = up(g32.get(v32.as_tensor()).unwrap());
            let b = to_vec(gf.get(v64.as_tensor()).unwrap());
            let scale = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                assert!(
                    (p - q).abs() <= 1e-4 * scale,
                    "{what} f32 d/d{name}[{i}]: {p} vs {q}"
                );
            }
        }
    }
}

#[test]
fn fused_radial_basis_matches_composed_ops_central_differences_and_f32() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    for (k, upper) in [(16usize, true), (5, false)] {
        let cutoff = 3.0;
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F64, &DEV);
        let rbf = GaussianRadialBasis::new(
            RadialBasisConfig {
                num_basis: k,
                cutoff,
                offset: None,
                upper_cutoff: upper,
            },
            vb,
        )
        .unwrap();
        randomize(&vm, &mut rng);
        let vars = sorted_vars(&vm);
        // Distances across the lower taper, the middle, the upper taper and past the cutoff
        // (kept away from the taper's kinks, where central differences do not apply).
        let d: Vec<f64> = (0..41)
            .map(|i| 0.05 + 3.3 * i as f64 / 40.0 + 0.013 * rng.random::<f64>())
            .collect();
        let n = d.len();
        let x = Var::from_tensor(&Tensor::from_vec(d, n, &DEV).unwrap()).unwrap();
        let r = randn(&mut rng, (n, k));
        let loss = |fused: bool| -> Tensor {
            let y = if fused {
                rbf.forward(x.as_tensor()).unwrap()
            } else {
                rbf.forward_composed(x.as_tensor()).unwrap()
            };
            (y * &r).unwrap().sum_all().unwrap()
        };
        let what = format!("GaussianRadialBasis(K = {k}, upper {upper})");
        let yf = rbf.forward(x.as_tensor()).unwrap();
        let yc = rbf.forward_composed(x.as_tensor()).unwrap();
        assert_close(
            &to_vec(&yf),
            &to_vec(&yc),
            1e-12,
            &format!("{what} forward"),
        );
        let gf = loss(true).backward().unwrap();
        let gc = loss(false).backward().unwrap();
        let all: Vec<(String, Var)> = std::iter::once(("d".to_string(), x.clone()))
            .chain(vars.iter().cloned())
            .collect();
        assert_eq!(all.len(), 4);
        for (name, v) in &all {
            let a = to_vec(gf.get(v.as_tensor()).unwrap());
            let b = to_vec(gc.get(v.as_tensor()).unwrap());
            assert_close(&a, &b, 1e-10, &format!("{what} d/d{name}"));
            let base = to_vec(v.as_tensor());
            for kk in 0..base.len() {
                let h = 1e-7;
                let at = |delta: f64| -> f64 {
                    let mut p = base.clone();
                    p[kk] += delta;
                    v.set(&Tensor::from_vec(p, v.shape(), &DEV).unwrap())
                        .unwrap();
                    loss(true).to_scalar::<f64>().unwrap()
                };
                let fd = (at(h) - at(-h)) / (2.0 * h);
                v.set(&Tensor::from_vec(base.clone(), v.shape(), &DEV).unwrap())
                    .unwrap();
                assert!(
                    (fd - a[kk]).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "{what} d/d{name}[{kk}]: analytic {} vs central {fd}",
                    a[kk]
                );
            }
        }
        // f32 against f64.
        let vm32 = VarMap::new();
        let vb32 = VarBuilder::from_varmap(&vm32, DType::F32, &DEV);
        let rbf32 = GaussianRadialBasis::new(
            RadialBasisConfig {
                num_basis: k,
                cutoff,
                offset: None,
                upper_cutoff: upper,
            },
            vb32,
        )
        .unwrap();
        copy_as_f32(&vm, &vm32);
        let x32 = Var::from_tensor(&x.as_tensor().to_dtype(DType::F32).unwrap()).unwrap();
        let y32 = rbf32.forward(x32.as_tensor()).unwrap();
        let up = |t: &Tensor| to_vec(&t.to_dtype(DType::F64).unwrap());
        assert_close(
            &up(&y32),
            &to_vec(&yf),
            1e-5,
            &format!("{what} f32 forward"),
        );
        let g32 = (y32 * r.to_dtype(DType::F32).unwrap())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let vars32 = sorted_vars(&vm32);
        let all32: Vec<(String, Var)> = std::iter::once(("d".to_string(), x32.clone()))
            .chain(vars32.iter().cloned())
            .collect();
        for ((name, v32), (_, v64)) in all32.iter().zip(&all) {
            let a = up(g32.get(v32.as_tensor()).unwrap());
            let b = to_vec(gf.get(v64.as_tensor()).unwrap());
            let scale = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for (i, (p, q)) in a.iter().zip(&b).enumerate() {
                assert!(
                    (p - q).abs() <= 1e-4 * scale,
                    "{what} f32 d/d{name}[{i}]: {p} vs {q}"
                );
            }
        }
    }
}
