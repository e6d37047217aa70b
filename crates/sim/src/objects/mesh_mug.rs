//! Mugs from meshes: the semantic geometry of a mug measured on its OBJ mesh.
//!
//! A procedural mug computes its rim circle, wall, handle centre line and handle loop from its
//! [`MugParams`](super::mug::MugParams); a mesh carries none of them. [`measure_mug`] measures
//! them on the mesh's vertices and triangles, and puts the mesh into the procedural mugs' frame
//! (origin at the centre of the base, z along the axis toward the opening, the handle in the +x
//! half of the x–z plane), so that the oracle's grasps, its hang poses and the evaluator's hang
//! relation treat a mesh mug as they treat a procedural one, through [`MugSemantics`]. A mesh
//! mug's render mesh is the mesh itself, its collision parts are the mesh's body decomposed by
//! V-HACD and its handle tube cut into short convex sectors where the measurement crossed it
//! ([`MeshMugParams::from_obj`]); the semantics come from the measurement ([`MugShape`]).
//!
//! The measurement ([`measure_mug`]):
//! 1. **Axis.** Candidates are the file's three axes, the three principal axes of the vertices'
//!    covariance (a heavy handle tilts these far from the mug's axis) and 2000 directions of a
//!    Fibonacci lattice on the hemisphere. For each,
//!    the vertices in the two end slabs (5 % of the extent along it) are taken about the line
//!    through the end slab's centroid; the axis is the candidate whose two end slabs are both
//!    closest to circles (the larger of the two relative median absolute deviations of the
//!    radii is the smallest, among ends whose points go all round, with no azimuth gap over
//!    45°): a mug's base and rim are rings, its handle and its side are not.
//!    The handle tilts the principal axes a little, so the axis is then refined (until it moves by less than 1e-12, at most 50 times) to
//!    the line through the centroids of the two end slabs (the centres of the rings).
//! 2. **Up.** A ray along the axis (10 % of the base radius off it) is cast into the mesh from
//!    beyond either end: from the base it meets the bottom at once, from the opening it runs
//!    down the cup to the inner bottom. The end with the shorter run is the base.
//! 3. **Handle direction.** The mean radial direction of the vertices farther from the axis
//!    than 90 % of the largest distance.
//! 4. **Body.** In that frame, rays cast horizontally at 12 azimuths at least 60° from the
//!    handle, inward from outside and outward from the axis, at two heights (30 % of the height
//!    and 1 cm under the rim) give the outer and inner wall radii; the outer radius is the line
//!    through the two heights' medians (the procedural mugs' linear taper), the wall the median
//!    of outer minus inner. A ray down the axis gives the inner bottom.
//! 5. **Handle.** Vertices more than 1 mm outside the body's outer radius within ± 60° of +x
//!    are the handle: their extent across the handle plane is its thickness (twice the
//!    [`MugShape::handle_radius`]), their height range its span. The ray from the body wall
//!    outward at mid-span meets the handle's inner side (the clearance); from the loop centre,
//!    halfway across that gap, rays in the handle plane every 5° meet the handle tube, entering
//!    and leaving it (both outside the body): their midpoints, from the top attachment over the outside to the bottom
//!    one, are the centre line, which is closed at both ends by a point in the middle of the
//!    body wall (as the procedural centre line starts and ends there).
//!
//! 6. **Centre of mass.** That of the collision parts at uniform density (the evaluator's
//!    mass properties), once [`MeshMugParams::from_obj`] has them; [`measure_mug`] alone puts
//!    it on the axis at mid-height, as the procedural mugs' hang pose assumes. A mesh handle
//!    can be heavy: pybullet's puts it 2.6 mm off the axis toward the handle and 5.5 mm below
//!    mid-height.
//!
//! Errors ([`MeshError::NotAMug`]) say which step found no mug (no ring-shaped ends, no bottom,
//! no handle outside the body, no wall, no handle around the loop centre).

