//! Shape primitives in `f64` nalgebra, and the mesh builders the procedural families use.
//!
//! Every object in a scene is a list of [`Part`]s (a [`Shape`] at a pose in the object's frame).
//! The same description feeds the physics colliders (converted to parry/rapier shapes in
//! [`crate::convert`]) and the ray-cast renderer. Cylinders run along the local **z** axis here
//! (parry's run along y; the conversion adds the rotation).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::TAU;

/// A solid shape in its own frame (metres).
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A ball centred at the origin.
    Ball {
        /// Radius.
        radius: f64,
    },
    /// A box centred at the origin.
    Cuboid {
        /// Half extents along x, y, z.
        half_extents: Vector3<f64>,
    },
    /// A capsule around the segment `a`–`b`.
    Capsule {
        /// First end of the segment.
        a: Point3<f64>,
        /// Second end of the segment.
        b: Point3<f64>,
        /// Radius.
        radius: f64,
    },
    /// A cylinder along z, centred at the origin.
    Cylinder {
        /// Half of the height along z.
        half_height: f64,
        /// Radius.
        radius: f64,
    },
    /// The convex hull of the points.
    ConvexHull {
        /// Points whose hull is the shape (at least 4, not coplanar).
        points: Vec<Point3<f64>>,
    },
    /// A triangle mesh (render geometry, or a collider of a fixed body).
    TriMesh {
        /// Vertices.
        vertices: Vec<Point3<f64>>,
        /// Triangles as vertex indices.
        triangles: Vec<[u32; 3]>,
    },
    /// The half-space `n · p ≤ 0` (the floor); collision only, never rendered.
    HalfSpace {
        /// Outward unit normal.
        normal: Vector3<f64>,
    },
}

/// A shape placed in a parent frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Part {
    /// The shape.
    pub shape: Shape,
    /// Pose of the shape in the parent frame.
    pub pose: Isometry3<f64>,
}

impl Part {
    /// A part at the identity pose.
    pub fn at_origin(shape: Shape) -> Self {
        Self {
            shape,
            pose: Isometry3::identity(),
        }
    }

    /// A part translated by `t`.
    pub fn at(shape: Shape, t: Vector3<f64>) -> Self {
        Self {
            shape,
            pose: Isometry3::from_parts(Translation3::from(t), UnitQuaternion::identity()),
        }
    }

    /// Axis-aligned bounds of the part in the parent frame, or `None` for a half-space.
    pub fn bounds(&self) -> Option<(Point3<f64>, Point3<f64>)> {
        let pts = self.hull_points()?;
        let mut lo = Point3::from([f64::INFINITY; 3]);
        let mut hi = Point3::from([f64::NEG_INFINITY; 3]);
        for p in pts {
            let q = self.pose * p;
            for i in 0..3 {
                lo[i] = lo[i].min(q[i]);
                hi[i] = hi[i].max(q[i]);
            }
        }
        Some((lo, hi))
    }

