//! Distances from capsules to an observed scene point cloud.
//!
//! The cloud is hashed into a uniform grid of cubic cells; a query visits the cells within the
//! query radius of the segment's bounding box and returns the closest point. The derivative of
//! a capsule's clearance (distance minus radius) with respect to a rigid motion of the capsule
//! is the motion of its witness point along the unit normal (the envelope theorem), which is how
//! [`crate::trajectory`] differentiates the collision cost.

use std::collections::HashMap;

use nalgebra::Vector3;

use crate::error::{Result, arg};

/// A scene point cloud indexed for closest-point queries.
#[derive(Debug, Clone)]
pub struct PointGrid {
    cell: f64,
    cells: HashMap<[i32; 3], Vec<u32>>,
    points: Vec<Vector3<f64>>,
}

/// The closest scene point to a segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    /// Distance from the segment (m).
    pub distance: f64,
    /// The witness point on the segment.
    pub on_segment: Vector3<f64>,
    /// The scene point.
    pub point: Vector3<f64>,
}

/// The closest point of the segment `a`–`b` to `p`.
pub fn closest_on_segment(a: &Vector3<f64>, b: &Vector3<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    let d = b - a;
    let l2 = d.norm_squared();
    if l2 <= 0.0 {
        return *a;
    }
    let t = ((p - a).dot(&d) / l2).clamp(0.0, 1.0);
    a + d * t
}

impl PointGrid {
    /// Indexes `points` (metres) in cells of `cell` metres.
    pub fn new(points: &[[f64; 3]], cell: f64) -> Result<Self> {
        if !(cell.is_finite() && cell > 0.0) {
            return Err(arg(
                "cell",
                format!("must be a positive cell size in metres, got {cell}"),
            ));
        }
        if points.len() > u32::MAX as usize {
            return Err(arg("points", "more than 2^32 points"));
        }
        let mut cells: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
        let mut pts = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            if p.iter().any(|v| !v.is_finite()) {
                return Err(arg("points", format!("point {i} is not finite: {p:?}")));
            }
            let v = Vector3::new(p[0], p[1], p[2]);
            cells.entry(Self::key(cell, &v)).or_default().push(i as u32);
            pts.push(v);
        }
        Ok(Self {
            cell,
            cells,
            points: pts,
        })
    }

    fn key(cell: f64, v: &Vector3<f64>) -> [i32; 3] {
        [
            (v.x / cell).floor() as i32,
            (v.y / cell).floor() as i32,
            (v.z / cell).floor() as i32,
        ]
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud is empty.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The closest point within `radius` of the segment `a`–`b`, if any. Ties go to the lower
    /// point index, so the answer is deterministic.
    pub fn closest_to_segment(
        &self,
        a: &Vector3<f64>,
        b: &Vector3<f64>,
        radius: f64,
    ) -> Option<Closest> {
        let lo = a.inf(b).add_scalar(-radius);
        let hi = a.sup(b).add_scalar(radius);
        let (klo, khi) = (Self::key(self.cell, &lo), Self::key(self.cell, &hi));
        let mut best: Option<(f64, u32, Vector3<f64>)> = None;
        for x in klo[0]..=khi[0] {
            for y in klo[1]..=khi[1] {
                for z in klo[2]..=khi[2] {
                    let Some(ids) = self.cells.get(&[x, y, z]) else {
                        continue;
                    };
                    for &i in ids {
                        let p = &self.points[i as usize];
                        let c = closest_on_segment(a, b, p);
                        let d = (p - c).norm();
                        if d > radius {
                            continue;
                        }
                        let better = match best {
                            None => true,
                            Some((bd, bi, _)) => d < bd || (d == bd && i < bi),
                        };
                        if better {
                            best = Some((d, i, c));
                        }
                    }
                }
            }
        }
        best.map(|(distance, i, on_segment)| Closest {
            distance,
            on_segment,
            point: self.points[i as usize],
        })
    }
}