use super::mesh::{Decomposition, MeshError, MeshParams, ObjMesh};
use super::{ObjectGeometry, Semantics};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// What the oracle's mug grasps and hang poses need of a mug (object frame: base centre at the
/// origin, axis z, handle toward +x in the x–z plane). Implemented by the procedural
/// [`MugParams`](super::mug::MugParams) (from its formulas) and by the measured [`MugShape`].
pub trait MugSemantics {
    /// Height of the rim (top of the wall).
    fn rim_height(&self) -> f64;
    /// Outer wall radius at the rim.
    fn rim_outer_radius(&self) -> f64;
    /// Outer wall radius at height `z`.
    fn outer_radius_at(&self, z: f64) -> f64;
    /// Wall thickness.
    fn wall_thickness(&self) -> f64;
    /// Height of the inner bottom.
    fn inner_bottom(&self) -> f64;
    /// Handle centre line from the top attachment to the bottom one (the oracle's handle grasp
    /// takes its outermost points).
    fn grasp_centerline(&self) -> Vec<Point3<f64>>;
    /// Half the handle's thickness across the handle plane.
    fn handle_half_thickness(&self) -> f64;
    /// Horizontal gap between the body wall and the handle's inner side at the loop centre.
    fn loop_clearance(&self) -> f64;
    /// Middle of the handle opening (where a peg is threaded).
    fn loop_centre(&self) -> Point3<f64>;
    /// Centre of mass the hang pose puts under the loop.
    fn mass_centre(&self) -> Point3<f64>;
}

/// A mug's semantic geometry measured on a mesh ([`measure_mug`]), in the mug frame (metres).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MugShape {
    /// Height of the rim (the highest body vertex).
    pub height: f64,
    /// Outer radius of the wall at the rim height (the measured taper line there).
    pub rim_radius: f64,
    /// Outer radius of the wall at the base (the taper line at z = 0).
    pub base_radius: f64,
    /// Wall thickness (outer minus inner radius).
    pub wall: f64,
    /// Height of the inner bottom.
    pub bottom: f64,
    /// Half the handle's thickness across the handle plane.
    pub handle_radius: f64,
    /// Gap between the outer wall and the handle's inner side at mid-span.
    pub handle_clearance: f64,
    /// Middle of the handle opening.
    pub loop_center: Point3<f64>,
    /// Handle centre line, top attachment to bottom one, in the x–z plane.
    pub handle_centerline: Vec<Point3<f64>>,
    /// Centre of mass of the collision parts at uniform density (as the evaluator's mass
    /// properties; [`MeshMugParams::from_obj`]); the hang pose puts it under the loop.
    pub center_of_mass: Point3<f64>,
}

impl MugShape {
    /// Outer wall radius at height `z` (linear taper).
    pub fn outer_radius(&self, z: f64) -> f64 {
        self.base_radius + (self.rim_radius - self.base_radius) * (z / self.height)
    }

    /// The same shape scaled by `s` about the origin.
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            height: s * self.height,
            rim_radius: s * self.rim_radius,
            base_radius: s * self.base_radius,
            wall: s * self.wall,
            bottom: s * self.bottom,
            handle_radius: s * self.handle_radius,
            handle_clearance: s * self.handle_clearance,
            loop_center: self.loop_center * s,
            handle_centerline: self.handle_centerline.iter().map(|p| p * s).collect(),
            center_of_mass: self.center_of_mass * s,
        }
    }

    /// The semantic record the evaluator and the cameras' labels read.
    pub fn semantics(&self) -> Semantics {
        Semantics::Mug {
            rim_center: Point3::new(0.0, 0.0, self.height),
            rim_radius: self.rim_radius,
            wall: self.wall,
            handle_centerline: self.handle_centerline.clone(),
            handle_loop: self.handle_centerline.clone(),
            handle_normal: Vector3::y(),
            handle_radius: self.handle_radius,
        }
    }
}

