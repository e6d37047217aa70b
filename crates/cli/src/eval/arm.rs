//! Arm mode of `edf eval` (`--arm decoupled|joint`): the pick is planned for a Franka Panda
//! (`edf-motion`) standing beside the table, and only a pose the arm reaches without collision
//! is executed.
//!
//! Per pick: the trained policy samples and ranks its candidates as usual; then
//! - `decoupled` plans to the kept candidates in critic order and executes the first one with a
//!   feasible trajectory (`edf_motion::plan_decoupled`);
//! - `joint` optimizes grasp and trajectory together from the first kept candidates, the critic's
//!   energy on the observed scene one cost term (`edf_motion::plan_joint`; the critic's
//!   exact gradient by autodiff, [`CriticEnergy`]).
//!
//! The planners check collisions against the observed scene cloud; the arm's start is Franka's
//! ready configuration. When no trajectory passes, the episode ends with the planner's label
//! (`ik_infeasible`, `arm_collision`, `joint_limit`). The executed trajectory then goes to the
//! evaluator as an [`ArmSweep`] (the capsules the planners check, at the planners' sub-steps):
//! it is measured against the scene's true geometry, and a penetration ends the episode as
//! `arm_contact`. The sweep carries the motion to the pre-grasp too ([`chain`], an
//! `ArmMotion`): the evaluator simulates the arm along it as a rapier multibody under joint
//! position control (a touch of the scene is `arm_contact`); the floating gripper grasps from
//! where the arm stopped, and with `--arm-through pick` (the default) the arm stays and follows
//! the hand through the pick test (docs/MOTION.md). The place is the trained policy's,
//! unchanged.
//! `--arm-trust-mm` bounds how far `joint` moves each grasp from its sample.

use std::cell::RefCell;
use std::time::Instant;

use edf_lie::{Se3, So3};
use edf_motion::{Arm, GraspEnergy, PANDA_READY, PlanConfig, PlanFailure, PointGrid};
use edf_sampler::EnergyField;
use edf_sim::eval::{
    ArmCapsule, ArmChain, ArmFailure, ArmFrame, ArmJoint, ArmMotion, ArmSweep, Decision,
    Policy as SimPolicy, PolicyError,
};
use edf_sim::observe::Observation;
use nalgebra::{Point3, Vector3};

use super::policies::{Decided, Trained};
use super::policy::{ArmRecord, encode};
use super::se3dif::Se3DifPolicy;
use crate::run::Stage;

/// Which planner the arm mode runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ArmPlanner {
    /// Sample grasps, then plan to the best reachable one.
    Decoupled,
    /// Optimize the grasp and the trajectory together with the critic's energy as a cost.
    Joint,
}

impl ArmPlanner {
    /// The name on the command line and in the report.
    pub fn name(self) -> &'static str {
        match self {
            ArmPlanner::Decoupled => "decoupled",
            ArmPlanner::Joint => "joint",
        }
    }
}

/// How far the simulated arm carries the hand ([`edf_sim::eval::ArmMotion::through_pick`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ArmThrough {
    /// Through the whole pick test: the arm follows the hand through the approach, the
    /// closing, the lift and the shake, its touches and its reach checked all along.
    #[default]
    Pick,
    /// To the pre-grasp only: the arm leaves there and the floating gripper picks alone.
    Pregrasp,
}

impl ArmThrough {
    /// The name on the command line and in the report.
    pub fn name(self) -> &'static str {
        match self {
            ArmThrough::Pick => "pick",
            ArmThrough::Pregrasp => "pregrasp",
        }
    }
}

/// Parses `--arm-base X,Y,YAW` (metres, metres, degrees).
///
/// # Errors
/// When it is not three finite numbers.
pub fn parse_base(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("expected X,Y,YAW (metres, metres, degrees): {e}"))?;
    match v.as_slice() {
        [x, y, yaw] if v.iter().all(|a| a.is_finite()) => Ok([*x, *y, *yaw]),
        _ => Err(format!("expected three finite numbers X,Y,YAW, got {s:?}")),
    }
}

/// Parses `--arm-trust-mm` (a positive, finite number of millimetres).
///
/// # Errors
/// When it is not one.
pub fn parse_trust_mm(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!(
            "expected a positive number of millimetres, got {s:?}"
        )),
    }
}

/// The arm's base pose from `[x, y, yaw°]`.
pub fn base_pose(b: [f64; 3]) -> Se3 {
    Se3::new(
        So3::exp(&Vector3::new(0.0, 0.0, b[2].to_radians())),
        Vector3::new(b[0], b[1], 0.0),
    )
}

