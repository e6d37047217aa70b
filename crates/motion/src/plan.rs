//! Two ways to plan a pick with an arm: decoupled (choose a grasp, then plan to it) and joint
//! (optimize the grasp and the trajectory together, the learned energy one cost term among the
//! others), and the checks every planned trajectory passes before it is executed.
//!
//! **Decoupled** ([`plan_decoupled`]): the sampler's grasp candidates in energy order; for each,
//! IK of the grasp (seeded at the start) and of the pre-grasp (seeded at the grasp's answer),
//! the trajectory optimizer with the grasp as a fixed goal from the straight joint-space path
//! start → pre-grasp → grasp (and, when that fails, from paths through raised via points,
//! [`PlanConfig::via_lifts`]), then [`assess`]; the first candidate that passes is executed.
//!
//! **Joint** ([`plan_joint`]): the same initializations for the first
//! [`PlanConfig::joint_starts`] candidates, but where IK does not converge the damped
//! least-squares descent's last configuration (the closest it reached within the limits) is
//! kept; each is optimized with the energy as the goal, so the grasp moves to where the energy
//! is low *and* the arm can reach without collision (optionally within a trust region around
//! its candidate, [`PlanConfig::joint_trust_radius`]); of those that pass [`assess`], the lowest
//! final energy is executed.

use std::time::Instant;

use edf_lie::Se3;
use nalgebra::Vector3;

use crate::arm::Arm;
use crate::distance::PointGrid;
use crate::energy::GraspEnergy;
use crate::error::Result;
use crate::ik::{IkConfig, descend, pose_gap, solve_ik};
use crate::trajectory::{Goal, Problem, Trajectory, TrajectoryConfig};

/// Why no trajectory was executed, as the evaluator labels it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanFailure {
    /// No candidate grasp (or its pre-grasp) has an IK solution within the joint limits.
    IkInfeasible,
    /// Every trajectory found comes closer to the scene than allowed.
    ArmCollision,
    /// Every trajectory found leaves the joint position or velocity limits.
    JointLimit,
}

impl PlanFailure {
    /// The failure label of the evaluation report.
    pub fn label(self) -> &'static str {
        match self {
            PlanFailure::IkInfeasible => "ik_infeasible",
            PlanFailure::ArmCollision => "arm_collision",
            PlanFailure::JointLimit => "joint_limit",
        }
    }
}

/// Settings of the planners.
#[derive(Debug, Clone)]
pub struct PlanConfig {
    /// IK settings.
    pub ik: IkConfig,
    /// Trajectory settings.
    pub trajectory: TrajectoryConfig,
    /// Candidates the decoupled planner tries, in energy order.
    pub max_candidates: usize,
    /// Candidates the joint planner starts from.
    pub joint_starts: usize,
    /// A trust region for the joint planner (m, in the trajectory's weighted pose metric,
    /// rotations at [`TrajectoryConfig::rotation_weight`] metres per radian): each grasp stays
    /// within it of the candidate it starts from ([`Goal::EnergyNear`]). `None`, the default, is
    /// SE(3)-DiF's formulation: the energy alone decides how far the grasp moves.
    pub joint_trust_radius: Option<f64>,
    /// Joint-space sub-steps per segment in [`assess`]'s clearance check.
    pub substeps: usize,
    /// Heights (m) by which the initial trajectories after the first lift the midpoint of the
    /// start → pre-grasp path: a gradient method cannot leave an obstacle it starts inside, so
    /// each plan tries the straight joint-space path, then paths through these via points.
    pub via_lifts: Vec<f64>,
    /// The largest grasp-pose error of a decoupled plan: position (m).
    pub goal_position_tolerance: f64,
    /// ... and rotation (rad).
    pub goal_rotation_tolerance: f64,
    /// The largest approach error: position (m) ...
    pub approach_position_tolerance: f64,
    /// ... and rotation (rad).
    pub approach_rotation_tolerance: f64,
}

impl Default for PlanConfig {
    fn default() -> Self {
        Self {
            ik: IkConfig::default(),
            trajectory: TrajectoryConfig::default(),
            max_candidates: 20,
            joint_starts: 4,
            joint_trust_radius: None,
            substeps: 4,
            via_lifts: vec![0.15, 0.3],
            goal_position_tolerance: 2e-3,
            goal_rotation_tolerance: 0.02,
            approach_position_tolerance: 2e-3,
            approach_rotation_tolerance: 0.02,
        }
    }
}

