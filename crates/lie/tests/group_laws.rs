//! Group laws of SO(3) and SE(3) over example sets that include near-identity and near-π
//! cases, plus property tests over random rotations, poses and twists.

use edf_lie::{
    Se3, So3, Twist, left_jacobian, left_jacobian_inv, right_jacobian, right_jacobian_inv,
    se3_left_jacobian, se3_left_jacobian_inv, se3_right_jacobian, se3_right_jacobian_inv,
};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use proptest::prelude::*;

const PI: f64 = std::f64::consts::PI;

/// Rotation vectors covering 0, tiny, generic, and angles approaching π.
fn example_rotvecs() -> Vec<Vector3<f64>> {
    let axis = Vector3::new(0.3, -0.5, 0.81).normalize();
    let mut v = vec![Vector3::zeros()];
    for angle in [
        1e-12,
        1e-8,
        1e-5,
        1e-3,
        0.1,
        1.0,
        2.0,
        3.0,
        PI - 1e-3,
        PI - 1e-6,
    ] {
        v.push(axis * angle);
        v.push(Vector3::new(0.0, 0.0, -angle));
    }
    v
}

fn example_poses() -> Vec<Se3> {
    let ts = [
        Vector3::zeros(),
        Vector3::new(0.1, -0.2, 0.3),
        Vector3::new(-5.0, 2.0, 1e-3),
    ];
    let mut out = Vec::new();
    for (i, r) in example_rotvecs().iter().enumerate() {
        out.push(Se3::new(So3::exp(r), ts[i % ts.len()]));
    }
    assert!(
        out.len() >= 3,
        "the law suite needs at least three examples"
    );
    out
}

fn close_pose(a: &Se3, b: &Se3, tol: f64) -> bool {
    (a.matrix() - b.matrix()).abs().max() < tol
}

#[test]
fn associativity_and_inverse() {
    let poses = example_poses();
    for a in &poses {
        assert!(close_pose(&(a * &a.inverse()), &Se3::identity(), 1e-14));
        assert!(close_pose(&(a.inverse() * *a), &Se3::identity(), 1e-14));
        for b in &poses {
            for c in poses.iter().step_by(5) {
                assert!(close_pose(&((a * b) * *c), &(a * &(b * c)), 1e-12));
            }
        }
    }
}

#[test]
fn exp_log_round_trips() {
    for phi in example_rotvecs() {
        let r = So3::exp(&phi);
        let back = r.log();
        let tol = 1e-13 + 1e-15 / (PI - phi.norm()).max(1e-16);
        assert!((back - phi).norm() < tol, "log(exp({phi:?})) = {back:?}");
        assert!((So3::exp(&back).matrix() - r.matrix()).abs().max() < 1e-14);
        for nu in [Vector3::zeros(), Vector3::new(0.3, 0.1, -2.0)] {
            let xi = Twist::new(phi, nu);
            let g = Se3::exp(&xi);
            let back = g.log();
            assert!((back.omega - phi).norm() < tol);
            assert!((back.nu - nu).norm() < 1e3 * tol, "{:?} vs {nu:?}", back.nu);
        }
    }
    for g in example_poses() {
        assert!(close_pose(&Se3::exp(&g.log()), &g, 1e-12));
    }
}

#[test]
fn adjoint_matches_conjugation() {
    let xi = Twist::new(Vector3::new(0.2, -0.4, 0.1), Vector3::new(1.0, 0.5, -0.3));
    for g in example_poses() {
        let lhs = g * Se3::exp(&xi) * g.inverse();
        let ad = g.adjoint() * xi.to_rot_first();
        let rhs = Se3::exp(&Twist::from_rot_first(&ad));
        assert!(close_pose(&lhs, &rhs, 1e-12));
        let applied = g.adjoint_apply(&xi).to_rot_first();
        assert!((applied - ad).norm() < 1e-13);
    }
}

