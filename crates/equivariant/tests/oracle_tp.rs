//! `tp.json`: e3nn's FullyConnectedTensorProduct (two normalizations, shared and per-sample
//! weights), a depthwise `uvu` TensorProduct and `o3.Linear` with biases, to 1e-12, including
//! the autograd gradients with respect to both inputs and the weights.

mod oracle_util;

use edf_equivariant::Irreps;
use edf_equivariant::linear::Linear;
use edf_equivariant::tp::{
    ConnectionMode, IrrepNormalization, PathNormalization, TensorProductPlan, TpNormalization,
    Weights,
};
use oracle_util::{f, flat, load, max_abs_diff};
use serde_json::Value;

const TOL: f64 = 1e-12;

fn irreps(v: &Value) -> Irreps {
    v.as_str().unwrap().parse().unwrap()
}

fn case<'a>(d: &'a Value, name: &str) -> &'a Value {
    d["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("case {name}"))
}

fn normalization(c: &Value) -> TpNormalization {
    TpNormalization {
        irrep: match c["irrep_normalization"].as_str().unwrap() {
            "component" => IrrepNormalization::Component,
            "norm" => IrrepNormalization::Norm,
            other => panic!("{other}"),
        },
        path: match c["path_normalization"].as_str().unwrap() {
            "element" => PathNormalization::Element,
            "path" => PathNormalization::Path,
            other => panic!("{other}"),
        },
    }
}

fn check_plan_against(plan: &TensorProductPlan, c: &Value) {
    let name = c["name"].as_str().unwrap();
    let ins = c["instructions"].as_array().unwrap();
    assert_eq!(plan.paths().len(), ins.len(), "{name}: number of paths");
    assert_eq!(
        plan.weight_numel() as u64,
        c["weight_numel"].as_u64().unwrap(),
        "{name}"
    );
    for (p, i) in plan.paths().iter().zip(ins) {
        assert_eq!(p.i_in1 as u64, i["i_in1"].as_u64().unwrap());
        assert_eq!(p.i_in2 as u64, i["i_in2"].as_u64().unwrap());
        assert_eq!(p.i_out as u64, i["i_out"].as_u64().unwrap());
        let mode = if i["mode"] == "uvw" {
            ConnectionMode::Uvw
        } else {
            ConnectionMode::Uvu
        };
        assert_eq!(p.mode, mode);
        assert_eq!(p.weight_offset as u64, i["weight_offset"].as_u64().unwrap());
        let shape: Vec<usize> = flat(&i["path_shape"]).iter().map(|&x| x as usize).collect();
        assert_eq!(p.path_shape, shape);
        assert!(
            (p.path_weight - f(&i["path_weight"])).abs() < 1e-14,
            "{name}: path weight"
        );
    }
    let per_sample = !c["shared_weights"].as_bool().unwrap();
    let (x1, x2, w) = (flat(&c["x1"]), flat(&c["x2"]), flat(&c["weights"]));
    let weights = if per_sample {
        Weights::PerSample(&w)
    } else {
        Weights::Shared(&w)
    };
    let mut out = vec![0.0; flat(&c["out"]).len()];
    plan.forward(&x1, &x2, weights, &mut out).unwrap();
    let err = max_abs_diff(&out, &flat(&c["out"]));
    assert!(err < TOL, "{name}: forward error {err:e}");
    let g = flat(&c["grad_cotangent"]);
    let (mut g1, mut g2, mut gw) = (vec![0.0; x1.len()], vec![0.0; x2.len()], vec![0.0; w.len()]);
    plan.backward(&x1, &x2, weights, &g, &mut g1, &mut g2, &mut gw)
        .unwrap();
    for (what, ours, key) in [
        ("grad_x1", &g1, "grad_x1"),
        ("grad_x2", &g2, "grad_x2"),
        ("grad_w", &gw, "grad_weights"),
    ] {
        let err = max_abs_diff(ours, &flat(&c[key]));
        assert!(err < TOL, "{name}: {what} error {err:e}");
    }
}

#[test]
fn fully_connected_cases_match_e3nn() {
    let d = load("tp.json");
    for name in ["fctp_shared", "fctp_shared_norm_path", "fctp_per_sample"] {
        let c = case(&d, name);
        let plan = TensorProductPlan::fully_connected(
            &irreps(&c["irreps_in1"]),
            &irreps(&c["irreps_in2"]),
            &irreps(&c["irreps_out"]),
            normalization(c),
        );
        check_plan_against(&plan, c);
    }
}

#[test]
fn depthwise_uvu_matches_e3nn() {
    let d = load("tp.json");
    let c = case(&d, "uvu_per_sample");
    let plan = TensorProductPlan::depthwise(
        &irreps(&c["irreps_in1"]),
        &irreps(&c["irreps_in2"]),
        |ir| ir.l() <= 2,
        normalization(c),
    );
    assert_eq!(plan.irreps_out(), &irreps(&c["irreps_out"]));
    check_plan_against(&plan, c);
}

#[test]
fn linear_with_biases_matches_e3nn() {
    let d = load("tp.json");
    let c = case(&d, "linear_bias");
    let lin = Linear::new(&irreps(&c["irreps_in"]), &irreps(&c["irreps_out"]), true);
    let ins = c["instructions"].as_array().unwrap();
    assert_eq!(lin.paths().len(), ins.len());
    for (p, i) in lin.paths().iter().zip(ins) {
        assert_eq!(p.i_in as u64, i["i_in"].as_u64().unwrap());
        assert_eq!(p.i_out as u64, i["i_out"].as_u64().unwrap());
        assert_eq!(p.weight_offset as u64, i["weight_offset"].as_u64().unwrap());
        assert_eq!(p.fan_in as u64, i["fan_in"].as_u64().unwrap());
        assert!((p.path_weight - f(&i["path_weight"])).abs() < 1e-15);
    }
    for (b, e) in lin
        .bias_blocks()
        .iter()
        .zip(c["bias_blocks"].as_array().unwrap())
    {
        assert_eq!(b.i_out as u64, e["i_out"].as_u64().unwrap());
        assert_eq!(b.bias_offset as u64, e["bias_offset"].as_u64().unwrap());
        assert_eq!(b.numel as u64, e["numel"].as_u64().unwrap());
    }
    assert_eq!(
        lin.weight_numel() as u64,
        c["weight_numel"].as_u64().unwrap()
    );
    assert_eq!(lin.bias_numel() as u64, c["bias_numel"].as_u64().unwrap());
    let (x, w, b) = (flat(&c["x"]), flat(&c["weights"]), flat(&c["bias"]));
    let mut out = vec![0.0; flat(&c["out"]).len()];
    lin.forward(&x, &w, &b, &mut out).unwrap();
    let err = max_abs_diff(&out, &flat(&c["out"]));
    assert!(err < TOL, "linear forward error {err:e}");
}