impl MugSemantics for MugShape {
    fn rim_height(&self) -> f64 {
        self.height
    }
    fn rim_outer_radius(&self) -> f64 {
        self.rim_radius
    }
    fn outer_radius_at(&self, z: f64) -> f64 {
        self.outer_radius(z)
    }
    fn wall_thickness(&self) -> f64 {
        self.wall
    }
    fn inner_bottom(&self) -> f64 {
        self.bottom
    }
    fn grasp_centerline(&self) -> Vec<Point3<f64>> {
        self.handle_centerline.clone()
    }
    fn handle_half_thickness(&self) -> f64 {
        self.handle_radius
    }
    fn loop_clearance(&self) -> f64 {
        self.handle_clearance
    }
    fn loop_centre(&self) -> Point3<f64> {
        self.loop_center
    }
    fn mass_centre(&self) -> Point3<f64> {
        self.center_of_mass
    }
}

/// A mug from meshes: the mesh object (collision parts, render mesh, mass) in the mug frame,
/// and its measured semantic geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeshMugParams {
    /// Collision parts and render mesh (mug frame).
    pub mesh: MeshParams,
    /// Measured semantics (mug frame).
    pub shape: MugShape,
}

impl MeshMugParams {
    /// The mesh's geometry with the measured semantics.
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let mut g = self.mesh.geometry(color);
        g.semantics = self.shape.semantics();
        g
    }

    /// The same mug scaled by `s` about its origin, with mass `mass`.
    pub fn scaled(&self, s: f64, mass: f64) -> Self {
        let sc = |v: &[f64; 3]| v.map(|c| c * s);
        Self {
            mesh: MeshParams {
                source: self.mesh.source.clone(),
                hulls: self
                    .mesh
                    .hulls
                    .iter()
                    .map(|h| h.iter().map(sc).collect())
                    .collect(),
                render_vertices: self.mesh.render_vertices.iter().map(sc).collect(),
                render_triangles: self.mesh.render_triangles.clone(),
                mass,
            },
            shape: self.shape.scaled(s),
        }
    }
}

/// A triangle soup for ray casting.
struct Soup<'a> {
    v: &'a [Point3<f64>],
    t: &'a [[u32; 3]],
}

impl Soup<'_> {
    /// Every ray parameter `s > 0` at which `o + s d` meets a triangle, ascending, with hits
    /// closer than 1e-7 merged (shared edges and duplicate faces).
    fn hits(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Vec<f64> {
        let mut out = Vec::new();
        for tri in self.t {
            let [a, b, c] = tri.map(|i| self.v[i as usize]);
            let (e1, e2) = (b - a, c - a);
            let p = d.cross(&e2);
            let det = e1.dot(&p);
            if det.abs() < 1e-15 {
                continue;
            }
            let inv = 1.0 / det;
            let s0 = o - a;
            let u = s0.dot(&p) * inv;
            if !(-1e-9..=1.0 + 1e-9).contains(&u) {
                continue;
            }
            let q = s0.cross(&e1);
            let w = d.dot(&q) * inv;
            if w < -1e-9 || u + w > 1.0 + 1e-9 {
                continue;
            }
            let s = e2.dot(&q) * inv;
            if s > 1e-9 {
                out.push(s);
            }
        }
        out.sort_by(f64::total_cmp);
        out.dedup_by(|a, b| (*a - *b).abs() < 1e-7);
        out
    }

    fn first(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<f64> {
        self.hits(o, d).first().copied()
    }
}

fn median(mut xs: Vec<f64>) -> Option<f64> {
    if xs.is_empty() {
        return None;
    }
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    Some(if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    })
}

/// Directions on the upper hemisphere tried as the mug's axis (a Fibonacci lattice, about 2.5°
/// apart), besides the file's axes and the principal axes.
const AXIS_SAMPLES: usize = 2000;

/// At most this many refinements of the axis through the end slabs' centroids.
const AXIS_REFINEMENTS: usize = 50;

/// Two unit vectors completing `a` to an orthonormal frame.
fn orthonormal_pair(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let t = if a.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = a.cross(&t).normalize();
    (e1, a.cross(&e1))
}

