//! Bowl: revolved wall on a foot ring (docs/BENCHMARK_DESIGN.md §3.2).
//!
//! Frame: origin at the centre of the foot ring's base, z along the axis. The outer wall runs
//! from the top of the foot ring `(foot_radius, FOOT_HEIGHT)` to the rim `(rim_radius, height)`;
//! the inner wall is its offset by the wall thickness. Collision: `BANDS` bands × `STAVES`
//! convex staves, foot-ring staves and a bottom disc. Render: the revolved closed profile.

use super::{InstanceBox, Interval, MAX_REJECTIONS, ObjectGeometry, Semantics};
use crate::geometry::{Part, RenderPart, Shape, revolve, revolved_staves};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// Angular staves per band.
pub const STAVES: usize = 16;
/// Bands along the wall profile.
pub const BANDS: usize = 4;
/// Foot-ring height.
pub const FOOT_HEIGHT: f64 = 0.006;
/// Foot-ring radial width.
pub const FOOT_WIDTH: f64 = 0.005;
/// Largest angle between the top band of the wall (the faceted band a rim pinch holds) and the
/// bowl axis (rad). A gripper pinches the wall with its pads flat on this band, so its hand,
/// 208 mm long along the closing axis, leans out by the same angle; on a shallower, more open
/// cone (the unseen conical bowls reach 54°) the hand's lower end meets the table or the dish
/// before the pads reach the wall, and with the pads at a smaller angle than the wall the pinch
/// turns the bowl in the hand or loses it (docs/BENCHMARK.md, "Calibration"). Unseen instances
/// with a steeper band are rejected by the sampler; every cap bowl passes (at most 21°).
pub const MAX_TOP_BAND_TILT: f64 = 40.0 * std::f64::consts::PI / 180.0;

/// Wall profile family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BowlProfile {
    /// A quarter ellipse: horizontal at the foot, vertical at the rim (train).
    Cap,
    /// A cone with a flared lip (unseen).
    Conical,
}

/// Bowl parameters (metres, kilograms).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BowlParams {
    /// Outer rim radius.
    pub rim_radius: f64,
    /// Height (foot base to rim).
    pub height: f64,
    /// Foot radius over rim radius.
    pub foot_frac: f64,
    /// Wall thickness.
    pub wall: f64,
    /// Wall profile.
    pub profile: BowlProfile,
    /// Mass.
    pub mass: f64,
}

struct BowlBox {
    rim_radius: Interval,
    height: Interval,
    foot_frac: Interval,
    wall: Interval,
}

const TRAIN: BowlBox = BowlBox {
    rim_radius: Interval::new(0.070, 0.080),
    height: Interval::new(0.050, 0.065),
    foot_frac: Interval::new(0.40, 0.50),
    wall: Interval::new(0.005, 0.005),
};

const UNSEEN: BowlBox = BowlBox {
    rim_radius: Interval::new(0.055, 0.095),
    height: Interval::new(0.040, 0.080),
    foot_frac: Interval::new(0.30, 0.60),
    wall: Interval::new(0.004, 0.007),
};

const MASS: Interval = Interval::new(0.25, 0.35);

impl BowlParams {
    /// Samples an instance from `which` box.
    pub fn sample(which: InstanceBox, rng: &mut impl Rng) -> Self {
        let b = match which {
            InstanceBox::Train => &TRAIN,
            InstanceBox::Unseen => &UNSEEN,
        };
        for _ in 0..MAX_REJECTIONS {
            let profile = match which {
                InstanceBox::Train => BowlProfile::Cap,
                InstanceBox::Unseen => {
                    if rng.random_bool(0.5) {
                        BowlProfile::Cap
                    } else {
                        BowlProfile::Conical
                    }
                }
            };
            let p = Self {
                rim_radius: b.rim_radius.sample(rng),
                height: b.height.sample(rng),
                foot_frac: b.foot_frac.sample(rng),
                wall: b.wall.sample(rng),
                profile,
                mass: MASS.sample(rng),
            };
            if which == InstanceBox::Train
                || (!p.in_train_box() && p.top_band_tilt() <= MAX_TOP_BAND_TILT)
            {
                return p;
            }
        }
        unreachable!("bowl sampler: no valid instance after {MAX_REJECTIONS} draws")
    }

