//! The pick test, the place test, the object-only place check and the legacy z-drop test.

use super::EvalError;
use super::arm::ArmController;
use super::chain::ArmStop;
use super::checks;
use super::outcome::{
    ArmFailure, EpisodeOutcome, PickFailure, PickOutcome, PlaceFailure, PlaceOutcome, StepOutcome,
    ZDropOutcome,
};
use super::policy::{Given, Policy, PolicyError};
use super::world::{
    EvalParams, Include, Owner, SceneShapes, SimWorld, Trace, held_parts, interp, shift,
};
use crate::convert;
use crate::gripper::Gripper;
use crate::observe::{Grasp, ObservedClouds, Observer};
use crate::scene::Scene;
use crate::spec::{EpisodeSpec, Role, Task};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use parry3d::query::{self, ShapeCastOptions};
use std::f64::consts::{PI, TAU};

/// Checks that a pose is finite with a unit quaternion (`what` names it in the error).
///
/// # Errors
/// [`EvalError::NonFinitePose`], [`EvalError::NonUnitQuaternion`].
pub fn validate_pose(what: &'static str, p: &Isometry3<f64>) -> Result<(), EvalError> {
    let q = p.rotation.quaternion();
    let t = p.translation.vector;
    let v = [q.w, q.i, q.j, q.k, t.x, t.y, t.z];
    if v.iter().any(|x| !x.is_finite()) {
        return Err(EvalError::NonFinitePose { what, value: v });
    }
    let norm = q.norm();
    if (norm - 1.0).abs() > 1e-6 {
        return Err(EvalError::NonUnitQuaternion { what, norm });
    }
    Ok(())
}

/// The evaluator of one task.
#[derive(Debug, Clone)]
pub struct Evaluator {
    task: Task,
    params: EvalParams,
    gripper: Gripper,
}

/// The pick's state handed to the place.
pub(crate) struct Held {
    pub tcp_obj: Isometry3<f64>,
}

/// What the runner keeps of a step besides its outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunOptions {
    /// Record the bodies' poses at 30 Hz (every 16 steps at the frozen 1/480 s) into
    /// [`StepRun::trace`].
    pub trace: bool,
    /// Render every cloud of the step's observations (those the policy did not ask for too)
    /// and keep them in [`StepRun::observed`].
    pub keep_observations: bool,
}

/// The executed pick of a step.
#[derive(Debug, Clone, PartialEq)]
pub struct PickRun<R> {
    /// The executed TCP pose.
    pub tcp: Isometry3<f64>,
    /// The policy's record.
    pub record: R,
}

/// The executed place of a step.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaceRun<R> {
    /// The grasp the evaluator measured after the pick (what the place was decided from).
    pub grasp: Grasp,
    /// The finger opening the place grasp cloud was rendered with, if the policy (or
    /// [`RunOptions::keep_observations`]) rendered it (m).
    pub grasp_opening: Option<f64>,
    /// The executed TCP pose.
    pub tcp: Isometry3<f64>,
    /// The policy's record.
    pub record: R,
}

/// Every cloud of a step's observations ([`RunOptions::keep_observations`]).
#[derive(Debug, Clone, PartialEq)]
pub struct StepObservations {
    /// The pick observation.
    pub pick: ObservedClouds,
    /// The place scene cloud (the scene without the step's object; rendered also when the
    /// pick failed).
    pub place_scene: edf_data::PointCloud,
    /// The place observation (only when the pick held the object).
    pub place: Option<ObservedClouds>,
}

/// One step as [`Evaluator::run_step`] ran it.
#[derive(Debug, Clone)]
pub struct StepRun<R> {
    /// The evaluator's verdict.
    pub outcome: StepOutcome,
    /// The pick.
    pub pick: PickRun<R>,
    /// The place (only when the pick held the object).
    pub place: Option<PlaceRun<R>>,
    /// Every object's pose at the end of the step (objects the step nudged included).
    pub poses: Vec<Isometry3<f64>>,
    /// The recorded bodies ([`RunOptions::trace`]).
    pub trace: Option<Trace>,
    /// The observations' clouds ([`RunOptions::keep_observations`]).
    pub observed: Option<StepObservations>,
}

/// One episode as [`Evaluator::run_episode`] ran it.
#[derive(Debug, Clone)]
pub struct EpisodeRun<R> {
    /// Episode index.
    pub index: u64,
    /// Number of steps the task has.
    pub n_steps: usize,
    /// The policy had no pose for the step after the last one run
    /// ([`PolicyError::NoPose`]).
    pub no_pose: bool,
    /// An arm-mode policy had no trajectory for the step after the last one run, or the
    /// evaluator found its motion in contact with the scene ([`PolicyError::Arm`]).
    pub arm_failure: Option<ArmFailure>,
    /// The account of that failure (the planner's, or the evaluator's: link, body, depth).
    pub arm_account: Option<String>,
    /// The steps that ran (a failed step ends the episode).
    pub steps: Vec<StepRun<R>>,
}

impl<R> EpisodeRun<R> {
    /// The evaluator's verdict on the episode.
    pub fn outcome(&self) -> EpisodeOutcome {
        EpisodeOutcome {
            index: self.index,
            steps: self.steps.iter().map(|s| s.outcome.clone()).collect(),
            n_steps: self.n_steps,
            oracle_infeasible: self.no_pose,
            arm_failure: self.arm_failure,
        }
    }
}

impl Evaluator {
    /// An evaluator for `task` with the bundled Franka-sized gripper.
    pub fn new(task: Task, params: EvalParams) -> Self {
        Self::with_gripper(task, params, Gripper::franka())
    }

