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
//! bodies, which the reader parses back.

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
}

impl Schema {
    /// Every schema.
    pub const ALL: [Schema; 3] = [
        Schema::PointCloud,
        Schema::PosesInFrame,
        Schema::FrameTransform,
    ];

    /// The schema name, e.g. `"foxglove.PointCloud"`.
    pub const fn name(self) -> &'static str {
        match self {
            Schema::PointCloud => "foxglove.PointCloud",
            Schema::PosesInFrame => "foxglove.PosesInFrame",
            Schema::FrameTransform => "foxglove.FrameTransform",
        }
    }

    /// The bundled JSON Schema text (`crates/data/src/schemas/`).
    pub fn text(self) -> &'static [u8] {
        match self {
            Schema::PointCloud => include_bytes!("schemas/foxglove.PointCloud.json"),
            Schema::PosesInFrame => include_bytes!("schemas/foxglove.PosesInFrame.json"),
            Schema::FrameTransform => include_bytes!("schemas/foxglove.FrameTransform.json"),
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
    schemas: [u16; 3],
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
            schemas: [0; 3],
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
    use nalgebra::Isometry3;
    use serde_json::{Value, json};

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
