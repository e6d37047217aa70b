//! Exact signed distances to an object's collision geometry, through parry's point
//! projection: the training targets of SDF-supervised baselines (`edf-se3dif`).
//!
//! Each collision [`Part`] is a convex solid (ball, box, capsule, cylinder, convex hull), whose
//! signed distance parry computes exactly: the distance to the projection onto its boundary,
//! negative inside. An object is the union of its parts; its signed distance is the minimum
//! over the parts, which is exact outside the object and at its surface, and inside it gives
//! minus the depth below the surface of the part the point is deepest in (the usual union of
//! distance fields; the inside of a union's true distance can only be larger in magnitude).
//! Distances are metres, positive outside.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::shape::SharedShape;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use thiserror::Error;

use crate::convert::{self, ConvertError};
use crate::geometry::{Part, Shape};
use crate::scene::SceneObject;

/// Why no distance field could be built.
#[derive(Debug, Error)]
pub enum SdfError {
    /// A part is not a solid (a triangle mesh or a half-space has no inside).
    #[error("part {index} is a {kind}, which has no inside; expected convex solids")]
    NotSolid {
        /// The part's index.
        index: usize,
        /// Its kind.
        kind: &'static str,
    },
    /// A part parry cannot represent.
    #[error("part {index}: {source}")]
    Convert {
        /// The part's index.
        index: usize,
        /// Parry's objection.
        source: ConvertError,
    },
    /// No part at all.
    #[error("an object without collision parts has no distance field")]
    Empty,
}

/// The signed distance field of a union of convex parts placed in the world.
#[derive(Clone)]
pub struct ObjectSdf {
    parts: Vec<(parry3d::math::Pose, SharedShape)>,
    lo: Point3<f64>,
    hi: Point3<f64>,
}

impl std::fmt::Debug for ObjectSdf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObjectSdf")
            .field("parts", &self.parts.len())
            .field("lo", &self.lo)
            .field("hi", &self.hi)
            .finish()
    }
}

impl ObjectSdf {
    /// The field of `parts` (in the object frame) with the object at `pose` (world frame).
    ///
    /// # Errors
    /// [`SdfError`] for a mesh or half-space part, a degenerate hull, or no part.
    pub fn new(parts: &[Part], pose: &Isometry3<f64>) -> Result<Self, SdfError> {
        if parts.is_empty() {
            return Err(SdfError::Empty);
        }
        let mut lo = Point3::from([f64::INFINITY; 3]);
        let mut hi = Point3::from([f64::NEG_INFINITY; 3]);
        let mut out = Vec::with_capacity(parts.len());
        for (index, p) in parts.iter().enumerate() {
            let kind = match p.shape {
                Shape::TriMesh { .. } => Some("triangle mesh"),
                Shape::HalfSpace { .. } => Some("half-space"),
                _ => None,
            };
            if let Some(kind) = kind {
                return Err(SdfError::NotSolid { index, kind });
            }
            let placed = Part {
                shape: p.shape.clone(),
                pose: pose * p.pose,
            };
            let (b_lo, b_hi) = placed.bounds().ok_or(SdfError::NotSolid {
                index,
                kind: "half-space",
            })?;
            for i in 0..3 {
                lo[i] = lo[i].min(b_lo[i]);
                hi[i] = hi[i].max(b_hi[i]);
            }
            out.push(convert::part(&placed).map_err(|source| SdfError::Convert { index, source })?);
        }
        Ok(Self { parts: out, lo, hi })
    }

    /// The field of a scene object's collision geometry at its pose.
    ///
    /// # Errors
    /// As [`ObjectSdf::new`].
    pub fn of_object(object: &SceneObject) -> Result<Self, SdfError> {
        Self::new(&object.geometry.collision, &object.pose)
    }

    /// The field of a scene object's collision geometry with the object at `pose`.
    ///
    /// # Errors
    /// As [`ObjectSdf::new`].
    pub fn of_object_at(object: &SceneObject, pose: &Isometry3<f64>) -> Result<Self, SdfError> {
        Self::new(&object.geometry.collision, pose)
    }