/// How far the ends of the vertex cloud along `a` are from circles about their own centroids:
/// the larger of the two ends' relative median absolute deviations of the radii.
fn ring_score(v: &[Point3<f64>], a: &Vector3<f64>) -> f64 {
    let h: Vec<f64> = v.iter().map(|p| p.coords.dot(a)).collect();
    let lo = h.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = h.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let slab = 0.05 * (hi - lo);
    let mut worst = 0.0f64;
    for end in [lo, hi] {
        let pts: Vec<Vector3<f64>> = v
            .iter()
            .zip(&h)
            .filter(|(_, hh)| (*hh - end).abs() <= slab)
            .map(|(p, hh)| p.coords - a * *hh)
            .collect();
        let c = pts.iter().fold(Vector3::zeros(), |s, p| s + p) / pts.len() as f64;
        let r: Vec<f64> = pts.iter().map(|p| (p - c).norm()).collect();
        let m = median(r.clone()).unwrap_or(0.0);
        if m <= 0.0 {
            return f64::INFINITY;
        }
        let mad = median(r.iter().map(|x| (x - m).abs()).collect()).unwrap_or(0.0);
        // A ring goes all round: no gap of more than 45° between the points' azimuths (seen
        // from the side, a cylinder's end has two clusters at one distance; a box's end is a
        // square, four points 90° apart).
        let (e1, e2) = orthonormal_pair(a);
        let mut az: Vec<f64> = pts
            .iter()
            .filter(|p| (*p - c).norm() > 0.1 * m)
            .map(|p| (p - c).dot(&e2).atan2((p - c).dot(&e1)))
            .collect();
        az.sort_by(f64::total_cmp);
        let gap = match (az.first(), az.last()) {
            (Some(f), Some(l)) => az
                .windows(2)
                .map(|w| w[1] - w[0])
                .fold(f + 2.0 * PI - l, f64::max),
            _ => 2.0 * PI,
        };
        if gap > 0.25 * PI {
            return f64::INFINITY;
        }
        worst = worst.max(mad / m);
    }
    worst
}

/// What [`measure_mug`] measures.
#[derive(Debug, Clone, PartialEq)]
pub struct MugMeasurement {
    /// From the file's frame into the mug frame.
    pub to_mug: Isometry3<f64>,
    /// The semantic geometry (mug frame).
    pub shape: MugShape,
    /// The handle tube where the rays from the loop centre cross it (entry and exit, x–z
    /// plane), from the top attachment to the bottom one, continued into the middle of the
    /// wall at both ends.
    pub handle_sections: Vec<[Point3<f64>; 2]>,
}