    /// Points (in the part frame) whose convex hull contains the shape: exact for hulls and
    /// meshes, a tight polytope around balls, capsules and cylinders. `None` for a half-space.
    pub fn hull_points(&self) -> Option<Vec<Point3<f64>>> {
        const N: usize = 16;
        // A circumscribed N-gon: vertices at radius r / cos(pi / N) contain the circle.
        let k = 1.0 / (std::f64::consts::PI / N as f64).cos();
        Some(match &self.shape {
            Shape::Ball { radius } => {
                let r = radius * k * k;
                let mut v = Vec::new();
                for i in 0..N {
                    for j in 1..N / 2 {
                        let (st, ct) = (std::f64::consts::PI * j as f64 / (N / 2) as f64).sin_cos();
                        let (sp, cp) = (TAU * i as f64 / N as f64).sin_cos();
                        v.push(Point3::new(r * st * cp, r * st * sp, r * ct));
                    }
                }
                v.push(Point3::new(0.0, 0.0, r));
                v.push(Point3::new(0.0, 0.0, -r));
                v
            }
            Shape::Cuboid { half_extents: h } => {
                let mut v = Vec::with_capacity(8);
                for sx in [-1.0, 1.0] {
                    for sy in [-1.0, 1.0] {
                        for sz in [-1.0, 1.0] {
                            v.push(Point3::new(sx * h.x, sy * h.y, sz * h.z));
                        }
                    }
                }
                v
            }
            Shape::Capsule { a, b, radius } => {
                let ball = Part::at_origin(Shape::Ball { radius: *radius });
                let pts = ball.hull_points()?;
                pts.iter()
                    .flat_map(|p| [a + p.coords, b + p.coords])
                    .collect()
            }
            Shape::Cylinder {
                half_height,
                radius,
            } => {
                let r = radius * k;
                let mut v = Vec::with_capacity(2 * N);
                for i in 0..N {
                    let (s, c) = (TAU * i as f64 / N as f64).sin_cos();
                    v.push(Point3::new(r * c, r * s, -half_height));
                    v.push(Point3::new(r * c, r * s, *half_height));
                }
                v
            }
            Shape::ConvexHull { points } => points.clone(),
            Shape::TriMesh { vertices, .. } => vertices.clone(),
            Shape::HalfSpace { .. } => return None,
        })
    }
}

/// A part with the base colour it is rendered with.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderPart {
    /// Geometry.
    pub part: Part,
    /// Base RGB colour in `[0, 1]`.
    pub color: [f32; 3],
}

/// Surface of revolution about the z axis of a closed `(r, z)` profile that starts and ends on
/// the axis (`r = 0`), with `segments` facets around.
///
/// Profile points with `r` below 1 µm collapse to one vertex on the axis, so the mesh is closed
/// without degenerate triangles.
pub fn revolve(profile: &[(f64, f64)], segments: usize) -> Shape {
    let mut vertices = Vec::new();
    let mut rings: Vec<Vec<u32>> = Vec::with_capacity(profile.len());
    for &(r, z) in profile {
        if r < 1e-6 {
            rings.push(vec![vertices.len() as u32]);
            vertices.push(Point3::new(0.0, 0.0, z));
        } else {
            let start = vertices.len() as u32;
            for i in 0..segments {
                let (s, c) = (TAU * i as f64 / segments as f64).sin_cos();
                vertices.push(Point3::new(r * c, r * s, z));
            }
            rings.push((start..start + segments as u32).collect());
        }
    }
    let mut triangles = Vec::new();
    for w in rings.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        match (a.len(), b.len()) {
            (1, 1) => {}
            (1, _) => {
                for i in 0..segments {
                    triangles.push([a[0], b[i], b[(i + 1) % segments]]);
                }
            }
            (_, 1) => {
                for i in 0..segments {
                    triangles.push([a[i], b[0], a[(i + 1) % segments]]);
                }
            }
            _ => {
                for i in 0..segments {
                    let j = (i + 1) % segments;
                    triangles.push([a[i], b[i], b[j]]);
                    triangles.push([a[i], b[j], a[j]]);
                }
            }
        }
    }
    Shape::TriMesh {
        vertices,
        triangles,
    }
}

