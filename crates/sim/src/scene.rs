//! A built scene: every object of an [`EpisodeSpec`] with its geometry and world pose.
//!
//! This is what the cameras render and what the physics evaluator turns into rapier bodies:
//! per object, the body type, the collision parts (object frame), the render parts and the
//! semantic geometry.

use crate::collide::StaticWorld;
use crate::convert::ConvertError;
use crate::geometry::{Part, RenderPart};
use crate::objects::{ObjectGeometry, Semantics};
use crate::spec::{BodyKind, EpisodeSpec, ObjectKind, Role};
use nalgebra::Isometry3;

/// One object of a built scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// Name (unique in the scene).
    pub name: String,
    /// Role in the task.
    pub role: Role,
    /// Body type.
    pub body: BodyKind,
    /// Rendered but not colliding with the gripper and objects.
    pub visual_only: bool,
    /// Pose of the object frame in the world.
    pub pose: Isometry3<f64>,
    /// Geometry in the object frame.
    pub geometry: ObjectGeometry,
    /// Family (for checks that need the parameters).
    pub kind: ObjectKind,
}

impl SceneObject {
    /// Semantic geometry (object frame).
    pub fn semantics(&self) -> &Semantics {
        &self.geometry.semantics
    }
}

/// A scene: objects in spec order (the index of an object is its label in rendered clouds).
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Objects.
    pub objects: Vec<SceneObject>,
}

impl Scene {
    /// The collision parts of every object except `exclude` and the visual-only ones, in world
    /// coordinates, for the oracle's static interference tests.
    ///
    /// # Errors
    /// [`ConvertError`] for a part parry cannot represent.
    pub fn static_world(&self, exclude: &[usize]) -> Result<StaticWorld, ConvertError> {
        StaticWorld::from_indexed_parts(
            self.objects
                .iter()
                .enumerate()
                .filter(|(i, o)| !exclude.contains(i) && !o.visual_only)
                .flat_map(|(i, o)| {
                    o.geometry.collision.iter().map(move |p| {
                        (
                            i,
                            Part {
                                shape: p.shape.clone(),
                                pose: o.pose * p.pose,
                            },
                        )
                    })
                }),
        )
    }

    /// Builds the geometry of every object of `spec`.
    pub fn build(spec: &EpisodeSpec) -> Self {
        let objects = spec
            .objects
            .iter()
            .map(|o| SceneObject {
                name: o.name.clone(),
                role: o.role,
                body: o.body,
                visual_only: o.visual_only,
                pose: o.pose,
                geometry: o.geometry(),
                kind: o.kind.clone(),
            })
            .collect();
        Self { objects }
    }

    /// Index of the object called `name`.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.name == name)
    }

    /// Every render part in world coordinates with the index of its object, objects in order.
    /// Objects listed in `hidden` are skipped.
    pub fn world_render_parts(&self, hidden: &[usize]) -> Vec<(usize, RenderPart)> {
        let mut out = Vec::new();
        for (i, o) in self.objects.iter().enumerate() {
            if hidden.contains(&i) {
                continue;
            }
            for rp in &o.geometry.render {
                let mut rp = rp.clone();
                rp.part.pose = o.pose * rp.part.pose;
                out.push((i, rp));
            }
        }
        out
    }
}
