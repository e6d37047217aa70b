//! `sh.json`: e3nn 0.6 real spherical harmonics, l = 0..4, every normalization, to 1e-12.

mod oracle_util;

use edf_equivariant::Parallelism;
use edf_equivariant::sh::{ShNormalization, SphericalHarmonics};
use oracle_util::{flat, load, max_abs_diff, vec3s};

const TOL: f64 = 1e-12;

fn check_set(set: &serde_json::Value, name: &str) {
    let vectors = vec3s(&set["vectors"]);
    assert!(vectors.len() >= 8, "{name}: too few vectors");
    for (key, norm) in [
        ("component", ShNormalization::Component),
        ("integral", ShNormalization::Integral),
        ("norm", ShNormalization::Norm),
    ] {
        let sh = SphericalHarmonics::new(4, norm, true);
        let mut out = vec![0.0; vectors.len() * 25];
        sh.eval_batch(&vectors, &mut out, Parallelism::Sequential)
            .unwrap();
        let err = max_abs_diff(&out, &flat(&set[key]));
        assert!(err < TOL, "{name}/{key}: max error {err:e}");
    }
}

#[test]
fn random_and_special_vectors_match_e3nn() {
    let d = load("sh.json");
    check_set(&d["random"], "random");
    check_set(&d["special"], "special");
}

#[test]
fn unnormalized_input_matches_e3nn() {
    let d = load("sh.json");
    let set = &d["unnormalized_input"];
    let vectors = vec3s(&set["vectors"]);
    let sh = SphericalHarmonics::new(4, ShNormalization::Component, false);
    let mut out = vec![0.0; vectors.len() * 25];
    sh.eval_batch(&vectors, &mut out, Parallelism::Sequential)
        .unwrap();
    let expect = flat(&set["component_normalize_false"]);
    // Values grow like |x|^4; compare relative to the largest entry of each row.
    for (i, (a, b)) in out.chunks(25).zip(expect.chunks(25)).enumerate() {
        let scale = b.iter().fold(1.0_f64, |m, v| m.max(v.abs()));
        let err = max_abs_diff(a, b) / scale;
        assert!(err < TOL, "row {i}: relative error {err:e}");
    }
}

#[test]
fn f32_matches_e3nn_to_single_precision() {
    let d = load("sh.json");
    let vectors = vec3s(&d["random"]["vectors"]);
    let v32: Vec<[f32; 3]> = vectors
        .iter()
        .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
        .collect();
    let sh = SphericalHarmonics::new(4, ShNormalization::Component, true);
    let mut out = vec![0.0_f32; v32.len() * 25];
    sh.eval_batch(&v32, &mut out, Parallelism::Sequential)
        .unwrap();
    let out64: Vec<f64> = out.iter().map(|&x| f64::from(x)).collect();
    let err = max_abs_diff(&out64, &flat(&d["random"]["component"]));
    assert!(err < 1e-5, "f32 max error {err:e}");
}
