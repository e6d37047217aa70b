//! The bodies of a scene and the gripper's links as Foxglove scene entities, so that replays
//! and episode logs show the mug, the hanger and the gripper instead of bare `/tf` axes.
//!
//! One [`Entity`] per body, in the body's own frame: its `frame_id` is the body's `/tf` child
//! frame (the object's name, or [`GRIPPER_FRAMES`]), so the 3D panel moves it with `/tf`
//! (entities are written frame-locked by [`edf_data::foxglove::json::scene_update`]). Two
//! layers, each on its own topic:
//!
//! * [`Layer::Visual`] ([`SCENE_TOPIC`]): the render parts, in their render colours — what the
//!   cameras see.
//! * [`Layer::Collision`] ([`COLLISION_TOPIC`]): the collision parts, translucent orange — what
//!   the physics sees (convex staves for a mug's wall, capsules for its handle).
//!
//! Shapes map exactly onto Foxglove primitives: boxes onto cubes, balls onto spheres, z-axis
//! cylinders onto cylinders, capsules onto a cylinder and two end spheres (a sphere equal to
//! one the entity already has, where capsules of a polyline meet, is written once), triangle
//! meshes onto indexed triangle lists, convex hulls onto the triangles of their hull (parry's,
//! vertices in `f32`). Half-spaces (the floor) are not drawn, so a body made only of one has
//! no entity.

use crate::convert::{ConvertError, hull_mesh};
use crate::geometry::{Part, Shape, z_to};
use crate::gripper::Gripper;
use crate::scene::{Scene, SceneObject};
use crate::spec::BodyKind;
use edf_data::foxglove::scene::{Color, Entity, Primitive};
use nalgebra::{Isometry3, Point3, Translation3, Vector3};

/// Topic of the visual layer (`foxglove.SceneUpdate`).
pub const SCENE_TOPIC: &str = "/scene";
/// Topic of the collision layer (`foxglove.SceneUpdate`).
pub const COLLISION_TOPIC: &str = "/scene/collision";
/// The `/tf` child frames of the gripper's links, in the order of
/// [`crate::eval::Frame::gripper`]: palm, left finger, right finger.
pub const GRIPPER_FRAMES: [&str; 3] = ["palm", "left_finger", "right_finger"];
/// Colour of the collision layer (RGB; drawn with [`COLLISION_ALPHA`]).
pub const COLLISION_RGB: [f32; 3] = [1.0, 0.55, 0.1];
/// Opacity of the collision layer.
pub const COLLISION_ALPHA: f64 = 0.4;

/// Which geometry of a body an entity draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layer {
    /// Render parts in their colours.
    Visual,
    /// Collision parts, translucent.
    Collision,
}

impl Layer {
    /// Both layers.
    pub const ALL: [Layer; 2] = [Layer::Visual, Layer::Collision];

    /// The topic the layer is written on.
    pub fn topic(self) -> &'static str {
        match self {
            Layer::Visual => SCENE_TOPIC,
            Layer::Collision => COLLISION_TOPIC,
        }
    }
}

