//! The workspace's one MCAP writer for Foxglove: Foxglove's well-known schemas (bundled here,
//! JSON Schema text, message encoding `json`) and the schema, channel and message plumbing of
//! every MCAP file the workspace writes — datasets ([`crate::mcap_io`]), `edf-sim`'s evaluation
//! replays and `edf eval`'s episode logs.
//!
//! [`FoxgloveWriter`] wraps [`mcap::Writer`]: schemas are added once each by [`Schema`],
//! channels by topic, and messages either with an explicit sequence and log time
//! ([`FoxgloveWriter::write`], as datasets index demonstrations) or on a running sequence at a
//! time in seconds ([`FoxgloveWriter::log`], as replays and logs do). [`json`] builds the
//! `serde_json` message bodies of the replays and logs; datasets serialize their own typed
//! bodies, which the reader parses back. [`scene`] describes the `foxglove.SceneUpdate`
//! entities (body geometry) of replays and logs, and [`validate`] checks a message body against
//! its bundled schema.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use mcap::McapError;
use mcap::records::{MessageHeader, Metadata};

/// Schema encoding of every schema written here.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Message encoding of every channel written here.
pub const MESSAGE_ENCODING: &str = "json";

/// One of Foxglove's well-known schemas this workspace writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Schema {
    /// `foxglove.PointCloud`.
    PointCloud,
    /// `foxglove.PosesInFrame`.
    PosesInFrame,
    /// `foxglove.FrameTransform`.
    FrameTransform,
    /// `foxglove.SceneUpdate` (replays and logs only; never in datasets).
    SceneUpdate,
}

impl Schema {
    /// Every schema.
    pub const ALL: [Schema; 4] = [
        Schema::PointCloud,
        Schema::PosesInFrame,
        Schema::FrameTransform,
        Schema::SceneUpdate,
    ];

    /// The schema name, e.g. `"foxglove.PointCloud"`.
    pub const fn name(self) -> &'static str {
        match self {
            Schema::PointCloud => "foxglove.PointCloud",
            Schema::PosesInFrame => "foxglove.PosesInFrame",
            Schema::FrameTransform => "foxglove.FrameTransform",
            Schema::SceneUpdate => "foxglove.SceneUpdate",
        }
    }

    /// The bundled JSON Schema text (`crates/data/src/schemas/`).
    pub fn text(self) -> &'static [u8] {
        match self {
            Schema::PointCloud => include_bytes!("schemas/foxglove.PointCloud.json"),
            Schema::PosesInFrame => include_bytes!("schemas/foxglove.PosesInFrame.json"),
            Schema::FrameTransform => include_bytes!("schemas/foxglove.FrameTransform.json"),
            Schema::SceneUpdate => include_bytes!("schemas/foxglove.SceneUpdate.json"),
        }
    }

    /// The schema of a name, if it is one of these.
    pub fn of_name(name: &str) -> Option<Schema> {
        Schema::ALL.into_iter().find(|s| s.name() == name)
    }

    fn index(self) -> usize {
        match self {
            Schema::PointCloud => 0,
            Schema::PosesInFrame => 1,
            Schema::FrameTransform => 2,
            Schema::SceneUpdate => 3,
        }
    }
}

/// Log time in nanoseconds of a time in seconds (negative times clamp to 0).
pub fn time_ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

/// An MCAP file of Foxglove messages being written.
///
/// Records appear in the order of the calls, so the bytes depend only on the calls and the
/// [`mcap::WriteOptions`].
pub struct FoxgloveWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Schema id by [`Schema::index`] (0: not added yet).
    schemas: [u16; Schema::ALL.len()],
    channels: BTreeMap<String, u16>,
    sequence: u32,
}

impl<W: Write + Seek> FoxgloveWriter<W> {
    /// A writer with the `mcap` crate's default options.
    ///
    /// # Errors
    /// The MCAP writer's.
    pub fn new(w: W) -> Result<Self, McapError> {
        Self::with_options(w, mcap::WriteOptions::default())
    }

    /// A writer with the given options.
    ///
    /// # Errors
    /// The MCAP writer's.
    pub fn with_options(w: W, options: mcap::WriteOptions) -> Result<Self, McapError> {
        Ok(Self {
            writer: options.create(w)?,
            schemas: [0; Schema::ALL.len()],
            channels: BTreeMap::new(),
            sequence: 0,
        })
    }

