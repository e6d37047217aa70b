//! Procedural object families (docs/BENCHMARK_DESIGN.md §3.2).
//!
//! Each family has a serializable parameter set, a sampler for the "train" and "unseen" boxes
//! (unseen instances have at least one parameter outside the train box, by rejection sampling),
//! and a `geometry()` builder that yields, from the same numbers, the collision parts (convex
//! compounds for dynamic objects), the render parts and the semantic geometry the oracles and
//! success checks use. Every object frame has z up; axisymmetric objects stand on their origin.

pub mod bottle;
pub mod bowl;
pub mod dish;
pub mod distractor;
pub mod hanger;
pub mod mesh;
pub mod mesh_mug;
pub mod mug;
pub mod shelf;

use crate::geometry::{Part, RenderPart};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Which parameter box an instance is drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InstanceBox {
    /// The training box (demonstrations, default and pose/distractor scenarios).
    Train,
    /// The wider unseen box, with at least one parameter outside the train box.
    Unseen,
}

/// A closed interval `[lo, hi]` of a real parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Interval {
    /// The interval `[lo, hi]`.
    pub const fn new(lo: f64, hi: f64) -> Self {
        Self { lo, hi }
    }

    /// A uniform sample.
    pub fn sample(&self, rng: &mut impl Rng) -> f64 {
        if self.hi > self.lo {
            rng.random_range(self.lo..=self.hi)
        } else {
            self.lo
        }
    }

    /// Whether `x` lies in the closed interval.
    pub fn contains(&self, x: f64) -> bool {
        self.lo <= x && x <= self.hi
    }
}

/// How many rejection rounds an unseen sampler tries before giving up (the unseen boxes are
/// so much wider than the train boxes that this is never reached in practice).
pub(crate) const MAX_REJECTIONS: usize = 10_000;

/// A line segment with a radius (a peg).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// Root of the segment.
    pub a: Point3<f64>,
    /// Tip of the segment.
    pub b: Point3<f64>,
    /// Radius around the segment.
    pub radius: f64,
}

/// A rectangle a shelf board offers to stand on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Board {
    /// Centre of the top face.
    pub center: Point3<f64>,
    /// Half extent along the object x axis (width).
    pub half_width: f64,
    /// Half extent along the object y axis (depth).
    pub half_depth: f64,
    /// Upward unit normal of the top face.
    pub normal: Vector3<f64>,
}

/// Semantic geometry of an object, in its own frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Semantics {
    /// A mug: axis z through the origin.
    Mug {
        /// Centre of the rim circle (top of the wall).
        rim_center: Point3<f64>,
        /// Outer rim radius.
        rim_radius: f64,
        /// Wall thickness.
        wall: f64,
        /// Handle centre line, from the top attachment to the bottom one, in the x–z plane.
        handle_centerline: Vec<Point3<f64>>,
        /// Handle-loop polygon: the centre line closed by the body-wall chord (x–z plane).
        handle_loop: Vec<Point3<f64>>,
        /// Normal of the handle plane (the y axis).
        handle_normal: Vector3<f64>,
        /// Handle tube radius.
        handle_radius: f64,
    },
    /// A hanger: its pegs.
    Hanger {
        /// Peg axis segments, root (at the post) to tip.
        pegs: Vec<Segment>,
    },
    /// A bowl: axis z.
    Bowl {
        /// Centre of the rim circle.
        rim_center: Point3<f64>,
        /// Rim radius (outer).
        rim_radius: f64,
        /// Wall thickness.
        wall: f64,
        /// Foot-ring radius.
        foot_radius: f64,
    },
    /// A dish: where a bowl goes.
    Dish {
        /// Centre of the flat top surface.
        center: Point3<f64>,
        /// Upward unit normal of the flat centre.
        normal: Vector3<f64>,
        /// Outer radius.
        radius: f64,
        /// Radius of the flat centre.
        flat_radius: f64,
    },
    /// A bottle: axis z, base at the origin.
    Bottle {
        /// Body radius.
        body_radius: f64,
        /// Body height.
        body_height: f64,
        /// Height of the top of the cap.
        height: f64,
        /// Centre of the cap.
        cap_center: Point3<f64>,
        /// Cap radius.
        cap_radius: f64,
    },
    /// A shelf: its boards.
    Shelf {
        /// Boards from the lowest up.
        boards: Vec<Board>,
    },
    /// No semantics (table, floor, pedestal, distractors).
    None,
}

/// What an object's parameters yield.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectGeometry {
    /// Collision parts (convex compound members; trimesh only for fixed bodies).
    pub collision: Vec<Part>,
    /// Render parts with their colours.
    pub render: Vec<RenderPart>,
    /// Semantic geometry.
    pub semantics: Semantics,
}

/// Multiplies each channel of `base` by an independent factor in `[1 - j, 1 + j]`, clamped to
/// `[0, 1]`.
pub fn jitter_color(base: [f32; 3], j: f64, rng: &mut impl Rng) -> [f32; 3] {
    let mut c = base;
    for v in &mut c {
        let f = 1.0 + rng.random_range(-j..=j);
        *v = ((*v as f64) * f).clamp(0.0, 1.0) as f32;
    }
    c
}
