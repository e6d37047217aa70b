//! Trajectory optimization in joint space: T waypoints, costs for smoothness, joint position and
//! velocity limits, clearance from the observed scene, the approach, and the goal — a fixed
//! grasp pose (decoupled planning) or the learned grasp energy at the final TCP pose (joint
//! grasp-and-motion optimization, SE(3)-DiF's formulation with the energy as one more cost).
//!
//! **Waypoints.** `q_0` is the start (fixed); `q_1 … q_T` are free; `q_{T−1}` is the pre-grasp
//! and `q_T` the grasp. The approach cost ties them: `tcp(q_T) = tcp(q_{T−1}) · shift(0, 0, a)`,
//! the evaluator's straight approach of `a` metres along the TCP's +z.
//!
//! **Cost.** `f(x) = ½ |r(x)|² + w_E E(tcp(q_T))`, with the residuals `r`:
//! - velocity `w_v (q_{t+1} − q_t)` and acceleration `w_a (q_{t+1} − 2 q_t + q_{t−1})`;
//! - joint limits: `w_l max(0, lower + m − q)` and `w_l max(0, q − upper + m)`;
//! - joint velocity: `w_s max(0, |q_{t+1} − q_t| / Δt − f v_max)` with `Δt = duration / T`;
//! - collision: per waypoint and capsule, `w_c max(0, d_safe − clearance)` with the clearance
//!   the distance from the capsule to the closest scene point minus its radius (the base and the
//!   first link, which stand on the table, are not checked; the hand and fingers are not checked
//!   at the grasp waypoint, where they enclose the object by design);
//! - approach: `w_p W log((tcp(q_{T−1}) S)⁻¹ tcp(q_T))`, `W = diag(ρ, ρ, ρ, 1, 1, 1)` (ρ metres per
//!   radian);
//! - goal (decoupled only): `w_g W log(tcp(q_T)⁻¹ g*)`.
//!
//! **Solver.** Penalty rounds of Levenberg–Marquardt: each round multiplies every weight but
//! the smoothness weights by [`TrajectoryConfig::penalty_growth`] and warm-starts from the last. In a
//! round, LM on the residuals with the energy's gradient added:
//! `(JᵀJ + λ (diag(JᵀJ) + εI)) δ = −(Jᵀ r + w_E J_Tᵀ ∇E)`, accepting a step when `f` decreases
//! (λ ÷ 3) and retrying with λ × 4 otherwise; the dense normal equations are solved by faer's
//! Cholesky factorization. There is no randomness: the result depends only on the inputs.

use edf_lie::{Se3, se3_left_jacobian_inv, se3_right_jacobian_inv};
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use nalgebra::{Matrix6xX, Vector3, Vector6};

use crate::arm::{Arm, Kinematics};
use crate::distance::PointGrid;
use crate::energy::GraspEnergy;
use crate::error::{MotionError, Result, arg};

