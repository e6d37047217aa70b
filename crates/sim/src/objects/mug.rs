//! Mug: revolved tapered wall with a bottom, plus a handle (docs/BENCHMARK_DESIGN.md §3.2).
//!
//! Frame: origin at the centre of the base, z along the axis, the handle in the +x half of the
//! x–z plane. Collision: `STAVES` convex staves (hulls of annular-sector frustums), a bottom
//! cylinder, and `HANDLE_CAPSULES` capsules along the handle centre line. Render: a revolved
//! mesh and a finer chain of capsules along the same centre line.

use super::mesh_mug::MugSemantics;
use super::{InstanceBox, Interval, MAX_REJECTIONS, ObjectGeometry, Semantics};
use crate::geometry::{Part, RenderPart, Shape, polyline_capsules, revolve, revolved_staves};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Number of convex staves of the body wall.
pub const STAVES: usize = 20;
/// Number of collision capsules along the handle.
pub const HANDLE_CAPSULES: usize = 10;
/// Bottom thickness (m).
pub const BOTTOM: f64 = 0.008;
/// Base colour (EDF's red mug).
pub const COLOR: [f32; 3] = [1.0, 0.2, 0.2];

/// Shape of the handle centre line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandleShape {
    /// A half ellipse from the top attachment out and down to the bottom one (train).
    Arc,
    /// Three straight pieces: out, down, back (unseen).
    DShape,
    /// An elliptical ear that bulges above and below the attachments (unseen).
    Ellipse,
}

/// Mug parameters (metres, kilograms).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MugParams {
    /// Outer rim radius.
    pub rim_radius: f64,
    /// Height.
    pub height: f64,
    /// Bottom radius over top radius.
    pub taper: f64,
    /// Wall thickness.
    pub wall: f64,
    /// Handle tube radius.
    pub handle_radius: f64,
    /// Horizontal gap between the body wall and the inner side of the handle.
    pub handle_clearance: f64,
    /// Vertical distance between the two attachments (centre line).
    pub handle_span: f64,
    /// Height of the handle centre over the mug height.
    pub handle_height_frac: f64,
    /// Handle shape.
    pub handle_shape: HandleShape,
    /// Mass.
    pub mass: f64,
}

struct MugBox {
    rim_radius: Interval,
    height: Interval,
    taper: Interval,
    wall: Interval,
    handle_radius: Interval,
    handle_clearance: Interval,
    handle_span: Interval,
    handle_height_frac: Interval,
}

const TRAIN: MugBox = MugBox {
    rim_radius: Interval::new(0.038, 0.044),
    height: Interval::new(0.085, 0.100),
    taper: Interval::new(0.90, 1.00),
    wall: Interval::new(0.005, 0.005),
    handle_radius: Interval::new(0.006, 0.007),
    handle_clearance: Interval::new(0.022, 0.026),
    handle_span: Interval::new(0.045, 0.055),
    handle_height_frac: Interval::new(0.50, 0.60),
};

const UNSEEN: MugBox = MugBox {
    rim_radius: Interval::new(0.032, 0.050),
    height: Interval::new(0.070, 0.120),
    taper: Interval::new(0.80, 1.05),
    wall: Interval::new(0.004, 0.006),
    handle_radius: Interval::new(0.005, 0.008),
    handle_clearance: Interval::new(0.018, 0.030),
    handle_span: Interval::new(0.035, 0.065),
    handle_height_frac: Interval::new(0.40, 0.70),
};

/// Mass range of a mug (kg; mesh mugs take theirs from it too).
pub(crate) const MASS: Interval = Interval::new(0.25, 0.35);

impl MugParams {
    /// Samples an instance from `which` box (rejecting handles that do not fit the body, and for
    /// the unseen box, instances that lie inside the train box).
    pub fn sample(which: InstanceBox, rng: &mut impl Rng) -> Self {
        let b = match which {
            InstanceBox::Train => &TRAIN,
            InstanceBox::Unseen => &UNSEEN,
        };
        for _ in 0..MAX_REJECTIONS {
            let handle_shape = match which {
                InstanceBox::Train => HandleShape::Arc,
                InstanceBox::Unseen => {
                    [HandleShape::Arc, HandleShape::DShape, HandleShape::Ellipse]
                        [rng.random_range(0..3)]
                }
            };
            let p = Self {
                rim_radius: b.rim_radius.sample(rng),
                height: b.height.sample(rng),
                taper: b.taper.sample(rng),
                wall: b.wall.sample(rng),
                handle_radius: b.handle_radius.sample(rng),
                handle_clearance: b.handle_clearance.sample(rng),
                handle_span: b.handle_span.sample(rng),
                handle_height_frac: b.handle_height_frac.sample(rng),
                handle_shape,
                mass: MASS.sample(rng),
            };
            if p.handle_fits() && (which == InstanceBox::Train || !p.in_train_box()) {
                return p;
            }
        }
        unreachable!("mug sampler: no valid instance after {MAX_REJECTIONS} draws")
    }

