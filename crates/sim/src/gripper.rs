//! The parallel-jaw gripper, read from a URDF with urdf-rs.
//!
//! The description (`fixtures/gripper/franka_hand.urdf`, Franka-hand dimensions from
//! docs/BENCHMARK_DESIGN.md §2) has four links: `palm`, `left_finger`, `right_finger` (prismatic joints
//! `left_finger_joint` / `right_finger_joint`, joint value = half the opening) and `tcp` (fixed,
//! 0.105 m along the palm's +z). Its `<collision>` boxes are the physics colliders; its
//! `<visual>` boxes, with their material colours, are what the grasp cameras render. Only
//! primitive geometry (box, cylinder, sphere, capsule) is accepted, so the physics and the
//! rendering never need a mesh.

use crate::geometry::{Part, RenderPart, Shape};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::path::Path;
use thiserror::Error;

/// The bundled gripper description.
pub const FRANKA_HAND_URDF: &str = include_str!("../../../fixtures/gripper/franka_hand.urdf");

/// Why a gripper description was rejected. `source` names the file (or `"<string>"`).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GripperError {
    /// The file could not be read.
    #[error("{source_name}: cannot read gripper URDF: {message}")]
    Io {
        /// File.
        source_name: String,
        /// OS error.
        message: String,
    },
    /// The XML is not a URDF robot.
    #[error("{source_name}: malformed URDF: {message}")]
    Parse {
        /// File.
        source_name: String,
        /// Parser error.
        message: String,
    },
    /// A required link is missing.
    #[error(
        "{source_name}: missing link {link:?} (expected links palm, left_finger, right_finger, tcp)"
    )]
    MissingLink {
        /// File.
        source_name: String,
        /// Link name.
        link: &'static str,
    },
    /// A required joint is missing or connects the wrong links.
    #[error("{source_name}: joint {joint:?}: {problem}")]
    BadJoint {
        /// File.
        source_name: String,
        /// Joint name.
        joint: &'static str,
        /// What is wrong and what was expected.
        problem: String,
    },
    /// A geometry kind the simulator does not support.
    #[error(
        "{source_name}: link {link:?} has {what} geometry (expected box, cylinder, sphere or capsule)"
    )]
    UnsupportedGeometry {
        /// File.
        source_name: String,
        /// Link.
        link: String,
        /// Geometry kind found.
        what: &'static str,
    },
    /// A link has no collision or no visual geometry.
    #[error("{source_name}: link {link:?} has no {what} geometry (expected at least one)")]
    NoGeometry {
        /// File.
        source_name: String,
        /// Link.
        link: String,
        /// `"collision"` or `"visual"`.
        what: &'static str,
    },
}

/// Which gripper link a part belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GripperLink {
    /// The palm (hand body and flange).
    Palm,
    /// The finger on the −y side.
    LeftFinger,
    /// The finger on the +y side.
    RightFinger,
}

/// One finger: its prismatic joint and geometry (finger-link frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Finger {
    /// Joint frame in the palm frame.
    pub origin: Isometry3<f64>,
    /// Unit sliding axis in the joint frame (opening direction).
    pub axis: Vector3<f64>,
    /// Joint limits (metres).
    pub limits: (f64, f64),
    /// Maximum force (N).
    pub effort: f64,
    /// Collision parts.
    pub collision: Vec<Part>,
    /// Render parts.
    pub visual: Vec<RenderPart>,
}

/// The gripper model.
#[derive(Debug, Clone, PartialEq)]
pub struct Gripper {
    /// Palm collision parts (palm frame).
    pub palm_collision: Vec<Part>,
    /// Palm render parts (palm frame).
    pub palm_visual: Vec<RenderPart>,
    /// Left (−y) finger.
    pub left: Finger,
    /// Right (+y) finger.
    pub right: Finger,
    /// TCP pose in the palm frame.
    pub tcp: Isometry3<f64>,
}

fn iso(o: &urdf_rs::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
        UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]),
    )
}

impl Gripper {
    /// The bundled Franka-sized hand.
    ///
    /// # Panics
    /// Never: the bundled description is tested.
    pub fn franka() -> Self {
        Self::from_urdf_str(FRANKA_HAND_URDF, "fixtures/gripper/franka_hand.urdf")
            .expect("bundled gripper URDF is valid")
    }