/// Settings of the trajectory optimizer (weights are per metre, radian or radian per second of
/// residual).
#[derive(Debug, Clone)]
pub struct TrajectoryConfig {
    /// Free waypoints T (the start is one more).
    pub waypoints: usize,
    /// Duration of the whole trajectory (s).
    pub duration: f64,
    /// The straight approach from pre-grasp to grasp along the TCP's +z (m).
    pub approach: f64,
    /// Velocity smoothness weight `w_v`.
    pub velocity_weight: f64,
    /// Acceleration smoothness weight `w_a`.
    pub acceleration_weight: f64,
    /// Joint-limit margin m (rad).
    pub limit_margin: f64,
    /// Joint-limit weight `w_l`.
    pub limit_weight: f64,
    /// Fraction f of each joint's velocity limit the trajectory may use.
    pub velocity_fraction: f64,
    /// Joint-velocity weight `w_s`.
    pub velocity_limit_weight: f64,
    /// Safety distance `d_safe` from the scene (m).
    pub safety_distance: f64,
    /// Collision weight `w_c`.
    pub collision_weight: f64,
    /// Metres per radian ρ of rotation errors.
    pub rotation_weight: f64,
    /// Approach weight `w_p`.
    pub approach_weight: f64,
    /// Goal-pose weight `w_g` (decoupled planning).
    pub goal_weight: f64,
    /// Energy weight `w_E` (joint optimization).
    pub energy_weight: f64,
    /// Links not checked at the grasp waypoint.
    pub grasp_exempt_links: Vec<String>,
    /// LM iterations per penalty round.
    pub iterations: usize,
    /// Penalty rounds: each multiplies every weight but the smoothness weights (limits, joint
    /// velocity, collision, approach, goal, energy) by [`TrajectoryConfig::penalty_growth`] and
    /// continues from the last round's answer, so that the constraints and the grasp win over
    /// smoothness while keeping their balance with each other.
    pub penalty_rounds: usize,
    /// The constraint weights' factor from one round to the next.
    pub penalty_growth: f64,
    /// Initial LM damping λ.
    pub initial_damping: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            waypoints: 16,
            duration: 4.0,
            approach: 0.10,
            velocity_weight: 1.0,
            acceleration_weight: 2.0,
            limit_margin: 0.02,
            limit_weight: 100.0,
            velocity_fraction: 0.8,
            velocity_limit_weight: 10.0,
            safety_distance: 0.02,
            collision_weight: 100.0,
            rotation_weight: 0.2,
            approach_weight: 300.0,
            goal_weight: 300.0,
            energy_weight: 1.0,
            grasp_exempt_links: vec!["panda_hand".into(), "panda_fingers".into()],
            iterations: 300,
            penalty_rounds: 3,
            penalty_growth: 10.0,
            initial_damping: 1e-3,
        }
    }
}

/// What the final waypoint must reach.
#[derive(Clone, Copy)]
pub enum Goal<'a> {
    /// A fixed grasp pose (decoupled planning).
    Pose(Se3),
    /// The learned grasp energy at the final TCP pose (joint optimization).
    Energy(&'a dyn GraspEnergy),
    /// The energy, with the final TCP pose kept within `radius` of `anchor` (a trust region
    /// around the sample the optimization starts from): the hinge residual
    /// `w_g max(0, |W log(tcp(q_T)⁻¹ anchor)| − radius)` joins the energy.
    EnergyNear {
        /// The energy.
        energy: &'a dyn GraspEnergy,
        /// The pose the grasp stays near.
        anchor: Se3,
        /// The radius in the weighted metric `W` (m; rotations at ρ metres per radian).
        radius: f64,
    },
}

/// One optimization problem.
pub struct Problem<'a> {
    /// The arm (with its base placed).
    pub arm: &'a Arm,
    /// The observed scene.
    pub scene: &'a PointGrid,
    /// The start configuration `q_0`.
    pub start: Vec<f64>,
    /// The goal.
    pub goal: Goal<'a>,
    /// Settings.
    pub config: TrajectoryConfig,
}

/// An optimized trajectory and how it ended.
#[derive(Debug, Clone)]
pub struct Trajectory {
    /// `q_0 … q_T`.
    pub waypoints: Vec<Vec<f64>>,
    /// Final cost `f` (at the last round's weights).
    pub cost: f64,
    /// The energy at the final TCP pose (energy goals only).
    pub energy: Option<f64>,
    /// Accepted LM steps.
    pub iterations: usize,
    /// The final TCP pose (the grasp).
    pub grasp: Se3,
}

struct Eval {
    r: Vec<f64>,
    jac: Option<Mat<f64>>,
    energy: Option<(f64, Vec<f64>)>,
    penalty: f64,
}

