//! The one place where nalgebra (`f64`) meets parry/rapier math (glam, `f32`).
//!
//! Everything above this module describes geometry with nalgebra `f64` types
//! ([`crate::geometry`]); parry 0.31 and rapier 0.36 use glam `f32` vectors, quaternions and
//! poses. Every conversion between the two goes through the functions here, so precision loss
//! (one rounding to `f32` per coordinate) and axis conventions (our cylinders run along z,
//! parry's along y) are handled exactly once.

use crate::geometry::{Part, Shape};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use parry3d::math::{Pose, Rotation, Vector};
use parry3d::shape::SharedShape;
use thiserror::Error;

/// A shape that parry cannot represent.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConvertError {
    /// The convex hull of a point set is degenerate (fewer than 4 points, or all coplanar).
    #[error(
        "convex hull of {points} points is degenerate (expected at least 4 non-coplanar points)"
    )]
    DegenerateHull {
        /// Number of points given.
        points: usize,
    },
    /// A triangle mesh was rejected by parry.
    #[error("triangle mesh with {vertices} vertices and {triangles} triangles rejected: {reason}")]
    BadMesh {
        /// Number of vertices.
        vertices: usize,
        /// Number of triangles.
        triangles: usize,
        /// Parry's reason.
        reason: String,
    },
}

/// nalgebra vector → glam vector.
pub(crate) fn vector(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// nalgebra point → glam vector.
pub(crate) fn point(p: &Point3<f64>) -> Vector {
    vector(&p.coords)
}

/// glam vector → nalgebra vector.
pub(crate) fn from_vector(v: Vector) -> Vector3<f64> {
    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
}

/// nalgebra rotation → glam quaternion.
pub(crate) fn rotation(q: &UnitQuaternion<f64>) -> Rotation {
    let c = q.quaternion().coords; // (x, y, z, w)
    Rotation::from_xyzw(c.x as f32, c.y as f32, c.z as f32, c.w as f32).normalize()
}

/// nalgebra isometry → parry pose.
pub(crate) fn pose(iso: &Isometry3<f64>) -> Pose {
    Pose::from_parts(vector(&iso.translation.vector), rotation(&iso.rotation))
}

/// Our z-axis cylinder is parry's y-axis cylinder turned by +90° about x.
fn y_to_z() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2)
}

/// A part as a parry shape and its pose in the parent frame.
///
/// # Errors
/// [`ConvertError`] for a degenerate hull or a mesh parry rejects.
pub(crate) fn part(part: &Part) -> Result<(Pose, SharedShape), ConvertError> {
    let mut iso = part.pose;
    let shape = match &part.shape {
        Shape::Ball { radius } => SharedShape::ball(*radius as f32),
        Shape::Cuboid { half_extents: h } => {
            SharedShape::cuboid(h.x as f32, h.y as f32, h.z as f32)
        }
        Shape::Capsule { a, b, radius } => SharedShape::capsule(point(a), point(b), *radius as f32),
        Shape::Cylinder {
            half_height,
            radius,
        } => {
            iso *= y_to_z();
            SharedShape::cylinder(*half_height as f32, *radius as f32)
        }
        Shape::ConvexHull { points } => {
            let pts: Vec<Vector> = points.iter().map(point).collect();
            SharedShape::convex_hull(&pts).ok_or(ConvertError::DegenerateHull {
                points: points.len(),
            })?
        }
        Shape::TriMesh {
            vertices,
            triangles,
        } => {
            let pts: Vec<Vector> = vertices.iter().map(point).collect();
            SharedShape::trimesh(pts, triangles.clone()).map_err(|e| ConvertError::BadMesh {
                vertices: vertices.len(),
                triangles: triangles.len(),
                reason: format!("{e:?}"),
            })?
        }
        Shape::HalfSpace { normal } => SharedShape::halfspace(vector(normal).normalize()),
    };
    Ok((pose(&iso), shape))
}

/// A part as a parry shape for **ray casting**: like [`part`], but convex hulls and cylinders
/// become triangle meshes of the same surface (parry casts rays on meshes through their BVH,
/// which is robust and fast; the support-map cast on thin or nearly flat hulls is neither).
/// Cylinders are faceted with 48 sides (the facets sit on the circle at their vertices).
///
/// # Errors
/// [`ConvertError`] for a degenerate hull or a mesh parry rejects.
pub(crate) fn render_part(p: &Part) -> Result<(Pose, SharedShape), ConvertError> {
    match &p.shape {
        Shape::ConvexHull { points } => {
            let (v, t) = hull_triangles(points)?;
            let n = (v.len(), t.len());
            let shape = SharedShape::trimesh(v, t).map_err(|e| ConvertError::BadMesh {
                vertices: n.0,
                triangles: n.1,
                reason: format!("{e:?}"),
            })?;
            Ok((pose(&p.pose), shape))
        }
        Shape::Cylinder {
            half_height,
            radius,
        } => part(&Part {
            shape: crate::geometry::cylinder_mesh(*radius, -half_height, *half_height, 48),
            pose: p.pose,
        }),
        _ => part(p),
    }
}

