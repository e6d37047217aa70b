//! The Panda's kinematics against published poses and finite differences; IK; the URDF checks.

use edf_lie::{Se3, So3, Twist};
use edf_motion::{Arm, IkConfig, MotionError, PANDA_READY, solve_ik};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_q(arm: &Arm, rng: &mut ChaCha8Rng) -> Vec<f64> {
    arm.joints
        .iter()
        .map(|j| rng.random_range(j.lower + 0.1..j.upper - 0.1))
        .collect()
}

#[test]
fn panda_matches_published_poses() {
    let arm = Arm::panda();
    assert_eq!(arm.dof(), 7);
    let frames: Vec<String> = (0..8).map(|i| format!("panda_link{i}")).collect();
    assert_eq!(arm.frames, frames);
    // All joints at zero (joint 4 outside its limits, as in Franka's DH table): the flange at
    // (0.088, 0, 0.333 + 0.316 + 0.384 − 0.107) = (0.088, 0, 0.926).
    let k = arm.kinematics(&[0.0; 7]);
    let flange = k.frames[7] * Se3::from_translation(Vector3::new(0.0, 0.0, 0.107));
    assert!(
        (flange.translation() - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-9,
        "{:?}",
        flange.translation()
    );
    // Franka's ready pose: flange at (0.307, 0, 0.590) (libfranka's O_T_EE with no end effector),
    // pointing straight down; our TCP 0.105 m further along the palm's z.
    let k = arm.kinematics(&PANDA_READY);
    let flange = k.frames[7] * Se3::from_translation(Vector3::new(0.0, 0.0, 0.107));
    assert!(
        (flange.translation() - Vector3::new(0.3069, 0.0, 0.5903)).norm() < 5e-4,
        "{:?}",
        flange.translation()
    );
    let tcp = k.tcp;
    assert!((tcp.translation() - Vector3::new(0.3069, 0.0, 0.5903 - 0.105)).norm() < 5e-4);
    let r = tcp.rotation().matrix();
    assert!((r[(2, 2)] + 1.0).abs() < 1e-9, "TCP z must point down: {r}");
    // With joint 7 at π/4 and the hand mounted at −π/4, the fingers open along world ±y.
    assert!((r[(1, 1)].abs() - 1.0).abs() < 1e-9, "{r}");
    // Published limits.
    let lims: Vec<(f64, f64, f64)> = arm
        .joints
        .iter()
        .map(|j| (j.lower, j.upper, j.velocity))
        .collect();
    assert_eq!(lims[3], (-3.0718, -0.0698, 2.175));
    assert_eq!(lims[6], (-2.8973, 2.8973, 2.61));
    // Published torque limits and the identified masses (the hand and fingers ride with the
    // last frame).
    let efforts: Vec<f64> = arm.joints.iter().map(|j| j.effort).collect();
    assert_eq!(efforts, [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]);
    assert_eq!(arm.frame_masses.len(), 8);
    assert_eq!(arm.frame_masses[0], 0.0);
    assert!((arm.frame_masses[1] - 4.970684).abs() < 1e-12);
    assert!((arm.frame_masses[7] - (0.735522 + 0.73 + 0.03)).abs() < 1e-12);
}

#[test]
fn tcp_jacobian_matches_finite_differences() {
    let arm = Arm::panda().with_base(Se3::new(
        So3::exp(&Vector3::new(0.0, 0.0, 0.4)),
        Vector3::new(-0.5, 0.1, 0.0),
    ));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let h = 1e-6;
    for _ in 0..20 {
        let q = random_q(&arm, &mut rng);
        let k = arm.kinematics(&q);
        let jac = arm.tcp_jacobian(&k);
        for i in 0..7 {
            let mut qp = q.clone();
            let mut qm = q.clone();
            qp[i] += h;
            qm[i] -= h;
            let fd = ((arm.tcp(&qm).inverse() * arm.tcp(&qp)).log().to_rot_first()) / (2.0 * h);
            let col = jac.column(i);
            assert!((fd - col).norm() < 1e-6, "joint {i}: fd {fd} vs {col}");
        }
    }
}

#[test]
fn point_jacobian_matches_finite_differences() {
    let arm = Arm::panda();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let h = 1e-6;
    let q = random_q(&arm, &mut rng);
    let k = arm.kinematics(&q);
    for frame in 0..=7 {
        let local = Vector3::new(0.03, -0.02, 0.05);
        let x = k.frames[frame].transform_point(&local);
        let jac = arm.point_jacobian(&k, frame, &x);
        for i in 0..7 {
            let mut qp = q.clone();
            let mut qm = q.clone();
            qp[i] += h;
            qm[i] -= h;
            let xp = arm.kinematics(&qp).frames[frame].transform_point(&local);
            let xm = arm.kinematics(&qm).frames[frame].transform_point(&local);
            let fd = (xp - xm) / (2.0 * h);
            assert!(
                (fd - jac.column(i)).norm() < 1e-7,
                "frame {frame} joint {i}"
            );
        }
    }
}

#[test]
fn ik_reaches_reachable_poses_and_refuses_unreachable_ones() {
    let arm = Arm::panda();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cfg = IkConfig::default();
    let mut solved = 0;
    for _ in 0..20 {
        let target = arm.tcp(&random_q(&arm, &mut rng));
        if let Some(s) = solve_ik(&arm, &target, &PANDA_READY, &cfg).unwrap() {
            assert!(arm.within_limits(&s.q, 0.0));
            let d = arm.tcp(&s.q).inverse() * target;
            assert!(d.translation().norm() < 1e-4 && d.rotation().angle() < 1e-3);
            solved += 1;
        }
    }
    // Every target is reachable by construction; restarts find nearly all of them.
    assert!(solved >= 18, "solved {solved} of 20");
    // Deterministic by seed.
    let target = arm.tcp(&random_q(&arm, &mut rng));
    let a = solve_ik(&arm, &target, &PANDA_READY, &cfg).unwrap();
    let b = solve_ik(&arm, &target, &PANDA_READY, &cfg).unwrap();
    assert_eq!(a, b);
    // 1.5 m away is beyond the Panda's ~0.86 m reach.
    let far = Se3::from_translation(Vector3::new(1.5, 0.0, 0.3));
    assert!(
        solve_ik(
            &arm,
            &far,
            &PANDA_READY,
            &IkConfig {
                restarts: 4,
                ..cfg.clone()
            }
        )
        .unwrap()
        .is_none()
    );
    let err = solve_ik(&arm, &far, &[0.0; 6], &cfg).unwrap_err();
    assert!(
        err.to_string().contains("seed_q") && err.to_string().contains("7 joint values"),
        "{err}"
    );
    let _ = Twist::zero();
}

#[test]
fn urdf_errors_name_the_link_or_joint() {
    let bad_geometry = edf_motion::PANDA_URDF.replacen(
        "<geometry><capsule radius=\"0.07\" length=\"0.16\"/></geometry>",
        "<geometry><box size=\"0.1 0.1 0.1\"/></geometry>",
        1,
    );
    let err = Arm::from_urdf_str(&bad_geometry, "x.urdf").unwrap_err();
    assert!(matches!(err, MotionError::Description { .. }));
    let msg = err.to_string();
    assert!(
        msg.starts_with("x.urdf:") && msg.contains("panda_link1") && msg.contains("box"),
        "{msg}"
    );

    let no_tcp = edf_motion::PANDA_URDF
        .replace("<link name=\"tcp\"/>", "")
        .replace("<child link=\"tcp\"/>", "<child link=\"tcp2\"/>");
    let msg = Arm::from_urdf_str(&no_tcp, "y.urdf")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("tcp"), "{msg}");

    let prismatic = edf_motion::PANDA_URDF.replacen(
        "name=\"panda_joint3\" type=\"revolute\"",
        "name=\"panda_joint3\" type=\"prismatic\"",
        1,
    );
    let msg = Arm::from_urdf_str(&prismatic, "z.urdf")
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("panda_joint3") && msg.contains("revolute or fixed"),
        "{msg}"
    );

    let msg = Arm::from_urdf_file(std::path::Path::new("/nonexistent/arm.urdf"))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("/nonexistent/arm.urdf"), "{msg}");
}

#[test]
fn capsules_cover_every_link_of_the_chain() {
    let arm = Arm::panda();
    let links: std::collections::BTreeSet<&str> =
        arm.capsules.iter().map(|c| c.link.as_str()).collect();
    for l in [
        "panda_link0",
        "panda_link1",
        "panda_link2",
        "panda_link3",
        "panda_link4",
        "panda_link5",
        "panda_link6",
        "panda_link7",
        "panda_hand",
        "panda_fingers",
    ] {
        assert!(links.contains(l), "{l}");
    }
    // The fingers ride with the last frame, 0.058–0.112 m along the palm's z from the flange.
    let k = arm.kinematics(&PANDA_READY);
    let fingers: Vec<_> = arm
        .capsules
        .iter()
        .zip(arm.capsules_world(&k))
        .filter(|(c, _)| c.link == "panda_fingers")
        .collect();
    assert_eq!(fingers.len(), 2);
    for (_, (a, b)) in fingers {
        let tip = a.z.min(b.z);
        // The finger tips' segment ends 0.011 m short of the tip, which sits 0.0072 m beyond the TCP.
        assert!(
            (tip - (k.tcp.translation().z - 0.0072 + 0.011)).abs() < 2e-4,
            "{tip}"
        );
    }
}