    /// Writes a metadata record.
    ///
    /// # Errors
    /// The MCAP writer's.
    pub fn metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), McapError> {
        self.writer.write_metadata(&Metadata {
            name: name.to_string(),
            metadata,
        })
    }

    /// Adds `schema` (once; later calls return its id).
    ///
    /// # Errors
    /// The MCAP writer's.
    pub fn add_schema(&mut self, schema: Schema) -> Result<u16, McapError> {
        let slot = &mut self.schemas[schema.index()];
        if *slot == 0 {
            *slot = self
                .writer
                .add_schema(schema.name(), SCHEMA_ENCODING, schema.text())?;
        }
        Ok(*slot)
    }

    /// Adds a JSON channel on `topic` with `schema` (`None`: schemaless JSON), adding the schema
    /// first if needed; returns the channel id.
    ///
    /// # Errors
    /// The MCAP writer's.
    pub fn add_channel(&mut self, topic: &str, schema: Option<Schema>) -> Result<u16, McapError> {
        let schema_id = match schema {
            Some(s) => self.add_schema(s)?,
            None => 0,
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, MESSAGE_ENCODING, &BTreeMap::new())?;
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message on `channel` with the given MCAP sequence and log (= publish) time.
    ///
    /// # Errors
    /// The MCAP writer's.
    pub fn write(
        &mut self,
        channel: u16,
        sequence: u32,
        time_ns: u64,
        data: &[u8],
    ) -> Result<(), McapError> {
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id: channel,
                sequence,
                log_time: time_ns,
                publish_time: time_ns,
            },
            data,
        )
    }

    /// Writes one message on the channel of `topic` at `t` seconds ([`time_ns`]), with the next
    /// number of a running sequence that starts at 1.
    ///
    /// # Errors
    /// The MCAP writer's.
    ///
    /// # Panics
    /// If no channel was added for `topic` (a bug of the caller).
    pub fn log(&mut self, topic: &str, t: f64, data: &[u8]) -> Result<(), McapError> {
        let channel = *self
            .channels
            .get(topic)
            .unwrap_or_else(|| panic!("no channel for topic {topic}"));
        self.sequence += 1;
        self.write(channel, self.sequence, time_ns(t), data)
    }

    /// Writes the summary and the closing magic.
    ///
    /// # Errors
    /// The MCAP writer's.
    pub fn finish(mut self) -> Result<(), McapError> {
        self.writer.finish()?;
        Ok(())
    }
}

/// `serde_json` bodies of the Foxglove messages of replays and logs (object keys in
/// `serde_json`'s default, sorted order).
pub mod json {
    use base64::Engine as _;
    use nalgebra::{Isometry3, Vector3};
    use serde_json::{Value, json};

    use super::scene::{Color, Entity, Primitive};
    use super::time_ns;

    /// A `foxglove.Time` of `t` seconds.
    pub fn stamp(t: f64) -> Value {
        let n = time_ns(t);
        json!({ "sec": n / 1_000_000_000, "nsec": n % 1_000_000_000 })
    }

    /// A `foxglove.Pose`.
    pub fn pose(p: &Isometry3<f64>) -> Value {
        let q = p.rotation.quaternion();
        let v = p.translation.vector;
        json!({
            "position": { "x": v.x, "y": v.y, "z": v.z },
            "orientation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
        })
    }

    /// A `foxglove.FrameTransform` from `world` to `child` at `t` seconds.
    pub fn frame_transform(t: f64, child: &str, p: &Isometry3<f64>) -> Value {
        let q = p.rotation.quaternion();
        let v = p.translation.vector;
        json!({
            "timestamp": stamp(t),
            "parent_frame_id": "world",
            "child_frame_id": child,
            "translation": { "x": v.x, "y": v.y, "z": v.z },
            "rotation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
        })
    }

    /// A `foxglove.PosesInFrame` in `world` at `t` seconds.
    pub fn poses_in_frame(t: f64, poses: &[Isometry3<f64>]) -> Value {
        json!({
            "timestamp": stamp(t),
            "frame_id": "world",
            "poses": poses.iter().map(pose).collect::<Vec<_>>(),
        })
    }

    fn vector3(v: &Vector3<f64>) -> Value {
        json!({ "x": v.x, "y": v.y, "z": v.z })
    }

