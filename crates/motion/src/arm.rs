//! A serial arm read from a URDF: forward kinematics, the TCP's geometric Jacobian and the
//! collision capsules of every link.
//!
//! The chain runs from the description's root link to the link named `tcp`. Revolute joints on
//! the chain are the arm's joints, in chain order; fixed joints fold into the next frame; any
//! other joint type on the chain is refused. Links hanging off the chain through fixed joints
//! (a hand's finger link, say) ride with their parent. Poses are [`Se3`] in metres; the base
//! pose places the description's root in the world.
//!
//! **Jacobian convention.** [`Arm::tcp_jacobian`] is the body Jacobian ordered `(ω, ν)`, the
//! project's tangent convention: `tcp(q + dq) ≈ tcp(q) · exp(J dq)` to first order.

use std::collections::BTreeMap;
use std::path::Path;

use edf_lie::{Se3, So3};
use nalgebra::{Matrix3xX, Matrix6xX, Unit, Vector3};

use crate::error::{MotionError, Result};

/// The bundled Panda description (Franka kinematics and limits, the benchmark's hand, capsules).
pub const PANDA_URDF: &str = include_str!("../../../fixtures/arm/panda.urdf");

/// The bundled description's path in the repository (for messages).
pub const PANDA_URDF_PATH: &str = "fixtures/arm/panda.urdf";

/// Franka's "ready" configuration (rad): the TCP about 0.49 m above the base, pointing down.
pub const PANDA_READY: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// One revolute joint of the chain.
#[derive(Debug, Clone)]
pub struct Joint {
    /// The URDF joint name.
    pub name: String,
    /// The pose of the joint frame in the previous actuated frame (fixed joints folded in).
    pub origin: Se3,
    /// The rotation axis in the joint frame (unit).
    pub axis: Unit<Vector3<f64>>,
    /// Lower position limit (rad).
    pub lower: f64,
    /// Upper position limit (rad).
    pub upper: f64,
    /// Velocity limit (rad/s).
    pub velocity: f64,
    /// Torque limit (N·m; the URDF limit's `effort`).
    pub effort: f64,
}

/// A capsule: the segment `a`–`b` swept by a ball of `radius`, in the frame of the actuated
/// link it moves with (see [`Capsule::frame`]).
#[derive(Debug, Clone)]
pub struct Capsule {
    /// The URDF link it belongs to.
    pub link: String,
    /// The actuated frame it rides with: 0 is the base, `i` the frame after joint `i - 1`.
    pub frame: usize,
    /// One end of the segment, in that frame.
    pub a: Vector3<f64>,
    /// The other end.
    pub b: Vector3<f64>,
    /// Radius (m).
    pub radius: f64,
}

/// A serial arm: joints, the TCP offset and the collision capsules.
#[derive(Debug, Clone)]
pub struct Arm {
    /// The arm's joints, base to tip.
    pub joints: Vec<Joint>,
    /// The TCP in the last actuated frame.
    pub tcp_offset: Se3,
    /// Every collision capsule of the chain's links.
    pub capsules: Vec<Capsule>,
    /// The robot base in the world.
    pub base: Se3,
    /// The link of each actuated frame: `frames[0]` the root link, `frames[i + 1]` joint `i`'s
    /// child (what [`Kinematics::frames`] and [`Capsule::frame`] index).
    pub frames: Vec<String>,
    /// The mass riding with each actuated frame (kg): the URDF `<inertial>` masses of the
    /// links on it, summed (0 where the description gives none).
    pub frame_masses: Vec<f64>,
}

/// The world poses of every actuated frame and the TCP for one configuration.
#[derive(Debug, Clone)]
pub struct Kinematics {
    /// `frames[0]` is the base, `frames[i + 1]` the frame after joint `i`.
    pub frames: Vec<Se3>,
    /// The TCP.
    pub tcp: Se3,
}

fn pose(o: &urdf_rs::Pose) -> Se3 {
    let q = nalgebra::UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]);
    Se3::new(
        So3::from_unit_quaternion(q),
        Vector3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
    )
}

impl Arm {
    /// The bundled Panda (`fixtures/arm/panda.urdf`) with its base at the world origin.
    ///
    /// # Panics
    /// Never: the bundled description is tested.
    pub fn panda() -> Self {
        Self::from_urdf_str(PANDA_URDF, PANDA_URDF_PATH).expect("bundled Panda URDF is valid")
    }

