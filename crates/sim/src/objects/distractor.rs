//! Distractors: the procedural "unseen" family of docs/BENCHMARK_DESIGN.md §3.2 (torus, cone, box, sphere,
//! random convex blob), 4–10 cm, random colours. Dynamic, or visual-only by scene flag.
//!
//! Frame: the object rests on its origin (lowest point at z = 0), centred in x and y.

use super::{Interval, ObjectGeometry, Semantics};
use crate::geometry::{Part, RenderPart, Shape, min_z, polyline_capsules, torus_mesh};
use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Overall size range (largest extent).
pub const SIZE: Interval = Interval::new(0.04, 0.10);

/// Distractor shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum DistractorShape {
    /// A torus lying flat.
    Torus {
        /// Centre-circle radius.
        major: f64,
        /// Tube radius.
        minor: f64,
    },
    /// An upright cone.
    Cone {
        /// Base radius.
        radius: f64,
        /// Height.
        height: f64,
    },
    /// A box.
    Box {
        /// Half extents.
        half_extents: [f64; 3],
    },
    /// A sphere.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// The convex hull of 8–20 random points.
    Blob {
        /// Hull points.
        points: Vec<[f64; 3]>,
    },
}

/// Distractor parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DistractorParams {
    /// Shape.
    pub shape: DistractorShape,
    /// Colour.
    pub color: [f32; 3],
    /// Mass.
    pub mass: f64,
}

impl DistractorParams {
    /// Samples a distractor (uniform over the five shapes, random colour).
    pub fn sample(rng: &mut impl Rng) -> Self {
        let s = SIZE.sample(rng);
        let shape = match rng.random_range(0..5) {
            0 => {
                let minor = rng.random_range(0.15..0.3) * 0.5 * s;
                DistractorShape::Torus {
                    major: 0.5 * s - minor,
                    minor,
                }
            }
            1 => DistractorShape::Cone {
                radius: rng.random_range(0.3..0.5) * s,
                height: s,
            },
            2 => DistractorShape::Box {
                half_extents: [
                    0.5 * s,
                    0.5 * s * rng.random_range(0.4..1.0),
                    0.5 * s * rng.random_range(0.4..1.0),
                ],
            },
            3 => DistractorShape::Sphere { radius: 0.5 * s },
            _ => {
                let n = rng.random_range(8..=20);
                let points = (0..n)
                    .map(|_| {
                        [
                            0.5 * s * rng.random_range(-1.0..1.0),
                            0.5 * s * rng.random_range(-1.0..1.0),
                            0.5 * s * rng.random_range(-1.0..1.0),
                        ]
                    })
                    .collect();
                DistractorShape::Blob { points }
            }
        };
        let color = [
            rng.random_range(0.1..1.0),
            rng.random_range(0.1..1.0),
            rng.random_range(0.1..1.0),
        ];
        Self {
            shape,
            color,
            mass: rng.random_range(0.1..0.3),
        }
    }

    /// Radius of the footprint circle (for spacing objects on the table).
    pub fn footprint_radius(&self) -> f64 {
        match &self.shape {
            DistractorShape::Torus { major, minor } => major + minor,
            DistractorShape::Cone { radius, .. } => *radius,
            DistractorShape::Box { half_extents: h } => (h[0] * h[0] + h[1] * h[1]).sqrt(),
            DistractorShape::Sphere { radius } => *radius,
            DistractorShape::Blob { points } => points
                .iter()
                .map(|p| (p[0] * p[0] + p[1] * p[1]).sqrt())
                .fold(0.0, f64::max),
        }
    }

    /// Collision, render and (empty) semantic geometry.
    pub fn geometry(&self) -> ObjectGeometry {
        let (collision, render): (Vec<Part>, Vec<Part>) = match &self.shape {
            DistractorShape::Torus { major, minor } => {
                let ring: Vec<Point3<f64>> = (0..=12)
                    .map(|i| {
                        let (s, c) = (TAU * i as f64 / 12.0).sin_cos();
                        Point3::new(major * c, major * s, 0.0)
                    })
                    .collect();
                (
                    polyline_capsules(&ring, *minor),
                    vec![Part::at_origin(torus_mesh(*major, *minor, 48, 16))],
                )
            }
            DistractorShape::Cone { radius, height } => {
                let mut pts: Vec<Point3<f64>> = (0..32)
                    .map(|i| {
                        let (s, c) = (TAU * i as f64 / 32.0).sin_cos();
                        Point3::new(radius * c, radius * s, 0.0)
                    })
                    .collect();
                pts.push(Point3::new(0.0, 0.0, *height));
                let p = Part::at_origin(Shape::ConvexHull { points: pts });
                (vec![p.clone()], vec![p])
            }
            DistractorShape::Box { half_extents: h } => {
                let p = Part::at_origin(Shape::Cuboid {
                    half_extents: Vector3::new(h[0], h[1], h[2]),
                });
                (vec![p.clone()], vec![p])
            }
            DistractorShape::Sphere { radius } => {
                let p = Part::at_origin(Shape::Ball { radius: *radius });
                (vec![p.clone()], vec![p])
            }
            DistractorShape::Blob { points } => {
                let p = Part::at_origin(Shape::ConvexHull {
                    points: points
                        .iter()
                        .map(|q| Point3::new(q[0], q[1], q[2]))
                        .collect(),
                });
                (vec![p.clone()], vec![p])
            }
        };
        // Rest the object on its origin.
        let lift = -min_z(&collision, &Isometry3::identity());
        let shift = |mut p: Part| {
            p.pose = Translation3::new(0.0, 0.0, lift) * p.pose;
            p
        };
        ObjectGeometry {
            collision: collision.into_iter().map(shift).collect(),
            render: render
                .into_iter()
                .map(|p| RenderPart {
                    part: shift(p),
                    color: self.color,
                })
                .collect(),
            semantics: Semantics::None,
        }
    }
}