/// Measures a mug on its mesh (vertices and triangles in the file's frame, metres): the
/// transform from the file's frame into the mug frame, the [`MugShape`] there and the handle
/// tube's sections. See the module documentation for the steps.
///
/// # Errors
/// [`MeshError::NotAMug`] naming the step that failed.
pub fn measure_mug(
    vertices: &[Point3<f64>],
    triangles: &[[u32; 3]],
    source_name: &str,
) -> Result<MugMeasurement, MeshError> {
    let fail = |reason: &str| MeshError::NotAMug {
        source_name: source_name.to_owned(),
        reason: reason.to_owned(),
    };
    if vertices.len() < 8 || triangles.is_empty() {
        return Err(fail("too few vertices or no triangles"));
    }
    // 1. Axis: the principal axis whose both ends are most ring-like.
    let n = vertices.len() as f64;
    let c = vertices.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let cov = vertices.iter().fold(Matrix3::zeros(), |s, p| {
        let d = p.coords - c;
        s + d * d.transpose()
    }) / n;
    let eig = cov.symmetric_eigen();
    let golden = PI * (3.0 - 5f64.sqrt());
    let candidates = (0..3)
        .map(|k| eig.eigenvectors.column(k).into_owned().normalize())
        .chain([Vector3::x(), Vector3::y(), Vector3::z()])
        .chain((0..AXIS_SAMPLES).map(|k| {
            let z = (k as f64 + 0.5) / AXIS_SAMPLES as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * k as f64;
            Vector3::new(r * phi.cos(), r * phi.sin(), z)
        }));
    let (axis, score) = candidates
        .map(|a| (a, ring_score(vertices, &a)))
        .min_by(|x, y| x.1.total_cmp(&y.1))
        .expect("candidate axes");
    if score > 0.1 {
        return Err(fail(&format!(
            "no axis with ring-shaped ends (best relative deviation {score:.3}, expected at most 0.1)"
        )));
    }
    // Refined: the line through the centroids of the two end slabs (the ring centres).
    let slabs = |a: &Vector3<f64>| {
        let h: Vec<f64> = vertices.iter().map(|p| p.coords.dot(a)).collect();
        let lo = h.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = h.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let slab = 0.05 * (hi - lo);
        let centroid = |end: f64| {
            let (s, k) = vertices
                .iter()
                .zip(&h)
                .filter(|(_, hh)| (*hh - end).abs() <= slab)
                .fold((Vector3::zeros(), 0usize), |(s, k), (p, _)| {
                    (s + p.coords, k + 1)
                });
            s / k as f64
        };
        (centroid(lo), centroid(hi))
    };
    let mut axis = axis;
    for _ in 0..AXIS_REFINEMENTS {
        let (c_lo, c_hi) = slabs(&axis);
        let next = (c_hi - c_lo).normalize();
        let done = (next - axis).norm() < 1e-12;
        axis = next;
        if done {
            break;
        }
    }
    // The axis line: through the centroid of the lower end slab.
    let h: Vec<f64> = vertices.iter().map(|p| p.coords.dot(&axis)).collect();
    let lo = h.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = h.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let slab = 0.05 * (hi - lo);
    let end: Vec<Vector3<f64>> = vertices
        .iter()
        .zip(&h)
        .filter(|(_, hh)| *hh - lo <= slab)
        .map(|(p, hh)| p.coords - axis * *hh)
        .collect();
    let on_axis = end.iter().fold(Vector3::zeros(), |s, p| s + p) / end.len() as f64;
    let soup = Soup {
        v: vertices,
        t: triangles,
    };
    // 2. Up: the base is the end where the axial ray meets the mesh soonest.
    let (perp, _) = orthonormal_pair(&axis);
    let r_end = end.iter().map(|p| (p - on_axis).norm()).fold(0.0, f64::max);
    let off = on_axis + perp * 0.1 * r_end;
    let margin = 0.1 * (hi - lo);
    let from_lo = soup.first(&Point3::from(off + axis * (lo - margin)), &axis);
    let from_hi = soup.first(&Point3::from(off + axis * (hi + margin)), &-axis);
    let (Some(a), Some(b)) = (from_lo, from_hi) else {
        return Err(fail(
            "the ray along the axis does not meet the mesh (no bottom)",
        ));
    };
    let (up, base_h) = if a <= b { (axis, lo) } else { (-axis, -hi) };
    let origin = Point3::from(on_axis + up * base_h);
    // 3. Handle direction.
    let radial = |p: &Point3<f64>| {
        let d = p - origin;
        d - up * d.dot(&up)
    };
    let r_max = vertices
        .iter()
        .map(|p| radial(p).norm())
        .fold(0.0, f64::max);
    let far = vertices
        .iter()
        .map(radial)
        .filter(|d| d.norm() >= 0.9 * r_max)
        .fold(Vector3::zeros(), |s, d| s + d.normalize());
    if far.norm() < 1e-9 {
        return Err(fail(
            "no handle direction (the farthest vertices cancel out)",
        ));
    }
    let x = far.normalize();
    let y = up.cross(&x);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        up.transpose(),
    ]));
    let rot = UnitQuaternion::from_rotation_matrix(&rot);
    let to_mug = Isometry3::from_parts(Translation3::identity(), rot)
        * Isometry3::from_parts(
            Translation3::from(-origin.coords),
            UnitQuaternion::identity(),
        );
    let v: Vec<Point3<f64>> = vertices.iter().map(|p| to_mug * p).collect();
    let soup = Soup {
        v: &v,
        t: triangles,
    };

    // 4. Body: wall radii by horizontal rays away from the handle.
    let azimuth = |p: &Point3<f64>| p.y.atan2(p.x);
    let height = v
        .iter()
        .filter(|p| azimuth(p).abs() >= PI / 3.0)
        .map(|p| p.z)
        .fold(f64::NEG_INFINITY, f64::max);
    if height.is_nan() || height <= 0.0 {
        return Err(fail("no body vertices away from the handle"));
    }
    let far_out = 2.0 * r_max + 0.01;
    let wall_at = |z: f64| -> (Vec<f64>, Vec<f64>) {
        let (mut outer, mut walls) = (Vec::new(), Vec::new());
        for k in 0..12 {
            let phi = PI / 3.0 + (4.0 * PI / 3.0) * (k as f64 + 0.5) / 12.0;
            let d = Vector3::new(phi.cos(), phi.sin(), 0.0);
            let ro = soup
                .first(&(Point3::new(0.0, 0.0, z) + d * far_out), &-d)
                .map(|s| far_out - s);
            let ri = soup.first(&Point3::new(0.0, 0.0, z), &d);
            if let (Some(ro), Some(ri)) = (ro, ri)
                && ro > ri
            {
                outer.push(ro);
                walls.push(ro - ri);
            }
        }
        (outer, walls)
    };
    let (z_lo, z_hi) = (0.3 * height, height - 0.01);
    if z_hi <= z_lo {
        return Err(fail(&format!(
            "the body is {height:.4} m tall (expected more than 1.5 cm)"
        )));
    }
    let (o_lo, _) = wall_at(z_lo);
    let (o_hi, w_hi) = wall_at(z_hi);
    let (Some(r_lo), Some(r_hi), Some(wall)) = (median(o_lo), median(o_hi), median(w_hi)) else {
        return Err(fail(
            "horizontal rays found no wall (expected a hollow body)",
        ));
    };
    let slope = (r_hi - r_lo) / (z_hi - z_lo);
    let base_radius = r_lo - slope * z_lo;
    let rim_radius = r_lo + slope * (height - z_lo);
    let outer = |z: f64| base_radius + slope * z;
    let bottom = soup
        .first(
            &Point3::new(0.1 * base_radius, 0.0, height + 0.01),
            &-Vector3::z(),
        )
        .map(|s| height + 0.01 - s)
        .ok_or_else(|| fail("no inner bottom under the opening"))?;

    // 5. Handle.
    let handle: Vec<&Point3<f64>> = v
        .iter()
        .filter(|p| azimuth(p).abs() <= PI / 3.0 && p.x.hypot(p.y) > outer(p.z) + 0.001)
        .collect();
    if handle.len() < 4 {
        return Err(fail(
            "no handle outside the body (expected vertices beyond the wall)",
        ));
    }
    let ext = |f: &dyn Fn(&Point3<f64>) -> f64| {
        handle
            .iter()
            .map(|p| f(p))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            })
    };
    let (y0, y1) = ext(&|p| p.y);
    let (hz0, hz1) = ext(&|p| p.z);
    let handle_radius = 0.5 * (y1 - y0);
    let zc = 0.5 * (hz0 + hz1);
    let x_wall = outer(zc);
    let inner = soup
        .hits(&Point3::new(x_wall + 0.0005, 0.0, zc), &Vector3::x())
        .first()
        .copied()
        .ok_or_else(|| fail("no handle beyond the wall at mid-span"))?;
    let handle_clearance = inner + 0.0005;
    let lc = Point3::new(x_wall + 0.5 * handle_clearance, 0.0, zc);
    // Rays from the loop centre, from straight up over +x to straight down and on toward the
    // body, every 5°; a ray whose first hit is on the body (within 0.5 mm of the outer wall
    // radius) is past an attachment.
    let mut line = Vec::new();
    let mut sections = Vec::new();
    for k in 0..=72 {
        let th = PI - (k as f64) * 5f64.to_radians(); // 180° (toward the body) → −90° …
        if !(-PI..=PI).contains(&th) {
            continue;
        }
        let d = Vector3::new(th.cos(), 0.0, th.sin());
        let hs = soup.hits(&lc, &d);
        if hs.len() < 2 {
            continue;
        }
        // Both the entry into the tube and the exit from it outside the body (near an
        // attachment the ray leaves the tube into the wall).
        let outside = |s: f64| {
            let p = lc + d * s;
            p.x > outer(p.z) + 0.0005
        };
        if !outside(hs[0]) || !outside(hs[1]) {
            continue;
        }
        line.push(lc + d * (0.5 * (hs[0] + hs[1])));
        sections.push([lc + d * hs[0], lc + d * hs[1]]);
    }
    if line.len() < 3 {
        return Err(fail(
            "fewer than three rays from the loop centre meet the handle",
        ));
    }
    // From the top attachment, over the outside, to the bottom one: the rays ran from above
    // the centre clockwise (toward +x, then down).
    let mid_wall = |p: &Point3<f64>| Point3::new(outer(p.z) - 0.5 * wall, 0.0, p.z);
    let first = mid_wall(&line[0]);
    let last = mid_wall(line.last().expect("non-empty"));
    line.insert(0, first);
    line.push(last);
    // The tube's sections continue into the middle of the wall at both ends.
    let into_wall = |s: &[Point3<f64>; 2]| s.map(|p| mid_wall(&p));
    let (s0, s1) = (
        into_wall(&sections[0]),
        into_wall(sections.last().expect("non-empty")),
    );
    sections.insert(0, s0);
    sections.push(s1);
    Ok(MugMeasurement {
        to_mug,
        handle_sections: sections,
        shape: MugShape {
            height,
            rim_radius,
            base_radius,
            wall,
            bottom,
            handle_radius,
            handle_clearance,
            loop_center: lc,
            handle_centerline: line,
            // On the axis at mid-height until the collision parts are known (`from_obj`).
            center_of_mass: Point3::new(0.0, 0.0, 0.5 * height),
        },
    })
}