    /// Whether every parameter lies inside the train box.
    pub fn in_train_box(&self) -> bool {
        let t = &TRAIN;
        t.rim_radius.contains(self.rim_radius)
            && t.height.contains(self.height)
            && t.taper.contains(self.taper)
            && t.wall.contains(self.wall)
            && t.handle_radius.contains(self.handle_radius)
            && t.handle_clearance.contains(self.handle_clearance)
            && t.handle_span.contains(self.handle_span)
            && t.handle_height_frac.contains(self.handle_height_frac)
            && self.handle_shape == HandleShape::Arc
    }

    /// The handle stays between the bottom and 4 mm under the rim.
    fn handle_fits(&self) -> bool {
        let (lo, hi) = self.handle_z_extent();
        hi <= self.height - 0.004 && lo >= BOTTOM + 0.004
    }

    fn handle_z_extent(&self) -> (f64, f64) {
        let c = self.centerline(2 * HANDLE_CAPSULES);
        let lo = c.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
        let hi = c.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    }

    /// Outer radius at height `z`.
    pub fn outer_radius(&self, z: f64) -> f64 {
        let rb = self.taper * self.rim_radius;
        rb + (self.rim_radius - rb) * (z / self.height)
    }

    /// Height of the handle centre.
    pub fn handle_height(&self) -> f64 {
        self.handle_height_frac * self.height
    }

    /// Middle of the handle opening: halfway between the body wall and the inner side of the
    /// handle at the handle-centre height (where an oracle threads a peg).
    pub fn loop_center(&self) -> Point3<f64> {
        let z = self.handle_height();
        Point3::new(self.outer_radius(z) + 0.5 * self.handle_clearance, 0.0, z)
    }

    /// Handle centre line, `n` pieces, from the top attachment to the bottom one.
    pub fn centerline(&self, n: usize) -> Vec<Point3<f64>> {
        let hc = self.handle_height();
        let x0 = self.outer_radius(hc) - 0.5 * self.wall;
        let ax = self.handle_clearance + self.handle_radius + 0.5 * self.wall;
        let az = 0.5 * self.handle_span;
        match self.handle_shape {
            HandleShape::Arc => (0..=n)
                .map(|i| {
                    let t = PI * i as f64 / n as f64;
                    Point3::new(x0 + ax * t.sin(), 0.0, hc + az * t.cos())
                })
                .collect(),
            HandleShape::DShape => {
                let corners = [
                    Point3::new(x0, 0.0, hc + az),
                    Point3::new(x0 + ax, 0.0, hc + az),
                    Point3::new(x0 + ax, 0.0, hc - az),
                    Point3::new(x0, 0.0, hc - az),
                ];
                // Split the three sides in proportion to their lengths.
                let lens = [ax, 2.0 * az, ax];
                let total: f64 = lens.iter().sum();
                let mut out = vec![corners[0]];
                for k in 0..3 {
                    let m = ((n as f64 * lens[k] / total).round() as usize).max(1);
                    for j in 1..=m {
                        let s = j as f64 / m as f64;
                        out.push(corners[k] + (corners[k + 1] - corners[k]) * s);
                    }
                }
                out
            }
            HandleShape::Ellipse => {
                let e = 0.35 * ax;
                let a = ax - e;
                let b = az / (1.0 - (e / a).powi(2)).sqrt();
                let phi_t = (-e / a).acos();
                (0..=n)
                    .map(|i| {
                        let phi = phi_t - 2.0 * phi_t * i as f64 / n as f64;
                        Point3::new(x0 + e + a * phi.cos(), 0.0, hc + b * phi.sin())
                    })
                    .collect()
            }
        }
    }