/// The Foxglove primitives of one part (in the part's parent frame), all in `color`.
///
/// # Errors
/// [`ConvertError::DegenerateHull`] for a convex hull of fewer than 4 or coplanar points.
pub fn part_primitives(part: &Part, color: Color) -> Result<Vec<(Primitive, Color)>, ConvertError> {
    let at = part.pose;
    let p = match &part.shape {
        Shape::Ball { radius } => vec![Primitive::Sphere {
            pose: at,
            size: Vector3::repeat(2.0 * radius),
        }],
        Shape::Cuboid { half_extents } => vec![Primitive::Cube {
            pose: at,
            size: 2.0 * half_extents,
        }],
        Shape::Cylinder {
            half_height,
            radius,
        } => vec![Primitive::Cylinder {
            pose: at,
            size: Vector3::new(2.0 * radius, 2.0 * radius, 2.0 * half_height),
        }],
        Shape::Capsule { a, b, radius } => {
            let ball = |c: &Point3<f64>| Primitive::Sphere {
                pose: at * Translation3::from(c.coords),
                size: Vector3::repeat(2.0 * radius),
            };
            let axis = b - a;
            let mut v = vec![ball(a)];
            if axis.norm() > 0.0 {
                let mid = nalgebra::center(a, b);
                v.push(Primitive::Cylinder {
                    pose: at
                        * Isometry3::from_parts(
                            Translation3::from(mid.coords),
                            z_to(&axis.normalize()),
                        ),
                    size: Vector3::new(2.0 * radius, 2.0 * radius, axis.norm()),
                });
                v.push(ball(b));
            }
            v
        }
        Shape::TriMesh {
            vertices,
            triangles,
        } => vec![Primitive::Triangles {
            pose: at,
            points: vertices.clone(),
            indices: triangles.iter().flatten().copied().collect(),
        }],
        Shape::ConvexHull { points } => {
            let (points, triangles) = hull_mesh(points)?;
            vec![Primitive::Triangles {
                pose: at,
                points,
                indices: triangles.into_iter().flatten().collect(),
            }]
        }
        Shape::HalfSpace { .. } => Vec::new(),
    };
    Ok(p.into_iter().map(|p| (p, color)).collect())
}

fn collision_color() -> Color {
    Color::rgba(COLLISION_RGB, COLLISION_ALPHA)
}

fn entity(
    id: &str,
    parts: impl IntoIterator<Item = (Part, Color)>,
    metadata: Vec<(String, String)>,
) -> Result<Option<Entity>, ConvertError> {
    let mut primitives: Vec<(Primitive, Color)> = Vec::new();
    for (p, c) in parts {
        for q in part_primitives(&p, c)? {
            // A polyline of capsules (a mug's handle) repeats each inner joint's ball.
            let repeated = matches!(q.0, Primitive::Sphere { .. }) && primitives.contains(&q);
            if !repeated {
                primitives.push(q);
            }
        }
    }
    Ok((!primitives.is_empty()).then(|| Entity {
        id: id.to_owned(),
        frame_id: id.to_owned(),
        primitives,
        metadata,
    }))
}

/// The entity of one scene object in its own frame (id and frame: the object's name), or
/// `None` when the layer has nothing to draw (the floor). Metadata: `role`, `family`, `body`
/// and `visual_only`.
///
/// # Errors
/// [`ConvertError`] for a degenerate convex hull.
pub fn object_entity(o: &SceneObject, layer: Layer) -> Result<Option<Entity>, ConvertError> {
    let text = |v: serde_json::Value, key: &str| match &v {
        serde_json::Value::String(s) => s.clone(),
        v => v[key].as_str().unwrap_or_default().to_owned(),
    };
    let metadata = vec![
        (
            "role".to_owned(),
            text(serde_json::to_value(o.role).unwrap_or_default(), ""),
        ),
        (
            "family".to_owned(),
            text(serde_json::to_value(&o.kind).unwrap_or_default(), "family"),
        ),
        (
            "body".to_owned(),
            match o.body {
                BodyKind::Fixed => "fixed".to_owned(),
                BodyKind::Dynamic { mass } => format!("dynamic, {mass} kg"),
            },
        ),
        ("visual_only".to_owned(), o.visual_only.to_string()),
    ];
    match layer {
        Layer::Visual => entity(
            &o.name,
            o.geometry
                .render
                .iter()
                .map(|r| (r.part.clone(), Color::rgb(r.color))),
            metadata,
        ),
        Layer::Collision => entity(
            &o.name,
            o.geometry
                .collision
                .iter()
                .map(|p| (p.clone(), collision_color())),
            metadata,
        ),
    }
}

