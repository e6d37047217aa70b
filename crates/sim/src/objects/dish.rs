//! Dish / plate: a flat centre disc and a tilted rim (docs/BENCHMARK_DESIGN.md §3.2). Fixed by default.
//!
//! Frame: origin at the centre of the underside, z up. The plate is a sheet of thickness
//! [`THICKNESS`]: flat out to `flat_radius`, then rising at `rim_angle` to the rim at
//! `height`. Collision: a disc and `STAVES` rim staves; render: the revolved closed profile.

use super::{InstanceBox, Interval, MAX_REJECTIONS, ObjectGeometry, Semantics};
use crate::geometry::{Part, RenderPart, Shape, revolve, revolved_staves};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Rim staves.
pub const STAVES: usize = 24;
/// Sheet thickness.
pub const THICKNESS: f64 = 0.006;
/// Mass when the dish is made dynamic.
pub const MASS: f64 = 0.5;

/// Dish parameters (metres, radians).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DishParams {
    /// Outer radius.
    pub radius: f64,
    /// Height of the rim above the underside.
    pub height: f64,
    /// Rim angle above the horizontal.
    pub rim_angle: f64,
}

struct DishBox {
    radius: Interval,
    height: Interval,
    rim_angle: Interval,
}

const TRAIN: DishBox = DishBox {
    radius: Interval::new(0.10, 0.12),
    height: Interval::new(0.015, 0.025),
    rim_angle: Interval::new(15.0 * PI / 180.0, 30.0 * PI / 180.0),
};

const UNSEEN: DishBox = DishBox {
    radius: Interval::new(0.085, 0.14),
    height: Interval::new(0.015, 0.025),
    rim_angle: Interval::new(10.0 * PI / 180.0, 40.0 * PI / 180.0),
};

impl DishParams {
    /// Samples an instance from `which` box whose flat centre is at least `min_flat_radius`
    /// wide (the bowl's foot radius + 1 cm).
    pub fn sample(which: InstanceBox, min_flat_radius: f64, rng: &mut impl Rng) -> Self {
        let b = match which {
            InstanceBox::Train => &TRAIN,
            InstanceBox::Unseen => &UNSEEN,
        };
        for _ in 0..MAX_REJECTIONS {
            let p = Self {
                radius: b.radius.sample(rng),
                height: b.height.sample(rng),
                rim_angle: b.rim_angle.sample(rng),
            };
            if p.flat_radius() >= min_flat_radius
                && (which == InstanceBox::Train || !p.in_train_box())
            {
                return p;
            }
        }
        unreachable!("dish sampler: no valid instance after {MAX_REJECTIONS} draws")
    }

    /// Whether every parameter lies inside the train box.
    pub fn in_train_box(&self) -> bool {
        let t = &TRAIN;
        t.radius.contains(self.radius)
            && t.height.contains(self.height)
            && t.rim_angle.contains(self.rim_angle)
    }

    /// Radius of the flat centre.
    pub fn flat_radius(&self) -> f64 {
        self.radius - (self.height - THICKNESS) / self.rim_angle.tan()
    }

    /// Collision, render and semantic geometry.
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let (r, h, rf, b) = (self.radius, self.height, self.flat_radius(), THICKNESS);
        let mut collision = vec![Part::at(
            Shape::Cylinder {
                half_height: 0.5 * b,
                radius: rf,
            },
            Vector3::new(0.0, 0.0, 0.5 * b),
        )];
        collision.extend(revolved_staves(
            &[((rf, 0.0), (rf, b)), ((r, h - b), (r, h))],
            STAVES,
        ));
        let profile = [(0.0, 0.0), (rf, 0.0), (r, h - b), (r, h), (rf, b), (0.0, b)];
        let render = vec![RenderPart {
            part: Part::at_origin(revolve(&profile, 64)),
            color,
        }];
        ObjectGeometry {
            collision,
            render,
            semantics: Semantics::Dish {
                center: Point3::new(0.0, 0.0, b),
                normal: Vector3::z(),
                radius: r,
                flat_radius: rf,
            },
        }
    }
}
