//! SO(3)/SE(3) against `fixtures/oracle/se3.json` (mpmath closed forms).

mod common;

use common::*;
use edf_lie::{Se3, So3, Twist, left_jacobian, left_jacobian_inv};
use nalgebra::Vector6;

#[test]
fn so3_exp_and_log_at_edge_angles() {
    let d = oracle("se3.json");
    let cases = d["so3"].as_array().unwrap();
    assert!(cases.len() >= 20);
    for c in cases {
        let phi = v3(&c["phi"]);
        let angle = f(&c["angle"]);
        let r = So3::exp(&phi);
        let want_r = m3(&c["R"]);
        assert!(
            (r.matrix() - want_r).abs().max() < 1e-13,
            "exp at angle {angle}"
        );
        let q = vec_f(&c["quat_wxyz"]);
        let got_q = r.quaternion();
        // qw >= 0 representatives; at exactly pi both signs are valid.
        let sign = if (got_q[0] - q[0]).abs() + (got_q[1] - q[1]).abs() < 1e-6 {
            1.0
        } else {
            -1.0
        };
        for k in 0..4 {
            assert!(
                (got_q[k] - sign * q[k]).abs() < 1e-13,
                "quat at angle {angle}"
            );
        }
        // Log from the matrix (the harder direction near pi).
        let from_m = So3::try_from_matrix(&want_r).unwrap();
        let log = from_m.log();
        let want_log = v3(&c["log_R"]);
        let tol = if angle < 3.0 {
            1e-12
        } else {
            (1e-15 / (std::f64::consts::PI - angle).max(1e-16)).max(1e-12)
        };
        if c["log_note"].as_str().unwrap().is_empty() {
            assert!(
                (log - want_log).abs().max() < tol,
                "log at angle {angle}: {log:?} vs {want_log:?}"
            );
        } else {
            // Exactly pi: either sign.
            let e = (log - want_log)
                .abs()
                .max()
                .min((log + want_log).abs().max());
            assert!(e < 1e-7, "log at pi");
        }
        assert!((from_m.angle() - angle).abs() < tol.max(1e-13));
    }
}

#[test]
fn se3_twists_exp_log_jacobians_adjoints() {
    let d = oracle("se3.json");
    let twists = d["twists"].as_array().unwrap();
    assert!(twists.len() >= 10);
    for c in twists {
        let rf = vec_f(&c["xi_rot_first"]);
        let xi = Twist::from_rot_first(&Vector6::from_column_slice(&rf));
        let tf = vec_f(&c["xi_trans_first"]);
        assert_eq!(xi.to_trans_first(), Vector6::from_column_slice(&tf));
        assert_eq!(
            Twist::from_trans_first(&Vector6::from_column_slice(&tf)),
            xi
        );

        let g = Se3::exp(&xi);
        assert!((g.matrix() - m4(&c["T"])).abs().max() < 1e-13);
        let t7 = vec_f(&c["T7_qt"]);
        let got7 = g.to_vec7();
        for k in 0..7 {
            assert!((got7[k] - t7[k]).abs() < 1e-13);
        }
        let from7 = Se3::try_from_vec7(&got7).unwrap();
        assert!((from7.matrix() - g.matrix()).abs().max() < 1e-15);

        assert!(
            (left_jacobian(&xi.omega) - m3(&c["left_jacobian"]))
                .abs()
                .max()
                < 1e-13
        );
        assert!(
            (left_jacobian_inv(&xi.omega) - m3(&c["left_jacobian_inv"]))
                .abs()
                .max()
                < 1e-13
        );
        assert!((g.adjoint() - m6(&c["Ad_rot_first"])).abs().max() < 1e-13);

        let log = Se3::try_from_matrix(&m4(&c["T"])).unwrap().log();
        let want = vec_f(&c["log_T_trans_first"]);
        let got = log.to_trans_first();
        for k in 0..6 {
            assert!((got[k] - want[k]).abs() < 1e-12, "log {got:?} vs {want:?}");
        }
    }
}

#[test]
fn compositions() {
    let d = oracle("se3.json");
    let twists = d["twists"].as_array().unwrap();
    for c in d["compositions"].as_array().unwrap() {
        let i = c["i"].as_u64().unwrap() as usize;
        let j = c["j"].as_u64().unwrap() as usize;
        let gi = Se3::try_from_matrix(&m4(&twists[i]["T"])).unwrap();
        let gj = Se3::try_from_matrix(&m4(&twists[j]["T"])).unwrap();
        assert!(((gi * gj).matrix() - m4(&c["T_i_T_j"])).abs().max() < 1e-13);
    }
}