/// The pick critic on one observation, as a [`GraspEnergy`] (its exact gradient by autodiff,
/// `edf_model::ModelEnergyField::energies_and_gradients`).
pub struct CriticEnergy<'a> {
    field: RefCell<edf_model::ModelEnergyField<'a>>,
}

impl GraspEnergy for CriticEnergy<'_> {
    fn energies(&self, poses: &[Se3]) -> edf_motion::Result<Vec<f64>> {
        let mut out = vec![0.0; poses.len()];
        self.field
            .borrow_mut()
            .energy(poses, &mut out)
            .map_err(|e| edf_motion::MotionError::Energy(e.to_string()))?;
        Ok(out)
    }

    fn energy_and_gradient(&self, pose: &Se3) -> edf_motion::Result<(f64, edf_lie::Twist)> {
        let (e, g) = self
            .field
            .borrow()
            .energies_and_gradients(std::slice::from_ref(pose))
            .map_err(|e| edf_motion::MotionError::Energy(e.to_string()))?;
        Ok((e[0], g[0]))
    }
}

/// An SE(3)-DiF model on one encoded observation, as a [`GraspEnergy`] at diffusion time `t`
/// (its sampler ends at `LangevinConfig::eps`, 1e-3): the energies of TCP poses and their exact
/// body-frame gradient, from the model's score (`Se3DifModel::energy_and_score`: `∂E/∂δ_ω` of
/// `R exp(δ_ω)`, already body-frame, and `∂E/∂δ_ν` of a world-frame translation, turned into the
/// body frame by `Rᵀ`, since `H exp(ξ)` moves the TCP by `R ν` to first order).
pub struct Se3DifEnergy<'a> {
    /// The model.
    pub model: &'a edf_se3dif::Se3DifModel,
    /// The encoded observation.
    pub cond: edf_se3dif::Conditioning,
    /// The diffusion time the energy is read at.
    pub t: f64,
}

impl GraspEnergy for Se3DifEnergy<'_> {
    fn energies(&self, poses: &[Se3]) -> edf_motion::Result<Vec<f64>> {
        self.model
            .energy(&self.cond, poses, self.t)
            .map_err(|e| edf_motion::MotionError::Energy(e.to_string()))
    }

    fn energy_and_gradient(&self, pose: &Se3) -> edf_motion::Result<(f64, edf_lie::Twist)> {
        let (e, s) = self
            .model
            .energy_and_score(&self.cond, std::slice::from_ref(pose), self.t)
            .map_err(|e| edf_motion::MotionError::Energy(e.to_string()))?;
        let s = s[0];
        let nu_world = Vector3::new(s[3], s[4], s[5]);
        let nu_body = pose.rotation().matrix().transpose() * nu_world;
        Ok((
            e[0],
            edf_lie::Twist::new(Vector3::new(s[0], s[1], s[2]), nu_body),
        ))
    }
}

/// A policy whose picks the arm can plan: its own pick decision (the candidates, ranked,
/// in [`StageSample::kept`](super::policy::StageSample::kept)) and its learned grasp energy on
/// the pick observation, the joint planner's cost.
pub trait ArmPlannable: SimPolicy<Record = Decided> {
    /// The energy of TCP poses on `obs`. Any draws come from a copy of the episode's stream,
    /// so that the place stage sees the same stream as without the arm.
    ///
    /// # Errors
    /// A render, an encoding or the model failing.
    fn pick_energy<'s>(
        &'s self,
        obs: &Observation<'_>,
    ) -> Result<Box<dyn GraspEnergy + 's>, PolicyError>;
}

impl ArmPlannable for Trained<'_, '_> {
    fn pick_energy<'s>(
        &'s self,
        obs: &Observation<'_>,
    ) -> Result<Box<dyn GraspEnergy + 's>, PolicyError> {
        let scene = obs.scene_cloud().map_err(PolicyError::failed)?;
        let grasp = obs.grasp_cloud().map_err(PolicyError::failed)?;
        let models = &self.policy.pick;
        let mut rng = self.rng.clone();
        let (es, eg) =
            encode(models.critic, scene, grasp, "pick", &mut rng).map_err(PolicyError::failed)?;
        Ok(Box::new(CriticEnergy {
            field: RefCell::new(models.critic.energy_field(es, eg, models.critic_t)),
        }))
    }
}