    /// An evaluator with another gripper description.
    pub fn with_gripper(task: Task, params: EvalParams, gripper: Gripper) -> Self {
        Self {
            task,
            params,
            gripper,
        }
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// The parameters.
    pub fn params(&self) -> &EvalParams {
        &self.params
    }

    /// The gripper.
    pub fn gripper(&self) -> &Gripper {
        &self.gripper
    }

    fn check_inputs(
        &self,
        spec: &EpisodeSpec,
        scene: &Scene,
        step: usize,
    ) -> Result<usize, EvalError> {
        if spec.id.task != self.task {
            return Err(EvalError::WrongTask {
                expected: self.task,
                found: spec.id.task,
            });
        }
        if scene.objects.len() != spec.objects.len() {
            return Err(EvalError::SceneMismatch {
                scene: scene.objects.len(),
                spec: spec.objects.len(),
            });
        }
        let s = spec.steps.get(step).ok_or(EvalError::StepOutOfRange {
            step,
            steps: spec.steps.len(),
        })?;
        let o = &scene.objects[s.object];
        if !matches!(o.body, crate::spec::BodyKind::Dynamic { .. }) || o.visual_only {
            return Err(EvalError::NotDynamic(o.name.clone()));
        }
        Ok(s.object)
    }

    /// Runs the pick test from `pick_tcp` and, if it succeeds, the place test to `place_tcp`,
    /// in `scene` (the spec's scene, possibly with earlier steps' objects moved). With
    /// `trace`, poses are recorded at 30 Hz (every 16 steps at the frozen 1/480 s).
    ///
    /// # Errors
    /// [`EvalError`] for invalid poses, a spec of another task, a bad step or scene.
    pub fn evaluate_step(
        &self,
        spec: &EpisodeSpec,
        scene: &Scene,
        step: usize,
        pick_tcp: &Isometry3<f64>,
        place_tcp: &Isometry3<f64>,
        trace: Option<&mut Trace>,
    ) -> Result<(StepOutcome, Vec<Isometry3<f64>>), EvalError> {
        validate_pose("place_tcp", place_tcp)?;
        self.evaluate_step_with(spec, scene, step, pick_tcp, &|_| *place_tcp, trace)
    }

    /// The place test's static penetration gate for each candidate place TCP pose, without
    /// running physics: the gripper with its fingers at `opening` (split evenly between the
    /// two fingers) and object `obj` held at `tcp_obj` (object pose in the TCP frame), placed
    /// rigidly at each pose, against the scene's fixed environment (m, 0 when clear). The place
    /// test also measures the simulated bodies and fails above
    /// [`EvalParams::max_penetration`]; this is the part a sampler's candidates can be sorted
    /// by before one is executed (`edf diagnose selection`).
    ///
    /// # Errors
    /// [`EvalError`] if a shape cannot be converted or `obj` is not in the scene.
    pub fn static_place_penetration(
        &self,
        scene: &Scene,
        obj: usize,
        tcp_obj: &Isometry3<f64>,
        opening: f64,
        place_tcps: &[Isometry3<f64>],
    ) -> Result<Vec<f64>, EvalError> {
        let object = scene.objects.get(obj).ok_or(EvalError::ObjectOutOfRange {
            index: obj,
            objects: scene.objects.len(),
        })?;
        let shapes = SceneShapes::new(scene)?;
        let sim = SimWorld::new(
            scene,
            &shapes,
            None,
            &self.params,
            &self.gripper,
            &Include {
                skip: &[obj],
                skip_environment: false,
            },
        )?;
        let q = [0.5 * opening; 2];
        let parts = held_parts(
            &self.gripper,
            q,
            Some((&object.geometry.collision, tcp_obj)),
        );
        place_tcps
            .iter()
            .map(|p| static_depth(&sim, &parts, p))
            .collect()
    }

    /// Like [`Evaluator::evaluate_step`], but the place TCP pose is computed from the
    /// measured in-hand transform (object pose in the TCP frame after the pick), as EDF's
    /// oracles did: `place_of(tcp_obj)`. With `trace`, poses are recorded as in
    /// [`Evaluator::evaluate_step`]. Returns the outcome and, like [`Evaluator::evaluate_step`],
    /// every object's pose at the end of the step (objects the step nudged included), for the
    /// next step's scene. A policy of two given poses on [`Evaluator::run_step`].
    ///
    /// # Errors
    /// As [`Evaluator::evaluate_step`].
    pub fn evaluate_step_with(
        &self,
        spec: &EpisodeSpec,
        scene: &Scene,
        step: usize,
        pick_tcp: &Isometry3<f64>,
        place_of: &dyn Fn(&Isometry3<f64>) -> Isometry3<f64>,
        trace: Option<&mut Trace>,
    ) -> Result<(StepOutcome, Vec<Isometry3<f64>>), EvalError> {
        let observer = Observer::demonstrations(self.task);
        let mut policy = Given {
            pick: *pick_tcp,
            place_of,
        };
        let opts = RunOptions {
            trace: trace.is_some(),
            keep_observations: false,
        };
        let run = self.run_step(&observer, spec, scene, step, &mut policy, &opts)?;
        if let (Some(t), Some(rec)) = (trace, run.trace) {
            *t = rec;
        }
        Ok((run.outcome, run.poses))
    }

    /// Runs step `step` of `spec` with `policy` in `scene` (the spec's scene, possibly with
    /// earlier steps' objects moved): the pick decided from the pick observation and executed;
    /// if the object is held, the place decided from the place observation (the object where
    /// the evaluator measured it in the hand) and executed. Observations are built by
    /// `observer`, the only place they are built, for demonstrations and evaluation alike.
    ///
    /// # Errors
    /// [`EvalError`] for invalid input or poses, a scene that does not match the spec, and the
    /// policy's own [`PolicyError`] as [`EvalError::Policy`] (also
    /// [`PolicyError::NoPose`], which [`Evaluator::run_episode`] turns into an outcome).
    pub fn run_step<P: Policy + ?Sized>(
        &self,
        observer: &Observer,
        spec: &EpisodeSpec,
        scene: &Scene,
        step: usize,
        policy: &mut P,
        opts: &RunOptions,
    ) -> Result<StepRun<P::Record>, EvalError> {
        self.run_step_with(
            observer,
            spec,
            scene,
            &SceneShapes::new(scene)?,
            step,
            policy,
            opts,
        )
    }

    #[allow(clippy::too_many_arguments)] // The public entry points wrap it.
    fn run_step_with<P: Policy + ?Sized>(
        &self,
        observer: &Observer,
        spec: &EpisodeSpec,
        scene: &Scene,
        shapes: &SceneShapes,
        step: usize,
        policy: &mut P,
        opts: &RunOptions,
    ) -> Result<StepRun<P::Record>, EvalError> {
        let obj = self.check_inputs(spec, scene, step)?;
        let target = spec.steps[step].target;
        let pick_obs = observer.observe(&self.gripper, spec, scene, step, None);
        let pick_decision = policy.pick(&pick_obs)?;
        let pick_tcp = pick_decision.tcp;
        validate_pose("pick_tcp", &pick_tcp)?;
        let mut sim = SimWorld::new(
            scene,
            shapes,
            None,
            &self.params,
            &self.gripper,
            &Include {
                skip: &[],
                skip_environment: false,
            },
        )?;
        if opts.trace {
            sim.record(((1.0 / (30.0 * self.params.dt)).round() as usize).max(1));
        }
        let arm_clearance = match &pick_decision.arm {
            Some(sweep) => {
                let c = sweep_clearance(&sim, sweep)?;
                if c.clearance < 0.0 {
                    return Err(EvalError::Policy(PolicyError::Arm {
                        failure: ArmFailure::ArmContact,
                        source: format!(
                            "the arm's {} penetrates {} by {:.1} mm at sample {} of {} of its \
                             motion to the grasp",
                            c.link,
                            scene.objects[c.object].name,
                            -1e3 * c.clearance,
                            c.sample + 1,
                            sweep.samples.len()
                        )
                        .into(),
                    }));
                }
                Some(c.clearance)
            }
            None => None,
        };
        // The arm executes its motion as a simulated body; the pick starts where it stopped.
        let mut pre = pick_tcp * shift(Vector3::new(0.0, 0.0, -self.params.approach));
        let mut arm_tracking = None;
        if let Some(motion) = pick_decision.arm.as_ref().and_then(|a| a.motion.as_ref()) {
            if let Some(last) = motion.waypoints.last() {
                let end = motion.chain.tcp_at(last);
                let (dp, dr) = (
                    (end.translation.vector - pre.translation.vector).norm(),
                    end.rotation.angle_to(&pre.rotation),
                );
                if dp > ARM_PREGRASP_TOLERANCE.0 || dr > ARM_PREGRASP_TOLERANCE.1 {
                    return Err(EvalError::Arm(format!(
                        "the trajectory ends {:.1} mm and {:.3} rad from the pick's pre-grasp \
                         (expected within {} mm and {} rad)",
                        1e3 * dp,
                        dr,
                        1e3 * ARM_PREGRASP_TOLERANCE.0,
                        ARM_PREGRASP_TOLERANCE.1
                    )));
                }
            }
            let run = sim.execute_arm(motion, &ArmController::default())?;
            if let Some(t) = run.touch {
                return Err(EvalError::Policy(PolicyError::Arm {
                    failure: ArmFailure::ArmContact,
                    source: format!(
                        "the simulated arm's {} touches {} ({:.1} mm deep) {:.2} s into its \
                         motion to the pre-grasp",
                        t.link,
                        scene.objects[t.object].name,
                        1e3 * t.depth,
                        t.time
                    )
                    .into(),
                }));
            }
            pre = run.tcp;
            arm_tracking = Some(run.tracking);
        }
        let (mut pick, held) = self.pick_from(&mut sim, obj, &pick_tcp, &pre);
        if let Some(stop) = sim.arm_stop() {
            let (failure, source) = match stop {
                ArmStop::Touch(t) => (
                    ArmFailure::ArmContact,
                    format!(
                        "the simulated arm's {} touches {} ({:.1} mm deep) {:.2} s into the \
                         pick (its {} phase), following the hand",
                        t.link,
                        scene.objects[t.object].name,
                        1e3 * t.depth,
                        t.time,
                        t.phase
                    ),
                ),
                ArmStop::Unreachable(m) | ArmStop::Lost(m) => {
                    let (what, off) = match stop {
                        ArmStop::Lost(_) => ("the simulated arm falls behind the hand", ""),
                        _ => (
                            "the hand's TCP leaves the simulated arm's reach",
                            "the nearest joint solution is ",
                        ),
                    };
                    let failure = if m.limited.is_some() {
                        ArmFailure::JointLimit
                    } else {
                        ArmFailure::IkInfeasible
                    };
                    let held = m
                        .limited
                        .as_ref()
                        .map(|j| format!(" ({j})"))
                        .unwrap_or_default();
                    (
                        failure,
                        format!(
                            "{what} {:.2} s into the pick (its {} phase): {off}{:.1} mm and \
                             {:.3} rad{}{held}",
                            m.time,
                            m.phase,
                            1e3 * m.error.0,
                            m.error.1,
                            if off.is_empty() { "" } else { " off" },
                        ),
                    )
                }
            };
            return Err(EvalError::Policy(PolicyError::Arm {
                failure,
                source: source.into(),
            }));
        }
        if let Some(t) = sim.remove_arm() {
            arm_tracking = Some(t);
        }
        pick.arm_clearance = arm_clearance;
        pick.arm_tracking = arm_tracking;
        let mut place_run = None;
        let mut place_obs = None;
        let place = match held {
            Some(h) => {
                let q = sim.finger_q();
                let grasp = Grasp {
                    tcp_obj: h.tcp_obj,
                    finger_opening: Some(q[0] + q[1]),
                };
                let obs = observer.observe(&self.gripper, spec, scene, step, Some(grasp));
                let d = policy.place(&obs)?;
                validate_pose("place_tcp", &d.tcp)?;
                let out = self.place(&mut sim, scene, shapes, obj, target, &d.tcp, &h)?;
                place_run = Some(PlaceRun {
                    grasp,
                    grasp_opening: obs.rendered_opening(),
                    tcp: d.tcp,
                    record: d.record,
                });
                place_obs = Some(obs);
                Some(out)
            }
            None => None,
        };
        let poses = snapshot(&sim, scene);
        let observed = if opts.keep_observations {
            let place_scene = match &place_obs {
                Some(o) => o.scene_cloud()?.clone(),
                None => observer.place_scene_cloud(spec, scene, step)?,
            };
            Some(StepObservations {
                pick: pick_obs.into_clouds()?,
                place_scene,
                place: place_obs.map(|o| o.into_clouds()).transpose()?,
            })
        } else {
            None
        };
        if let (Some(p), Some(o)) = (&mut place_run, &observed) {
            p.grasp_opening = o.place.as_ref().map(|c| c.opening);
        }
        Ok(StepRun {
            outcome: StepOutcome { pick, place },
            pick: PickRun {
                tcp: pick_tcp,
                record: pick_decision.record,
            },
            place: place_run,
            poses,
            trace: sim.trace.take(),
            observed,
        })
    }

    /// The place check without a gripper (the "teleport" mode of docs/BENCHMARK_DESIGN.md §3.8): the
    /// object is set at `object_pose` at rest, then the penetration gate, the z-drop on that
    /// snapshot, the settle and the task relation run as in the place test.
    ///
    /// # Errors
    /// As [`Evaluator::evaluate_step`].
    pub fn evaluate_object_place(
        &self,
        spec: &EpisodeSpec,
        scene: &Scene,
        step: usize,
        object_pose: &Isometry3<f64>,
    ) -> Result<PlaceOutcome, EvalError> {
        validate_pose("object_pose", object_pose)?;
        let obj = self.check_inputs(spec, scene, step)?;
        let target = spec.steps[step].target;
        let shapes = SceneShapes::new(scene)?;
        let mut sim = SimWorld::new(
            scene,
            &shapes,
            None,
            &self.params,
            &self.gripper,
            &Include {
                skip: &[],
                skip_environment: false,
            },
        )?;
        sim.set_object_pose(obj, object_pose);
        sim.step_to(None);
        let statics = static_depth(&sim, &scene.objects[obj].geometry.collision, object_pose)?;
        let pen = statics.max(sim.object_penetration(obj, |o| sim.is_fixed(o)));
        let snapshot = snapshot(&sim, scene);
        let zd = zdrop_with(&self.params, &self.gripper, scene, &shapes, &snapshot, obj)?;
        if pen > self.params.max_penetration {
            return Ok(PlaceOutcome {
                failure: Some(PlaceFailure::PlacePenetration),
                no_free_approach: false,
                penetration: pen,
                final_pose: edf_data::pose::to_vec7(object_pose),
                zdrop: zd,
                relation_failure: None,
            });
        }
        let (failure, relation_failure) = self.settle_and_check(&mut sim, scene, obj, target);
        Ok(PlaceOutcome {
            failure,
            no_free_approach: false,
            penetration: pen,
            final_pose: edf_data::pose::to_vec7(&sim.object_pose(obj).expect("object")),
            zdrop: zd,
            relation_failure,
        })
    }

    /// Runs every step of `spec` with `policy`, each step from the scene the earlier steps
    /// left behind (every object where the physics left it); a failed step ends the episode,
    /// and so does a policy that has no pose ([`PolicyError::NoPose`]: the episode's
    /// `oracle_infeasible`). With `opts.trace`, each step's bodies are recorded.
    ///
    /// # Errors
    /// As [`Evaluator::run_step`], except [`PolicyError::NoPose`].
    pub fn run_episode<P: Policy + ?Sized>(
        &self,
        spec: &EpisodeSpec,
        observer: &Observer,
        policy: &mut P,
        opts: &RunOptions,
    ) -> Result<EpisodeRun<P::Record>, EvalError> {
        if spec.id.task != self.task {
            return Err(EvalError::WrongTask {
                expected: self.task,
                found: spec.id.task,
            });
        }
        let mut scene = Scene::build(spec);
        // Later steps only move objects: the shapes stay valid for the whole episode.
        let shapes = SceneShapes::new(&scene)?;
        let mut steps = Vec::new();
        let mut no_pose = false;
        let (mut arm_failure, mut arm_account) = (None, None);
        for k in 0..spec.steps.len() {
            let run = match self.run_step_with(observer, spec, &scene, &shapes, k, policy, opts) {
                Err(EvalError::Policy(PolicyError::NoPose(_))) => {
                    no_pose = true;
                    break;
                }
                Err(EvalError::Policy(PolicyError::Arm { failure, source })) => {
                    arm_failure = Some(failure);
                    arm_account = Some(source.to_string());
                    break;
                }
                r => r?,
            };
            let ok = run.outcome.success();
            if ok {
                // Later steps see every object where the physics left it (the placed one and
                // any the step nudged).
                for (o, p) in scene.objects.iter_mut().zip(&run.poses) {
                    o.pose = *p;
                }
            }
            steps.push(run);
            if !ok {
                break;
            }
        }
        Ok(EpisodeRun {
            index: spec.id.index,
            n_steps: spec.steps.len(),
            no_pose,
            arm_failure,
            arm_account,
            steps,
        })
    }

    /// The pick test (docs/BENCHMARK_DESIGN.md §3.6 "Pick"), the gripper starting at `pre`
    /// (the pre-grasp `approach` behind `tcp`, or where a simulated arm brought it) and
    /// approaching `tcp`.
    pub(crate) fn pick_from(
        &self,
        sim: &mut SimWorld,
        obj: usize,
        tcp: &Isometry3<f64>,
        pre: &Isometry3<f64>,
    ) -> (PickOutcome, Option<Held>) {
        let p = self.params.clone();
        let pre = *pre;
        let open = self.gripper.left.limits.1;
        let mut out = PickOutcome {
            failure: None,
            pregrasp_penetration: 0.0,
            approach_penetration: 0.0,
            slip_translation: f64::NAN,
            slip_rotation: f64::NAN,
            arm_clearance: None,
            arm_tracking: None,
        };
        // 1. Pre-grasp.
        sim.phase = "pregrasp";
        sim.add_gripper(&pre, open);
        // One step computes the contacts (rapier registers bodies in its islands on the
        // first physics step, so a collision-only pass must not come first).
        sim.step_to(Some(&pre));
        out.pregrasp_penetration = sim.gripper_penetration(|o| !matches!(o, Owner::Gripper(_)));
        if out.pregrasp_penetration > p.pregrasp_penetration {
            out.failure = Some(PickFailure::PregraspCollision);
            return (out, None);
        }
        sim.hold(0.2);
        if sim.arm_stop().is_some() {
            return (out, None);
        }
        // 2. Approach.
        sim.phase = "approach";
        let n = sim.n_steps(0.5);
        for i in 1..=n {
            let t = interp(&pre, tcp, i as f64 / n as f64);
            sim.step_to(Some(&t));
            let d = sim.gripper_penetration(|o| sim.is_fixed(o));
            out.approach_penetration = out.approach_penetration.max(d);
            if d > p.max_penetration {
                out.failure = Some(PickFailure::ApproachCollision);
                return (out, None);
            }
        }
        if sim.arm_stop().is_some() {
            return (out, None);
        }
        // 3. Close: the motor target runs to fully closed and beyond, so a blocked finger
        // pushes with the force cap.
        sim.phase = "close";
        let n = sim.n_steps(1.5);
        let q_min = self.gripper.left.limits.0 - 0.02;
        for i in 1..=n {
            let t = i as f64 * p.dt;
            sim.set_finger_target((open - p.finger_speed * t).max(q_min));
            sim.step_to(Some(tcp));
            let q = sim.finger_q();
            if t > 0.2 && sim.finger_speed() < 0.001 && (q[0] < open - 0.002) {
                break;
            }
        }
        sim.set_finger_target(q_min);
        sim.hold(0.1);
        if sim.arm_stop().is_some() {
            return (out, None);
        }
        let (l, r) = (sim.finger_touches(0), sim.finger_touches(1));
        if !(l.contains(&obj) && r.contains(&obj)) {
            let other = l
                .iter()
                .find(|j| r.contains(j) && sim.objects[**j].as_ref().is_some_and(|b| b.dynamic));
            out.failure = Some(if other.is_some() {
                PickFailure::WrongObject
            } else {
                PickFailure::NoGrasp
            });
            return (out, None);
        }
        // 4. Lift 0.2 m over 1 s, hold 0.5 s.
        sim.phase = "lift";
        let lifted = shift(Vector3::new(0.0, 0.0, 0.20)) * tcp;
        let n = sim.n_steps(1.0);
        for i in 1..=n {
            sim.step_to(Some(&interp(tcp, &lifted, i as f64 / n as f64)));
        }
        sim.hold(0.5);
        if sim.arm_stop().is_some() {
            return (out, None);
        }
        if !self.holding(sim, obj) {
            out.failure = Some(PickFailure::DroppedLift);
            return (out, None);
        }
        let in_hand_lift = sim.tcp().inverse() * sim.object_pose(obj).expect("object");
        // 5. Shake: ±5 cm along x, then y, at 1.5 Hz; ±20° about the TCP x axis at 1 Hz. Each
        // is one cosine cycle from the +amplitude extreme (so it starts and ends at rest and
        // peaks at A(2πf)², 4.4 m/s² for the translations), reached from and left back to the
        // centre by smoothstep moves of a quarter period.
        sim.phase = "shake";
        for axis in [Vector3::x(), Vector3::y()] {
            self.shake(sim, 1.5, &|x| shift(axis * (0.05 * x)) * lifted);
        }
        let rot = |x: f64| {
            lifted
                * Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 20f64.to_radians() * x),
                )
        };
        self.shake(sim, 1.0, &rot);
        sim.hold(0.5);
        if sim.arm_stop().is_some() {
            return (out, None);
        }
        if !self.holding(sim, obj) {
            out.failure = Some(PickFailure::DroppedShake);
            return (out, None);
        }
        let in_hand = sim.tcp().inverse() * sim.object_pose(obj).expect("object");
        let slip = in_hand_lift.inverse() * in_hand;
        out.slip_translation = slip.translation.vector.norm();
        out.slip_rotation = slip.rotation.angle();
        if out.slip_translation > p.max_slip_translation || out.slip_rotation > p.max_slip_rotation
        {
            out.failure = Some(PickFailure::Slipped);
            return (out, None);
        }
        (out, Some(Held { tcp_obj: in_hand }))
    }

    /// One shake cycle at `freq` Hz along the path `at(x)`, `x ∈ [−1, 1]` the normalized
    /// amplitude (`at(0)` is the rest pose).
    fn shake(&self, sim: &mut SimWorld, freq: f64, at: &dyn Fn(f64) -> Isometry3<f64>) {
        let quarter = sim.n_steps(0.25 / freq);
        for i in 1..=quarter {
            let u = i as f64 / quarter as f64;
            sim.step_to(Some(&at(u * u * (3.0 - 2.0 * u))));
        }
        let n = sim.n_steps(1.0 / freq);
        for i in 1..=n {
            let th = TAU * i as f64 / n as f64;
            sim.step_to(Some(&at(th.cos())));
        }
        for i in 1..=quarter {
            let u = i as f64 / quarter as f64;
            sim.step_to(Some(&at(1.0 - u * u * (3.0 - 2.0 * u))));
        }
    }

    fn holding(&self, sim: &SimWorld, obj: usize) -> bool {
        sim.finger_touches(0).contains(&obj)
            && sim.finger_touches(1).contains(&obj)
            && sim.object_min_z(obj) > self.params.min_lift_height
    }

    /// The place test (docs/BENCHMARK_DESIGN.md §3.6 "Place").
    #[allow(clippy::too_many_arguments)] // One call site; the pieces of one place test.
    fn place(
        &self,
        sim: &mut SimWorld,
        scene: &Scene,
        shapes: &SceneShapes,
        obj: usize,
        target: usize,
        place_tcp: &Isometry3<f64>,
        held: &Held,
    ) -> Result<PlaceOutcome, EvalError> {
        let p = self.params.clone();
        let parts = &scene.objects[obj].geometry.collision;
        let q = sim.finger_q();
        let in_hand = held_parts(&self.gripper, q, Some((parts, &held.tcp_obj)));
        // 1. A collision-free straight sweep out of the place pose.
        sim.phase = "carry";
        let dir = free_direction(sim, &in_hand, place_tcp, p.preplace_distance)?;
        let no_free_approach = dir.is_none();
        match dir {
            Some(d) => {
                let pre = shift(d * p.preplace_distance) * place_tcp;
                sim.teleport(&pre, Some((obj, &held.tcp_obj)));
                sim.hold(0.1);
                sim.phase = "place_approach";
                let n = sim.n_steps(0.5);
                for i in 1..=n {
                    sim.step_to(Some(&interp(&pre, place_tcp, i as f64 / n as f64)));
                }
            }
            None => {
                sim.teleport(place_tcp, Some((obj, &held.tcp_obj)));
                sim.step_to(Some(place_tcp));
            }
        }
        // 2. Penetration gate: the rigidly carried gripper + object at the place pose, and the
        // simulated ones.
        let statics = static_depth(sim, &in_hand, place_tcp)?;
        let dynamic = sim
            .object_penetration(obj, |o| sim.is_fixed(o))
            .max(sim.gripper_penetration(|o| sim.is_fixed(o)));
        let pen = statics.max(dynamic);
        let snap = snapshot(sim, scene);
        let zd = zdrop_with(&p, &self.gripper, scene, shapes, &snap, obj)?;
        let final_now = sim.object_pose(obj).expect("object");
        if pen > p.max_penetration {
            return Ok(PlaceOutcome {
                failure: Some(PlaceFailure::PlacePenetration),
                no_free_approach,
                penetration: pen,
                final_pose: edf_data::pose::to_vec7(&final_now),
                zdrop: zd,
                relation_failure: None,
            });
        }
        // 3. Release over 0.3 s, retreat 10 cm along −TCP z over 0.5 s.
        sim.phase = "release";
        let open = self.gripper.left.limits.1;
        let q0 = sim.finger_q()[0];
        let n = sim.n_steps(0.3);
        for i in 1..=n {
            let u = i as f64 / n as f64;
            sim.set_finger_target(q0 + (open - q0) * u);
            sim.step_to(Some(place_tcp));
        }
        sim.phase = "retreat";
        let before = sim.object_pose(obj).expect("object").translation.vector;
        let back = place_tcp * shift(Vector3::new(0.0, 0.0, -0.10));
        let n = sim.n_steps(0.5);
        for i in 1..=n {
            sim.step_to(Some(&interp(place_tcp, &back, i as f64 / n as f64)));
        }
        let retreat_dir = place_tcp.rotation * -Vector3::z();
        let moved =
            (sim.object_pose(obj).expect("object").translation.vector - before).dot(&retreat_dir);
        let touching = sim.finger_touches(0).contains(&obj) || sim.finger_touches(1).contains(&obj);
        if moved > 0.05 && touching {
            return Ok(PlaceOutcome {
                failure: Some(PlaceFailure::StuckInGripper),
                no_free_approach,
                penetration: pen,
                final_pose: edf_data::pose::to_vec7(&sim.object_pose(obj).expect("object")),
                zdrop: zd,
                relation_failure: None,
            });
        }
        let (failure, relation_failure) = self.settle_and_check(sim, scene, obj, target);
        Ok(PlaceOutcome {
            failure,
            no_free_approach,
            penetration: pen,
            final_pose: edf_data::pose::to_vec7(&sim.object_pose(obj).expect("object")),
            zdrop: zd,
            relation_failure,
        })
    }

    /// Settle, stability, support and task relation (steps 4–6 of the place test): the first
    /// failure, and the task relation judged on the final state regardless.
    fn settle_and_check(
        &self,
        sim: &mut SimWorld,
        scene: &Scene,
        obj: usize,
        target: usize,
    ) -> (Option<PlaceFailure>, Option<PlaceFailure>) {
        let p = &self.params.clone();
        sim.phase = "settle";
        let n = sim.n_steps(p.settle);
        let n_last_speed = sim.n_steps(0.5);
        let n_last_drift = sim.n_steps(1.0);
        let (mut vmax, mut wmax) = (0.0f64, 0.0f64);
        let mut start_drift = None;
        for i in 1..=n {
            sim.step_to(None);
            if n - i < n_last_speed {
                let (v, w) = sim.object_speed(obj);
                vmax = vmax.max(v);
                wmax = wmax.max(w);
            }
            if n - i == n_last_drift {
                start_drift = sim.object_pose(obj);
            }
        }
        let end = sim.object_pose(obj).expect("object");
        let drift = start_drift.map_or(Isometry3::identity(), |s| s.inverse() * end);
        let fall_through = end.translation.vector.z < crate::spec::FLOOR_Z + 0.05;
        let unstable = !fall_through
            && (vmax > p.max_settle_speed
                || wmax > p.max_settle_spin
                || drift.translation.vector.norm() > p.max_drift_translation
                || drift.rotation.angle() > p.max_drift_rotation);
        let touches = sim.object_touches(obj);
        let owners: Vec<usize> = touches
            .iter()
            .filter_map(|o| match o {
                Owner::Object { index, .. } => Some(*index),
                Owner::Gripper(_) | Owner::Arm(_) => None,
            })
            .collect();
        let fell = fall_through
            || owners
                .iter()
                .any(|&j| scene.objects[j].role == Role::Environment);
        let wrong_support = owners.iter().any(|&j| {
            j != target
                && matches!(
                    scene.objects[j].role,
                    Role::Distractor | Role::Manipulated | Role::Target
                )
        });
        let relation = checks::relation(sim, scene, obj, target, &touches, p);
        let first = if unstable {
            Some(PlaceFailure::Unstable)
        } else if fell {
            Some(PlaceFailure::Fell)
        } else if wrong_support {
            Some(PlaceFailure::WrongSupport)
        } else {
            relation
        };
        (first, relation)
    }
}