impl Problem<'_> {
    fn check(&self) -> Result<()> {
        self.arm.check_configuration(&self.start, "start")?;
        let c = &self.config;
        if c.waypoints < 2 {
            return Err(arg(
                "waypoints",
                format!("must be at least 2, got {}", c.waypoints),
            ));
        }
        if !(c.duration > 0.0 && c.approach >= 0.0 && c.velocity_fraction > 0.0) {
            return Err(arg(
                "TrajectoryConfig",
                "duration and velocity_fraction must be positive, approach non-negative",
            ));
        }
        Ok(())
    }

    fn n(&self) -> usize {
        self.arm.dof() * self.config.waypoints
    }

    fn waypoint<'x>(&'x self, x: &'x [f64], t: usize) -> &'x [f64] {
        let d = self.arm.dof();
        if t == 0 {
            &self.start
        } else {
            &x[(t - 1) * d..t * d]
        }
    }

    fn checked(&self, t: usize, link: &str, frame: usize) -> bool {
        frame >= 2
            && !(t == self.config.waypoints
                && self.config.grasp_exempt_links.iter().any(|l| l == link))
    }

    fn weights(&self) -> Vector6<f64> {
        let w = self.config.rotation_weight;
        Vector6::new(w, w, w, 1.0, 1.0, 1.0)
    }

    /// Residuals (and their Jacobian) at `x`.
    fn evaluate(&self, x: &[f64], with_jacobian: bool, penalty: f64) -> Result<Eval> {
        let c = &self.config;
        let d = self.arm.dof();
        let tt = c.waypoints;
        let n = self.n();
        let mut rows: Vec<(f64, Vec<(usize, f64)>)> = Vec::new();
        let col = |t: usize, j: usize| -> Option<usize> { (t >= 1).then(|| (t - 1) * d + j) };
        let mut push = |r: f64, entries: Vec<(Option<usize>, f64)>| {
            rows.push((
                r,
                entries
                    .into_iter()
                    .filter_map(|(c, v)| c.map(|c| (c, v)))
                    .collect(),
            ));
        };
        let dt = c.duration / tt as f64;
        // Smoothness and velocity limits.
        for t in 0..tt {
            let (a, b) = (self.waypoint(x, t), self.waypoint(x, t + 1));
            for j in 0..d {
                let dq = b[j] - a[j];
                push(
                    c.velocity_weight * dq,
                    vec![
                        (col(t + 1, j), c.velocity_weight),
                        (col(t, j), -c.velocity_weight),
                    ],
                );
                let vmax = c.velocity_fraction * self.arm.joints[j].velocity;
                let excess = dq.abs() / dt - vmax;
                let s = penalty * c.velocity_limit_weight * dq.signum() / dt;
                if excess > 0.0 {
                    push(
                        penalty * c.velocity_limit_weight * excess,
                        vec![(col(t + 1, j), s), (col(t, j), -s)],
                    );
                } else {
                    push(0.0, vec![]);
                }
            }
        }
        for t in 1..tt {
            let (a, b, e) = (
                self.waypoint(x, t - 1),
                self.waypoint(x, t),
                self.waypoint(x, t + 1),
            );
            let w = c.acceleration_weight;
            for j in 0..d {
                push(
                    w * (e[j] - 2.0 * b[j] + a[j]),
                    vec![
                        (col(t + 1, j), w),
                        (col(t, j), -2.0 * w),
                        (col(t - 1, j), w),
                    ],
                );
            }
        }
        // Joint limits.
        for t in 1..=tt {
            let q = self.waypoint(x, t);
            for (j, jt) in self.arm.joints.iter().enumerate() {
                let lo = jt.lower + c.limit_margin - q[j];
                let hi = q[j] - (jt.upper - c.limit_margin);
                let w = penalty * c.limit_weight;
                if lo > 0.0 {
                    push(w * lo, vec![(col(t, j), -w)]);
                } else if hi > 0.0 {
                    push(w * hi, vec![(col(t, j), w)]);
                } else {
                    push(0.0, vec![]);
                }
            }
        }
        // Collisions, approach and goal need kinematics.
        let kin: Vec<Kinematics> = (0..=tt)
            .map(|t| self.arm.kinematics(self.waypoint(x, t)))
            .collect();
        for t in 1..=tt {
            let k = &kin[t];
            for (cap, (a, b)) in self.arm.capsules.iter().zip(self.arm.capsules_world(k)) {
                if !self.checked(t, &cap.link, cap.frame) {
                    continue;
                }
                let reach = cap.radius + c.safety_distance;
                let Some(hit) = self.scene.closest_to_segment(&a, &b, reach) else {
                    push(0.0, vec![]);
                    continue;
                };
                let clearance = hit.distance - cap.radius;
                let w = penalty * c.collision_weight;
                let normal = if hit.distance > 1e-9 {
                    (hit.on_segment - hit.point) / hit.distance
                } else {
                    Vector3::z()
                };
                let jp = self.arm.point_jacobian(k, cap.frame, &hit.on_segment);
                let g = jp.transpose() * normal;
                push(
                    w * (c.safety_distance - clearance),
                    (0..d).map(|j| (col(t, j), -w * g[j])).collect(),
                );
            }
        }
        let wv = self.weights();
        // Approach tie.
        {
            let s = Se3::from_translation(Vector3::new(0.0, 0.0, c.approach));
            let a = kin[tt - 1].tcp * s;
            let e = (a.inverse() * kin[tt].tcp).log();
            let ev = e.to_rot_first();
            let jb = self.arm.tcp_jacobian(&kin[tt]);
            let ja = self.arm.tcp_jacobian(&kin[tt - 1]);
            let db: Matrix6xX<f64> = se3_right_jacobian_inv(&e) * jb;
            let da: Matrix6xX<f64> = -(se3_left_jacobian_inv(&e) * s.inverse().adjoint()) * ja;
            for r in 0..6 {
                let w = penalty * c.approach_weight * wv[r];
                let mut entries: Vec<(Option<usize>, f64)> =
                    (0..d).map(|j| (col(tt, j), w * db[(r, j)])).collect();
                entries.extend((0..d).map(|j| (col(tt - 1, j), w * da[(r, j)])));
                push(w * ev[r], entries);
            }
        }
        let mut energy = None;
        match self.goal {
            Goal::Pose(target) => {
                let e = (kin[tt].tcp.inverse() * target).log();
                let ev = e.to_rot_first();
                let jb = self.arm.tcp_jacobian(&kin[tt]);
                let de: Matrix6xX<f64> = -(se3_left_jacobian_inv(&e) * jb);
                for r in 0..6 {
                    let w = penalty * c.goal_weight * wv[r];
                    push(
                        w * ev[r],
                        (0..d).map(|j| (col(tt, j), w * de[(r, j)])).collect(),
                    );
                }
            }
            Goal::Energy(model) | Goal::EnergyNear { energy: model, .. } => {
                if let Goal::EnergyNear { anchor, radius, .. } = self.goal {
                    let e = (kin[tt].tcp.inverse() * anchor).log();
                    let ev = e.to_rot_first().component_mul(&wv);
                    let norm = ev.norm();
                    let w = penalty * c.goal_weight;
                    if norm > radius && norm > 1e-12 {
                        let jb = self.arm.tcp_jacobian(&kin[tt]);
                        let de: Matrix6xX<f64> = -(se3_left_jacobian_inv(&e) * jb);
                        let u = ev / norm;
                        push(
                            w * (norm - radius),
                            (0..d)
                                .map(|j| {
                                    let g: f64 = (0..6).map(|r| u[r] * wv[r] * de[(r, j)]).sum();
                                    (col(tt, j), w * g)
                                })
                                .collect(),
                        );
                    } else {
                        push(0.0, vec![]);
                    }
                }
                let (e, g) = model.energy_and_gradient(&kin[tt].tcp)?;
                let jb = self.arm.tcp_jacobian(&kin[tt]);
                let gq = jb.transpose() * g.to_rot_first();
                let mut grad = vec![0.0; n];
                for j in 0..d {
                    grad[(tt - 1) * d + j] = penalty * c.energy_weight * gq[j];
                }
                energy = Some((e, grad));
            }
        }
        let r: Vec<f64> = rows.iter().map(|(r, _)| *r).collect();
        let jac = with_jacobian.then(|| {
            let mut m = Mat::<f64>::zeros(rows.len(), n);
            for (i, (_, e)) in rows.iter().enumerate() {
                for &(cidx, v) in e {
                    m[(i, cidx)] += v;
                }
            }
            m
        });
        Ok(Eval {
            r,
            jac,
            energy,
            penalty,
        })
    }

    fn cost(&self, e: &Eval) -> f64 {
        0.5 * e.r.iter().map(|v| v * v).sum::<f64>()
            + e.energy
                .as_ref()
                .map_or(0.0, |(v, _)| e.penalty * self.config.energy_weight * v)
    }

    /// The residuals at a trajectory (`q_1 … q_T` flattened) and their Jacobian (rows ×
    /// `dof · T`), for tests and diagnostics.
    pub fn residuals(&self, x: &[f64]) -> Result<(Vec<f64>, Mat<f64>)> {
        self.check()?;
        if x.len() != self.n() {
            return Err(arg(
                "x",
                format!("expected {} values, got {}", self.n(), x.len()),
            ));
        }
        let e = self.evaluate(x, true, 1.0)?;
        Ok((e.r, e.jac.expect("requested")))
    }

    /// Optimizes from `initial` (`q_1 … q_T`, one configuration per free waypoint).
    pub fn optimize(&self, initial: &[Vec<f64>]) -> Result<Trajectory> {
        self.check()?;
        let d = self.arm.dof();
        if initial.len() != self.config.waypoints {
            return Err(arg(
                "initial",
                format!(
                    "expected {} waypoints, got {}",
                    self.config.waypoints,
                    initial.len()
                ),
            ));
        }
        for q in initial {
            self.arm.check_configuration(q, "initial")?;
        }
        let mut x: Vec<f64> = initial.iter().flatten().copied().collect();
        let n = x.len();
        let mut accepted = 0;
        let mut penalty = 1.0;
        let mut cur = self.evaluate(&x, true, penalty)?;
        let mut f = self.cost(&cur);
        for round in 0..self.config.penalty_rounds.max(1) {
            if round > 0 {
                penalty *= self.config.penalty_growth;
                cur = self.evaluate(&x, true, penalty)?;
                f = self.cost(&cur);
            }
            let mut lambda = self.config.initial_damping;
            let mut stalls = 0;
            for _ in 0..self.config.iterations {
                let jac = cur.jac.as_ref().expect("kept with its Jacobian");
                let rvec = Mat::<f64>::from_fn(cur.r.len(), 1, |i, _| cur.r[i]);
                let jtj = jac.transpose() * jac;
                let mut g = jac.transpose() * &rvec;
                if let Some((_, ge)) = &cur.energy {
                    for i in 0..n {
                        g[(i, 0)] += ge[i];
                    }
                }
                let mut step_taken = false;
                for _ in 0..12 {
                    let mut h = jtj.clone();
                    for i in 0..n {
                        h[(i, i)] += lambda * (jtj[(i, i)] + 1e-6);
                    }
                    let llt = h.llt(Side::Lower).map_err(|e| {
                        MotionError::Solve(format!(
                            "trajectory step: normal equations not positive definite ({e:?})"
                        ))
                    })?;
                    let delta = llt.solve(&g);
                    let cand: Vec<f64> = (0..n).map(|i| x[i] - delta[(i, 0)]).collect();
                    let next = self.evaluate(&cand, true, penalty)?;
                    let fn_ = self.cost(&next);
                    if fn_.is_finite() && fn_ < f {
                        let rel = (f - fn_) / f.abs().max(1e-12);
                        stalls = if rel < 1e-7 { stalls + 1 } else { 0 };
                        x = cand;
                        cur = next;
                        f = fn_;
                        lambda = (lambda / 3.0).max(1e-9);
                        accepted += 1;
                        step_taken = true;
                        break;
                    }
                    lambda *= 4.0;
                }
                if !step_taken || stalls >= 3 {
                    break;
                }
            }
        }
        let mut waypoints = vec![self.start.clone()];
        waypoints.extend(x.chunks(d).map(<[f64]>::to_vec));
        let grasp = self.arm.tcp(waypoints.last().expect("T >= 2"));
        Ok(Trajectory {
            waypoints,
            cost: f,
            energy: cur.energy.map(|(e, _)| e),
            iterations: accepted,
            grasp,
        })
    }
}