    /// Whether every parameter lies inside the train box.
    pub fn in_train_box(&self) -> bool {
        let t = &TRAIN;
        t.rim_radius.contains(self.rim_radius)
            && t.height.contains(self.height)
            && t.foot_frac.contains(self.foot_frac)
            && t.wall.contains(self.wall)
            && self.profile == BowlProfile::Cap
    }

    /// Angle between the top band of the outer wall and the axis (rad; positive when the wall
    /// opens outward).
    pub fn top_band_tilt(&self) -> f64 {
        let o = self.outer_profile();
        let (a, b) = (o[o.len() - 2], o[o.len() - 1]);
        (b.0 - a.0).atan2(b.1 - a.1)
    }

    /// Foot radius.
    pub fn foot_radius(&self) -> f64 {
        self.foot_frac * self.rim_radius
    }

    /// Outer wall profile `(r, z)`, `BANDS + 1` points from the foot to the rim.
    pub fn outer_profile(&self) -> Vec<(f64, f64)> {
        let (f, r, h) = (self.foot_radius(), self.rim_radius, self.height);
        let rise = h - FOOT_HEIGHT;
        (0..=BANDS)
            .map(|i| {
                let s = i as f64 / BANDS as f64;
                match self.profile {
                    BowlProfile::Cap => {
                        let th = FRAC_PI_2 * s;
                        (
                            f + (r - f) * th.sin(),
                            FOOT_HEIGHT + rise * (1.0 - th.cos()),
                        )
                    }
                    BowlProfile::Conical => {
                        // Straight cone to 80 % of the height at 90 % of the rim radius, then a
                        // flare to the rim.
                        let k = 0.8;
                        if s <= k {
                            let u = s / k;
                            (f + (0.9 * r - f) * u, FOOT_HEIGHT + 0.8 * rise * u)
                        } else {
                            let u = (s - k) / (1.0 - k);
                            (0.9 * r + 0.1 * r * u, FOOT_HEIGHT + rise * (0.8 + 0.2 * u))
                        }
                    }
                }
            })
            .collect()
    }

    /// Inner wall profile: the outer one offset inward by the wall thickness.
    pub fn inner_profile(&self) -> Vec<(f64, f64)> {
        let o = self.outer_profile();
        let n = o.len();
        (0..n)
            .map(|i| {
                let (a, b) = (o[i.saturating_sub(1)], o[(i + 1).min(n - 1)]);
                let (dr, dz) = (b.0 - a.0, b.1 - a.1);
                let len = (dr * dr + dz * dz).sqrt();
                // Rotate the tangent by +90°: toward the inside of the bowl.
                let (nr, nz) = (-dz / len, dr / len);
                (o[i].0 + self.wall * nr, o[i].1 + self.wall * nz)
            })
            .collect()
    }

    /// Collision, render and semantic geometry.
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let outer = self.outer_profile();
        let inner = self.inner_profile();
        let f = self.foot_radius();
        let bands: Vec<_> = outer.iter().copied().zip(inner.iter().copied()).collect();
        let mut collision = revolved_staves(&bands, STAVES);
        collision.extend(revolved_staves(
            &[
                ((f, 0.0), (f - FOOT_WIDTH, 0.0)),
                ((f, FOOT_HEIGHT), (f - FOOT_WIDTH, FOOT_HEIGHT)),
            ],
            STAVES,
        ));
        collision.push(Part::at(
            Shape::Cylinder {
                half_height: 0.5 * self.wall,
                radius: f,
            },
            Vector3::new(0.0, 0.0, FOOT_HEIGHT + 0.5 * self.wall),
        ));
        let mut profile = vec![
            (0.0, FOOT_HEIGHT),
            (f - FOOT_WIDTH, FOOT_HEIGHT),
            (f - FOOT_WIDTH, 0.0),
            (f, 0.0),
        ];
        profile.extend(outer.iter().copied());
        profile.extend(inner.iter().rev().copied());
        profile.push((0.0, inner[0].1));
        let render = vec![RenderPart {
            part: Part::at_origin(revolve(&profile, 48)),
            color,
        }];
        ObjectGeometry {
            collision,
            render,
            semantics: Semantics::Bowl {
                rim_center: Point3::new(0.0, 0.0, self.height),
                rim_radius: self.rim_radius,
                wall: self.wall,
                foot_radius: f,
            },
        }
    }
}
