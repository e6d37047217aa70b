//! `wigner.json`: e3nn's Wigner D (l = 0..3) for 20 rotations, and its so(3) generators.

mod oracle_util;

use edf_equivariant::wigner::{so3_generators, wigner_d, wigner_d_from_quaternion};
use nalgebra::Matrix3;
use oracle_util::{flat, load, max_abs_diff};

const TOL: f64 = 1e-12;

fn mat3(v: &serde_json::Value) -> Matrix3<f64> {
    Matrix3::from_row_slice(&flat(v))
}

fn row_major(m: &nalgebra::DMatrix<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

#[test]
fn d_matches_e3nn_from_matrix_and_quaternion() {
    let d = load("wigner.json");
    let rots = d["rotations"].as_array().unwrap();
    assert!(rots.len() >= 20);
    for (i, rot) in rots.iter().enumerate() {
        let r = mat3(&rot["R"]);
        let q = flat(&rot["quat_wxyz"]);
        for (l, expect) in rot["D"].as_array().unwrap().iter().enumerate() {
            let expect = flat(expect);
            let err = max_abs_diff(&row_major(&wigner_d(l as u32, &r)), &expect);
            assert!(
                err < TOL,
                "rotation {i}, l = {l}: from matrix, error {err:e}"
            );
            let dq = wigner_d_from_quaternion(l as u32, [q[0], q[1], q[2], q[3]]);
            let err = max_abs_diff(&row_major(&dq), &expect);
            assert!(
                err < TOL,
                "rotation {i}, l = {l}: from quaternion, error {err:e}"
            );
        }
    }
}

#[test]
fn generators_match_e3nn() {
    let d = load("wigner.json");
    for (l, gens) in d["generators"].as_array().unwrap().iter().enumerate() {
        let ours = so3_generators(l as u32);
        for (k, g) in gens.as_array().unwrap().iter().enumerate() {
            let err = max_abs_diff(&row_major(&ours[k]), &flat(g));
            assert!(err < TOL, "l = {l}, k = {k}: error {err:e}");
        }
    }
}

#[test]
fn worked_example_sh_rx_equals_d_sh_x() {
    let d = load("wigner.json");
    let ex = &d["equivariance_example"];
    let r = mat3(&ex["R"]);
    let sh_x = ex["SH_x_component"].as_array().unwrap();
    let sh_rx = ex["SH_Rx_component"].as_array().unwrap();
    for l in 0..sh_x.len() {
        let y = nalgebra::DVector::from_vec(flat(&sh_x[l]));
        let got = wigner_d(l as u32, &r) * y;
        let err = max_abs_diff(got.as_slice(), &flat(&sh_rx[l]));
        assert!(err < TOL, "l = {l}: error {err:e}");
    }
}
