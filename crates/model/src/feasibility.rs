//! Observation-only feasibility of sampled end-effector poses: the point-cloud collision check
//! of the EDF authors' real-robot pipeline (docs/METHOD.md §6).
//!
//! A sampled pose `T` places the grasp cloud (TCP frame: the gripper and whatever it holds) at
//! `T · grasp`. The pose *collides* where transformed grasp points come within `radius` of a
//! scene point. The pipeline tries the ranked samples in order and executes the first one with
//! no collision. Nothing here reads the simulator: the two clouds are the policy's own
//! observation.
//!
//! ```
//! use edf_data::PointCloud;
//! use edf_model::feasibility::observed_collisions;
//! use nalgebra::{Isometry3, Point3, Vector3};
//!
//! let cloud = |pts: &[[f32; 3]]| {
//!     let points: Vec<Point3<f32>> = pts.iter().map(|p| Point3::from(*p)).collect();
//!     let colors = vec![[0.5f32; 3]; points.len()];
//!     PointCloud::try_new(points, colors, None)
//! };
//! let scene = cloud(&[[0.0, 0.0, 0.0]])?;
//! let grasp = cloud(&[[0.0, 0.0, 0.0], [0.0, 0.0, 0.1]])?;
//! let at = |z: f64| Isometry3::translation(0.0, 0.0, z);
//! // At the origin one grasp point touches the scene point; 5 cm up, none does.
//! let hits = observed_collisions(&scene, &grasp, &[at(0.0), at(0.05)], 0.003)?;
//! assert_eq!(hits, vec![1, 0]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use edf_data::PointCloud;
use edf_equivariant::pointcloud::{PointCloudError, radius_bipartite};
use nalgebra::{Isometry3, Point3};

/// The largest total number of transformed grasp points one call may query (poses × grasp
/// points), so that the edge list stays bounded.
pub const MAX_QUERY_POINTS: usize = 1 << 26;

/// For each pose, the number of grasp points (TCP frame) that come within `radius` (metres) of
/// some scene point (world frame) once the grasp cloud is moved to the pose.
///
/// # Errors
/// A radius that is not positive and finite, or more than [`MAX_QUERY_POINTS`] transformed
/// points.
pub fn observed_collisions(
    scene: &PointCloud,
    grasp: &PointCloud,
    poses: &[Isometry3<f64>],
    radius: f64,
) -> Result<Vec<usize>, PointCloudError> {
    if !(radius.is_finite() && radius > 0.0) {
        return Err(PointCloudError::InvalidLength {
            argument: "radius",
            value: radius,
        });
    }
    let n = grasp.len();
    if poses.is_empty() || n == 0 || scene.is_empty() {
        return Ok(vec![0; poses.len()]);
    }
    let total = n
        .checked_mul(poses.len())
        .filter(|t| *t <= MAX_QUERY_POINTS);
    let Some(total) = total else {
        return Err(PointCloudError::InvalidLength {
            argument: "poses × grasp points",
            value: n as f64 * poses.len() as f64,
        });
    };
    let mut targets = Vec::with_capacity(total);
    for pose in poses {
        targets.extend(moved(grasp, pose));
    }
    let sources = near(scene, &targets, radius);
    // One nearest neighbour per query point is enough to know that it collides.
    let edges = radius_bipartite(&sources, &targets, radius, Some(1))?;
    let mut counts = vec![0; poses.len()];
    for &d in &edges.dst {
        counts[d as usize / n] += 1;
    }
    Ok(counts)
}

/// Moves `pose` by pure translation out of the observed scene: while grasp points come within
/// `radius` of scene points, step `step` metres along the summed repulsion
/// `Σ (y − x)/|y − x| · (radius − |y − x|)` of each such grasp point `y` from its nearest scene
/// point `x`, for at most `max_shift` metres from `pose` and `max_shift / step` steps. Returns
/// the moved pose and its distance from `pose` (metres).
///
/// # Errors
/// As [`observed_collisions`], for `radius`.
pub fn push_out(
    scene: &PointCloud,
    grasp: &PointCloud,
    pose: &Isometry3<f64>,
    radius: f64,
    step: f64,
    max_shift: f64,
) -> Result<(Isometry3<f64>, f64), PointCloudError> {
    let mut pose = *pose;
    let world: Vec<[f64; 3]> = moved(grasp, &pose);
    let sources = near(scene, &world, max_shift + radius);
    let mut shift = nalgebra::Vector3::zeros();
    // Each step moves `step`: at most `max_shift / step` of them, even when they oscillate.
    let max_steps = (max_shift / step).floor() as usize;
    for _ in 0..max_steps {
        let targets = moved(grasp, &pose);
        let edges = radius_bipartite(&sources, &targets, radius, Some(1))?;
        if edges.dst.is_empty() {
            break;
        }
        let mut f = nalgebra::Vector3::zeros();
        for (&s, &d) in edges.src.iter().zip(&edges.dst) {
            let v = nalgebra::Vector3::from(targets[d as usize])
                - nalgebra::Vector3::from(sources[s as usize]);
            let n = v.norm();
            if n > 1e-9 {
                f += v / n * (radius - n);
            }
        }
        let Some(dir) = f.try_normalize(1e-12) else {
            break;
        };
        let next = shift + dir * step;
        if next.norm() > max_shift {
            break;
        }
        shift = next;
        pose.translation.vector += dir * step;
    }
    Ok((pose, shift.norm()))
}