/// The entities of the gripper's three links, each in its link frame (ids and frames:
/// [`GRIPPER_FRAMES`]), the fingers' geometry as the URDF places it in the finger frame.
///
/// # Errors
/// [`ConvertError`] for a degenerate convex hull (a URDF gripper has none: it is made of
/// boxes, cylinders, spheres and capsules).
pub fn gripper_entities(g: &Gripper, layer: Layer) -> Result<Vec<Entity>, ConvertError> {
    let links = [
        (&g.palm_visual, &g.palm_collision),
        (&g.left.visual, &g.left.collision),
        (&g.right.visual, &g.right.collision),
    ];
    let mut out = Vec::new();
    for (name, (visual, collision)) in GRIPPER_FRAMES.iter().zip(links) {
        let parts: Vec<(Part, Color)> = match layer {
            Layer::Visual => visual
                .iter()
                .map(|r| (r.part.clone(), Color::rgb(r.color)))
                .collect(),
            Layer::Collision => collision
                .iter()
                .map(|p| (p.clone(), collision_color()))
                .collect(),
        };
        let metadata = vec![("role".to_owned(), "gripper".to_owned())];
        out.extend(entity(name, parts, metadata)?);
    }
    Ok(out)
}

/// A capsule as `(a, b, radius)`: the segment's ends and the radius.
pub type CapsuleSegment = (Point3<f64>, Point3<f64>, f64);

/// The entities of an arm drawn as capsules (arm-mode episode logs): one entity per link frame
/// `name`, frame-locked to it, its capsules `(a, b, radius)` in that frame, in the collision
/// colour.
///
/// # Errors
/// [`ConvertError`] for a degenerate capsule.
pub fn capsule_entities(
    links: &[(String, Vec<CapsuleSegment>)],
) -> Result<Vec<Entity>, ConvertError> {
    let mut out = Vec::new();
    for (name, caps) in links {
        let parts = caps.iter().map(|&(a, b, radius)| {
            (
                Part::at_origin(Shape::Capsule { a, b, radius }),
                collision_color(),
            )
        });
        out.extend(entity(
            name,
            parts,
            vec![("role".to_owned(), "arm".to_owned())],
        )?);
    }
    Ok(out)
}

/// Every body's entity on `layer`: the scene's objects in scene order (those with something
/// to draw), then the gripper's links.
///
/// # Errors
/// [`ConvertError`] for a degenerate convex hull.
pub fn body_entities(
    scene: &Scene,
    gripper: &Gripper,
    layer: Layer,
) -> Result<Vec<Entity>, ConvertError> {
    let mut out = Vec::new();
    for o in &scene.objects {
        out.extend(object_entity(o, layer)?);
    }
    out.extend(gripper_entities(gripper, layer)?);
    Ok(out)
}