/// Poses of every scene object now (objects not in the world keep their scene pose).
fn snapshot(sim: &SimWorld, scene: &Scene) -> Vec<Isometry3<f64>> {
    (0..scene.objects.len())
        .map(|i| sim.object_pose(i).unwrap_or(scene.objects[i].pose))
        .collect()
}

/// The closest approach of an arm's motion to the scene ([`sweep_clearance`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SweepClearance {
    /// Signed clearance (m): the distance when clear, minus the penetration depth otherwise.
    pub clearance: f64,
    /// The sample of the motion where it is smallest.
    pub sample: usize,
    /// The link.
    pub link: String,
    /// The scene object (index in the scene).
    pub object: usize,
}

/// How far an arm motion's last commanded TCP may be from the pick's pre-grasp (m, rad): a
/// plan's approach tolerance is 2 mm and 0.02 rad.
const ARM_PREGRASP_TOLERANCE: (f64, f64) = (0.005, 0.05);

/// Distances beyond this are not resolved ([`sweep_clearance`] reports at most it, m).
const SWEEP_CLEARANCE_RANGE: f64 = 0.5;

/// The smallest signed clearance between the capsules of `sweep` and every body of the scene as
/// `sim` holds it (fixed and dynamic objects, the gripper left out), by parry's exact distance
/// and contact queries on the true shapes (a pair parry cannot query counts as out of range). An
/// empty sweep is [`SWEEP_CLEARANCE_RANGE`] away.
pub(crate) fn sweep_clearance(
    sim: &SimWorld,
    sweep: &super::policy::ArmSweep,
) -> Result<SweepClearance, EvalError> {
    let scene = sim.object_shapes();
    let mut best = SweepClearance {
        clearance: SWEEP_CLEARANCE_RANGE,
        sample: 0,
        link: String::new(),
        object: 0,
    };
    let margin = SWEEP_CLEARANCE_RANGE as f32;
    for (k, capsules) in sweep.samples.iter().enumerate() {
        for c in capsules {
            let part = crate::geometry::Part::at_origin(crate::geometry::Shape::Capsule {
                a: c.a,
                b: c.b,
                radius: c.radius,
            });
            let (pose, shape) = convert::part(&part)?;
            let aabb = parry3d::bounding_volume::BoundingVolume::loosened(
                &shape.compute_aabb(&pose),
                margin.min(best.clearance.max(0.0) as f32),
            );
            for (obj, spose, sshape) in &scene {
                if !parry3d::bounding_volume::BoundingVolume::intersects(
                    &aabb,
                    &sshape.compute_aabb(spose),
                ) {
                    continue;
                }
                // The scene's shape goes first (a slab or a compound; see `static_depth`).
                let d = match query::contact(spose, sshape.as_ref(), &pose, shape.as_ref(), 0.0) {
                    Ok(Some(contact)) => f64::from(contact.dist),
                    _ => query::distance(spose, sshape.as_ref(), &pose, shape.as_ref())
                        .map_or(SWEEP_CLEARANCE_RANGE, |d| f64::from(d.distance)),
                };
                if d < best.clearance {
                    best = SweepClearance {
                        clearance: d,
                        sample: k,
                        link: c.link.clone(),
                        object: *obj,
                    };
                }
            }
        }
    }
    Ok(best)
}