    fn color(c: &Color) -> Value {
        json!({ "r": c.r, "g": c.g, "b": c.b, "a": c.a })
    }

    /// A mesh coordinate rounded to the micrometre, so that it prints in a few digits.
    fn micrometre(v: f64) -> f64 {
        (v * 1e6).round() / 1e6
    }

    /// A `foxglove.SceneEntity` of `e` at `t` seconds: frame-locked to `e.frame_id`, lifetime
    /// zero (it stays until replaced), the primitives sorted into Foxglove's per-kind arrays.
    /// Triangle-list vertices are rounded to 1 µm; poses and sizes are written exactly.
    pub fn scene_entity(t: f64, e: &Entity) -> Value {
        let (mut cubes, mut spheres, mut cylinders, mut triangles) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (p, c) in &e.primitives {
            match p {
                Primitive::Cube { pose: at, size } => cubes.push(json!({
                    "pose": pose(at), "size": vector3(size), "color": color(c),
                })),
                Primitive::Sphere { pose: at, size } => spheres.push(json!({
                    "pose": pose(at), "size": vector3(size), "color": color(c),
                })),
                Primitive::Cylinder { pose: at, size } => cylinders.push(json!({
                    "pose": pose(at), "size": vector3(size), "bottom_scale": 1.0,
                    "top_scale": 1.0, "color": color(c),
                })),
                Primitive::Triangles {
                    pose: at,
                    points,
                    indices,
                } => triangles.push(json!({
                    "pose": pose(at),
                    "points": points
                        .iter()
                        .map(|q| json!({
                            "x": micrometre(q.x), "y": micrometre(q.y), "z": micrometre(q.z),
                        }))
                        .collect::<Vec<_>>(),
                    "color": color(c),
                    "colors": [],
                    "indices": indices,
                })),
            }
        }
        json!({
            "timestamp": stamp(t),
            "frame_id": e.frame_id,
            "id": e.id,
            "lifetime": { "sec": 0, "nsec": 0 },
            "frame_locked": true,
            "metadata": e
                .metadata
                .iter()
                .map(|(k, v)| json!({ "key": k, "value": v }))
                .collect::<Vec<_>>(),
            "arrows": [],
            "cubes": cubes,
            "spheres": spheres,
            "cylinders": cylinders,
            "lines": [],
            "triangles": triangles,
            "texts": [],
            "models": [],
        })
    }

    /// A `foxglove.SceneUpdate` at `t` seconds that adds (or replaces) `entities` and deletes
    /// nothing.
    pub fn scene_update(t: f64, entities: &[Entity]) -> Value {
        json!({
            "deletions": [],
            "entities": entities.iter().map(|e| scene_entity(t, e)).collect::<Vec<_>>(),
        })
    }

