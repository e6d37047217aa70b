//! Bottle: body cylinder, shoulder frustum, neck and cap (docs/BENCHMARK_DESIGN.md §3.2).
//!
//! Frame: origin at the centre of the base, z along the axis. Collision: four convex parts
//! (cylinder, hull of the shoulder frustum, neck cylinder, cap cylinder); render: the revolved
//! profile, with the cap in its own colour.

use super::{InstanceBox, Interval, MAX_REJECTIONS, ObjectGeometry, Semantics};
use crate::geometry::{Part, RenderPart, Shape, cylinder_mesh, revolve};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Cap height.
pub const CAP_HEIGHT: f64 = 0.018;
/// Cap radius minus neck radius.
pub const CAP_LIP: f64 = 0.002;
/// Base colour of the bottle.
pub const COLOR: [f32; 3] = [0.2, 0.5, 0.85];
/// Cap colour.
pub const CAP_COLOR: [f32; 3] = [0.92, 0.92, 0.9];

/// Bottle parameters (metres, kilograms).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BottleParams {
    /// Body radius.
    pub body_radius: f64,
    /// Body height.
    pub body_height: f64,
    /// Shoulder (frustum) height.
    pub shoulder: f64,
    /// Neck radius.
    pub neck_radius: f64,
    /// Neck length.
    pub neck_length: f64,
    /// Mass (filled).
    pub mass: f64,
}

struct BottleBox {
    body_radius: Interval,
    body_height: Interval,
}

const TRAIN: BottleBox = BottleBox {
    body_radius: Interval::new(0.030, 0.034),
    body_height: Interval::new(0.14, 0.17),
};

const UNSEEN: BottleBox = BottleBox {
    body_radius: Interval::new(0.026, 0.038),
    body_height: Interval::new(0.11, 0.21),
};

const SHOULDER: Interval = Interval::new(0.02, 0.04);
const NECK_RADIUS: Interval = Interval::new(0.012, 0.015);
const NECK_LENGTH: Interval = Interval::new(0.02, 0.04);
const MASS: Interval = Interval::new(0.4, 0.6);

impl BottleParams {
    /// Samples an instance from `which` box.
    pub fn sample(which: InstanceBox, rng: &mut impl Rng) -> Self {
        let b = match which {
            InstanceBox::Train => &TRAIN,
            InstanceBox::Unseen => &UNSEEN,
        };
        for _ in 0..MAX_REJECTIONS {
            let p = Self {
                body_radius: b.body_radius.sample(rng),
                body_height: b.body_height.sample(rng),
                shoulder: SHOULDER.sample(rng),
                neck_radius: NECK_RADIUS.sample(rng),
                neck_length: NECK_LENGTH.sample(rng),
                mass: MASS.sample(rng),
            };
            if which == InstanceBox::Train || !p.in_train_box() {
                return p;
            }
        }
        unreachable!("bottle sampler: no valid instance after {MAX_REJECTIONS} draws")
    }

    /// Whether every parameter lies inside the train box.
    pub fn in_train_box(&self) -> bool {
        TRAIN.body_radius.contains(self.body_radius)
            && TRAIN.body_height.contains(self.body_height)
            && SHOULDER.contains(self.shoulder)
            && NECK_RADIUS.contains(self.neck_radius)
            && NECK_LENGTH.contains(self.neck_length)
    }

    /// Total height (base to the top of the cap).
    pub fn height(&self) -> f64 {
        self.body_height + self.shoulder + self.neck_length + CAP_HEIGHT
    }

    /// Collision, render and semantic geometry (`color` is the body colour).
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let (rb, hb, rn) = (self.body_radius, self.body_height, self.neck_radius);
        let z_neck = hb + self.shoulder;
        let z_cap = z_neck + self.neck_length;
        let top = z_cap + CAP_HEIGHT;
        let rc = rn + CAP_LIP;
        let mut shoulder = Vec::with_capacity(48);
        let grow = 1.0 / (std::f64::consts::PI / 24.0).cos();
        for i in 0..24 {
            let (s, c) = (TAU * i as f64 / 24.0).sin_cos();
            shoulder.push(Point3::new(rb * grow * c, rb * grow * s, hb));
            shoulder.push(Point3::new(rn * grow * c, rn * grow * s, z_neck));
        }
        let cyl = |r: f64, z0: f64, z1: f64| {
            Part::at(
                Shape::Cylinder {
                    half_height: 0.5 * (z1 - z0),
                    radius: r,
                },
                Vector3::new(0.0, 0.0, 0.5 * (z0 + z1)),
            )
        };
        let collision = vec![
            cyl(rb, 0.0, hb),
            Part::at_origin(Shape::ConvexHull { points: shoulder }),
            cyl(rn, z_neck - 0.002, z_cap),
            cyl(rc, z_cap, top),
        ];
        let body = revolve(
            &[
                (0.0, 0.0),
                (rb, 0.0),
                (rb, hb),
                (rn, z_neck),
                (rn, z_cap),
                (0.0, z_cap),
            ],
            48,
        );
        let render = vec![
            RenderPart {
                part: Part::at_origin(body),
                color,
            },
            RenderPart {
                part: Part::at_origin(cylinder_mesh(rc, z_cap, top, 32)),
                color: CAP_COLOR,
            },
        ];
        ObjectGeometry {
            collision,
            render,
            semantics: Semantics::Bottle {
                body_radius: rb,
                body_height: hb,
                height: top,
                cap_center: Point3::new(0.0, 0.0, z_cap + 0.5 * CAP_HEIGHT),
                cap_radius: rc,
            },
        }
    }
}