/// Central-difference Jacobian of `f` at 0 (columns are perturbation directions).
fn fd3(f: impl Fn(&Vector3<f64>) -> Vector3<f64>) -> Matrix3<f64> {
    let h = 1e-6;
    Matrix3::from_fn(|i, j| {
        let mut e = Vector3::zeros();
        e[j] = h;
        (f(&e)[i] - f(&-e)[i]) / (2.0 * h)
    })
}

fn fd6(f: impl Fn(&Vector6<f64>) -> Vector6<f64>) -> Matrix6<f64> {
    let h = 1e-6;
    Matrix6::from_fn(|i, j| {
        let mut e = Vector6::zeros();
        e[j] = h;
        (f(&e)[i] - f(&-e)[i]) / (2.0 * h)
    })
}

#[test]
fn so3_jacobians_against_central_differences() {
    for phi in example_rotvecs() {
        if phi.norm() > 3.0 {
            continue; // log is not differentiable across the cut at π
        }
        let r = So3::exp(&phi);
        // Left: exp(φ + δ) exp(φ)⁻¹ = exp(J_l δ).
        let jl = fd3(|d| (So3::exp(&(phi + d)) * r.inverse()).log());
        assert!(
            (jl - left_jacobian(&phi)).abs().max() < 1e-8,
            "J_l at {phi:?}"
        );
        let jr = fd3(|d| (r.inverse() * So3::exp(&(phi + d))).log());
        assert!(
            (jr - right_jacobian(&phi)).abs().max() < 1e-8,
            "J_r at {phi:?}"
        );
        let il = left_jacobian(&phi) * left_jacobian_inv(&phi);
        let ir = right_jacobian(&phi) * right_jacobian_inv(&phi);
        assert!((il - Matrix3::identity()).abs().max() < 1e-12);
        assert!((ir - Matrix3::identity()).abs().max() < 1e-12);
    }
}

#[test]
fn se3_jacobians_against_central_differences() {
    for (k, phi) in example_rotvecs().into_iter().enumerate() {
        if phi.norm() > 3.0 {
            continue;
        }
        let nu = Vector3::new(0.4, -0.2, 0.7) * (1.0 + k as f64 * 0.1);
        let xi = Twist::new(phi, nu);
        let g = Se3::exp(&xi);
        let add = |d: &Vector6<f64>| Se3::exp(&Twist::from_rot_first(&(xi.to_rot_first() + d)));
        let jl = fd6(|d| (add(d) * g.inverse()).log().to_rot_first());
        assert!(
            (jl - se3_left_jacobian(&xi)).abs().max() < 1e-7,
            "SE3 J_l at {phi:?}"
        );
        let jr = fd6(|d| (g.inverse() * add(d)).log().to_rot_first());
        assert!(
            (jr - se3_right_jacobian(&xi)).abs().max() < 1e-7,
            "SE3 J_r at {phi:?}"
        );
        let il = se3_left_jacobian(&xi) * se3_left_jacobian_inv(&xi);
        let ir = se3_right_jacobian(&xi) * se3_right_jacobian_inv(&xi);
        assert!((il - Matrix6::identity()).abs().max() < 1e-11);
        assert!((ir - Matrix6::identity()).abs().max() < 1e-11);
    }
}