/// The `foxglove.SceneUpdate` message of each layer at `t` seconds, with its topic: every
/// body's entity ([`body_entities`]). Written once per replay or log, when the bodies are set
/// up; the entities then follow `/tf`.
///
/// # Errors
/// [`ConvertError`] for a degenerate convex hull.
pub fn scene_updates(
    t: f64,
    scene: &Scene,
    gripper: &Gripper,
) -> Result<Vec<(&'static str, serde_json::Value)>, ConvertError> {
    Layer::ALL
        .iter()
        .map(|&layer| {
            let entities = body_entities(scene, gripper, layer)?;
            Ok((
                layer.topic(),
                edf_data::foxglove::json::scene_update(t, &entities),
            ))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{EpisodeId, EpisodeSpec, ObjectKind, Scenario, Split, Task};
    use nalgebra::UnitQuaternion;

    fn color() -> Color {
        Color::rgb([0.1, 0.2, 0.3])
    }

    #[test]
    fn a_capsule_is_a_cylinder_between_two_balls() {
        let at = Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 0.1),
        );
        let (a, b) = (Point3::new(0.0, 0.0, 0.0), Point3::new(0.03, 0.04, 0.0));
        let part = Part {
            shape: Shape::Capsule { a, b, radius: 0.01 },
            pose: at,
        };
        let p = part_primitives(&part, color()).unwrap();
        assert_eq!(p.len(), 3);
        let Primitive::Cylinder { pose, size } = &p[1].0 else {
            panic!("{:?}", p[1]);
        };
        assert!((size - Vector3::new(0.02, 0.02, 0.05)).norm() < 1e-12);
        // The cylinder's ends (±z/2 in its frame) are the segment's ends.
        let ends = [
            pose * Point3::new(0.0, 0.0, -0.025),
            pose * Point3::new(0.0, 0.0, 0.025),
        ];
        assert!((ends[0] - at * a).norm() < 1e-12 && (ends[1] - at * b).norm() < 1e-12);
        for (q, end) in [(&p[0].0, a), (&p[2].0, b)] {
            let Primitive::Sphere { pose, size } = q else {
                panic!("{q:?}");
            };
            assert!((pose.translation.vector - (at * end).coords).norm() < 1e-12);
            assert_eq!(size.x, 0.02);
        }
    }

    #[test]
    fn hulls_become_their_triangles_and_half_spaces_nothing() {
        let mut points = Vec::new();
        for x in [-1.0, 1.0] {
            for y in [-1.0, 1.0] {
                for z in [-1.0, 1.0] {
                    points.push(Point3::new(x, y, z));
                }
            }
        }
        points.push(Point3::origin());
        let hull = part_primitives(&Part::at_origin(Shape::ConvexHull { points }), color());
        let Primitive::Triangles {
            points, indices, ..
        } = &hull.unwrap()[0].0
        else {
            panic!("not triangles");
        };
        assert_eq!(points.len(), 8, "the interior point is not a vertex");
        assert_eq!(indices.len(), 3 * 12);
        assert!(indices.iter().all(|&i| (i as usize) < points.len()));
        let too_few = Shape::ConvexHull {
            points: vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)],
        };
        assert!(part_primitives(&Part::at_origin(too_few), color()).is_err());
        let floor = Shape::HalfSpace {
            normal: Vector3::z(),
        };
        assert!(
            part_primitives(&Part::at_origin(floor), color())
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn every_body_but_the_floor_has_an_entity_in_its_own_frame() {
        let id = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 0).unwrap();
        let scene = Scene::build(&EpisodeSpec::generate(id).unwrap());
        let gripper = Gripper::franka();
        for layer in Layer::ALL {
            let e = body_entities(&scene, &gripper, layer).unwrap();
            let expected: Vec<&str> = scene
                .objects
                .iter()
                .filter(|o| o.kind != ObjectKind::Floor)
                .map(|o| o.name.as_str())
                .chain(GRIPPER_FRAMES)
                .collect();
            let ids: Vec<&str> = e.iter().map(|e| e.id.as_str()).collect();
            assert_eq!(ids, expected);
            assert!(
                e.iter()
                    .all(|e| e.frame_id == e.id && !e.primitives.is_empty())
            );
        }
        let mug = scene.objects.iter().find(|o| o.name == "mug").unwrap();
        let visual = object_entity(mug, Layer::Visual).unwrap().unwrap();
        // The revolved body mesh and the handle's capsules, in the mug's colour.
        assert!(matches!(
            visual.primitives[0].0,
            Primitive::Triangles { .. }
        ));
        assert_eq!(
            visual.primitives[0].1,
            Color::rgb(mug.geometry.render[0].color)
        );
        let meta: Vec<(&str, &str)> = visual
            .metadata
            .iter()
            .map(|(k, v)| (k.as_str(), v.as_str()))
            .collect();
        assert_eq!(meta[0], ("role", "manipulated"));
        assert_eq!(meta[1], ("family", "mug"));
        let collision = object_entity(mug, Layer::Collision).unwrap().unwrap();
        assert!(
            collision
                .primitives
                .iter()
                .all(|(_, c)| c.a == COLLISION_ALPHA)
        );
    }
}