impl MeshMugParams {
    /// A mesh mug from one mesh, measured ([`measure_mug`]) and put into the mug frame;
    /// unscaled, with mass `mass`. The render mesh is the whole mesh. The collision parts:
    /// * the body (every triangle without a handle vertex: one more than 1 mm outside the
    ///   outer wall within ± 60° of the handle) decomposed by V-HACD
    ///   ([`Decomposition::Vhacd`]), which follows the hollow cup;
    /// * the handle as one convex piece per pair of neighbouring measured tube sections (the
    ///   rays' entry and exit points, ± the handle's half-thickness across its plane), from the
    ///   middle of the wall at the top attachment round to the bottom one: a chain of
    ///   5°-sectors that follows the mesh's tube and never spans the loop.
    ///
    /// The centre of mass is that of the parts at uniform density.
    ///
    /// Why not the collision mesh shipped with pybullet's mug, or V-HACD throughout:
    /// `mug_col.obj` models the body as one solid hull (a cup that cannot be pinched by its
    /// rim: taken as it is, the oracle found no pick in 17 of 20 episodes), and with its five
    /// box-shaped handle hulls beside a V-HACD body, 4 of 20 hung mugs were still rocking on
    /// the peg at the end of the settle (`unstable`; example `oracle_steps`, episodes 0–19 of
    /// `unseen-instances-mesh`). V-HACD of the whole mesh hung all 20 of pybullet's mugs, but
    /// on the D-handled test mug of `tests/mesh_mug.rs` one of its hulls bridged the two
    /// handle roots across the loop and no peg could pass; with the sector chain, 19 of the 20
    /// pybullet mugs hang at rest (one `unstable`).
    ///
    /// # Errors
    /// Those of [`measure_mug`] and [`MeshParams::from_obj`].
    pub fn from_obj(visual: &ObjMesh, mass: f64) -> Result<Self, MeshError> {
        let (v, t) = visual.merged();
        let MugMeasurement {
            to_mug,
            mut shape,
            handle_sections,
        } = measure_mug(&v, &t, &visual.source_name)?;
        let v: Vec<Point3<f64>> = v.iter().map(|p| to_mug * p).collect();
        let is_handle = |p: &Point3<f64>| {
            p.y.atan2(p.x).abs() <= PI / 3.0 && p.x.hypot(p.y) > shape.outer_radius(p.z) + 0.001
        };
        let handle_vertex: Vec<bool> = v.iter().map(is_handle).collect();
        let body = ObjMesh {
            source_name: format!("{} (body)", visual.source_name),
            groups: vec![super::mesh::ObjGroup {
                name: "body".to_owned(),
                vertices: v.clone(),
                triangles: t
                    .iter()
                    .copied()
                    .filter(|tri| tri.iter().all(|&i| !handle_vertex[i as usize]))
                    .collect(),
            }],
        };
        let mut hulls: Vec<Vec<[f64; 3]>> = body
            .convex_parts(Decomposition::Vhacd)?
            .into_iter()
            .map(|h| h.iter().map(|p| [p.x, p.y, p.z]).collect())
            .collect();
        let hr = shape.handle_radius;
        for w in handle_sections.windows(2) {
            hulls.push(
                w.iter()
                    .flatten()
                    .flat_map(|p| [[p.x, -hr, p.z], [p.x, hr, p.z]])
                    .collect(),
            );
        }
        let mesh = MeshParams {
            source: visual.source_name.clone(),
            hulls,
            render_vertices: v.iter().map(|p| [p.x, p.y, p.z]).collect(),
            render_triangles: t,
            mass,
        };
        // In the handle plane: the hang pose turns the mug about the loop's normal, and the
        // measurement takes the mug to be symmetric about that plane.
        let parts = mesh.geometry([1.0; 3]).collision;
        if let Some(com) = crate::convert::center_of_mass(&parts) {
            shape.center_of_mass = Point3::new(com.x, 0.0, com.z);
        }
        Ok(Self { mesh, shape })
    }
}