/// The surface of the convex hull of `points` as a triangle mesh (parry's hull, vertices in
/// `f32`).
///
/// # Errors
/// [`ConvertError::DegenerateHull`] for fewer than 4 points or coplanar ones.
fn hull_triangles(points: &[Point3<f64>]) -> Result<(Vec<Vector>, Vec<[u32; 3]>), ConvertError> {
    let pts: Vec<Vector> = points.iter().map(point).collect();
    let (v, t) = parry3d::transformation::try_convex_hull(&pts).map_err(|_| {
        ConvertError::DegenerateHull {
            points: points.len(),
        }
    })?;
    if t.is_empty() {
        return Err(ConvertError::DegenerateHull {
            points: points.len(),
        });
    }
    Ok((v, t))
}

/// A triangle mesh: vertices and triangles as vertex indices.
pub(crate) type Mesh = (Vec<Point3<f64>>, Vec<[u32; 3]>);

/// [`hull_triangles`] in nalgebra `f64` (the vertices rounded to `f32` once, by parry).
///
/// # Errors
/// [`ConvertError::DegenerateHull`] for fewer than 4 points or coplanar ones.
pub(crate) fn hull_mesh(points: &[Point3<f64>]) -> Result<Mesh, ConvertError> {
    let (v, t) = hull_triangles(points)?;
    Ok((
        v.into_iter()
            .map(|p| Point3::from(from_vector(p)))
            .collect(),
        t,
    ))
}

/// Parry's approximate convex decomposition (V-HACD, default parameters) of a triangle mesh:
/// the points of each convex part (the exact hull of the mesh triangles it holds).
pub(crate) fn convex_decomposition(
    vertices: &[Point3<f64>],
    triangles: &[[u32; 3]],
) -> Vec<Vec<Point3<f64>>> {
    use parry3d::transformation::vhacd::{VHACD, VHACDParameters};
    let pts: Vec<Vector> = vertices.iter().map(point).collect();
    let d = VHACD::decompose(&VHACDParameters::default(), &pts, triangles, true);
    d.compute_exact_convex_hulls(&pts, triangles)
        .into_iter()
        .map(|(v, _)| {
            v.into_iter()
                .map(|p| Point3::from(from_vector(p)))
                .collect()
        })
        .collect()
}

/// The centre of mass of the parts at uniform density (parry's mass properties of their
/// compound, as the evaluator's bodies), `None` if a part cannot be converted.
pub(crate) fn center_of_mass(parts: &[Part]) -> Option<Point3<f64>> {
    let com = compound(parts).ok()?.mass_properties(1.0).local_com;
    Some(Point3::from(from_vector(com)))
}

/// The parts of one body as a single parry compound (the collider shape of a dynamic object).
///
/// # Errors
/// [`ConvertError`] if any part cannot be converted.
#[allow(dead_code)] // Used by the rapier evaluator (issue 6) and the tests.
pub(crate) fn compound(parts: &[Part]) -> Result<SharedShape, ConvertError> {
    let shapes = parts.iter().map(part).collect::<Result<Vec<_>, _>>()?;
    Ok(SharedShape::compound(shapes))
}

/// glam vector → nalgebra point.
#[allow(dead_code)] // Used by the rapier evaluator (`eval`).
pub(crate) fn from_point(v: Vector) -> Point3<f64> {
    Point3::from(from_vector(v))
}

/// glam quaternion → nalgebra rotation (renormalized in `f64`).
#[allow(dead_code)] // Used by the rapier evaluator (`eval`).
pub(crate) fn from_rotation(q: &Rotation) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(q.w),
        f64::from(q.x),
        f64::from(q.y),
        f64::from(q.z),
    ))
}

/// parry/rapier pose → nalgebra isometry.
#[allow(dead_code)] // Used by the rapier evaluator (`eval`).
pub(crate) fn from_pose(p: &Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::from(from_vector(p.translation)),
        from_rotation(&p.rotation),
    )
}