    /// Collision, render and semantic geometry.
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let h = self.height;
        let w = self.wall;
        let rt = self.rim_radius;
        let rb = self.outer_radius(0.0);
        let mut collision = revolved_staves(
            &[((rb, 0.0), (rb - w, 0.0)), ((rt, h), (rt - w, h))],
            STAVES,
        );
        collision.push(Part::at(
            Shape::Cylinder {
                half_height: 0.5 * BOTTOM,
                radius: rb - 0.5 * w,
            },
            Vector3::new(0.0, 0.0, 0.5 * BOTTOM),
        ));
        collision.extend(polyline_capsules(
            &self.centerline(HANDLE_CAPSULES),
            self.handle_radius,
        ));

        let inner_bottom = self.outer_radius(BOTTOM) - w;
        let body = revolve(
            &[
                (0.0, 0.0),
                (rb, 0.0),
                (rt, h),
                (rt - w, h),
                (inner_bottom, BOTTOM),
                (0.0, BOTTOM),
            ],
            48,
        );
        let mut render = vec![RenderPart {
            part: Part::at_origin(body),
            color,
        }];
        render.extend(
            polyline_capsules(&self.centerline(3 * HANDLE_CAPSULES), self.handle_radius)
                .into_iter()
                .map(|part| RenderPart { part, color }),
        );
        let centerline = self.centerline(2 * HANDLE_CAPSULES);
        ObjectGeometry {
            collision,
            render,
            semantics: Semantics::Mug {
                rim_center: Point3::new(0.0, 0.0, h),
                rim_radius: rt,
                wall: w,
                handle_loop: centerline.clone(),
                handle_centerline: centerline,
                handle_normal: Vector3::y(),
                handle_radius: self.handle_radius,
            },
        }
    }
}

impl MugSemantics for MugParams {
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
        BOTTOM
    }
    fn grasp_centerline(&self) -> Vec<Point3<f64>> {
        self.centerline(40)
    }
    fn handle_half_thickness(&self) -> f64 {
        self.handle_radius
    }
    fn loop_clearance(&self) -> f64 {
        self.handle_clearance
    }
    fn loop_centre(&self) -> Point3<f64> {
        self.loop_center()
    }
    fn mass_centre(&self) -> Point3<f64> {
        Point3::new(0.0, 0.0, 0.5 * self.height)
    }
}

/// The pose of mug `m` hung by its handle on the peg from `a` (root) to `b` (tip) of radius
/// `peg_radius`, all in one frame: the peg axis through the handle loop at `insertion` of the
/// peg's length, the loop plane perpendicular to the peg with its face `flip` = ±1 toward the
/// post, the centre of mass below the loop centre turned by `swing` (rad) about the peg, and the
/// mug lifted along the peg normal by up to 1 cm while the peg stays 2 mm clear of the loop's
/// inner boundary (docs/BENCHMARK_DESIGN.md §3.5, "Mug place").
pub fn hang_pose(
    m: &(impl MugSemantics + ?Sized),
    a: &Point3<f64>,
    b: &Point3<f64>,
    peg_radius: f64,
    insertion: f64,
    flip: f64,
    swing: f64,
) -> Isometry3<f64> {
    let d = (b - a).normalize();
    let p = a + (b - a) * insertion;
    // The loop plane is perpendicular to the peg (so the peg stays clear of the body on both
    // sides of the loop), either face of the loop toward the post.
    let y_w = d * flip;
    // Hanging: the centre of mass below the loop centre (gravity projected onto the loop
    // plane), ± the swing about the peg.
    let lc = m.loop_centre();
    let com = m.mass_centre();
    let v = (com - lc).normalize(); // in the mug's x–z plane
    let down = (-Vector3::z() + d * d.z).normalize();
    let t = UnitQuaternion::from_axis_angle(&Unit::new_normalize(y_w), swing) * down;
    let src = Matrix3::from_columns(&[v, Vector3::y(), v.cross(&Vector3::y())]);
    let dst = Matrix3::from_columns(&[t, y_w, t.cross(&y_w)]);
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        dst * src.transpose(),
    ));
    // Hanging, the loop's vertical extent is the handle clearance (the wall below, the handle
    // tube above the peg).
    let up = -down;
    let inner_half = 0.5 * m.loop_clearance();
    let lift = (inner_half - peg_radius - 0.002).clamp(0.0, 0.01);
    let origin = p + up * lift - r * lc.coords;
    crate::geometry::pose(r, origin.coords)
}