    /// Reads a description from a file.
    pub fn from_urdf_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| MotionError::Description {
            source_name: path.display().to_string(),
            message: format!("cannot read the arm URDF: {e}"),
        })?;
        Self::from_urdf_str(&text, &path.display().to_string())
    }

    /// Reads a description from its XML; `source_name` names it in errors.
    pub fn from_urdf_str(xml: &str, source_name: &str) -> Result<Self> {
        let bad = |message: String| MotionError::Description {
            source_name: source_name.to_string(),
            message,
        };
        let robot =
            urdf_rs::read_from_string(xml).map_err(|e| bad(format!("malformed URDF: {e}")))?;
        let links: BTreeMap<&str, &urdf_rs::Link> =
            robot.links.iter().map(|l| (l.name.as_str(), l)).collect();
        if !links.contains_key("tcp") {
            return Err(bad(
                "missing link \"tcp\" (the chain runs from the root to it)".into(),
            ));
        }
        let parent_joint: BTreeMap<&str, &urdf_rs::Joint> = robot
            .joints
            .iter()
            .map(|j| (j.child.link.as_str(), j))
            .collect();
        // Walk tcp -> root.
        let mut chain = Vec::new();
        let mut link = "tcp";
        while let Some(j) = parent_joint.get(link) {
            chain.push(*j);
            link = j.parent.link.as_str();
            if chain.len() > robot.joints.len() {
                return Err(bad("the joints form a cycle".into()));
            }
        }
        chain.reverse();
        let root = link;

        // Fold fixed joints; record which actuated frame each link rides with.
        let mut joints = Vec::new();
        let mut pending = Se3::identity();
        let mut frame_of: BTreeMap<String, (usize, Se3)> = BTreeMap::new();
        frame_of.insert(root.to_string(), (0, Se3::identity()));
        let mut frames = vec![root.to_string()];
        for j in &chain {
            let origin = pose(&j.origin);
            match j.joint_type {
                urdf_rs::JointType::Revolute => {
                    let a = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
                    let axis = Unit::try_new(a, 1e-9)
                        .ok_or_else(|| bad(format!("joint {:?}: axis must be non-zero", j.name)))?;
                    let (lower, upper, velocity, effort) = (
                        j.limit.lower,
                        j.limit.upper,
                        j.limit.velocity,
                        j.limit.effort,
                    );
                    if !(lower.is_finite() && upper.is_finite() && lower < upper) {
                        return Err(bad(format!(
                            "joint {:?}: limit lower {lower} must be below upper {upper}",
                            j.name
                        )));
                    }
                    if !(velocity.is_finite() && velocity > 0.0) {
                        return Err(bad(format!(
                            "joint {:?}: limit velocity must be positive, got {velocity}",
                            j.name
                        )));
                    }
                    if !(effort.is_finite() && effort >= 0.0) {
                        return Err(bad(format!(
                            "joint {:?}: limit effort must be non-negative, got {effort}",
                            j.name
                        )));
                    }
                    joints.push(Joint {
                        name: j.name.clone(),
                        origin: pending * origin,
                        axis,
                        lower,
                        upper,
                        velocity,
                        effort,
                    });
                    pending = Se3::identity();
                    frame_of.insert(j.child.link.clone(), (joints.len(), Se3::identity()));
                    frames.push(j.child.link.clone());
                }
                urdf_rs::JointType::Fixed => {
                    pending = pending * origin;
                    frame_of.insert(j.child.link.clone(), (joints.len(), pending));
                }
                ref other => {
                    return Err(bad(format!(
                        "joint {:?} on the chain is {other:?} (expected revolute or fixed)",
                        j.name
                    )));
                }
            }
        }
        if joints.is_empty() {
            return Err(bad("no revolute joint between the root and \"tcp\"".into()));
        }
        // Links attached to chain links through fixed joints (fingers): resolve until stable.
        loop {
            let mut added = false;
            for j in &robot.joints {
                if frame_of.contains_key(&j.child.link) {
                    continue;
                }
                if let Some(&(frame, ref off)) = frame_of.get(&j.parent.link)
                    && matches!(j.joint_type, urdf_rs::JointType::Fixed)
                {
                    let off = *off * pose(&j.origin);
                    frame_of.insert(j.child.link.clone(), (frame, off));
                    added = true;
                }
            }
            if !added {
                break;
            }
        }

        let mut capsules = Vec::new();
        let mut frame_masses = vec![0.0; joints.len() + 1];
        for (name, l) in &links {
            let Some((frame, off)) = frame_of.get(*name) else {
                continue;
            };
            let mass = l.inertial.mass.value;
            if !(mass.is_finite() && mass >= 0.0) {
                return Err(bad(format!(
                    "link {name:?}: inertial mass must be non-negative, got {mass}"
                )));
            }
            frame_masses[*frame] += mass;
            for c in &l.collision {
                let at = *off * pose(&c.origin);
                let (radius, half) = match c.geometry {
                    urdf_rs::Geometry::Capsule { radius, length } => (radius, 0.5 * length),
                    urdf_rs::Geometry::Sphere { radius } => (radius, 0.0),
                    ref g => {
                        return Err(bad(format!(
                            "link {name:?} has {} collision geometry (expected capsule or sphere)",
                            geometry_name(g)
                        )));
                    }
                };
                if !(radius.is_finite() && radius > 0.0 && half.is_finite() && half >= 0.0) {
                    return Err(bad(format!(
                        "link {name:?}: capsule radius {radius} and length {} must be positive",
                        2.0 * half
                    )));
                }
                capsules.push(Capsule {
                    link: (*name).to_string(),
                    frame: *frame,
                    a: at.transform_point(&Vector3::new(0.0, 0.0, -half)),
                    b: at.transform_point(&Vector3::new(0.0, 0.0, half)),
                    radius,
                });
            }
        }
        Ok(Self {
            joints,
            tcp_offset: pending,
            capsules,
            base: Se3::identity(),
            frames,
            frame_masses,
        })
    }

    /// The same arm with its base at `base` in the world.
    pub fn with_base(mut self, base: Se3) -> Self {
        self.base = base;
        self
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Checks that `q` has one finite value per joint.
    pub fn check_configuration(&self, q: &[f64], argument: &'static str) -> Result<()> {
        if q.len() != self.dof() {
            return Err(crate::error::arg(
                argument,
                format!("expected {} joint values, got {}", self.dof(), q.len()),
            ));
        }
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(crate::error::arg(
                argument,
                format!("joint {i} is {}", q[i]),
            ));
        }
        Ok(())
    }

    /// Whether `q` is within every joint's position limits (with `margin` rad inside them).
    pub fn within_limits(&self, q: &[f64], margin: f64) -> bool {
        self.joints
            .iter()
            .zip(q)
            .all(|(j, &v)| v >= j.lower + margin && v <= j.upper - margin)
    }

    /// `q` clamped into the position limits.
    pub fn clamp(&self, q: &mut [f64]) {
        for (j, v) in self.joints.iter().zip(q.iter_mut()) {
            *v = v.clamp(j.lower, j.upper);
        }
    }

    /// World poses of every actuated frame and the TCP. `q` must have [`Arm::dof`] values.
    pub fn kinematics(&self, q: &[f64]) -> Kinematics {
        debug_assert_eq!(q.len(), self.dof());
        let mut frames = Vec::with_capacity(self.dof() + 1);
        let mut t = self.base;
        frames.push(t);
        for (j, &v) in self.joints.iter().zip(q) {
            let r = So3::from_axis_angle(&j.axis, v);
            t = t * j.origin * Se3::from_rotation(r);
            frames.push(t);
        }
        let tcp = t * self.tcp_offset;
        Kinematics { frames, tcp }
    }

    /// The TCP's world pose.
    pub fn tcp(&self, q: &[f64]) -> Se3 {
        self.kinematics(q).tcp
    }

    /// The TCP's body Jacobian, `(ω, ν)` rows: `tcp(q + dq) ≈ tcp(q) · exp(J dq)`.
    pub fn tcp_jacobian(&self, k: &Kinematics) -> Matrix6xX<f64> {
        let n = self.dof();
        let rt = k.tcp.rotation().matrix().transpose();
        let p = *k.tcp.translation();
        let mut jac = Matrix6xX::zeros(n);
        for i in 0..n {
            let (z, o) = self.axis_world(k, i);
            let w = rt * z;
            let v = rt * z.cross(&(p - o));
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&w);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&v);
        }
        jac
    }

    /// The world-frame velocity Jacobian (3 × dof) of a point `x` (world coordinates) that
    /// moves with actuated frame `frame`: joints at or past the frame do not move it.
    pub fn point_jacobian(&self, k: &Kinematics, frame: usize, x: &Vector3<f64>) -> Matrix3xX<f64> {
        let mut jac = Matrix3xX::zeros(self.dof());
        for i in 0..frame.min(self.dof()) {
            let (z, o) = self.axis_world(k, i);
            jac.fixed_view_mut::<3, 1>(0, i)
                .copy_from(&z.cross(&(x - o)));
        }
        jac
    }

    /// Joint `i`'s axis and a point on it, in the world.
    fn axis_world(&self, k: &Kinematics, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        // Joint i rotates frame i + 1 about its own axis; frame i + 1's origin is on the axis.
        let f = &k.frames[i + 1];
        (
            f.rotation().rotate(self.joints[i].axis.as_ref()),
            *f.translation(),
        )
    }

    /// The capsule segments in the world for a configuration: `(a, b)` per capsule.
    pub fn capsules_world(&self, k: &Kinematics) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        self.capsules
            .iter()
            .map(|c| {
                (
                    k.frames[c.frame].transform_point(&c.a),
                    k.frames[c.frame].transform_point(&c.b),
                )
            })
            .collect()
    }
}

fn geometry_name(g: &urdf_rs::Geometry) -> &'static str {
    match g {
        urdf_rs::Geometry::Box { .. } => "box",
        urdf_rs::Geometry::Cylinder { .. } => "cylinder",
        urdf_rs::Geometry::Capsule { .. } => "capsule",
        urdf_rs::Geometry::Sphere { .. } => "sphere",
        urdf_rs::Geometry::Mesh { .. } => "mesh",
    }
}