/// What [`assess`] measured on a trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    /// The smallest capsule–scene clearance over the waypoints and the sub-steps between them
    /// (m; capped at the query radius, 0.3 m, when nothing is nearer).
    pub min_clearance: f64,
    /// Every waypoint within the position limits.
    pub within_limits: bool,
    /// The largest `|Δq| / Δt` over the joints' velocity limits.
    pub max_velocity_ratio: f64,
    /// The approach's error: (rotation rad, position m).
    pub approach_error: (f64, f64),
    /// Length of the TCP's path through the waypoints (m).
    pub tcp_path_length: f64,
    /// Length of the joint-space path (rad, Euclidean).
    pub joint_path_length: f64,
}

/// The clearance query radius of [`assess`] (m).
pub const CLEARANCE_QUERY_RADIUS: f64 = 0.3;

/// One capsule of the arm at one sample of a trajectory ([`swept_capsules`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweptCapsule {
    /// The capsule's index in [`Arm::capsules`].
    pub capsule: usize,
    /// One end of its segment in the world.
    pub a: Vector3<f64>,
    /// The other end.
    pub b: Vector3<f64>,
}

/// The capsules the planners check, in the world, along a trajectory: `substeps` joint-space
/// sub-steps per segment (the segment's end included, so `q_1 … q_T`), per sub-step the capsules
/// of every link but the base and the first link (they stand on the table); on the last segment,
/// the approach, the palm and fingers close in on the object by design and the grasp-exempt
/// links ([`TrajectoryConfig::grasp_exempt_links`]) are left out. What [`assess`] measures and
/// what an evaluator checks against the true scene.
pub fn swept_capsules(
    arm: &Arm,
    waypoints: &[Vec<f64>],
    cfg: &TrajectoryConfig,
    substeps: usize,
) -> Vec<Vec<SweptCapsule>> {
    let tt = waypoints.len().saturating_sub(1);
    let sub = substeps.max(1);
    let mut out = Vec::with_capacity(tt * sub);
    for t in 1..=tt {
        let (a, b) = (&waypoints[t - 1], &waypoints[t]);
        let approach = t == tt;
        for s in 1..=sub {
            let q = lerp(a, b, s as f64 / sub as f64);
            let k = arm.kinematics(&q);
            out.push(
                arm.capsules
                    .iter()
                    .zip(arm.capsules_world(&k))
                    .enumerate()
                    .filter(|(_, (cap, _))| {
                        cap.frame >= 2 && !(approach && cfg.grasp_exempt_links.contains(&cap.link))
                    })
                    .map(|(capsule, (_, (a, b)))| SweptCapsule { capsule, a, b })
                    .collect(),
            );
        }
    }
    out
}

/// Measures a trajectory: clearance (with `substeps` joint-space sub-steps per segment, the same
/// links checked as in the optimizer; [`swept_capsules`]), limits, velocities, the approach and
/// path lengths.
pub fn assess(
    arm: &Arm,
    scene: &PointGrid,
    traj: &Trajectory,
    cfg: &TrajectoryConfig,
    substeps: usize,
) -> Assessment {
    let w = &traj.waypoints;
    let tt = w.len() - 1;
    let dt = cfg.duration / tt as f64;
    let mut min_clearance = CLEARANCE_QUERY_RADIUS;
    let mut max_velocity_ratio: f64 = 0.0;
    let mut tcp_path_length = 0.0;
    let mut joint_path_length = 0.0;
    let within_limits = w.iter().all(|q| arm.within_limits(q, 0.0));
    let tcp: Vec<Se3> = w.iter().map(|q| arm.tcp(q)).collect();
    for t in 1..=tt {
        let (a, b) = (&w[t - 1], &w[t]);
        for (j, jt) in arm.joints.iter().enumerate() {
            max_velocity_ratio = max_velocity_ratio.max((b[j] - a[j]).abs() / dt / jt.velocity);
        }
        joint_path_length += a
            .iter()
            .zip(b)
            .map(|(x, y)| (y - x).powi(2))
            .sum::<f64>()
            .sqrt();
        tcp_path_length += (tcp[t].translation() - tcp[t - 1].translation()).norm();
    }
    for c in swept_capsules(arm, w, cfg, substeps).iter().flatten() {
        let r = arm.capsules[c.capsule].radius;
        if let Some(hit) = scene.closest_to_segment(&c.a, &c.b, r + CLEARANCE_QUERY_RADIUS) {
            min_clearance = min_clearance.min(hit.distance - r);
        }
    }
    let s = Se3::from_translation(Vector3::new(0.0, 0.0, cfg.approach));
    let approach_error = pose_gap(&(tcp[tt - 1] * s), &tcp[tt]);
    Assessment {
        min_clearance,
        within_limits,
        max_velocity_ratio,
        approach_error,
        tcp_path_length,
        joint_path_length,
    }
}

