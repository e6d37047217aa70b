//! Static interference tests (parry `intersection_test`) between a set of parts and the
//! scene: used by the scripted oracle to discard poses where the gripper or the held object
//! would sit inside something. This is a geometric pre-filter, not the physics evaluator.

use crate::convert::{self, ConvertError};
use crate::geometry::Part;
use crate::scene::Scene;
use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::Pose;
use parry3d::query;
use parry3d::shape::SharedShape;

/// Collision parts of a scene in world coordinates, as parry shapes with their AABBs.
pub struct StaticWorld {
    shapes: Vec<(usize, Pose, SharedShape, Aabb)>,
}

impl StaticWorld {
    /// Collision parts of every object except `exclude` and visual-only ones.
    ///
    /// # Errors
    /// [`ConvertError`] for a part parry cannot represent.
    pub fn new(scene: &Scene, exclude: &[usize]) -> Result<Self, ConvertError> {
        let mut shapes = Vec::new();
        for (i, o) in scene.objects.iter().enumerate() {
            if exclude.contains(&i) || o.visual_only {
                continue;
            }
            for p in &o.geometry.collision {
                let world = Part {
                    shape: p.shape.clone(),
                    pose: o.pose * p.pose,
                };
                let (pose, shape) = convert::part(&world)?;
                let aabb = shape.compute_aabb(&pose);
                shapes.push((i, pose, shape, aabb));
            }
        }
        Ok(Self { shapes })
    }

    /// Loose parts (world frame), all reported as object 0 by [`Self::first_hit`].
    ///
    /// # Errors
    /// [`ConvertError`] for a part parry cannot represent.
    pub fn from_parts(parts: &[Part]) -> Result<Self, ConvertError> {
        let shapes = parts
            .iter()
            .map(|p| {
                let (pose, shape) = convert::part(p)?;
                let aabb = shape.compute_aabb(&pose);
                Ok((0, pose, shape, aabb))
            })
            .collect::<Result<_, ConvertError>>()?;
        Ok(Self { shapes })
    }

    /// The index of the first object that intersects any of `parts` (world frame), if any.
    /// Unsupported shape pairs count as no intersection.
    ///
    /// # Errors
    /// [`ConvertError`] for a part parry cannot represent.
    pub fn first_hit(&self, parts: &[Part]) -> Result<Option<usize>, ConvertError> {
        for p in parts {
            let (pose, shape) = convert::part(p)?;
            let aabb = shape.compute_aabb(&pose);
            for (obj, opose, oshape, oaabb) in &self.shapes {
                if !aabb.intersects(oaabb) {
                    continue;
                }
                if query::intersection_test(&pose, shape.as_ref(), opose, oshape.as_ref())
                    .is_ok_and(|r| r.intersecting)
                {
                    return Ok(Some(*obj));
                }
            }
        }
        Ok(None)
    }
}
