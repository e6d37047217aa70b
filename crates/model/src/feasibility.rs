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
    let sources: Vec<[f64; 3]> = scene
        .points()
        .iter()
        .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
        .collect();
    let mut targets = Vec::with_capacity(total);
    for pose in poses {
        targets.extend(grasp.points().iter().map(|p| {
            let w = pose * Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
            [w.x, w.y, w.z]
        }));
    }
    // One nearest neighbour per query point is enough to know that it collides.
    let edges = radius_bipartite(&sources, &targets, radius, Some(1))?;
    let mut counts = vec![0; poses.len()];
    for &d in &edges.dst {
        counts[d as usize / n] += 1;
    }
    Ok(counts)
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

    #[test]
    fn first_feasible_prefers_no_collision_then_rank() {
        assert_eq!(first_feasible(&[3, 1, 2], &[0, 0, 5, 4]), Some(1));
        assert_eq!(first_feasible(&[3, 2], &[0, 0, 5, 4]), Some(3));
        assert_eq!(first_feasible(&[2, 3], &[0, 0, 4, 4]), Some(2));
        assert_eq!(first_feasible(&[], &[0]), None);
    }
}