/// The file of pybullet's mug in the asset cache's `pybullet/objects/`: its visual mesh
/// (measured, decomposed, rendered; [`MeshMugParams::from_obj`] says why not `mug_col.obj`).
pub const PYBULLET_MUG_FILE: &str = "mug.obj";

/// Errors loading a mesh mug from the asset cache.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshMugError {
    /// An asset file is absent.
    #[error(transparent)]
    Asset(#[from] crate::assets::AssetError),
    /// A mesh could not be read or measured.
    #[error(transparent)]
    Mesh(#[from] MeshError),
}

/// pybullet's mug ([`PYBULLET_MUG_FILE`] in the asset cache), measured and decomposed
/// ([`MeshMugParams::from_obj`]), unscaled, mass 0.3 kg. Read once per process and cache
/// directory (the cache is keyed by the file's path, so a test may point `EDF_ASSETS`
/// elsewhere).
///
/// # Errors
/// [`MeshMugError::Asset`] naming a missing file, [`MeshMugError::Mesh`] for a file that
/// cannot be read or measured.
pub fn pybullet_mug() -> Result<MeshMugParams, MeshMugError> {
    use std::sync::{Mutex, OnceLock};
    type Cache = Mutex<Vec<(std::path::PathBuf, MeshMugParams)>>;
    static CACHE: OnceLock<Cache> = OnceLock::new();
    let visual = crate::assets::pybullet_object(PYBULLET_MUG_FILE)?;
    let cache = CACHE.get_or_init(|| Mutex::new(Vec::new()));
    if let Some((_, m)) = cache
        .lock()
        .expect("mesh mug cache")
        .iter()
        .find(|(p, _)| *p == visual)
    {
        return Ok(m.clone());
    }
    let m = MeshMugParams::from_obj(&super::mesh::read_obj(&visual)?, 0.3)?;
    cache
        .lock()
        .expect("mesh mug cache")
        .push((visual, m.clone()));
    Ok(m)
}