impl ArmPlannable for Se3DifPolicy<'_> {
    fn pick_energy<'s>(
        &'s self,
        obs: &Observation<'_>,
    ) -> Result<Box<dyn GraspEnergy + 's>, PolicyError> {
        let mut rng = self.rng.clone();
        let scene = obs.scene_cloud().map_err(PolicyError::failed)?;
        let models = self.models;
        let cond = models
            .encode(Stage::Pick, scene, None, obs.task_step().object, &mut rng)
            .map_err(|e| PolicyError::failed(format!("{e:#}")))?;
        // The energy at the sampler's final time.
        Ok(Box::new(Se3DifEnergy {
            model: &models.pick,
            cond,
            t: models.sampler.config().eps,
        }))
    }
}

/// A policy with its pick planned for an arm: the trained EDF policy ([`Trained`], the
/// critic's energy) or the SE(3)-DiF baseline ([`Se3DifPolicy`], its pick model's energy).
pub struct ArmPlanned<'p, P> {
    /// The policy (its place is used unchanged).
    pub inner: P,
    /// The arm, its base placed.
    pub arm: &'p Arm,
    /// Which planner.
    pub planner: ArmPlanner,
    /// The planners' settings.
    pub config: &'p PlanConfig,
    /// How far the simulated arm carries the hand.
    pub through: ArmThrough,
}

fn label(f: PlanFailure) -> ArmFailure {
    match f {
        PlanFailure::IkInfeasible => ArmFailure::IkInfeasible,
        PlanFailure::ArmCollision => ArmFailure::ArmCollision,
        PlanFailure::JointLimit => ArmFailure::JointLimit,
    }
}

impl<P: ArmPlannable> SimPolicy for ArmPlanned<'_, P> {
    type Record = Decided;

    fn pick(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        let mut d = self.inner.pick(obs)?;
        let sample = &mut d.record.sample;
        let scene = obs.scene_cloud().map_err(PolicyError::failed)?;
        let pts: Vec<[f64; 3]> = scene
            .points()
            .iter()
            .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
            .collect();
        let grid = PointGrid::new(&pts, 0.05).map_err(PolicyError::failed)?;
        let candidates: Vec<Se3> = sample.kept.iter().map(|k| k.pose).collect();
        let t = Instant::now();
        let (plan, energy) = match self.planner {
            ArmPlanner::Decoupled => (
                edf_motion::plan_decoupled(self.arm, &grid, &PANDA_READY, &candidates, self.config),
                None,
            ),
            ArmPlanner::Joint => {
                let energy = self.inner.pick_energy(obs)?;
                let plan = edf_motion::plan_joint(
                    self.arm,
                    &grid,
                    &PANDA_READY,
                    &candidates,
                    energy.as_ref(),
                    self.config,
                );
                (plan, Some(energy))
            }
        };
        let plan = plan.map_err(PolicyError::failed)?;
        let plan_s = t.elapsed().as_secs_f64();
        let (traj, a) = match plan.outcome {
            Ok(ok) => ok,
            Err(f) => {
                return Err(PolicyError::Arm {
                    failure: label(f),
                    source: format!(
                        "{} planning found no trajectory to any of {} candidates in {plan_s:.1} s",
                        self.planner.name(),
                        candidates.len()
                    )
                    .into(),
                });
            }
        };
        let arm_sweep = sweep(self.arm, &traj.waypoints, self.config, self.through);
        let candidate = plan.candidate.unwrap_or(0);
        // The joint planner's grasp is scored by the energy it optimized; the decoupled
        // planner executes a kept sample (within the planner's tolerance), scored by the
        // ranking.
        let e = match &energy {
            Some(energy) => energy
                .energies(&[traj.grasp])
                .map_err(PolicyError::failed)?[0],
            None => sample.kept[candidate].energy,
        };
        sample.chosen = candidate;
        sample.best = traj.grasp.to_isometry();
        sample.arm = Some(ArmRecord {
            planner: self.planner.name().to_owned(),
            candidate,
            plan_s,
            optimizations: plan.optimizations,
            tcp_path_m: a.tcp_path_length,
            joint_path_rad: a.joint_path_length,
            min_clearance_m: a.min_clearance,
            energy: e,
            waypoints: traj.waypoints,
        });
        d.tcp = sample.best;
        d.arm = Some(arm_sweep);
        Ok(d)
    }

    fn place(&mut self, obs: &Observation<'_>) -> Result<Decision<Decided>, PolicyError> {
        self.inner.place(obs)
    }
}