    /// Axis-aligned bounds (world frame) containing the object.
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        (self.lo, self.hi)
    }

    /// The signed distance (m) at `p` and the nearest point of the surface of the part that
    /// attains it.
    pub fn distance_and_closest(&self, p: &Point3<f64>) -> (f64, Point3<f64>) {
        let q = convert::point(p);
        let mut best = (f64::INFINITY, *p);
        for (pose, shape) in &self.parts {
            let proj = shape.project_point(pose, q, false);
            let c = convert::from_point(proj.point);
            let d = (p - c).norm();
            let s = if proj.is_inside { -d } else { d };
            if s < best.0 {
                best = (s, c);
            }
        }
        best
    }

    /// The signed distance (m) at `p`, positive outside.
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        self.distance_and_closest(p).0
    }

    /// `n` sample points and their signed distances: the first half uniform in the object's
    /// bounds grown by `margin` (m), the second near the surface (a uniform point of that box
    /// projected onto the surface, plus isotropic Gaussian noise of `surface_std` metres).
    pub fn sample(
        &self,
        n: usize,
        margin: f64,
        surface_std: f64,
        rng: &mut impl Rng,
    ) -> Vec<(Point3<f64>, f64)> {
        let uniform = |rng: &mut dyn rand::RngCore| -> Point3<f64> {
            Point3::from(Vector3::from_fn(|i, _| {
                let (a, b) = (self.lo[i] - margin, self.hi[i] + margin);
                a + (b - a) * rng.random::<f64>()
            }))
        };
        (0..n)
            .map(|k| {
                let p = if k < n / 2 {
                    uniform(rng)
                } else {
                    let (_, c) = self.distance_and_closest(&uniform(rng));
                    let noise: Vector3<f64> =
                        Vector3::from_fn(|_, _| StandardNormal.sample(rng)) * surface_std;
                    c + noise
                };
                (p, self.signed_distance(&p))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn distances_of_a_placed_ball_and_box_union_are_exact() {
        let parts = vec![
            Part::at(Shape::Ball { radius: 0.05 }, Vector3::new(0.0, 0.0, 0.1)),
            Part::at_origin(Shape::Cuboid {
                half_extents: Vector3::new(0.1, 0.02, 0.03),
            }),
        ];
        let pose = Isometry3::translation(1.0, 2.0, 0.0);
        let f = ObjectSdf::new(&parts, &pose).unwrap();
        let at = |x: f64, y: f64, z: f64| f.signed_distance(&Point3::new(1.0 + x, 2.0 + y, z));
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        // Above the ball, inside the ball, beside the box, inside the box, off a box corner.
        assert!(close(at(0.0, 0.0, 0.2), 0.05), "{}", at(0.0, 0.0, 0.2));
        assert!(close(at(0.0, 0.01, 0.12), -(0.05 - 0.0005f64.sqrt())));
        assert!(close(at(0.15, 0.0, 0.0), 0.05));
        assert!(close(at(0.09, 0.0, 0.0), -0.01));
        let corner = at(0.13, 0.06, -0.03);
        assert!(
            close(corner, (0.03f64.powi(2) + 0.04f64.powi(2)).sqrt()),
            "{corner}"
        );
        let (lo, hi) = f.bounds();
        assert!(lo.x <= 0.9 + 1e-9 && hi.x >= 1.1 - 1e-9 && hi.z >= 0.15 - 1e-9);
        let samples = f.sample(200, 0.03, 0.005, &mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(samples.len(), 200);
        // The near-surface half is within a few noise widths of the surface.
        assert!(samples[100..].iter().all(|(_, d)| d.abs() < 0.05));
        assert!(samples.iter().any(|(_, d)| *d < 0.0) && samples.iter().any(|(_, d)| *d > 0.0));
        for (p, d) in &samples {
            assert_eq!(*d, f.signed_distance(p));
        }
    }

    #[test]
    fn meshes_and_empty_objects_are_refused() {
        let mesh = crate::geometry::cylinder_mesh(0.05, 0.0, 0.1, 8);
        let e = ObjectSdf::new(&[Part::at_origin(mesh)], &Isometry3::identity()).unwrap_err();
        assert!(e.to_string().contains("triangle mesh"), "{e}");
        assert!(matches!(
            ObjectSdf::new(&[], &Isometry3::identity()),
            Err(SdfError::Empty)
        ));
    }
}
