//! Shelf: fixed cuboid boards between two sides, with a back panel (docs/BENCHMARK_DESIGN.md §3.2).
//!
//! Frame: origin at the centre of the footprint on the table, x along the boards' width, the
//! open front toward −y, the back panel at +y. Board `k` (from 0) has its top face at
//! `first_board + k · gap`; the highest board is the open top (a valid level).

use super::{Board, InstanceBox, Interval, MAX_REJECTIONS, ObjectGeometry, Semantics};
use crate::geometry::{Part, RenderPart, Shape};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Base colour (light wood).
pub const COLOR: [f32; 3] = [0.72, 0.56, 0.36];
/// Thickness of a front lip strip.
pub const LIP_THICKNESS: f64 = 0.005;

/// Shelf parameters (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShelfParams {
    /// Board width (x).
    pub width: f64,
    /// Board depth (y).
    pub depth: f64,
    /// Board, side and back thickness.
    pub thickness: f64,
    /// Number of boards.
    pub levels: u32,
    /// Height of the first board's top face.
    pub first_board: f64,
    /// Vertical distance between board tops.
    pub gap: f64,
    /// Height of the lip along each board's front edge (0 for none).
    pub lip: f64,
}

struct ShelfBox {
    width: Interval,
    levels: (u32, u32),
    lip: Interval,
}

const TRAIN: ShelfBox = ShelfBox {
    width: Interval::new(0.30, 0.45),
    levels: (2, 2),
    lip: Interval::new(0.0, 0.0),
};

const UNSEEN: ShelfBox = ShelfBox {
    width: Interval::new(0.25, 0.55),
    levels: (1, 3),
    lip: Interval::new(0.0, 0.015),
};

const DEPTH: Interval = Interval::new(0.18, 0.24);
const THICKNESS: Interval = Interval::new(0.015, 0.02);
const FIRST_BOARD: Interval = Interval::new(0.10, 0.15);
const GAP: Interval = Interval::new(0.22, 0.28);

impl ShelfParams {
    /// Samples an instance from `which` box. The gap between boards is drawn from
    /// `[max(0.22, min_gap), max(0.28, min_gap + 0.02)]` so that the bottle fits (bottle
    /// height + 4 cm); the gap is therefore a derived parameter, not part of the train box.
    pub fn sample(which: InstanceBox, min_gap: f64, rng: &mut impl Rng) -> Self {
        let b = match which {
            InstanceBox::Train => &TRAIN,
            InstanceBox::Unseen => &UNSEEN,
        };
        let gap = Interval::new(GAP.lo.max(min_gap), GAP.hi.max(min_gap + 0.02));
        for _ in 0..MAX_REJECTIONS {
            let p = Self {
                width: b.width.sample(rng),
                depth: DEPTH.sample(rng),
                thickness: THICKNESS.sample(rng),
                levels: rng.random_range(b.levels.0..=b.levels.1),
                first_board: FIRST_BOARD.sample(rng),
                gap: gap.sample(rng),
                lip: b.lip.sample(rng),
            };
            if which == InstanceBox::Train || !p.in_train_box() {
                return p;
            }
        }
        unreachable!("shelf sampler: no valid instance after {MAX_REJECTIONS} draws")
    }

    /// Whether every box parameter lies inside the train box (the gap is derived, see
    /// [`ShelfParams::sample`]).
    pub fn in_train_box(&self) -> bool {
        TRAIN.width.contains(self.width)
            && DEPTH.contains(self.depth)
            && THICKNESS.contains(self.thickness)
            && self.levels == TRAIN.levels.0
            && FIRST_BOARD.contains(self.first_board)
            && self.lip == 0.0
    }

    /// Board top faces, lowest first.
    pub fn boards(&self) -> Vec<Board> {
        (0..self.levels)
            .map(|k| Board {
                center: Point3::new(0.0, 0.0, self.first_board + k as f64 * self.gap),
                half_width: 0.5 * self.width,
                half_depth: 0.5 * self.depth,
                normal: Vector3::z(),
            })
            .collect()
    }

    /// Height of the top of the sides (flush with the highest board).
    pub fn total_height(&self) -> f64 {
        self.first_board + (self.levels.max(1) - 1) as f64 * self.gap
    }

    /// Collision, render and semantic geometry (all cuboids; collision and render agree).
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let (w, d, t) = (self.width, self.depth, self.thickness);
        let top = self.total_height();
        let cuboid = |hx: f64, hy: f64, hz: f64, c: Vector3<f64>| {
            Part::at(
                Shape::Cuboid {
                    half_extents: Vector3::new(hx, hy, hz),
                },
                c,
            )
        };
        let mut parts = Vec::new();
        for s in [-1.0, 1.0] {
            parts.push(cuboid(
                0.5 * t,
                0.5 * d,
                0.5 * top,
                Vector3::new(s * 0.5 * (w + t), 0.0, 0.5 * top),
            ));
        }
        parts.push(cuboid(
            0.5 * w + t,
            0.5 * t,
            0.5 * top,
            Vector3::new(0.0, 0.5 * (d + t), 0.5 * top),
        ));
        let boards = self.boards();
        for b in &boards {
            parts.push(cuboid(
                0.5 * w,
                0.5 * d,
                0.5 * t,
                b.center.coords - Vector3::new(0.0, 0.0, 0.5 * t),
            ));
            if self.lip > 0.0 {
                parts.push(cuboid(
                    0.5 * w,
                    0.5 * LIP_THICKNESS,
                    0.5 * self.lip,
                    Vector3::new(
                        0.0,
                        -0.5 * d + 0.5 * LIP_THICKNESS,
                        b.center.z + 0.5 * self.lip,
                    ),
                ));
            }
        }
        let render = parts
            .iter()
            .map(|p| RenderPart {
                part: p.clone(),
                color,
            })
            .collect();
        ObjectGeometry {
            collision: parts,
            render,
            semantics: Semantics::Shelf { boards },
        }
    }
}