    /// A `foxglove.PointCloud` in `frame` at `t` seconds, points stored in the frame itself:
    /// fields `x, y, z, red, green, blue, alpha` as `FLOAT32` (alpha 1), from `(x, y, z, r, g,
    /// b)` points.
    pub fn point_cloud(
        t: f64,
        frame: &str,
        points: impl ExactSizeIterator<Item = [f32; 6]>,
    ) -> Value {
        let mut data = Vec::with_capacity(points.len() * 28);
        for p in points {
            for v in [p[0], p[1], p[2], p[3], p[4], p[5], 1.0] {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        let fields: Vec<Value> = ["x", "y", "z", "red", "green", "blue", "alpha"]
            .iter()
            .enumerate()
            .map(|(k, n)| json!({ "name": n, "offset": 4 * k, "type": 7 }))
            .collect();
        json!({
            "timestamp": stamp(t),
            "frame_id": frame,
            "pose": pose(&Isometry3::identity()),
            "point_stride": 28,
            "fields": fields,
            "data": base64::engine::general_purpose::STANDARD.encode(&data),
        })
    }
}

/// The geometry of `foxglove.SceneUpdate` entities: what replays and logs draw for each body.
///
/// An [`Entity`] is one body (an object, a gripper link) in that body's own frame: its
/// `frame_id` is the body's `/tf` child frame and it is written frame-locked, so the 3D panel
/// moves it with `/tf`. [`json::scene_update`] turns entities into the message body.
pub mod scene {
    use nalgebra::{Isometry3, Point3, Vector3};

    /// An RGBA colour, each channel in `[0, 1]`.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Color {
        /// Red.
        pub r: f64,
        /// Green.
        pub g: f64,
        /// Blue.
        pub b: f64,
        /// Alpha (1: opaque).
        pub a: f64,
    }

    impl Color {
        /// An opaque colour of an RGB triple.
        pub fn rgb(c: [f32; 3]) -> Self {
            Self::rgba(c, 1.0)
        }

        /// A colour of an RGB triple and an alpha.
        pub fn rgba(c: [f32; 3], a: f64) -> Self {
            Self {
                r: f64::from(c[0]),
                g: f64::from(c[1]),
                b: f64::from(c[2]),
                a,
            }
        }
    }

    /// One drawing primitive, placed by `pose` in its entity's frame (metres).
    #[derive(Debug, Clone, PartialEq)]
    pub enum Primitive {
        /// A box centred at the pose (`foxglove.CubePrimitive`).
        Cube {
            /// Centre and orientation.
            pose: Isometry3<f64>,
            /// Full extents along the box's x, y, z.
            size: Vector3<f64>,
        },
        /// An ellipsoid centred at the pose (`foxglove.SpherePrimitive`).
        Sphere {
            /// Centre and orientation.
            pose: Isometry3<f64>,
            /// Diameters along x, y, z.
            size: Vector3<f64>,
        },
        /// A cylinder along the pose's z axis, centred at the pose
        /// (`foxglove.CylinderPrimitive`, both end scales 1).
        Cylinder {
            /// Centre and orientation.
            pose: Isometry3<f64>,
            /// Diameters along x and y, height along z.
            size: Vector3<f64>,
        },
        /// An indexed triangle list (`foxglove.TriangleListPrimitive`).
        Triangles {
            /// Origin of the vertices.
            pose: Isometry3<f64>,
            /// Vertices.
            points: Vec<Point3<f64>>,
            /// Three vertex indices per triangle.
            indices: Vec<u32>,
        },
    }

    /// One `foxglove.SceneEntity`: a body's primitives in the body's frame.
    #[derive(Debug, Clone, PartialEq)]
    pub struct Entity {
        /// Entity id, unique on its topic (the body's name).
        pub id: String,
        /// Frame of the primitives: the body's `/tf` child frame.
        pub frame_id: String,
        /// Primitives with their colours.
        pub primitives: Vec<(Primitive, Color)>,
        /// Key–value metadata Foxglove shows on selection.
        pub metadata: Vec<(String, String)>,
    }
}

/// Checks a JSON message body against `schema`'s bundled JSON Schema: `type`, `properties`,
/// `required`, `items`, `minimum`, `maximum`, `oneOf` of `const`s (Foxglove's enums) and
/// `contentEncoding: base64`. Stricter than JSON Schema in one way: a property the schema does
/// not list is an error (Foxglove ignores such a field silently, so a misspelt one would go
/// unnoticed). A keyword outside that set in the schema is an error too, so nothing passes
/// unchecked.
///
/// # Errors
/// The first mismatch, as `path: what was found (expected what)`, the path from the message
/// root (`$.entities[0].cubes[1].size.x`).
pub fn validate(schema: Schema, message: &serde_json::Value) -> Result<(), String> {
    let s: serde_json::Value = serde_json::from_slice(schema.text())
        .map_err(|e| format!("bundled schema {} does not parse: {e}", schema.name()))?;
    check(&s, message, "$")
}

fn check(s: &serde_json::Value, v: &serde_json::Value, path: &str) -> Result<(), String> {
    use base64::Engine as _;
    use serde_json::Value;
    let s = s
        .as_object()
        .ok_or_else(|| format!("{path}: schema node is not an object"))?;
    for key in s.keys() {
        if !matches!(
            key.as_str(),
            "title"
                | "description"
                | "$comment"
                | "type"
                | "properties"
                | "required"
                | "items"
                | "minimum"
                | "maximum"
                | "oneOf"
                | "contentEncoding"
        ) {
            return Err(format!("{path}: schema keyword `{key}` is not supported"));
        }
    }
    let kind = |v: &Value| match v {
        Value::Null => "null",
        Value::Bool(_) => "boolean",
        Value::Number(n) if n.is_u64() || n.is_i64() => "integer",
        Value::Number(_) => "number",
        Value::String(_) => "string",
        Value::Array(_) => "array",
        Value::Object(_) => "object",
    };
    if let Some(t) = s.get("type").and_then(Value::as_str) {
        let found = kind(v);
        let ok = found == t || (t == "number" && found == "integer");
        if !ok {
            return Err(format!("{path}: {found} {v} (expected {t})"));
        }
    }
    if let Some(n) = v.as_f64() {
        if let Some(lo) = s.get("minimum").and_then(Value::as_f64)
            && n < lo
        {
            return Err(format!("{path}: {n} (expected at least {lo})"));
        }
        if let Some(hi) = s.get("maximum").and_then(Value::as_f64)
            && n > hi
        {
            return Err(format!("{path}: {n} (expected at most {hi})"));
        }
    }
    if let Some(options) = s.get("oneOf").and_then(Value::as_array) {
        let allowed: Vec<&Value> = options.iter().filter_map(|o| o.get("const")).collect();
        if allowed.len() != options.len() {
            return Err(format!(
                "{path}: schema `oneOf` other than a list of `const`s is not supported"
            ));
        }
        if !allowed.contains(&v) {
            return Err(format!(
                "{path}: {v} (expected one of {})",
                allowed
                    .iter()
                    .map(|a| a.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    if let Some(enc) = s.get("contentEncoding").and_then(Value::as_str) {
        if enc != "base64" {
            return Err(format!("{path}: contentEncoding `{enc}` is not supported"));
        }
        let text = v.as_str().unwrap_or_default();
        base64::engine::general_purpose::STANDARD
            .decode(text)
            .map_err(|e| format!("{path}: not base64 ({e})"))?;
    }
    if let (Some(props), Some(obj)) = (
        s.get("properties").and_then(Value::as_object),
        v.as_object(),
    ) {
        for req in s
            .get("required")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            let req = req.as_str().unwrap_or_default();
            if !obj.contains_key(req) {
                return Err(format!("{path}: no field `{req}` (expected it: required)"));
            }
        }
        for (k, x) in obj {
            let sub = props.get(k).ok_or_else(|| {
                format!(
                    "{path}: field `{k}` (expected one of {})",
                    props.keys().cloned().collect::<Vec<_>>().join(", ")
                )
            })?;
            check(sub, x, &format!("{path}.{k}"))?;
        }
    }
    if let (Some(items), Some(arr)) = (s.get("items"), v.as_array()) {
        for (i, x) in arr.iter().enumerate() {
            check(items, x, &format!("{path}[{i}]"))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::scene::{Color, Entity, Primitive};
    use super::*;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
    use serde_json::json;

    fn entity() -> Entity {
        let at = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let c = Color::rgba([0.2, 0.4, 0.6], 0.5);
        Entity {
            id: "mug".into(),
            frame_id: "mug".into(),
            primitives: vec![
                (
                    Primitive::Cube {
                        pose: at,
                        size: Vector3::new(0.1, 0.2, 0.3),
                    },
                    c,
                ),
                (
                    Primitive::Sphere {
                        pose: Isometry3::identity(),
                        size: Vector3::repeat(0.02),
                    },
                    c,
                ),
                (
                    Primitive::Cylinder {
                        pose: at,
                        size: Vector3::new(0.02, 0.02, 0.1),
                    },
                    c,
                ),
                (
                    Primitive::Triangles {
                        pose: Isometry3::identity(),
                        points: vec![
                            Point3::new(0.0, 0.0, 0.0),
                            Point3::new(0.012_345_678_9, 0.0, 0.0),
                            Point3::new(0.0, 0.01, 0.0),
                        ],
                        indices: vec![0, 1, 2],
                    },
                    c,
                ),
            ],
            metadata: vec![("role".into(), "grasped".into())],
        }
    }

    #[test]
    fn every_bundled_schema_is_named_and_parses() {
        for s in Schema::ALL {
            assert_eq!(Schema::of_name(s.name()), Some(s));
            let v: serde_json::Value = serde_json::from_slice(s.text()).unwrap();
            assert_eq!(v["title"], s.name());
        }
    }

    #[test]
    fn the_message_builders_match_their_schemas() {
        let p = Isometry3::translation(1.0, 2.0, 3.0);
        validate(
            Schema::FrameTransform,
            &json::frame_transform(1.5, "mug", &p),
        )
        .unwrap();
        validate(Schema::PosesInFrame, &json::poses_in_frame(2.0, &[p, p])).unwrap();
        let pts = vec![[0.0f32, 1.0, 2.0, 0.5, 0.5, 0.5]];
        validate(
            Schema::PointCloud,
            &json::point_cloud(0.0, "world", pts.into_iter()),
        )
        .unwrap();
        let u = json::scene_update(0.25, &[entity()]);
        validate(Schema::SceneUpdate, &u).unwrap();
        let e = &u["entities"][0];
        assert_eq!(e["frame_id"], "mug");
        assert_eq!(e["frame_locked"], true);
        assert_eq!(e["timestamp"], json!({ "sec": 0, "nsec": 250_000_000 }));
        for kind in ["cubes", "spheres", "cylinders", "triangles"] {
            assert_eq!(e[kind].as_array().unwrap().len(), 1, "{kind}");
        }
        assert_eq!(
            e["cubes"][0]["size"],
            json!({ "x": 0.1, "y": 0.2, "z": 0.3 })
        );
        assert_eq!(e["cylinders"][0]["size"]["z"], 0.1);
        assert_eq!(e["triangles"][0]["points"][1]["x"], 0.012346);
        assert_eq!(e["triangles"][0]["indices"], json!([0, 1, 2]));
        assert_eq!(
            e["metadata"][0],
            json!({ "key": "role", "value": "grasped" })
        );
    }

    #[test]
    fn validate_names_what_does_not_match() {
        let good = json::scene_update(0.0, &[entity()]);
        let bad = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut v = good.clone();
            edit(&mut v);
            validate(Schema::SceneUpdate, &v).unwrap_err()
        };
        let e = bad(&|v| {
            let m = v["entities"][0].as_object_mut().unwrap();
            let x = m.remove("frame_locked").unwrap();
            m.insert("frame_lock".into(), x);
        });
        assert!(e.contains("$.entities[0]: no field `frame_locked`"), "{e}");
        let e = bad(&|v| {
            v["entities"][0]["extra"] = json!(1);
        });
        assert!(e.contains("field `extra`"), "{e}");
        let e = bad(&|v| v["entities"][0]["cubes"][0]["size"]["x"] = json!("1"));
        assert!(e.contains("$.entities[0].cubes[0].size.x: string"), "{e}");
        let e = bad(&|v| v["entities"][0]["timestamp"]["nsec"] = json!(1_000_000_000u64));
        assert!(e.contains("expected at most 999999999"), "{e}");
        let e = bad(&|v| v["entities"][0]["triangles"][0]["indices"][0] = json!(-1));
        assert!(e.contains("expected at least 0"), "{e}");
        let e = bad(&|v| {
            v["deletions"] = json!([{ "timestamp": { "sec": 0, "nsec": 0 }, "type": 2, "id": "" }])
        });
        assert!(e.contains("expected one of 0, 1"), "{e}");
        let mut cloud = json::point_cloud(0.0, "world", std::iter::empty());
        cloud["data"] = json!("not base64!");
        let e = validate(Schema::PointCloud, &cloud).unwrap_err();
        assert!(e.contains("$.data: not base64"), "{e}");
    }

    #[test]
    fn a_scene_update_channel_reads_back_with_its_schema() {
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut w = FoxgloveWriter::new(&mut buf).unwrap();
        w.add_channel("/scene", Some(Schema::SceneUpdate)).unwrap();
        let body = json::scene_update(0.0, &[entity()]).to_string();
        w.log("/scene", 0.0, body.as_bytes()).unwrap();
        w.finish().unwrap();
        let bytes = buf.into_inner();
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(msgs.len(), 1);
        let ch = &msgs[0].channel;
        assert_eq!(ch.topic, "/scene");
        assert_eq!(ch.message_encoding, MESSAGE_ENCODING);
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(schema.name, "foxglove.SceneUpdate");
        assert_eq!(schema.encoding, SCHEMA_ENCODING);
        assert_eq!(&schema.data[..], Schema::SceneUpdate.text());
        let v: serde_json::Value = serde_json::from_slice(&msgs[0].data).unwrap();
        validate(Schema::SceneUpdate, &v).unwrap();
    }
}