    /// Reads a gripper URDF file.
    ///
    /// # Errors
    /// [`GripperError`] naming the file and what was expected.
    pub fn from_urdf_file(path: &Path) -> Result<Self, GripperError> {
        let name = path.display().to_string();
        let xml = std::fs::read_to_string(path).map_err(|e| GripperError::Io {
            source_name: name.clone(),
            message: e.to_string(),
        })?;
        Self::from_urdf_str(&xml, &name)
    }

    /// Parses a gripper URDF; `source_name` is used in error messages.
    ///
    /// # Errors
    /// [`GripperError`] naming the source and what was expected.
    pub fn from_urdf_str(xml: &str, source_name: &str) -> Result<Self, GripperError> {
        let src = source_name.to_owned();
        let robot = urdf_rs::read_from_string(xml).map_err(|e| GripperError::Parse {
            source_name: src.clone(),
            message: e.to_string(),
        })?;
        let link =
            |name: &'static str| {
                robot.links.iter().find(|l| l.name == name).ok_or_else(|| {
                    GripperError::MissingLink {
                        source_name: src.clone(),
                        link: name,
                    }
                })
            };
        let palm = link("palm")?;
        let left = link("left_finger")?;
        let right = link("right_finger")?;
        link("tcp")?;
        let joint = |name: &'static str, child: &str, kind: urdf_rs::JointType| {
            let j = robot
                .joints
                .iter()
                .find(|j| j.name == name)
                .ok_or_else(|| GripperError::BadJoint {
                    source_name: src.clone(),
                    joint: name,
                    problem: "missing".to_owned(),
                })?;
            if j.parent.link != "palm" || j.child.link != child || j.joint_type != kind {
                return Err(GripperError::BadJoint {
                    source_name: src.clone(),
                    joint: name,
                    problem: format!(
                        "is {:?} from {:?} to {:?} (expected {:?} from \"palm\" to {:?})",
                        j.joint_type, j.parent.link, j.child.link, kind, child
                    ),
                });
            }
            Ok(j)
        };
        let finger = |l: &urdf_rs::Link, jname: &'static str| -> Result<Finger, GripperError> {
            let j = joint(jname, &l.name, urdf_rs::JointType::Prismatic)?;
            let axis = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
            let (lo, hi) = (j.limit.lower, j.limit.upper);
            if axis.norm() < 1e-9
                || !(lo.is_finite() && hi.is_finite() && lo < hi)
                || j.limit.effort <= 0.0
            {
                return Err(GripperError::BadJoint {
                    source_name: src.clone(),
                    joint: jname,
                    problem: format!(
                        "axis {:?}, limits [{lo}, {hi}], effort {} (expected a non-zero axis, finite lower < upper, effort > 0)",
                        j.axis.xyz.0, j.limit.effort
                    ),
                });
            }
            Ok(Finger {
                origin: iso(&j.origin),
                axis: axis.normalize(),
                limits: (lo, hi),
                effort: j.limit.effort,
                collision: collision_parts(&src, l)?,
                visual: visual_parts(&src, l, &robot.materials)?,
            })
        };
        let left = finger(left, "left_finger_joint")?;
        let right = finger(right, "right_finger_joint")?;
        let tcp = iso(&joint("tcp_joint", "tcp", urdf_rs::JointType::Fixed)?.origin);
        Ok(Self {
            palm_collision: collision_parts(&src, palm)?,
            palm_visual: visual_parts(&src, palm, &robot.materials)?,
            left,
            right,
            tcp,
        })
    }

    /// Largest opening (sum of the two fingers' upper limits).
    pub fn max_opening(&self) -> f64 {
        self.left.limits.1 + self.right.limits.1
    }

    /// Pose of a finger link in the palm frame at opening `opening` (clamped to the limits;
    /// each finger moves by half of it).
    pub fn finger_pose(&self, finger: &Finger, opening: f64) -> Isometry3<f64> {
        let q = (0.5 * opening).clamp(finger.limits.0, finger.limits.1);
        finger.origin * Translation3::from(finger.axis * q)
    }

    /// Collision parts in the **TCP** frame at `opening`, tagged by link.
    pub fn collision_parts(&self, opening: f64) -> Vec<(GripperLink, Part)> {
        let to_tcp = self.tcp.inverse();
        let mut out: Vec<(GripperLink, Part)> = self
            .palm_collision
            .iter()
            .map(|p| (GripperLink::Palm, moved(p, &to_tcp)))
            .collect();
        for (link, f) in [
            (GripperLink::LeftFinger, &self.left),
            (GripperLink::RightFinger, &self.right),
        ] {
            let m = to_tcp * self.finger_pose(f, opening);
            out.extend(f.collision.iter().map(|p| (link, moved(p, &m))));
        }
        out
    }

    /// Render parts in the **TCP** frame at `opening`.
    pub fn render_parts(&self, opening: f64) -> Vec<RenderPart> {
        let to_tcp = self.tcp.inverse();
        let mut out: Vec<RenderPart> = self
            .palm_visual
            .iter()
            .map(|r| RenderPart {
                part: moved(&r.part, &to_tcp),
                color: r.color,
            })
            .collect();
        for f in [&self.left, &self.right] {
            let m = to_tcp * self.finger_pose(f, opening);
            out.extend(f.visual.iter().map(|r| RenderPart {
                part: moved(&r.part, &m),
                color: r.color,
            }));
        }
        out
    }

    /// Pad (inner-face) centres of the two fingers in the TCP frame at `opening`.
    pub fn pad_centers(&self, opening: f64) -> [Point3<f64>; 2] {
        let to_tcp = self.tcp.inverse();
        [&self.left, &self.right].map(|f| {
            let m = to_tcp * self.finger_pose(f, opening);
            // The finger frame's origin is on the pad plane at the finger root; the pad centre
            // is half a finger length along +z.
            let len = f
                .collision
                .iter()
                .filter_map(|p| p.bounds())
                .map(|(_, hi)| hi.z)
                .fold(0.0, f64::max);
            m * Point3::new(0.0, 0.0, 0.5 * len)
        })
    }
}