/// The deepest penetration of `parts` (at `frame`) into the fixed environment, by exact
/// parry contact queries (unsupported pairs count as 0).
fn static_depth(
    sim: &SimWorld,
    parts: &[crate::geometry::Part],
    frame: &Isometry3<f64>,
) -> Result<f64, EvalError> {
    let env = sim.fixed_shapes();
    let mut d: f64 = 0.0;
    for part in parts {
        let world = crate::geometry::Part {
            shape: part.shape.clone(),
            pose: frame * part.pose,
        };
        let (pose, shape) = convert::part(&world)?;
        let aabb = shape.compute_aabb(&pose);
        for (epose, eshape) in &env {
            if !parry3d::bounding_volume::BoundingVolume::intersects(
                &aabb,
                &eshape.compute_aabb(epose),
            ) {
                continue;
            }
            // The environment shape goes first: parry 0.31's support-map–half-space contact
            // is wrong when the half-space is the second shape (it passes the inverse pose).
            if let Ok(Some(c)) = query::contact(epose, eshape.as_ref(), &pose, shape.as_ref(), 0.0)
            {
                d = d.max(-f64::from(c.dist));
            }
        }
    }
    Ok(d)
}

/// Candidate sweep directions: world +z, −TCP z, then 48 directions spread over the
/// hemisphere around −TCP z (a Fibonacci spiral).
fn candidate_directions(tcp: &Isometry3<f64>) -> Vec<Vector3<f64>> {
    let back = tcp.rotation * -Vector3::z();
    let mut out = vec![Vector3::z(), back];
    let frame = crate::geometry::z_to(&back);
    let golden = PI * (3.0 - 5f64.sqrt());
    for k in 0..48 {
        let z = 1.0 - (k as f64 + 0.5) / 48.0;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = golden * k as f64;
        out.push(frame * Vector3::new(r * phi.cos(), r * phi.sin(), z));
    }
    out
}