/// One planner's answer.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The trajectory to execute and its assessment, or why there is none.
    pub outcome: std::result::Result<(Trajectory, Assessment), PlanFailure>,
    /// The candidate the executed plan started from (its index in the candidate list).
    pub candidate: Option<usize>,
    /// The executed grasp's energy under the model (when the planner knows it).
    pub energy: Option<f64>,
    /// Wall-clock planning time (s).
    pub seconds: f64,
    /// Trajectory optimizations run.
    pub optimizations: usize,
}

fn pregrasp(grasp: &Se3, approach: f64) -> Se3 {
    *grasp * Se3::from_translation(Vector3::new(0.0, 0.0, -approach))
}

fn interpolate(start: &[f64], pre: &[f64], grasp: &[f64], waypoints: usize) -> Vec<Vec<f64>> {
    let mut out: Vec<Vec<f64>> = (1..waypoints)
        .map(|t| lerp(start, pre, t as f64 / (waypoints - 1) as f64))
        .collect();
    out.push(grasp.to_vec());
    out
}

fn lerp(a: &[f64], b: &[f64], u: f64) -> Vec<f64> {
    a.iter().zip(b).map(|(x, y)| x + (y - x) * u).collect()
}

/// The initial trajectories of one plan: the straight joint-space path start → pre-grasp →
/// grasp, then one through a via configuration per [`PlanConfig::via_lifts`] (IK of the
/// path's midpoint TCP raised by the lift, seeded at the midpoint; skipped when IK fails).
fn initializations(
    arm: &Arm,
    start: &[f64],
    pre: &[f64],
    grasp: &[f64],
    cfg: &PlanConfig,
) -> Result<Vec<Vec<Vec<f64>>>> {
    let tt = cfg.trajectory.waypoints;
    let mut out = vec![interpolate(start, pre, grasp, tt)];
    let mid = lerp(start, pre, 0.5);
    let mid_tcp = arm.tcp(&mid);
    for &lift in &cfg.via_lifts {
        let target = Se3::from_translation(Vector3::new(0.0, 0.0, lift)) * mid_tcp;
        let Some(via) = solve_ik(
            arm,
            &target,
            &mid,
            &IkConfig {
                restarts: 0,
                ..cfg.ik.clone()
            },
        )?
        else {
            continue;
        };
        let half = (tt - 1) as f64 / 2.0;
        let mut w: Vec<Vec<f64>> = (1..tt)
            .map(|t| {
                let t = t as f64;
                if t <= half {
                    lerp(start, &via.q, t / half)
                } else {
                    lerp(&via.q, pre, (t - half) / half)
                }
            })
            .collect();
        w.push(grasp.to_vec());
        out.push(w);
    }
    Ok(out)
}

fn verdict(a: &Assessment, cfg: &PlanConfig) -> std::result::Result<(), PlanFailure> {
    if !a.within_limits || a.max_velocity_ratio > 1.0 {
        return Err(PlanFailure::JointLimit);
    }
    if a.min_clearance < 0.0 {
        return Err(PlanFailure::ArmCollision);
    }
    if a.approach_error.0 > cfg.approach_rotation_tolerance
        || a.approach_error.1 > cfg.approach_position_tolerance
    {
        // The straight approach is not reproduced: the pre-grasp is out of reach.
        return Err(PlanFailure::IkInfeasible);
    }
    Ok(())
}

fn worst(failures: &[PlanFailure]) -> PlanFailure {
    // Report the failure that got furthest: a collision or a limit means IK succeeded.
    if failures.contains(&PlanFailure::ArmCollision) {
        PlanFailure::ArmCollision
    } else if failures.contains(&PlanFailure::JointLimit) {
        PlanFailure::JointLimit
    } else {
        PlanFailure::IkInfeasible
    }
}