/// The arm's motion along `waypoints` as the evaluator checks and executes it: the planners'
/// checked capsules at their sub-steps (`edf_motion::swept_capsules`), and the trajectory from
/// the start to the pre-grasp (every waypoint but the last, the grasp: the approach is the
/// pick test's) for the evaluator's simulated arm, each segment in the planner's time, the arm
/// then carrying the hand as `through` says.
pub fn sweep(
    arm: &Arm,
    waypoints: &[Vec<f64>],
    config: &PlanConfig,
    through: ArmThrough,
) -> ArmSweep {
    let samples = edf_motion::swept_capsules(arm, waypoints, &config.trajectory, config.substeps)
        .into_iter()
        .map(|caps| {
            caps.into_iter()
                .map(|c| {
                    let cap = &arm.capsules[c.capsule];
                    ArmCapsule {
                        link: cap.link.clone(),
                        a: Point3::from(c.a),
                        b: Point3::from(c.b),
                        radius: cap.radius,
                    }
                })
                .collect()
        })
        .collect();
    // Every waypoint but the grasp, one per segment.
    let segments = waypoints.len().saturating_sub(1).max(1);
    ArmSweep {
        samples,
        motion: Some(ArmMotion {
            chain: chain(arm),
            waypoints: waypoints[..segments].to_vec(),
            segment_time: config.trajectory.duration / segments as f64,
            through_pick: through == ArmThrough::Pick,
        }),
    }
}

/// The arm as the evaluator simulates it: its joints with their limits and torques, the
/// capsules and masses of each actuated frame, the TCP offset, and as its hand the links
/// rigidly attached beyond the last joint's child (the Panda's `panda_hand` and
/// `panda_fingers`: the evaluator's floating gripper stands for them during the pick).
pub fn chain(arm: &Arm) -> ArmChain {
    let mut frames: Vec<ArmFrame> = arm
        .frame_masses
        .iter()
        .map(|&mass| ArmFrame {
            mass,
            capsules: Vec::new(),
        })
        .collect();
    for c in &arm.capsules {
        frames[c.frame].capsules.push(ArmCapsule {
            link: c.link.clone(),
            a: Point3::from(c.a),
            b: Point3::from(c.b),
            radius: c.radius,
        });
    }
    ArmChain {
        base: arm.base.to_isometry(),
        joints: arm
            .joints
            .iter()
            .map(|j| ArmJoint {
                name: j.name.clone(),
                origin: j.origin.to_isometry(),
                axis: j.axis,
                lower: j.lower,
                upper: j.upper,
                velocity: j.velocity,
                effort: j.effort,
            })
            .collect(),
        frames,
        tcp: arm.tcp_offset.to_isometry(),
        hand: hand_links(arm),
    }
}

