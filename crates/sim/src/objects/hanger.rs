//! Hanger (mug tree): base disc, post cylinder and capsule pegs. A fixed body.
//!
//! Frame: origin at the centre of the base disc on the table, z up; peg `k` points along
//! azimuth `yaws[k]` (from +x toward +y), raised by `elevation` above the horizontal.

use super::{InstanceBox, Interval, MAX_REJECTIONS, ObjectGeometry, Segment, Semantics};
use crate::geometry::{Part, RenderPart, Shape, cylinder_mesh, pose, z_to};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Base disc thickness.
pub const BASE_THICKNESS: f64 = 0.005;
/// Base colour (green, like the paper's hanger).
pub const COLOR: [f32; 3] = [0.2, 0.7, 0.3];

/// Hanger parameters (metres, radians).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HangerParams {
    /// Base disc radius.
    pub base_radius: f64,
    /// Post radius.
    pub post_radius: f64,
    /// Post height above the base.
    pub post_height: f64,
    /// Peg azimuths (one per peg).
    pub peg_yaws: Vec<f64>,
    /// Peg radius.
    pub peg_radius: f64,
    /// Peg length from the post surface to the tip's centre.
    pub peg_length: f64,
    /// Peg elevation above the horizontal.
    pub peg_elevation: f64,
    /// Height of the peg root over the post height.
    pub peg_height_frac: f64,
}

struct HangerBox {
    post_radius: Interval,
    post_height: Interval,
    peg_radius: Interval,
    peg_length: Interval,
    peg_elevation: Interval,
    peg_height_frac: Interval,
}

const TRAIN: HangerBox = HangerBox {
    post_radius: Interval::new(0.0125, 0.02),
    post_height: Interval::new(0.25, 0.32),
    peg_radius: Interval::new(0.006, 0.009),
    peg_length: Interval::new(0.08, 0.12),
    peg_elevation: Interval::new(35.0 * PI / 180.0, 50.0 * PI / 180.0),
    peg_height_frac: Interval::new(0.55, 0.75),
};

const UNSEEN: HangerBox = HangerBox {
    post_radius: Interval::new(0.0125, 0.025),
    post_height: Interval::new(0.20, 0.35),
    peg_radius: Interval::new(0.005, 0.011),
    peg_length: Interval::new(0.07, 0.15),
    peg_elevation: Interval::new(20.0 * PI / 180.0, 65.0 * PI / 180.0),
    peg_height_frac: Interval::new(0.35, 0.85),
};

const BASE_RADIUS: Interval = Interval::new(0.06, 0.09);
/// Minimum angle between two pegs of an unseen hanger.
const MIN_PEG_SEPARATION: f64 = PI / 3.0;

fn angle_gap(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(TAU);
    d.min(TAU - d)
}

impl HangerParams {
    /// Samples an instance from `which` box (the unseen sampler rejects instances inside the
    /// train box).
    pub fn sample(which: InstanceBox, rng: &mut impl Rng) -> Self {
        let b = match which {
            InstanceBox::Train => &TRAIN,
            InstanceBox::Unseen => &UNSEEN,
        };
        for _ in 0..MAX_REJECTIONS {
            let peg_yaws = match which {
                InstanceBox::Train => {
                    if rng.random_bool(0.5) {
                        vec![0.0]
                    } else {
                        vec![0.0, PI]
                    }
                }
                InstanceBox::Unseen => {
                    let n = rng.random_range(1..=3);
                    let mut yaws: Vec<f64> = vec![0.0];
                    while yaws.len() < n {
                        let y = rng.random_range(0.0..TAU);
                        if yaws.iter().all(|&o| angle_gap(o, y) >= MIN_PEG_SEPARATION) {
                            yaws.push(y);
                        }
                    }
                    yaws
                }
            };
            let p = Self {
                base_radius: BASE_RADIUS.sample(rng),
                post_radius: b.post_radius.sample(rng),
                post_height: b.post_height.sample(rng),
                peg_yaws,
                peg_radius: b.peg_radius.sample(rng),
                peg_length: b.peg_length.sample(rng),
                peg_elevation: b.peg_elevation.sample(rng),
                peg_height_frac: b.peg_height_frac.sample(rng),
            };
            if which == InstanceBox::Train || !p.in_train_box() {
                return p;
            }
        }
        unreachable!("hanger sampler: no valid instance after {MAX_REJECTIONS} draws")
    }

    /// Whether every parameter lies inside the train box (1 peg, or 2 pegs half a turn apart).
    pub fn in_train_box(&self) -> bool {
        let t = &TRAIN;
        let pegs_ok = match self.peg_yaws.as_slice() {
            [_] => true,
            [a, b] => (angle_gap(*a, *b) - PI).abs() < 1e-9,
            _ => false,
        };
        pegs_ok
            && t.post_radius.contains(self.post_radius)
            && t.post_height.contains(self.post_height)
            && t.peg_radius.contains(self.peg_radius)
            && t.peg_length.contains(self.peg_length)
            && t.peg_elevation.contains(self.peg_elevation)
            && t.peg_height_frac.contains(self.peg_height_frac)
    }

    /// Peg axis segments (root on the post surface, tip), in the hanger frame.
    pub fn pegs(&self) -> Vec<Segment> {
        let z = BASE_THICKNESS + self.peg_height_frac * self.post_height;
        let (se, ce) = self.peg_elevation.sin_cos();
        self.peg_yaws
            .iter()
            .map(|&yaw| {
                let (sy, cy) = yaw.sin_cos();
                let d = Vector3::new(ce * cy, ce * sy, se);
                let axis = Point3::new(0.0, 0.0, z);
                Segment {
                    a: axis + d * self.post_radius,
                    b: axis + d * (self.post_radius + self.peg_length),
                    radius: self.peg_radius,
                }
            })
            .collect()
    }

    /// Collision, render and semantic geometry.
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let top = BASE_THICKNESS + self.post_height;
        let mut collision = vec![
            Part::at(
                Shape::Cylinder {
                    half_height: 0.5 * BASE_THICKNESS,
                    radius: self.base_radius,
                },
                Vector3::new(0.0, 0.0, 0.5 * BASE_THICKNESS),
            ),
            Part::at(
                Shape::Cylinder {
                    half_height: 0.5 * self.post_height,
                    radius: self.post_radius,
                },
                Vector3::new(0.0, 0.0, BASE_THICKNESS + 0.5 * self.post_height),
            ),
        ];
        let mut render = vec![
            RenderPart {
                part: Part::at_origin(cylinder_mesh(self.base_radius, 0.0, BASE_THICKNESS, 48)),
                color,
            },
            RenderPart {
                part: Part::at_origin(cylinder_mesh(self.post_radius, BASE_THICKNESS, top, 32)),
                color,
            },
        ];
        let pegs = self.pegs();
        for s in &pegs {
            // The collider starts inside the post so the joint has no gap.
            let dir = (s.b - s.a).normalize();
            let peg = Part {
                shape: Shape::Capsule {
                    a: Point3::origin(),
                    b: Point3::new(0.0, 0.0, (s.b - s.a).norm() + 0.5 * self.post_radius),
                    radius: self.peg_radius,
                },
                pose: pose(z_to(&dir), (s.a - dir * 0.5 * self.post_radius).coords),
            };
            render.push(RenderPart {
                part: peg.clone(),
                color,
            });
            collision.push(peg);
        }
        ObjectGeometry {
            collision,
            render,
            semantics: Semantics::Hanger { pegs },
        }
    }
}