/// A closed torus mesh about the z axis: `major` radius of the centre circle, `minor` of the tube.
pub fn torus_mesh(major: f64, minor: f64, around: usize, tube: usize) -> Shape {
    let mut vertices = Vec::with_capacity(around * tube);
    for i in 0..around {
        let (sp, cp) = (TAU * i as f64 / around as f64).sin_cos();
        for j in 0..tube {
            let (st, ct) = (TAU * j as f64 / tube as f64).sin_cos();
            let r = major + minor * ct;
            vertices.push(Point3::new(r * cp, r * sp, minor * st));
        }
    }
    let mut triangles = Vec::with_capacity(2 * around * tube);
    let id = |i: usize, j: usize| ((i % around) * tube + (j % tube)) as u32;
    for i in 0..around {
        for j in 0..tube {
            triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Shape::TriMesh {
        vertices,
        triangles,
    }
}

/// A point `(r, z)` of a profile of revolution.
pub type Profile = (f64, f64);

/// Convex staves of a solid of revolution: for each band between consecutive `(outer, inner)`
/// profile pairs and each of `k` angular sectors, the hull of the 8 corner points (pushed out
/// radially by `1 / cos(pi / k)` so that the flat stave faces touch the round surfaces at their
/// middles instead of cutting inside them).
pub fn revolved_staves(bands: &[(Profile, Profile)], k: usize) -> Vec<Part> {
    let grow = 1.0 / (std::f64::consts::PI / k as f64).cos();
    let mut parts = Vec::with_capacity(bands.len().saturating_sub(1) * k);
    for w in bands.windows(2) {
        let (o0, i0) = w[0];
        let (o1, i1) = w[1];
        for s in 0..k {
            let mut pts = Vec::with_capacity(8);
            for a in [s, s + 1] {
                let (sn, cs) = (TAU * a as f64 / k as f64).sin_cos();
                for (r, z) in [o0, o1, i0, i1] {
                    pts.push(Point3::new(r * grow * cs, r * grow * sn, z));
                }
            }
            parts.push(Part::at_origin(Shape::ConvexHull { points: pts }));
        }
    }
    parts
}

/// Capsules along a polyline.
pub fn polyline_capsules(points: &[Point3<f64>], radius: f64) -> Vec<Part> {
    points
        .windows(2)
        .map(|w| {
            Part::at_origin(Shape::Capsule {
                a: w[0],
                b: w[1],
                radius,
            })
        })
        .collect()
}

/// Rotation that maps the local z axis onto `dir` (any unit vector), by the shortest arc.
pub fn z_to(dir: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::z(), dir).unwrap_or_else(|| {
        // `dir` is -z: turn half a revolution about x.
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    })
}

/// A pose from a rotation and a translation.
pub fn pose(rotation: UnitQuaternion<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(t), rotation)
}

/// The parts moved rigidly by `at` (object frame → `at`'s frame).
pub fn placed(parts: &[Part], at: &Isometry3<f64>) -> Vec<Part> {
    parts
        .iter()
        .map(|p| Part {
            shape: p.shape.clone(),
            pose: at * p.pose,
        })
        .collect()
}

/// Lowest z over all parts placed at `pose` (for resting an object on a surface). Exact for
/// every shape kind (support point in -z).
pub fn min_z(parts: &[Part], pose: &Isometry3<f64>) -> f64 {
    let mut z = f64::INFINITY;
    for p in parts {
        let m = pose * p.pose;
        let lowest = match &p.shape {
            Shape::Ball { radius } => m.translation.vector.z - radius,
            Shape::Capsule { a, b, radius } => (m * a).z.min((m * b).z) - radius,
            Shape::Cylinder {
                half_height,
                radius,
            } => {
                let u = m.rotation * Vector3::z();
                m.translation.vector.z
                    - half_height * u.z.abs()
                    - radius * (1.0 - u.z * u.z).max(0.0).sqrt()
            }
            Shape::HalfSpace { .. } => f64::NEG_INFINITY,
            _ => p
                .hull_points()
                .unwrap_or_default()
                .iter()
                .map(|q| (m * q).z)
                .fold(f64::INFINITY, f64::min),
        };
        z = z.min(lowest);
    }
    z
}

/// A closed cylinder mesh about z from `z0` to `z1` (render geometry of a cylinder).
pub fn cylinder_mesh(radius: f64, z0: f64, z1: f64, segments: usize) -> Shape {
    revolve(
        &[(0.0, z0), (radius, z0), (radius, z1), (0.0, z1)],
        segments,
    )
}
