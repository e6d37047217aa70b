//! Static interference tests (parry `intersection_test`) between a set of parts and the
//! scene: used by the scripted oracle to discard poses where the gripper or the held object
//! would sit inside something. This is a geometric pre-filter, not the physics evaluator. It
//! knows parts only, not scenes, so the world description (`spec`, which tests hangers with it)
//! stays below the built scene.

use crate::convert::{self, ConvertError};
use crate::geometry::Part;
use parry3d::bounding_volume::{Aabb, BoundingVolume};
use parry3d::math::Pose;
use parry3d::query;
use parry3d::shape::SharedShape;

/// One part of a [`StaticWorld`]: its object index, parry pose and shape, and world AABB.
fn entry(i: usize, p: &Part) -> Result<(usize, Pose, SharedShape, Aabb), ConvertError> {
    let (pose, shape) = convert::part(p)?;
    let aabb = shape.compute_aabb(&pose);
    Ok((i, pose, shape, aabb))
}

/// Collision parts of a scene in world coordinates, as parry shapes with their AABBs.
pub struct StaticWorld {
    shapes: Vec<(usize, Pose, SharedShape, Aabb)>,
}

impl StaticWorld {
    /// Parts (world frame), each reported by [`Self::first_hit`] as the object index it comes
    /// with ([`Scene::static_world`](crate::scene::Scene::static_world) builds one from a
    /// scene).
    ///
    /// # Errors
    /// [`ConvertError`] for a part parry cannot represent.
    pub fn from_indexed_parts(
        parts: impl IntoIterator<Item = (usize, Part)>,
    ) -> Result<Self, ConvertError> {
        let shapes = parts
            .into_iter()
            .map(|(i, p)| entry(i, &p))
            .collect::<Result<_, ConvertError>>()?;
        Ok(Self { shapes })
    }

    /// Loose parts (world frame), all reported as object 0 by [`Self::first_hit`].
    ///
    /// # Errors
    /// [`ConvertError`] for a part parry cannot represent.
    pub fn from_parts(parts: &[Part]) -> Result<Self, ConvertError> {
        let shapes = parts
            .iter()
            .map(|p| entry(0, p))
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
            let (_, pose, shape, aabb) = entry(0, p)?;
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