/// The links with capsules on the last actuated frame other than that frame's own link, by
/// name.
fn hand_links(arm: &Arm) -> Vec<String> {
    let last = arm.frames.len() - 1;
    let mut out: Vec<String> = Vec::new();
    for c in &arm.capsules {
        if c.frame == last && c.link != arm.frames[last] && !out.contains(&c.link) {
            out.push(c.link.clone());
        }
    }
    out.sort();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The SE(3)-DiF energy's exact body-frame gradient equals central differences of its
    /// energies along `H exp(ξ)`, at a tilted pose away from the scene centroid (so that a
    /// frame mix-up between world and body translation would show).
    #[test]
    fn se3dif_energy_gradient_matches_central_differences_in_the_body_frame() {
        use candle_core::DType;
        let cfg = edf_se3dif::Se3DifConfig::cpu(false);
        let (model, _) = edf_se3dif::Se3DifModel::init(&cfg, 5, DType::F64).unwrap();
        let scene: Vec<[f32; 3]> = (0..200)
            .map(|i| {
                let a = i as f32 * 0.7;
                [
                    0.5 + 0.04 * a.cos(),
                    0.1 + 0.04 * a.sin(),
                    0.02 + 0.0005 * i as f32,
                ]
            })
            .collect();
        let cond = model.encode(&scene, None).unwrap();
        let energy = Se3DifEnergy {
            model: &model,
            cond,
            t: 0.3,
        };
        let pose = Se3::new(
            So3::exp(&Vector3::new(2.6, 0.7, -0.4)),
            Vector3::new(0.53, 0.06, 0.15),
        );
        let (e, g) = energy.energy_and_gradient(&pose).unwrap();
        assert!((e - energy.energies(&[pose]).unwrap()[0]).abs() < 1e-12);
        // Steps of 1e-6 (rad, m) in f64: the feature net is piecewise linear (ReLU), and the
        // trait's default steps (1 mrad, 0.5 mm) already cross enough kinks here to move the
        // translation part by a third (measured).
        let h = 1e-6;
        let mut fd = nalgebra::Vector6::zeros();
        for k in 0..6 {
            let mut v = nalgebra::Vector6::zeros();
            v[k] = h;
            let p = pose * Se3::exp(&edf_lie::Twist::from_rot_first(&v));
            let m = pose * Se3::exp(&edf_lie::Twist::from_rot_first(&-v));
            let e = energy.energies(&[p, m]).unwrap();
            fd[k] = (e[0] - e[1]) / (2.0 * h);
        }
        let exact = g.to_rot_first();
        assert!(fd.norm() > 1e-3, "a flat energy tests nothing: {fd}");
        assert!(
            (exact - fd).norm() < 1e-6 * fd.norm(),
            "exact {exact} vs differences {fd}"
        );
    }

    /// The evaluator's chain is the planner's arm: the same frames and TCP at any
    /// configuration, the same capsules and masses per frame, the trajectory but its last
    /// waypoint.
    #[test]
    fn the_simulated_chain_is_the_planned_arm() {
        let arm = Arm::panda().with_base(base_pose([-0.85, 0.1, 30.0]));
        let c = chain(&arm);
        for q in [
            PANDA_READY.to_vec(),
            vec![0.3, -0.4, 0.5, -2.0, 0.2, 1.9, -0.6],
            vec![-1.0, 1.0, -2.0, -0.5, 2.0, 0.5, 2.5],
        ] {
            let k = arm.kinematics(&q);
            for (a, b) in c.frames_at(&q).iter().zip(&k.frames) {
                assert!((a.to_homogeneous() - b.to_isometry().to_homogeneous()).norm() < 1e-12);
            }
            let d = c.tcp_at(&q).to_homogeneous() - k.tcp.to_isometry().to_homogeneous();
            assert!(d.norm() < 1e-12, "{d}");
        }
        assert_eq!(c.frames.len(), arm.frame_masses.len());
        let caps: usize = c.frames.iter().map(|f| f.capsules.len()).sum();
        assert_eq!(caps, arm.capsules.len());
        assert!(
            c.frames[7]
                .capsules
                .iter()
                .any(|k| k.link == "panda_fingers")
        );
        let waypoints = vec![PANDA_READY.to_vec(); 5];
        let s = sweep(&arm, &waypoints, &PlanConfig::default(), ArmThrough::Pick);
        let m = s.motion.expect("a planned sweep carries its motion");
        assert!(m.through_pick);
        assert_eq!(m.chain.hand, ["panda_fingers", "panda_hand"]);
        assert!(
            !sweep(
                &arm,
                &waypoints,
                &PlanConfig::default(),
                ArmThrough::Pregrasp
            )
            .motion
            .unwrap()
            .through_pick
        );
        assert_eq!(m.waypoints.len(), 4);
        assert!((m.segment_time - PlanConfig::default().trajectory.duration / 4.0).abs() < 1e-12);
    }

    #[test]
    fn the_base_parses_and_the_defaults_agree() {
        assert_eq!(
            parse_base("-0.6,0,0").unwrap(),
            super::super::EvalArgs::defaults().arm_base
        );
        assert_eq!(parse_base(" 0.1, -0.2 ,90").unwrap(), [0.1, -0.2, 90.0]);
        assert_eq!(parse_trust_mm(" 10 ").unwrap(), 10.0);
        for bad in ["0", "-1", "inf", "x"] {
            assert!(
                parse_trust_mm(bad).unwrap_err().contains("millimetres"),
                "{bad}"
            );
        }
        for bad in ["1,2", "1,2,3,4", "a,b,c", "1,nan,0", ""] {
            let e = parse_base(bad).unwrap_err();
            assert!(e.contains("X,Y,YAW"), "{bad}: {e}");
        }
        let b = base_pose([0.5, 0.1, 90.0]);
        assert!((b.rotation().rotate(&Vector3::x()) - Vector3::y()).norm() < 1e-12);
        assert_eq!(*b.translation(), Vector3::new(0.5, 0.1, 0.0));
    }

    #[test]
    fn planner_failures_map_to_the_report_labels() {
        for (f, l) in [
            (PlanFailure::IkInfeasible, "ik_infeasible"),
            (PlanFailure::ArmCollision, "arm_collision"),
            (PlanFailure::JointLimit, "joint_limit"),
        ] {
            assert_eq!(label(f).label(), l);
            assert_eq!(f.label(), l);
        }
    }
}