/// The first candidate direction whose straight sweep of `parts` (TCP frame) from `tcp` over
/// `dist` is free of the fixed environment (exact parry shape casts; initial contacts that
/// the sweep moves out of are ignored).
fn free_direction(
    sim: &SimWorld,
    parts: &[crate::geometry::Part],
    tcp: &Isometry3<f64>,
    dist: f64,
) -> Result<Option<Vector3<f64>>, EvalError> {
    let env = sim.fixed_shapes();
    let env_aabbs: Vec<_> = env.iter().map(|(p, s)| s.compute_aabb(p)).collect();
    let shapes = parts
        .iter()
        .map(|part| {
            convert::part(&crate::geometry::Part {
                shape: part.shape.clone(),
                pose: tcp * part.pose,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let opts = ShapeCastOptions {
        max_time_of_impact: 1.0,
        target_distance: 0.0,
        stop_at_penetration: false,
        compute_impact_geometry_on_penetration: false,
    };
    'dirs: for d in candidate_directions(tcp) {
        let vel = convert::vector(&(d * dist));
        for (pose, shape) in &shapes {
            let a0 = shape.compute_aabb(pose);
            let moved = parry3d::math::Pose::from_parts(pose.translation + vel, pose.rotation);
            let a =
                parry3d::bounding_volume::BoundingVolume::merged(&a0, &shape.compute_aabb(&moved));
            for (k, (epose, eshape)) in env.iter().enumerate() {
                if !parry3d::bounding_volume::BoundingVolume::intersects(&a, &env_aabbs[k]) {
                    continue;
                }
                // Environment first, as in `static_depth`.
                match query::cast_shapes(
                    epose,
                    parry3d::math::Vector::ZERO,
                    eshape.as_ref(),
                    pose,
                    vel,
                    shape.as_ref(),
                    opts,
                ) {
                    Ok(None) => {}
                    _ => continue 'dirs,
                }
            }
        }
        return Ok(Some(d));
    }
    Ok(None)
}

/// The legacy z-drop test (EDF's `check_place_success`): from the snapshot `poses`, with the
/// table, floor, pedestals and gripper removed, 2 s of gravity; success iff the object's
/// origin is still above the table top (z = 0).
///
/// # Errors
/// [`EvalError::Convert`] for a shape parry cannot represent.
pub fn zdrop(
    params: &EvalParams,
    gripper: &Gripper,
    scene: &Scene,
    poses: &[Isometry3<f64>],
    obj: usize,
) -> Result<ZDropOutcome, EvalError> {
    zdrop_with(
        params,
        gripper,
        scene,
        &SceneShapes::new(scene)?,
        poses,
        obj,
    )
}

/// [`zdrop`] with the scene's shapes already converted.
fn zdrop_with(
    params: &EvalParams,
    gripper: &Gripper,
    scene: &Scene,
    shapes: &SceneShapes,
    poses: &[Isometry3<f64>],
    obj: usize,
) -> Result<ZDropOutcome, EvalError> {
    let mut sim = SimWorld::new(
        scene,
        shapes,
        Some(poses),
        params,
        gripper,
        &Include {
            skip: &[],
            skip_environment: true,
        },
    )?;
    let n = sim.n_steps(2.0);
    for _ in 0..n {
        sim.step_to(None);
    }
    let z = sim.object_pose(obj).expect("object").translation.vector.z;
    Ok(ZDropOutcome {
        success: z > 0.0,
        final_z: z,
    })
}
