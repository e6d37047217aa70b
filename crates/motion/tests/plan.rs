//! The trajectory optimizer's derivatives, the energy trait's gradient, and the two planners.

use edf_lie::{Se3, So3};
use edf_motion::synthetic::{plane, rim_energy, rim_grasp, sphere, top_down};
use edf_motion::trajectory::{Goal, Problem, TrajectoryConfig};
use edf_motion::{
    Arm, GraspEnergy, PANDA_READY, PlanConfig, PlanFailure, PointGrid, PoseSetEnergy, assess,
    plan_decoupled, plan_joint,
};
use nalgebra::Vector3;

struct FiniteDifferenceOnly(PoseSetEnergy);

impl GraspEnergy for FiniteDifferenceOnly {
    fn energies(&self, poses: &[Se3]) -> edf_motion::Result<Vec<f64>> {
        self.0.energies(poses)
    }
}

#[test]
fn default_energy_gradient_matches_the_closed_form() {
    let e = rim_energy(Vector3::new(0.5, 0.0, 0.1), 0.1, 12);
    let fd = FiniteDifferenceOnly(e.clone());
    for (k, g) in [
        top_down(Vector3::new(0.58, 0.03, 0.12), 0.4),
        top_down(Vector3::new(0.45, -0.05, 0.09), -1.0),
        Se3::new(
            So3::exp(&Vector3::new(2.0, 0.3, -0.2)),
            Vector3::new(0.5, 0.1, 0.1),
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let (ea, ga) = e.energy_and_gradient(&g).unwrap();
        let (ef, gf) = fd.energy_and_gradient(&g).unwrap();
        assert!((ea - ef).abs() < 1e-12);
        let (a, f) = (ga.to_rot_first(), gf.to_rot_first());
        assert!(
            (a - f).norm() < 1e-3 * (1.0 + a.norm()),
            "pose {k}: closed form {a} vs differences {f}"
        );
    }
}

#[test]
fn residual_jacobian_matches_finite_differences() {
    let arm = Arm::panda();
    // Points close to the arm's path so collision rows are active.
    let mut pts = plane((0.2, 0.7), (-0.3, 0.3), 0.0, 0.02);
    pts.extend(plane((0.3, 0.45), (-0.05, 0.05), 0.3, 0.01));
    let scene = PointGrid::new(&pts, 0.05).unwrap();
    let goal = top_down(Vector3::new(0.5, 0.05, 0.15), 0.3);
    let cfg = TrajectoryConfig {
        waypoints: 5,
        duration: 0.6,
        ..TrajectoryConfig::default()
    };
    let energy = rim_energy(Vector3::new(0.5, 0.0, 0.1), 0.1, 12);
    let mut x = Vec::new();
    for t in 1..=cfg.waypoints {
        for (j, q) in PANDA_READY.iter().enumerate() {
            x.push(q + 0.15 * (t as f64) * ((j as f64) * 0.7).sin());
        }
    }
    // An anchor 5 cm from the trajectory's final TCP: the trust region's hinge is active.
    let anchor = Se3::from_translation(Vector3::new(0.05, 0.0, 0.0)) * arm.tcp(&x[x.len() - 7..]);
    for goal in [
        Goal::Pose(goal),
        Goal::Energy(&energy),
        Goal::EnergyNear {
            energy: &energy,
            anchor,
            radius: 0.01,
        },
    ] {
        let p = Problem {
            arm: &arm,
            scene: &scene,
            start: PANDA_READY.to_vec(),
            goal,
            config: cfg.clone(),
        };
        let (r, jac) = p.residuals(&x).unwrap();
        assert!(r.iter().any(|v| *v != 0.0));
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for i in 0..x.len() {
            let mut xp = x.clone();
            let mut xm = x.clone();
            xp[i] += h;
            xm[i] -= h;
            let (rp, _) = p.residuals(&xp).unwrap();
            let (rm, _) = p.residuals(&xm).unwrap();
            for k in 0..r.len() {
                let fd = (rp[k] - rm[k]) / (2.0 * h);
                let err = (fd - jac[(k, i)]).abs() / (1.0 + fd.abs());
                worst = worst.max(err);
            }
        }
        assert!(worst < 1e-4, "worst relative Jacobian error {worst}");
    }
}

#[test]
fn decoupled_planning_reaches_a_grasp_over_the_table() {
    let arm = Arm::panda();
    let scene = PointGrid::new(&plane((0.1, 0.8), (-0.4, 0.4), 0.0, 0.02), 0.05).unwrap();
    let grasp = top_down(Vector3::new(0.5, 0.15, 0.08), 0.5);
    let cfg = PlanConfig::default();
    let plan = plan_decoupled(&arm, &scene, &PANDA_READY, &[grasp], &cfg).unwrap();
    let (traj, a) = plan.outcome.expect("reachable grasp over a bare table");
    let d = traj.grasp.inverse() * grasp;
    assert!(
        d.translation().norm() < 2e-3 && d.rotation().angle() < 0.02,
        "{:?}",
        d.translation()
    );
    assert!(
        a.min_clearance >= 0.0 && a.within_limits && a.max_velocity_ratio <= 1.0,
        "{a:?}"
    );
    // The pre-grasp is the approach distance above the grasp.
    assert!(a.approach_error.1 < 2e-3, "{a:?}");
    // Deterministic.
    let again = plan_decoupled(&arm, &scene, &PANDA_READY, &[grasp], &cfg).unwrap();
    assert_eq!(again.outcome.unwrap().0.waypoints, traj.waypoints);
}

#[test]
fn the_optimizer_goes_around_an_obstacle() {
    let arm = Arm::panda();
    let table = plane((0.1, 0.8), (-0.4, 0.4), 0.0, 0.02);
    let grasp = top_down(Vector3::new(0.45, -0.3, 0.08), 0.0);
    let cfg = PlanConfig::default();
    let free = PointGrid::new(&table, 0.05).unwrap();
    let (first, _) = plan_decoupled(&arm, &free, &PANDA_READY, &[grasp], &cfg)
        .unwrap()
        .outcome
        .unwrap();
    // A 10 cm ball of points on the first plan's TCP path, where it has covered 40 % of the
    // distance from the start to the pre-grasp.
    let n = first.waypoints.len() - 1;
    let tcp: Vec<Vector3<f64>> = first
        .waypoints
        .iter()
        .map(|q| *arm.tcp(q).translation())
        .collect();
    let half = 0.4 * (tcp[n - 1] - tcp[0]).norm();
    let wrist = *tcp.iter().find(|p| (*p - tcp[0]).norm() >= half).unwrap();
    let mut pts = table.clone();
    // A 10 cm ball of points (and its centre).
    pts.extend(sphere(wrist, 0.05, 400));
    pts.push([wrist.x, wrist.y, wrist.z]);
    let scene = PointGrid::new(&pts, 0.05).unwrap();
    let old = assess(&arm, &scene, &first, &cfg.trajectory, cfg.substeps);
    let mut at_start = first.clone();
    at_start.waypoints = vec![PANDA_READY.to_vec(); 2];
    let start_clearance = assess(&arm, &scene, &at_start, &cfg.trajectory, 1).min_clearance;
    assert!(
        start_clearance > 0.03,
        "the start must be clear of the ball: {start_clearance}"
    );
    assert!(
        old.min_clearance < 0.0,
        "the first plan runs through the ball: {old:?}"
    );
    let (traj, a) = plan_decoupled(&arm, &scene, &PANDA_READY, &[grasp], &cfg)
        .unwrap()
        .outcome
        .expect("the ball can be avoided");
    assert!(a.min_clearance >= 0.0, "{a:?}");
    let d = traj.grasp.inverse() * grasp;
    assert!(d.translation().norm() < 2e-3, "{:?}", d.translation());
}

#[test]
fn joint_optimization_reaches_grasps_that_decoupled_planning_cannot() {
    // A 30 cm wide ring of equally good top-down grasps (a large bowl's rim) at the edge of the
    // arm's reach: the rim's far side is out of reach, its near side is not. The candidates
    // (what a sampler would return) all lie on the far side.
    let arm = Arm::panda();
    let centre = Vector3::new(0.72, 0.0, 0.1);
    let energy = rim_energy(centre, 0.15, 36);
    let scene = PointGrid::new(&plane((0.1, 1.0), (-0.5, 0.5), 0.0, 0.03), 0.05).unwrap();
    let candidates: Vec<Se3> = [0.15f64, -0.25, 0.35]
        .iter()
        .map(|th| rim_grasp(centre, 0.15, *th))
        .collect();
    let cfg = PlanConfig::default();
    let decoupled = plan_decoupled(&arm, &scene, &PANDA_READY, &candidates, &cfg).unwrap();
    assert_eq!(
        *decoupled.outcome.as_ref().map(|_| ()).unwrap_err(),
        PlanFailure::IkInfeasible
    );
    let joint = plan_joint(&arm, &scene, &PANDA_READY, &candidates, &energy, &cfg).unwrap();
    let (traj, a) = joint
        .outcome
        .expect("the near part of the rim is reachable");
    assert!(a.min_clearance >= 0.0 && a.within_limits, "{a:?}");
    // The executed grasp is on the rim: its energy is near the ring's minimum.
    let e = energy.energies(&[traj.grasp]).unwrap()[0];
    let on_rim = energy.energies(&[energy.poses[9]]).unwrap()[0];
    assert!(
        e < on_rim + 0.5,
        "grasp energy {e} against {on_rim} on the rim; grasp {:?}",
        traj.grasp.translation()
    );
}

#[test]
fn a_trust_region_keeps_the_joint_grasp_near_its_candidate() {
    // A reachable rim; the candidate 3 cm outside it. Unbounded, the energy pulls the grasp
    // onto the rim; with a 1 cm trust region it stays within 1 cm of the candidate.
    let arm = Arm::panda();
    let centre = Vector3::new(0.5, 0.0, 0.1);
    let energy = rim_energy(centre, 0.1, 36);
    let scene = PointGrid::new(&plane((0.1, 1.0), (-0.5, 0.5), 0.0, 0.03), 0.05).unwrap();
    let candidate = rim_grasp(centre, 0.13, 0.2);
    let w = TrajectoryConfig::default().rotation_weight;
    let gap = |g: &Se3| {
        let v = (g.inverse() * candidate).log().to_rot_first();
        (w * w * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            + v[3] * v[3]
            + v[4] * v[4]
            + v[5] * v[5])
            .sqrt()
    };
    let mut cfg = PlanConfig::default();
    let free = plan_joint(&arm, &scene, &PANDA_READY, &[candidate], &energy, &cfg).unwrap();
    let (free, _) = free.outcome.expect("reachable");
    cfg.joint_trust_radius = Some(0.01);
    let held = plan_joint(&arm, &scene, &PANDA_READY, &[candidate], &energy, &cfg).unwrap();
    let (held, a) = held.outcome.expect("reachable");
    assert!(a.min_clearance >= 0.0 && a.within_limits, "{a:?}");
    assert!(
        gap(&free.grasp) > 0.02,
        "unbounded: moved {}",
        gap(&free.grasp)
    );
    assert!(
        gap(&held.grasp) < 0.0105,
        "trust region: moved {}",
        gap(&held.grasp)
    );
    // It still moved toward the rim, as far as the region lets it.
    assert!(
        gap(&held.grasp) > 0.008,
        "trust region: moved {}",
        gap(&held.grasp)
    );
}
