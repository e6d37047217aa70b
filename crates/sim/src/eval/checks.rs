//! Task relations of the place test (docs/BENCHMARK_DESIGN.md §3.6, step 6), from the semantic geometry.

use super::outcome::PlaceFailure;
use super::world::{EvalParams, Owner, SimWorld};
use crate::objects::Semantics;
use crate::scene::Scene;
use nalgebra::{Point3, Vector3};

/// The task relation between object `obj` and its target, given what the object touches.
pub(crate) fn relation(
    sim: &SimWorld,
    scene: &Scene,
    obj: usize,
    target: usize,
    touches: &[Owner],
    p: &EvalParams,
) -> Option<PlaceFailure> {
    let o = &scene.objects[obj];
    let t = &scene.objects[target];
    let pose = sim.object_pose(obj).expect("object");
    let touching_target: Vec<usize> = touches
        .iter()
        .filter_map(|ow| match ow {
            Owner::Object { index, part } if *index == target => Some(*part),
            _ => None,
        })
        .collect();
    match (o.semantics(), t.semantics()) {
        (Semantics::Mug { handle_loop, .. }, Semantics::Hanger { pegs }) => {
            // Peg colliders follow the base and the post (objects/hanger.rs).
            let on_peg = touching_target.iter().any(|&k| k >= 2);
            if !on_peg {
                return Some(PlaceFailure::NotByHandle);
            }
            let to_mug = pose.inverse() * t.pose;
            let pierced = pegs.iter().any(|s| {
                let (a, b) = (to_mug * s.a, to_mug * s.b);
                segment_pierces_loop(&a, &b, handle_loop)
            });
            if pierced {
                None
            } else {
                Some(PlaceFailure::NotByHandle)
            }
        }
        (
            Semantics::Bowl { .. },
            Semantics::Dish {
                center,
                normal,
                radius,
                ..
            },
        ) => {
            if touching_target.is_empty() {
                return Some(PlaceFailure::NotOnTarget);
            }
            let axis = pose.rotation * Vector3::z();
            let n = t.pose.rotation * normal;
            if axis.dot(&n) < p.max_tilt.cos() || axis.z <= 0.0 {
                return Some(PlaceFailure::Orientation);
            }
            let c = t.pose * center;
            let d = pose.translation.vector - c.coords;
            let horiz = d - n * d.dot(&n);
            if horiz.norm() > 0.5 * radius {
                return Some(PlaceFailure::OffCenter);
            }
            let (vertical, other) = sim.impulse_split(obj, target);
            let total = vertical + other;
            if total > 0.0 && vertical < 0.8 * total {
                return Some(PlaceFailure::Leaning);
            }
            None
        }
        (Semantics::Bottle { .. }, Semantics::Shelf { boards }) => {
            if touching_target.is_empty() {
                return Some(PlaceFailure::NotOnTarget);
            }
            let axis = pose.rotation * Vector3::z();
            if axis.z < p.max_tilt.cos() {
                return Some(PlaceFailure::Tilt);
            }
            // Base centre in the shelf frame; the board it stands on is the highest one whose
            // top is within 1 cm below the base.
            let base = t.pose.inverse() * Point3::from(pose.translation.vector);
            let on = boards.iter().enumerate().find(|(_, b)| {
                let dz = base.z - b.center.z;
                (-0.005..0.01).contains(&dz)
                    && (base.x - b.center.x).abs() <= b.half_width - 0.01
                    && (base.y - b.center.y).abs() <= b.half_depth - 0.01
            });
            let Some((k, _)) = on else {
                return Some(PlaceFailure::OffBoard);
            };
            // Shelf colliders: two sides, the back, then each board (and its lip).
            let per_board = match &t.kind {
                crate::spec::ObjectKind::Shelf(s) if s.lip > 0.0 => 2,
                _ => 1,
            };
            let other_board = touching_target
                .iter()
                .any(|&part| part >= 3 && (part - 3) / per_board != k);
            if other_board {
                return Some(PlaceFailure::WrongLevel);
            }
            None
        }
        _ => Some(PlaceFailure::NotOnTarget),
    }
}

/// Whether the segment `a`–`b` (mug frame) crosses the handle plane `y = 0` inside the
/// handle-loop polygon (its `x`–`z` points, closed by the chord along the body wall).
pub(crate) fn segment_pierces_loop(a: &Point3<f64>, b: &Point3<f64>, lp: &[Point3<f64>]) -> bool {
    let (ya, yb) = (a.y, b.y);
    if ya == yb || ya.signum() == yb.signum() && ya != 0.0 && yb != 0.0 {
        return false;
    }
    let s = ya / (ya - yb);
    let x = a.x + s * (b.x - a.x);
    let z = a.z + s * (b.z - a.z);
    point_in_polygon(x, z, lp)
}

/// Even-odd point-in-polygon test in the `x`–`z` plane (the polygon is closed implicitly).
pub(crate) fn point_in_polygon(x: f64, z: f64, poly: &[Point3<f64>]) -> bool {
    let n = poly.len();
    if n < 3 {
        return false;
    }
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let (xi, zi) = (poly[i].x, poly[i].z);
        let (xj, zj) = (poly[j].x, poly[j].z);
        if (zi > z) != (zj > z) && x < (xj - xi) * (z - zi) / (zj - zi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loop_piercing() {
        let sq = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 1.0),
            Point3::new(0.0, 0.0, 1.0),
        ];
        assert!(segment_pierces_loop(
            &Point3::new(0.5, -1.0, 0.5),
            &Point3::new(0.5, 1.0, 0.5),
            &sq
        ));
        assert!(!segment_pierces_loop(
            &Point3::new(1.5, -1.0, 0.5),
            &Point3::new(1.5, 1.0, 0.5),
            &sq
        ));
        assert!(!segment_pierces_loop(
            &Point3::new(0.5, 0.5, 0.5),
            &Point3::new(0.5, 1.0, 0.5),
            &sq
        ));
    }
}