/// The grasp points at `pose` (world frame).
fn moved(grasp: &PointCloud, pose: &Isometry3<f64>) -> Vec<[f64; 3]> {
    grasp
        .points()
        .iter()
        .map(|p| {
            let w = pose * Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
            [w.x, w.y, w.z]
        })
        .collect()
}

/// The scene points within `margin` of the bounding box of `points`: the only ones a query
/// of radius at most `margin` around `points` can reach.
fn near(scene: &PointCloud, points: &[[f64; 3]], margin: f64) -> Vec<[f64; 3]> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] - margin);
            hi[k] = hi[k].max(p[k] + margin);
        }
    }
    scene
        .points()
        .iter()
        .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
        .filter(|p| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]))
        .collect()
}

/// The index to execute among `order` (sample indices, best first, e.g. the critic's kept
/// samples by ascending energy): the first whose collision count is zero, else the one with the
/// fewest collisions (the earlier on ties). `None` when `order` is empty.
///
/// # Panics
/// If an index of `order` is out of range of `collisions`.
pub fn first_feasible(order: &[usize], collisions: &[usize]) -> Option<usize> {
    order
        .iter()
        .copied()
        .enumerate()
        .min_by_key(|&(rank, i)| (collisions[i], rank))
        .map(|(_, i)| i)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(points: Vec<Point3<f32>>) -> PointCloud {
        let colors = vec![[0.5; 3]; points.len()];
        PointCloud::try_new(points, colors, None).unwrap()
    }

    /// A 2 cm square of the floor z = 0 at 1 mm spacing.
    fn floor() -> PointCloud {
        let mut pts = Vec::new();
        for i in -10..=10 {
            for j in -10..=10 {
                pts.push(Point3::new(i as f32 * 1e-3, j as f32 * 1e-3, 0.0));
            }
        }
        cloud(pts)
    }

    #[test]
    fn push_out_lifts_a_cloud_off_the_floor_and_stops_when_clear() {
        let grasp = cloud(vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.001, 0.0, 0.0),
        ]);
        // 1 mm above the floor: pushed straight up until 3 mm clear, in 0.5 mm steps.
        let start = Isometry3::translation(0.0, 0.0, 0.001);
        let (moved, shift) = push_out(&floor(), &grasp, &start, 3e-3, 0.5e-3, 0.02).unwrap();
        let z = moved.translation.vector.z;
        assert!((3e-3..=3.5e-3 + 1e-12).contains(&z), "z {z}");
        assert!(moved.translation.vector.xy().norm() < 1e-9, "{moved}");
        assert!((shift - (z - 0.001)).abs() < 1e-12);
        assert_eq!(
            observed_collisions(&floor(), &grasp, &[moved], 3e-3).unwrap(),
            vec![0]
        );
        // Already clear: untouched.
        let clear = Isometry3::translation(0.0, 0.0, 0.01);
        let (same, shift) = push_out(&floor(), &grasp, &clear, 3e-3, 0.5e-3, 0.02).unwrap();
        assert_eq!((same, shift), (clear, 0.0));
        // The cap holds: at most 1 mm.
        let (_, shift) = push_out(&floor(), &grasp, &start, 3e-3, 0.5e-3, 1e-3).unwrap();
        assert!(shift <= 1e-3 + 1e-12, "{shift}");
    }

    #[test]
    fn collisions_count_points_not_pairs_and_reject_bad_radii() {
        // Both grasp points touch many floor points; each counts once.
        let grasp = cloud(vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.001, 0.0, 0.0),
        ]);
        let at = Isometry3::translation(0.0, 0.0, 0.0005);
        assert_eq!(
            observed_collisions(&floor(), &grasp, &[at], 3e-3).unwrap(),
            vec![2]
        );
        for r in [0.0, -1.0, f64::NAN] {
            assert!(observed_collisions(&floor(), &grasp, &[at], r).is_err());
        }
    }

    #[test]
    fn first_feasible_prefers_no_collision_then_rank() {
        assert_eq!(first_feasible(&[3, 1, 2], &[0, 0, 5, 4]), Some(1));
        assert_eq!(first_feasible(&[3, 2], &[0, 0, 5, 4]), Some(3));
        assert_eq!(first_feasible(&[2, 3], &[0, 0, 4, 4]), Some(2));
        assert_eq!(first_feasible(&[], &[0]), None);
    }
}