/// Decoupled planning over `candidates` (grasp poses in the order to try, best first).
pub fn plan_decoupled(
    arm: &Arm,
    scene: &PointGrid,
    start: &[f64],
    candidates: &[Se3],
    cfg: &PlanConfig,
) -> Result<Plan> {
    arm.check_configuration(start, "start")?;
    let clock = Instant::now();
    let mut failures = Vec::new();
    let mut optimizations = 0;
    for (i, grasp) in candidates.iter().take(cfg.max_candidates).enumerate() {
        let Some(qg) = solve_ik(arm, grasp, start, &cfg.ik)? else {
            failures.push(PlanFailure::IkInfeasible);
            continue;
        };
        let Some(qp) = solve_ik(
            arm,
            &pregrasp(grasp, cfg.trajectory.approach),
            &qg.q,
            &cfg.ik,
        )?
        else {
            failures.push(PlanFailure::IkInfeasible);
            continue;
        };
        let problem = Problem {
            arm,
            scene,
            start: start.to_vec(),
            goal: Goal::Pose(*grasp),
            config: cfg.trajectory.clone(),
        };
        for init in initializations(arm, start, &qp.q, &qg.q, cfg)? {
            let traj = problem.optimize(&init)?;
            optimizations += 1;
            let a = assess(arm, scene, &traj, &cfg.trajectory, cfg.substeps);
            let (rot, pos) = pose_gap(&traj.grasp, grasp);
            let goal_ok = rot <= cfg.goal_rotation_tolerance && pos <= cfg.goal_position_tolerance;
            match verdict(&a, cfg) {
                Ok(()) if goal_ok => {
                    return Ok(Plan {
                        outcome: Ok((traj, a)),
                        candidate: Some(i),
                        energy: None,
                        seconds: clock.elapsed().as_secs_f64(),
                        optimizations,
                    });
                }
                Ok(()) => failures.push(PlanFailure::IkInfeasible),
                Err(f) => failures.push(f),
            }
        }
    }
    Ok(Plan {
        outcome: Err(worst(&failures)),
        candidate: None,
        energy: None,
        seconds: clock.elapsed().as_secs_f64(),
        optimizations,
    })
}

/// Joint grasp-and-trajectory optimization from the first [`PlanConfig::joint_starts`]
/// `candidates`, with `energy` as the goal.
pub fn plan_joint(
    arm: &Arm,
    scene: &PointGrid,
    start: &[f64],
    candidates: &[Se3],
    energy: &dyn GraspEnergy,
    cfg: &PlanConfig,
) -> Result<Plan> {
    arm.check_configuration(start, "start")?;
    let clock = Instant::now();
    let mut failures = Vec::new();
    let mut best: Option<(f64, usize, Trajectory, Assessment)> = None;
    let mut optimizations = 0;
    for (i, grasp) in candidates.iter().take(cfg.joint_starts).enumerate() {
        let qg = match solve_ik(arm, grasp, start, &cfg.ik)? {
            Some(s) => s.q,
            None => {
                let mut q = start.to_vec();
                descend(arm, grasp, &mut q, &cfg.ik);
                q
            }
        };
        let pre = pregrasp(&arm.tcp(&qg), cfg.trajectory.approach);
        let qp = match solve_ik(arm, &pre, &qg, &cfg.ik)? {
            Some(s) => s.q,
            None => {
                let mut q = qg.clone();
                descend(arm, &pre, &mut q, &cfg.ik);
                q
            }
        };
        let problem = Problem {
            arm,
            scene,
            start: start.to_vec(),
            goal: match cfg.joint_trust_radius {
                Some(radius) => Goal::EnergyNear {
                    energy,
                    anchor: *grasp,
                    radius,
                },
                None => Goal::Energy(energy),
            },
            config: cfg.trajectory.clone(),
        };
        for init in initializations(arm, start, &qp, &qg, cfg)? {
            let traj = problem.optimize(&init)?;
            optimizations += 1;
            let a = assess(arm, scene, &traj, &cfg.trajectory, cfg.substeps);
            match verdict(&a, cfg) {
                Ok(()) => {
                    let e = traj.energy.unwrap_or(f64::INFINITY);
                    if best.as_ref().is_none_or(|b| e < b.0) {
                        best = Some((e, i, traj, a));
                    }
                    // A feasible trajectory from this start: the later initializations of the
                    // same start only matter when this one fails.
                    break;
                }
                Err(f) => failures.push(f),
            }
        }
    }
    let seconds = clock.elapsed().as_secs_f64();
    Ok(match best {
        Some((e, i, traj, a)) => Plan {
            outcome: Ok((traj, a)),
            candidate: Some(i),
            energy: Some(e),
            seconds,
            optimizations,
        },
        None => Plan {
            outcome: Err(worst(&failures)),
            candidate: None,
            energy: None,
            seconds,
            optimizations,
        },
    })
}