#[test]
fn bad_input_is_a_typed_error() {
    use edf_lie::LieError;
    assert!(matches!(
        So3::try_from_quaternion(f64::NAN, 0.0, 0.0, 0.0),
        Err(LieError::NonFinite { .. })
    ));
    assert!(matches!(
        So3::try_from_quaternion(2.0, 0.0, 0.0, 0.0),
        Err(LieError::NotUnitQuaternion { .. })
    ));
    // Near-unit quaternions are renormalized, and the sign is standardized to qw >= 0.
    let q = So3::try_from_quaternion(-1.01, 0.0, 0.0, 0.0)
        .unwrap()
        .quaternion();
    assert_eq!(q, [1.0, 0.0, 0.0, 0.0]);
    assert!(Se3::try_from_vec7(&[1.0, 0.0, 0.0, 0.0, f64::INFINITY, 0.0, 0.0]).is_err());
    let mut m = Matrix3::identity();
    m[(0, 0)] = 1.1;
    assert!(So3::try_from_matrix(&m).is_err());
    assert!(So3::try_from_matrix(&(-Matrix3::identity())).is_err());
    let mut t = nalgebra::Matrix4::identity();
    t[(3, 0)] = 0.5;
    assert!(Se3::try_from_matrix(&t).is_err());
    assert!(edf_lie::Igso3::new(0.0).is_err());
    assert!(edf_lie::Igso3::new(-1.0).is_err());
    assert!(edf_lie::Igso3::new(f64::NAN).is_err());
    let k = edf_lie::Se3Kernel::new(0.15, 2.5).unwrap();
    assert!(k.at(0.0).is_err());
    assert!(k.at(-0.1).is_err());
    assert!(edf_lie::Se3Kernel::new(-1.0, 2.5).is_err());
    assert!(edf_lie::Se3Kernel::new(1.0, 0.0).is_err());
    let msg = So3::try_from_quaternion(2.0, 0.0, 0.0, 0.0)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("quaternion norm 2"), "{msg}");
}

fn rotvec_strategy() -> impl Strategy<Value = Vector3<f64>> {
    (
        -1.0f64..1.0,
        -1.0f64..1.0,
        -1.0f64..1.0,
        prop_oneof![0.0f64..1e-6, 0.0f64..PI, (PI - 1e-4)..PI],
    )
        .prop_filter("nonzero axis", |(x, y, z, _)| x * x + y * y + z * z > 1e-6)
        .prop_map(|(x, y, z, a)| Vector3::new(x, y, z).normalize() * a)
}

fn pose_strategy() -> impl Strategy<Value = Se3> {
    (rotvec_strategy(), -2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0)
        .prop_map(|(r, x, y, z)| Se3::new(So3::exp(&r), Vector3::new(x, y, z)))
}

fn twist_strategy() -> impl Strategy<Value = Twist> {
    (rotvec_strategy(), -2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0)
        .prop_map(|(r, x, y, z)| Twist::new(r, Vector3::new(x, y, z)))
}

proptest! {
    #[test]
    fn prop_associativity(a in pose_strategy(), b in pose_strategy(), c in pose_strategy()) {
        prop_assert!(close_pose(&((a * b) * c), &(a * (b * c)), 1e-12));
    }

    #[test]
    fn prop_inverse(a in pose_strategy()) {
        prop_assert!(close_pose(&(a * a.inverse()), &Se3::identity(), 1e-13));
    }

    #[test]
    fn prop_exp_log(g in pose_strategy()) {
        prop_assert!(close_pose(&Se3::exp(&g.log()), &g, 1e-11));
    }

    #[test]
    fn prop_adjoint(g in pose_strategy(), xi in twist_strategy()) {
        let xi = xi.scale(0.5);
        let lhs = g * Se3::exp(&xi) * g.inverse();
        let rhs = Se3::exp(&g.adjoint_apply(&xi));
        prop_assert!(close_pose(&lhs, &rhs, 1e-11));
    }

    #[test]
    fn prop_vec7_round_trip(g in pose_strategy()) {
        let back = Se3::try_from_vec7(&g.to_vec7()).unwrap();
        prop_assert!(close_pose(&back, &g, 1e-15));
        prop_assert!(g.to_vec7()[0] >= 0.0);
    }

    #[test]
    fn prop_rotation_action(r in rotvec_strategy(), x in -1.0f64..1.0, y in -1.0f64..1.0) {
        let rot = So3::exp(&r);
        let v = Vector3::new(x, y, 0.3);
        prop_assert!((rot.rotate(&v) - rot.matrix() * v).norm() < 1e-14);
        prop_assert!((rot.rotate(&v).norm() - v.norm()).abs() < 1e-14);
    }
}