fn moved(p: &Part, m: &Isometry3<f64>) -> Part {
    Part {
        shape: p.shape.clone(),
        pose: m * p.pose,
    }
}

fn shape(src: &str, link: &str, g: &urdf_rs::Geometry) -> Result<Shape, GripperError> {
    Ok(match g {
        urdf_rs::Geometry::Box { size } => Shape::Cuboid {
            half_extents: Vector3::new(0.5 * size[0], 0.5 * size[1], 0.5 * size[2]),
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            half_height: 0.5 * length,
            radius: *radius,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            a: Point3::new(0.0, 0.0, -0.5 * length),
            b: Point3::new(0.0, 0.0, 0.5 * length),
            radius: *radius,
        },
        urdf_rs::Geometry::Sphere { radius } => Shape::Ball { radius: *radius },
        urdf_rs::Geometry::Mesh { .. } => {
            return Err(GripperError::UnsupportedGeometry {
                source_name: src.to_owned(),
                link: link.to_owned(),
                what: "mesh",
            });
        }
    })
}

fn collision_parts(src: &str, l: &urdf_rs::Link) -> Result<Vec<Part>, GripperError> {
    if l.collision.is_empty() {
        return Err(GripperError::NoGeometry {
            source_name: src.to_owned(),
            link: l.name.clone(),
            what: "collision",
        });
    }
    l.collision
        .iter()
        .map(|c| {
            Ok(Part {
                shape: shape(src, &l.name, &c.geometry)?,
                pose: iso(&c.origin),
            })
        })
        .collect()
}

fn visual_parts(
    src: &str,
    l: &urdf_rs::Link,
    materials: &[urdf_rs::Material],
) -> Result<Vec<RenderPart>, GripperError> {
    if l.visual.is_empty() {
        return Err(GripperError::NoGeometry {
            source_name: src.to_owned(),
            link: l.name.clone(),
            what: "visual",
        });
    }
    l.visual
        .iter()
        .map(|v| {
            let rgba = v
                .material
                .as_ref()
                .and_then(|m| {
                    m.color.as_ref().or_else(|| {
                        materials
                            .iter()
                            .find(|g| g.name == m.name)
                            .and_then(|g| g.color.as_ref())
                    })
                })
                .map(|c| c.rgba.0)
                .unwrap_or([0.5, 0.5, 0.5, 1.0]);
            Ok(RenderPart {
                part: Part {
                    shape: shape(src, &l.name, &v.geometry)?,
                    pose: iso(&v.origin),
                },
                color: [rgba[0] as f32, rgba[1] as f32, rgba[2] as f32],
            })
        })
        .collect()
}
