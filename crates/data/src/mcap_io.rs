//! Datasets as MCAP files with Foxglove's well-known schemas, JSON-encoded.
//!
//! The full specification is `docs/DATA_FORMAT.md`; in short:
//!
//! * Schemas `foxglove.PointCloud`, `foxglove.PosesInFrame` and `foxglove.FrameTransform`,
//!   schema encoding `jsonschema`, message encoding `json` (point data base64 in `data`).
//! * Topics [`TOPICS`]: `/pick/scene_cloud`, `/pick/grasp_cloud`, `/pick/target_poses`,
//!   `/place/scene_cloud`, `/place/grasp_cloud`, `/place/target_poses` and `/tf`.
//! * Demonstration `k` is every message whose MCAP `sequence` is `k`, logged at `k` seconds, so
//!   Foxglove's timeline steps through the demonstrations.
//! * Metadata record `edf-data.dataset` first (format, version, name, demo count, extras), then
//!   one `edf-data.demo` metadata record before each demonstration's messages.
//! * Point fields `x, y, z, red, green, blue, alpha` as little-endian `FLOAT32`, then an
//!   optional `label` (`UINT16` or `UINT32`), packed without padding.
//!
//! Floats are stored exactly: point data as raw little-endian bits, poses as JSON numbers printed
//! in shortest round-trip form and parsed back correctly rounded (serde_json's
//! `float_roundtrip`), so [`read_dataset`] returns bit-identical values.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fmt;
use std::io::{self, Seek, Write};
use std::path::{Path, PathBuf};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use mcap::McapError;
use mcap::records::{Metadata, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::atomic::{AtomicError, write_atomically};
use crate::cloud::{CloudError, Labels, PointCloud, Rgb};
use crate::demo::{Dataset, DatasetMeta, DemoError, DemoMeta, DemoStep, Demonstration, StepKind};
use crate::foxglove::{FoxgloveWriter, MESSAGE_ENCODING, SCHEMA_ENCODING, Schema};
use crate::pose::{self, PoseError};

/// Value of the `format` key of the `edf-data.dataset` metadata record.
pub const FORMAT: &str = "edf-data.dataset";
/// Version of this layout, the `version` key of the `edf-data.dataset` metadata record.
pub const FORMAT_VERSION: u32 = 1;
/// Name of the dataset-level metadata record.
pub const DATASET_METADATA: &str = "edf-data.dataset";
/// Name of the per-demonstration metadata records.
pub const DEMO_METADATA: &str = "edf-data.demo";
/// Frame of scene clouds, target poses and the parent of `/tf`.
pub const WORLD_FRAME: &str = "world";

/// Every topic of a dataset file, in the order of the messages of one demonstration.
pub const TOPICS: [&str; 7] = [
    "/pick/scene_cloud",
    "/pick/grasp_cloud",
    "/pick/target_poses",
    "/place/scene_cloud",
    "/place/grasp_cloud",
    "/place/target_poses",
    "/tf",
];

const SCHEMA_POINT_CLOUD: &str = Schema::PointCloud.name();
const SCHEMA_POSES: &str = Schema::PosesInFrame.name();
const SCHEMA_TRANSFORM: &str = Schema::FrameTransform.name();

/// Foxglove `NumericType` values used here.
const UINT16: u8 = 3;
const UINT32: u8 = 5;
const FLOAT32: u8 = 7;

/// Bytes of the fixed part of a point: `x, y, z, red, green, blue, alpha` as `f32`.
const POINT_BYTES: usize = 28;
const FLOAT_FIELDS: [&str; 7] = ["x", "y", "z", "red", "green", "blue", "alpha"];

/// Frame of the grasp cloud of a step (the TCP at that step's first target pose).
pub fn tcp_frame(kind: StepKind) -> &'static str {
    match kind {
        StepKind::Pick => "pick_tcp",
        StepKind::Place => "place_tcp",
    }
}

/// Chunk compression of the MCAP file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Uncompressed chunks.
    None,
    /// LZ4 frames: fast, larger files.
    Lz4,
    /// Zstandard at its default level, single-threaded (the deterministic default).
    #[default]
    Zstd,
}

/// How to write a dataset. The output depends only on the dataset and these options: no clock,
/// no thread count, no hash order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriteOptions {
    /// Chunk compression.
    pub compression: Compression,
}

/// Failure to write a dataset.
#[derive(Debug, Error)]
pub enum WriteError {
    /// A file-system step failed.
    #[error("{}: cannot {action}: {source}", path.display())]
    Io {
        /// What was being done.
        action: &'static str,
        /// The file involved (the temporary file or the target).
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// The MCAP writer failed.
    #[error("{}: MCAP writer failed: {source}", path.display())]
    Mcap {
        /// The target file.
        path: PathBuf,
        /// The writer's error.
        source: McapError,
    },
    /// The dataset has more demonstrations than the format can index.
    #[error("{}: {demos} demonstrations (expected at most {max}, the MCAP sequence range)", path.display())]
    TooManyDemos {
        /// The target file.
        path: PathBuf,
        /// Number of demonstrations.
        demos: usize,
        /// The limit.
        max: u64,
    },
}

/// Where in a file a read failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    /// The file as a whole.
    File,
    /// An MCAP record (0 is the header), other than a message.
    Record {
        /// Record number in file order, chunk contents flattened.
        index: usize,
        /// Record type (`"Schema"`, `"Channel"`, `"Metadata"`, ...).
        kind: &'static str,
    },
    /// A message record.
    Message {
        /// Record number in file order, chunk contents flattened.
        record: usize,
        /// Message number in file order (0-based).
        message: usize,
        /// Topic of its channel.
        topic: String,
        /// Its MCAP sequence, the demonstration index.
        demo: u32,
    },
    /// A record that could not be read, typically where a truncated file ends.
    Unreadable {
        /// Record number in file order, chunk contents flattened.
        index: usize,
        /// The last record read successfully (`"Header"`, or for a message its topic and
        /// demonstration), to locate the damage.
        after: String,
    },
    /// A demonstration assembled from several records.
    Demo {
        /// Demonstration index.
        demo: u32,
        /// The part concerned (a topic or `"edf-data.demo"`).
        part: String,
    },
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::File => write!(f, "file"),
            Location::Record { index, kind } => write!(f, "record {index} ({kind})"),
            Location::Message {
                record,
                message,
                topic,
                demo,
            } => write!(
                f,
                "record {record} (message {message} on topic {topic}, demo {demo})"
            ),
            Location::Unreadable { index, after } => {
                write!(f, "record {index} (unreadable, after {after})")
            }
            Location::Demo { demo, part } => write!(f, "demo {demo}, {part}"),
        }
    }
}

/// What is wrong at a [`Location`].
#[derive(Debug, Error)]
pub enum ReadProblem {
    /// The file could not be read.
    #[error("cannot read: {0}")]
    Io(#[source] io::Error),
    /// The file does not start with the MCAP magic.
    #[error(
        "not an MCAP file (expected the MCAP magic bytes 89 4D 43 41 50 30 0D 0A at the start)"
    )]
    NotMcap,
    /// The MCAP layer failed, typically a truncated or corrupted file.
    #[error(
        "{0} (expected an intact MCAP file ending in a footer and the magic bytes: truncated or corrupted?)"
    )]
    Mcap(#[source] McapError),
    /// Records came before the `edf-data.dataset` metadata record.
    #[error(
        "expected metadata record `edf-data.dataset` before any schema, channel or message (not an edf-data dataset)"
    )]
    NoDatasetHeader,
    /// The file ended without the `edf-data.dataset` metadata record.
    #[error("no metadata record `edf-data.dataset` (not an edf-data dataset)")]
    MissingDatasetHeader,
    /// A second `edf-data.dataset` record.
    #[error("second `edf-data.dataset` metadata record (expected exactly one)")]
    DuplicateDatasetHeader,
    /// The format name or version is not this crate's.
    #[error("format `{format}` version `{version}` (expected `edf-data.dataset` version 1)")]
    UnsupportedFormat {
        /// Value of the `format` key.
        format: String,
        /// Value of the `version` key.
        version: String,
    },
    /// A metadata record of another name.
    #[error("metadata record `{name}` (expected `edf-data.dataset` or `edf-data.demo`)")]
    ForeignMetadata {
        /// Its name.
        name: String,
    },
    /// A required metadata key is absent.
    #[error("missing key `{key}`")]
    MissingKey {
        /// The key.
        key: String,
    },
    /// A metadata key that this format does not define.
    #[error("unexpected key `{key}` (expected the documented keys or `extra.*`)")]
    UnexpectedKey {
        /// The key.
        key: String,
    },
    /// A metadata value does not parse.
    #[error("key `{key}` = `{value}` (expected {expected})")]
    BadValue {
        /// The key.
        key: String,
        /// Its value.
        value: String,
        /// What it should be.
        expected: &'static str,
    },
    /// Demonstration metadata out of order.
    #[error("demo metadata index {found} (expected {expected}: demos are stored in order)")]
    DemoOrder {
        /// Index found.
        found: u64,
        /// Index expected.
        expected: u64,
    },
    /// The number of demonstrations found differs from the declared one.
    #[error(
        "{found} `edf-data.demo` records (expected {declared}, the `demos` key of `edf-data.dataset`)"
    )]
    DemoCount {
        /// Declared in the dataset record.
        declared: u64,
        /// Found.
        found: u64,
    },
    /// A schema other than the three Foxglove schemas.
    #[error(
        "schema `{name}` with encoding `{encoding}` (expected foxglove.PointCloud, foxglove.PosesInFrame or foxglove.FrameTransform with encoding jsonschema)"
    )]
    ForeignSchema {
        /// Its name.
        name: String,
        /// Its encoding.
        encoding: String,
    },
    /// A channel on a topic this format does not define.
    #[error("channel on topic `{topic}` (expected one of the edf-data topics, see TOPICS)")]
    ForeignTopic {
        /// The topic.
        topic: String,
    },
    /// A channel whose schema or encoding does not fit its topic.
    #[error(
        "topic `{topic}` has schema `{schema}` and encoding `{encoding}` (expected {expected} with encoding json)"
    )]
    ChannelSchema {
        /// The topic.
        topic: String,
        /// Its schema name (empty if none).
        schema: String,
        /// Its message encoding.
        encoding: String,
        /// The schema the topic needs.
        expected: &'static str,
    },
    /// A message on a channel never declared.
    #[error("message on unknown channel id {channel} (expected a channel record first)")]
    UnknownChannel {
        /// The channel id.
        channel: u16,
    },
    /// A message whose demonstration index is not below the declared count.
    #[error("demo index {demo} (expected below {demos}, the declared number of demos)")]
    DemoOutOfRange {
        /// Its sequence.
        demo: u32,
        /// The declared count.
        demos: u64,
    },
    /// A second message for the same demonstration and slot.
    #[error("second message for this demo (expected exactly one)")]
    DuplicateMessage,
    /// A message is missing.
    #[error("no message (expected exactly one per demo)")]
    MissingMessage,
    /// The demonstration's metadata record is missing.
    #[error("no `edf-data.demo` metadata record before its messages")]
    MissingDemoMetadata,
    /// The JSON does not match the schema.
    #[error("invalid {schema} JSON: {source}")]
    Json {
        /// The schema expected.
        schema: &'static str,
        /// The parser's error.
        source: serde_json::Error,
    },
    /// The point data is not valid base64.
    #[error("point data is not valid base64: {0}")]
    Base64(#[source] base64::DecodeError),
    /// A frame id other than the expected one.
    #[error("frame `{found}` (expected `{expected}`)")]
    Frame {
        /// Found.
        found: String,
        /// Expected.
        expected: String,
    },
    /// The point cloud message has a non-identity origin pose.
    #[error("point cloud pose is not the identity (expected points stored in the frame itself)")]
    CloudPose,
    /// A point field this format does not define.
    #[error(
        "point field `{name}` (expected x, y, z, red, green, blue, alpha and optionally label)"
    )]
    UnexpectedField {
        /// Its name.
        name: String,
    },
    /// A point field listed twice.
    #[error("point field `{name}` listed twice")]
    DuplicateField {
        /// Its name.
        name: String,
    },
    /// A required point field is absent.
    #[error("no point field `{name}`")]
    MissingField {
        /// Its name.
        name: &'static str,
    },
    /// A point field of the wrong numeric type.
    #[error("point field `{name}` has type {found} (expected {expected})")]
    FieldType {
        /// Its name.
        name: String,
        /// Foxglove NumericType found.
        found: u8,
        /// What it should be.
        expected: &'static str,
    },
    /// A point field that does not fit in the stride.
    #[error("point field `{name}` at offset {offset} does not fit in point_stride {stride}")]
    FieldOutOfStride {
        /// Its name.
        name: String,
        /// Its offset.
        offset: u32,
        /// The stride.
        stride: u32,
    },
    /// The data length is not a multiple of the stride.
    #[error(
        "{len} bytes of point data with point_stride {stride} (expected a positive stride dividing the length)"
    )]
    DataLength {
        /// Decoded length.
        len: usize,
        /// The stride.
        stride: u32,
    },
    /// An alpha other than 1.
    #[error("point {index} has alpha {value} (expected 1)")]
    Alpha {
        /// Point index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// The decoded cloud is invalid.
    #[error(transparent)]
    Cloud(#[from] CloudError),
    /// A decoded pose is invalid.
    #[error("poses[{index}]: {source}")]
    Pose {
        /// Index within the message.
        index: usize,
        /// What is wrong.
        source: PoseError,
    },
    /// The decoded step is invalid.
    #[error(transparent)]
    Demo(#[from] DemoError),
    /// `/tf` does not repeat the step's first target pose.
    #[error("transform to `{frame}` differs from target_poses[0] (expected the same bits)")]
    TransformMismatch {
        /// Child frame.
        frame: &'static str,
    },
}

/// Failure to read a dataset: the file, where in it, and what was wrong.
#[derive(Debug, Error)]
#[error("{}: {location}: {problem}", path.display())]
pub struct ReadError {
    /// The file.
    pub path: PathBuf,
    /// Where in the file.
    pub location: Location,
    /// What is wrong, including what was expected (boxed to keep `Result`s small).
    #[source]
    pub problem: Box<ReadProblem>,
}

// ---------------------------------------------------------------------------------------------
// JSON message bodies (Foxglove's schemas, the fields this format uses).

#[derive(Debug, Serialize, Deserialize)]
struct TimeJ {
    sec: u32,
    nsec: u32,
}

#[derive(Debug, Serialize, Deserialize)]
struct Vector3J {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct QuaternionJ {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct PoseJ {
    position: Vector3J,
    orientation: QuaternionJ,
}

#[derive(Debug, Serialize, Deserialize)]
struct FieldJ<'a> {
    #[serde(borrow)]
    name: Cow<'a, str>,
    offset: u32,
    #[serde(rename = "type")]
    numeric_type: u8,
}

#[derive(Debug, Serialize, Deserialize)]
struct PointCloudJ<'a> {
    timestamp: TimeJ,
    #[serde(borrow)]
    frame_id: Cow<'a, str>,
    pose: PoseJ,
    point_stride: u32,
    #[serde(borrow)]
    fields: Vec<FieldJ<'a>>,
    #[serde(borrow)]
    data: Cow<'a, str>,
}

#[derive(Debug, Serialize, Deserialize)]
struct PosesInFrameJ<'a> {
    timestamp: TimeJ,
    #[serde(borrow)]
    frame_id: Cow<'a, str>,
    poses: Vec<PoseJ>,
}

#[derive(Debug, Serialize, Deserialize)]
struct FrameTransformJ<'a> {
    timestamp: TimeJ,
    #[serde(borrow)]
    parent_frame_id: Cow<'a, str>,
    #[serde(borrow)]
    child_frame_id: Cow<'a, str>,
    translation: Vector3J,
    rotation: QuaternionJ,
}

fn pose_to_json(p: &Isometry3<f64>) -> PoseJ {
    let [w, x, y, z, tx, ty, tz] = pose::to_vec7(p);
    PoseJ {
        position: Vector3J {
            x: tx,
            y: ty,
            z: tz,
        },
        orientation: QuaternionJ { x, y, z, w },
    }
}

fn vec7_of(t: &Vector3J, q: &QuaternionJ) -> [f64; 7] {
    [q.w, q.x, q.y, q.z, t.x, t.y, t.z]
}

// ---------------------------------------------------------------------------------------------
// Writing.

/// Writes `dataset` to `path` atomically (temporary file in the same directory, fsync, rename).
///
/// The bytes depend only on `dataset`, `options` and this crate's version.
///
/// # Errors
/// [`WriteError`] naming the file and the step that failed; the target is then untouched.
pub fn write_dataset(
    path: &Path,
    dataset: &Dataset,
    options: &WriteOptions,
) -> Result<(), WriteError> {
    if u32::try_from(dataset.demos.len()).is_err() {
        return Err(WriteError::TooManyDemos {
            path: path.to_path_buf(),
            demos: dataset.demos.len(),
            max: u64::from(u32::MAX),
        });
    }
    write_atomically(path, |w| encode_dataset(w, dataset, options)).map_err(|e| match e {
        AtomicError::Io {
            action,
            path,
            source,
        } => WriteError::Io {
            action,
            path,
            source,
        },
        AtomicError::Inner(source) => WriteError::Mcap {
            path: path.to_path_buf(),
            source,
        },
    })
}

/// Encodes `dataset` as MCAP into any seekable writer (for in-memory use and tests; prefer
/// [`write_dataset`] for files).
///
/// # Errors
/// The MCAP writer's error, including I/O errors of `w`.
///
/// # Panics
/// If the dataset has more than `u32::MAX` demonstrations.
pub fn encode_dataset<W: Write + Seek>(
    w: W,
    dataset: &Dataset,
    options: &WriteOptions,
) -> Result<(), McapError> {
    let demos = u32::try_from(dataset.demos.len()).expect("at most u32::MAX demonstrations");
    let mcap_options = mcap::WriteOptions::new()
        .compression(match options.compression {
            Compression::None => None,
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::Zstd => Some(mcap::Compression::Zstd),
        })
        .compression_threads(0)
        .compression_level(0)
        .profile("")
        .library(concat!("edf-data ", env!("CARGO_PKG_VERSION")));
    let mut writer = FoxgloveWriter::with_options(w, mcap_options)?;

    writer.metadata(DATASET_METADATA, dataset_metadata(&dataset.meta, demos))?;

    for schema in [
        Schema::PointCloud,
        Schema::PosesInFrame,
        Schema::FrameTransform,
    ] {
        writer.add_schema(schema)?;
    }
    let mut channels = [0u16; 7];
    for (i, topic) in TOPICS.iter().enumerate() {
        let schema = Slot::of_topic(topic).expect("TOPICS are slots").schema();
        channels[i] = writer.add_channel(topic, Schema::of_name(schema))?;
    }

    for (k, demo) in dataset.demos.iter().enumerate() {
        let k = k as u32;
        writer.metadata(DEMO_METADATA, demo_metadata(demo, k))?;
        let time_ns = u64::from(k) * 1_000_000_000;
        let stamp = || TimeJ { sec: k, nsec: 0 };
        for (s, kind) in StepKind::ALL.into_iter().enumerate() {
            let step = demo.step(kind);
            let scene = cloud_json(step.scene_cloud(), WORLD_FRAME, stamp());
            writer.write(channels[3 * s], k, time_ns, &to_json(&scene))?;
            let grasp = cloud_json(step.grasp_cloud(), tcp_frame(kind), stamp());
            writer.write(channels[3 * s + 1], k, time_ns, &to_json(&grasp))?;
            let poses = PosesInFrameJ {
                timestamp: stamp(),
                frame_id: Cow::Borrowed(WORLD_FRAME),
                poses: step.target_poses().iter().map(pose_to_json).collect(),
            };
            writer.write(channels[3 * s + 2], k, time_ns, &to_json(&poses))?;
            let first = pose_to_json(&step.target_poses()[0]);
            let tf = FrameTransformJ {
                timestamp: stamp(),
                parent_frame_id: Cow::Borrowed(WORLD_FRAME),
                child_frame_id: Cow::Borrowed(tcp_frame(kind)),
                translation: first.position,
                rotation: first.orientation,
            };
            writer.write(channels[6], k, time_ns, &to_json(&tf))?;
        }
    }
    writer.finish()?;
    Ok(())
}

fn to_json<T: Serialize>(value: &T) -> Vec<u8> {
    // Our message structs have string keys and finite numbers only: serialization cannot fail.
    serde_json::to_vec(value).expect("JSON serialization of a message struct")
}

fn cloud_json<'a>(cloud: &PointCloud, frame: &'a str, timestamp: TimeJ) -> PointCloudJ<'a> {
    let (label_type, label_bytes) = match cloud.labels() {
        None => (None, 0),
        Some(Labels::U16(_)) => (Some(UINT16), 2),
        Some(Labels::U32(_)) => (Some(UINT32), 4),
    };
    let stride = POINT_BYTES + label_bytes;
    let mut fields: Vec<FieldJ<'a>> = FLOAT_FIELDS
        .iter()
        .enumerate()
        .map(|(i, name)| FieldJ {
            name: Cow::Borrowed(name),
            offset: 4 * i as u32,
            numeric_type: FLOAT32,
        })
        .collect();
    if let Some(t) = label_type {
        fields.push(FieldJ {
            name: Cow::Borrowed("label"),
            offset: POINT_BYTES as u32,
            numeric_type: t,
        });
    }
    let mut bytes = Vec::with_capacity(stride * cloud.len());
    for (i, (p, c)) in cloud.points().iter().zip(cloud.colors()).enumerate() {
        for v in [p.x, p.y, p.z, c[0], c[1], c[2], 1.0f32] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        match cloud.labels() {
            None => {}
            Some(Labels::U16(l)) => bytes.extend_from_slice(&l[i].to_le_bytes()),
            Some(Labels::U32(l)) => bytes.extend_from_slice(&l[i].to_le_bytes()),
        }
    }
    PointCloudJ {
        timestamp,
        frame_id: Cow::Borrowed(frame),
        pose: pose_to_json(&Isometry3::identity()),
        point_stride: stride as u32,
        fields,
        data: Cow::Owned(BASE64.encode(&bytes)),
    }
}

fn dataset_metadata(meta: &DatasetMeta, demos: u32) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("format".to_string(), FORMAT.to_string());
    m.insert("version".to_string(), FORMAT_VERSION.to_string());
    m.insert("name".to_string(), meta.name.clone());
    m.insert("demos".to_string(), demos.to_string());
    for (k, v) in &meta.extra {
        m.insert(format!("extra.{k}"), v.clone());
    }
    m
}

fn demo_metadata(demo: &Demonstration, index: u32) -> BTreeMap<String, String> {
    let meta = &demo.meta;
    let mut m = BTreeMap::new();
    m.insert("index".to_string(), index.to_string());
    m.insert("task".to_string(), meta.task.clone());
    m.insert("scenario".to_string(), meta.scenario.clone());
    m.insert("split".to_string(), meta.split.clone());
    m.insert("episode".to_string(), meta.episode.to_string());
    m.insert("instance".to_string(), meta.instance.to_string());
    m.insert("seed".to_string(), meta.seed.to_string());
    for kind in StepKind::ALL {
        let modes = serde_json::to_string(demo.step(kind).modes()).expect("strings serialize");
        m.insert(format!("{kind}.modes"), modes);
    }
    for (k, v) in &meta.extra {
        m.insert(format!("extra.{k}"), v.clone());
    }
    m
}

// ---------------------------------------------------------------------------------------------
// Reading.

/// One message slot of a demonstration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Scene(StepKind),
    Grasp(StepKind),
    Poses(StepKind),
    Tf(StepKind),
}

impl Slot {
    fn of_topic(topic: &str) -> Option<Slot> {
        Some(match topic {
            "/pick/scene_cloud" => Slot::Scene(StepKind::Pick),
            "/pick/grasp_cloud" => Slot::Grasp(StepKind::Pick),
            "/pick/target_poses" => Slot::Poses(StepKind::Pick),
            "/place/scene_cloud" => Slot::Scene(StepKind::Place),
            "/place/grasp_cloud" => Slot::Grasp(StepKind::Place),
            "/place/target_poses" => Slot::Poses(StepKind::Place),
            // The step of a transform comes from its child frame.
            "/tf" => Slot::Tf(StepKind::Pick),
            _ => return None,
        })
    }

    fn schema(self) -> &'static str {
        match self {
            Slot::Scene(_) | Slot::Grasp(_) => SCHEMA_POINT_CLOUD,
            Slot::Poses(_) => SCHEMA_POSES,
            Slot::Tf(_) => SCHEMA_TRANSFORM,
        }
    }
}

#[derive(Default)]
struct StepParts {
    scene: Option<PointCloud>,
    grasp: Option<PointCloud>,
    poses: Option<Vec<Isometry3<f64>>>,
    tf: Option<[f64; 7]>,
    modes: Vec<String>,
}

struct DemoParts {
    meta: DemoMeta,
    steps: [StepParts; 2],
}

fn step_index(kind: StepKind) -> usize {
    match kind {
        StepKind::Pick => 0,
        StepKind::Place => 1,
    }
}

fn topic_of(slot: Slot) -> &'static str {
    match slot {
        Slot::Scene(StepKind::Pick) => TOPICS[0],
        Slot::Grasp(StepKind::Pick) => TOPICS[1],
        Slot::Poses(StepKind::Pick) => TOPICS[2],
        Slot::Scene(StepKind::Place) => TOPICS[3],
        Slot::Grasp(StepKind::Place) => TOPICS[4],
        Slot::Poses(StepKind::Place) => TOPICS[5],
        Slot::Tf(_) => TOPICS[6],
    }
}

fn record_kind(r: &Record<'_>) -> &'static str {
    match r {
        Record::Header(_) => "Header",
        Record::Footer(_) => "Footer",
        Record::Schema { .. } => "Schema",
        Record::Channel(_) => "Channel",
        Record::Message { .. } => "Message",
        Record::Chunk { .. } => "Chunk",
        Record::MessageIndex(_) => "MessageIndex",
        Record::ChunkIndex(_) => "ChunkIndex",
        Record::Attachment { .. } => "Attachment",
        Record::AttachmentIndex(_) => "AttachmentIndex",
        Record::Statistics(_) => "Statistics",
        Record::Metadata(_) => "Metadata",
        Record::MetadataIndex(_) => "MetadataIndex",
        Record::SummaryOffset(_) => "SummaryOffset",
        Record::DataEnd(_) => "DataEnd",
        Record::Unknown { .. } => "Unknown",
    }
}

/// Reads a dataset written by [`write_dataset`], bit-exactly.
///
/// # Errors
/// [`ReadError`] naming the file, the record (record number, and for messages the message
/// number, topic and demonstration) and what was expected: for a missing file, a non-MCAP or
/// truncated file, an MCAP file of another kind (foreign schemas, topics or metadata), or
/// content that breaks an invariant of the records.
pub fn read_dataset(path: &Path) -> Result<Dataset, ReadError> {
    let bytes = std::fs::read(path).map_err(|e| ReadError {
        path: path.to_path_buf(),
        location: Location::File,
        problem: Box::new(ReadProblem::Io(e)),
    })?;
    decode_dataset(&bytes, path)
}

/// Decodes a dataset from MCAP bytes; `path` only names the source in errors.
///
/// # Errors
/// As [`read_dataset`].
pub fn decode_dataset(bytes: &[u8], path: &Path) -> Result<Dataset, ReadError> {
    let err = |location: Location, problem: ReadProblem| ReadError {
        path: path.to_path_buf(),
        location,
        problem: Box::new(problem),
    };
    if bytes.len() < mcap::MAGIC.len() || &bytes[..mcap::MAGIC.len()] != mcap::MAGIC {
        return Err(err(Location::File, ReadProblem::NotMcap));
    }
    // Every CRC the writer records is checked, and no record may claim more than
    // `record_limit` bytes, so a corrupted length cannot trigger a huge allocation.
    let record_limit = bytes.len().saturating_mul(64).max(1 << 30);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true)
            .with_record_length_limit(record_limit),
    );
    let mut rest = bytes;
    let mut index = 0usize;
    let mut dataset_meta: Option<(DatasetMeta, u64)> = None;
    let mut demos: Vec<DemoParts> = Vec::new();
    let mut demo_records: u64 = 0;
    // Channel id → slot; schema id → (name, encoding).
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, (String, Slot)> = BTreeMap::new();
    let mut message_count = 0usize;
    let mut last_read = String::from("the start magic");

    while let Some(event) = reader.next_event() {
        let record = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            Ok(LinearReadEvent::Record { data, opcode }) => mcap::parse_record(opcode, data),
            Err(e) => Err(e),
        };
        let record = record.map_err(|e| {
            err(
                Location::Unreadable {
                    index,
                    after: std::mem::take(&mut last_read),
                },
                ReadProblem::Mcap(e),
            )
        })?;
        let kind = record_kind(&record);
        last_read = match &record {
            Record::Message { header, .. } => format!(
                "record {index} (message {message_count} on topic {}, demo {})",
                channels
                    .get(&header.channel_id)
                    .map_or("?", |(topic, _)| topic.as_str()),
                header.sequence
            ),
            Record::Metadata(m) => format!("record {index} (Metadata `{}`)", m.name),
            _ => format!("record {index} ({kind})"),
        };
        let at = || Location::Record { index, kind };
        let needs_header = matches!(
            record,
            Record::Schema { .. } | Record::Channel(_) | Record::Message { .. }
        );
        if needs_header && dataset_meta.is_none() {
            return Err(err(at(), ReadProblem::NoDatasetHeader));
        }
        match record {
            Record::Metadata(Metadata { name, metadata }) => {
                if name == DATASET_METADATA {
                    if dataset_meta.is_some() {
                        return Err(err(at(), ReadProblem::DuplicateDatasetHeader));
                    }
                    let (meta, n) = parse_dataset_metadata(&metadata).map_err(|p| err(at(), p))?;
                    dataset_meta = Some((meta, n));
                } else if name == DEMO_METADATA {
                    let Some((_, declared)) = &dataset_meta else {
                        return Err(err(at(), ReadProblem::NoDatasetHeader));
                    };
                    let (k, meta, modes) =
                        parse_demo_metadata(&metadata, demo_records).map_err(|p| err(at(), p))?;
                    if k >= *declared {
                        return Err(err(
                            at(),
                            ReadProblem::DemoOutOfRange {
                                demo: k as u32,
                                demos: *declared,
                            },
                        ));
                    }
                    let mut parts = DemoParts {
                        meta,
                        steps: Default::default(),
                    };
                    for (s, m) in modes.into_iter().enumerate() {
                        parts.steps[s].modes = m;
                    }
                    demos.push(parts);
                    demo_records += 1;
                } else {
                    return Err(err(at(), ReadProblem::ForeignMetadata { name }));
                }
            }
            Record::Schema { header, .. } => {
                let dataset_schema = matches!(
                    header.name.as_str(),
                    SCHEMA_POINT_CLOUD | SCHEMA_POSES | SCHEMA_TRANSFORM
                );
                if !dataset_schema || header.encoding != SCHEMA_ENCODING {
                    return Err(err(
                        at(),
                        ReadProblem::ForeignSchema {
                            name: header.name,
                            encoding: header.encoding,
                        },
                    ));
                }
                schemas.insert(header.id, (header.name, header.encoding));
            }
            Record::Channel(ch) => {
                let Some(slot) = Slot::of_topic(&ch.topic) else {
                    return Err(err(at(), ReadProblem::ForeignTopic { topic: ch.topic }));
                };
                let schema = schemas
                    .get(&ch.schema_id)
                    .map_or(String::new(), |s| s.0.clone());
                if schema != slot.schema() || ch.message_encoding != MESSAGE_ENCODING {
                    return Err(err(
                        at(),
                        ReadProblem::ChannelSchema {
                            topic: ch.topic,
                            schema,
                            encoding: ch.message_encoding,
                            expected: slot.schema(),
                        },
                    ));
                }
                channels.insert(ch.id, (ch.topic, slot));
            }
            Record::Message { header, data } => {
                let message = message_count;
                message_count += 1;
                let Some((topic, slot)) = channels.get(&header.channel_id) else {
                    return Err(err(
                        at(),
                        ReadProblem::UnknownChannel {
                            channel: header.channel_id,
                        },
                    ));
                };
                let demo = header.sequence;
                let at_msg = Location::Message {
                    record: index,
                    message,
                    topic: topic.clone(),
                    demo,
                };
                let declared = dataset_meta.as_ref().map_or(0, |d| d.1);
                if u64::from(demo) >= declared {
                    return Err(err(
                        at_msg,
                        ReadProblem::DemoOutOfRange {
                            demo,
                            demos: declared,
                        },
                    ));
                }
                let Some(parts) = demos.get_mut(demo as usize) else {
                    return Err(err(at_msg, ReadProblem::MissingDemoMetadata));
                };
                store_message(parts, *slot, &data).map_err(|p| err(at_msg, p))?;
            }
            // Indexes, statistics, chunk framing and attachments carry nothing we need.
            _ => {}
        }
        index += 1;
    }

    let Some((meta, declared)) = dataset_meta else {
        return Err(err(Location::File, ReadProblem::MissingDatasetHeader));
    };
    if demo_records != declared {
        return Err(err(
            Location::File,
            ReadProblem::DemoCount {
                declared,
                found: demo_records,
            },
        ));
    }
    let mut out = Vec::with_capacity(demos.len());
    for (k, parts) in demos.into_iter().enumerate() {
        out.push(assemble(parts).map_err(|(part, p)| {
            err(
                Location::Demo {
                    demo: k as u32,
                    part,
                },
                p,
            )
        })?);
    }
    Ok(Dataset { meta, demos: out })
}

fn store_message(parts: &mut DemoParts, slot: Slot, data: &[u8]) -> Result<(), ReadProblem> {
    let json_err = |schema| move |source| ReadProblem::Json { schema, source };
    match slot {
        Slot::Scene(kind) | Slot::Grasp(kind) => {
            let msg: PointCloudJ<'_> =
                serde_json::from_slice(data).map_err(json_err(SCHEMA_POINT_CLOUD))?;
            let expected = match slot {
                Slot::Scene(_) => WORLD_FRAME,
                _ => tcp_frame(kind),
            };
            check_frame(&msg.frame_id, expected)?;
            let step = &mut parts.steps[step_index(kind)];
            let target = match slot {
                Slot::Scene(_) => &mut step.scene,
                _ => &mut step.grasp,
            };
            if target.is_some() {
                return Err(ReadProblem::DuplicateMessage);
            }
            *target = Some(decode_cloud(&msg)?);
        }
        Slot::Poses(kind) => {
            let msg: PosesInFrameJ<'_> =
                serde_json::from_slice(data).map_err(json_err(SCHEMA_POSES))?;
            check_frame(&msg.frame_id, WORLD_FRAME)?;
            let step = &mut parts.steps[step_index(kind)];
            if step.poses.is_some() {
                return Err(ReadProblem::DuplicateMessage);
            }
            let poses = msg
                .poses
                .iter()
                .enumerate()
                .map(|(index, p)| {
                    pose::try_from_vec7(vec7_of(&p.position, &p.orientation))
                        .map_err(|source| ReadProblem::Pose { index, source })
                })
                .collect::<Result<Vec<_>, _>>()?;
            step.poses = Some(poses);
        }
        Slot::Tf(_) => {
            let msg: FrameTransformJ<'_> =
                serde_json::from_slice(data).map_err(json_err(SCHEMA_TRANSFORM))?;
            check_frame(&msg.parent_frame_id, WORLD_FRAME)?;
            let kind = match msg.child_frame_id.as_ref() {
                "pick_tcp" => StepKind::Pick,
                "place_tcp" => StepKind::Place,
                other => {
                    return Err(ReadProblem::Frame {
                        found: other.to_string(),
                        expected: "pick_tcp or place_tcp".to_string(),
                    });
                }
            };
            let step = &mut parts.steps[step_index(kind)];
            if step.tf.is_some() {
                return Err(ReadProblem::DuplicateMessage);
            }
            let v = vec7_of(&msg.translation, &msg.rotation);
            pose::try_from_vec7(v).map_err(|source| ReadProblem::Pose { index: 0, source })?;
            step.tf = Some(v);
        }
    }
    Ok(())
}

fn check_frame(found: &str, expected: &str) -> Result<(), ReadProblem> {
    if found == expected {
        Ok(())
    } else {
        Err(ReadProblem::Frame {
            found: found.to_string(),
            expected: expected.to_string(),
        })
    }
}

fn decode_cloud(msg: &PointCloudJ<'_>) -> Result<PointCloud, ReadProblem> {
    let identity = pose::to_vec7(&Isometry3::identity()).map(f64::to_bits);
    if vec7_of(&msg.pose.position, &msg.pose.orientation).map(f64::to_bits) != identity {
        return Err(ReadProblem::CloudPose);
    }
    let stride = msg.point_stride;
    let mut float_offsets: [Option<usize>; 7] = [None; 7];
    let mut label: Option<(usize, u8)> = None;
    for f in &msg.fields {
        let size: u64 = if let Some(i) = FLOAT_FIELDS.iter().position(|n| *n == f.name) {
            if float_offsets[i].is_some() {
                return Err(ReadProblem::DuplicateField {
                    name: f.name.to_string(),
                });
            }
            if f.numeric_type != FLOAT32 {
                return Err(ReadProblem::FieldType {
                    name: f.name.to_string(),
                    found: f.numeric_type,
                    expected: "7 (FLOAT32)",
                });
            }
            float_offsets[i] = Some(f.offset as usize);
            4
        } else if f.name == "label" {
            if label.is_some() {
                return Err(ReadProblem::DuplicateField {
                    name: f.name.to_string(),
                });
            }
            let size = match f.numeric_type {
                UINT16 => 2,
                UINT32 => 4,
                t => {
                    return Err(ReadProblem::FieldType {
                        name: f.name.to_string(),
                        found: t,
                        expected: "3 (UINT16) or 5 (UINT32)",
                    });
                }
            };
            label = Some((f.offset as usize, f.numeric_type));
            size
        } else {
            return Err(ReadProblem::UnexpectedField {
                name: f.name.to_string(),
            });
        };
        if u64::from(f.offset) + size > u64::from(stride) {
            return Err(ReadProblem::FieldOutOfStride {
                name: f.name.to_string(),
                offset: f.offset,
                stride,
            });
        }
    }
    let mut offsets = [0usize; 7];
    for (i, o) in float_offsets.iter().enumerate() {
        offsets[i] = o.ok_or(ReadProblem::MissingField {
            name: FLOAT_FIELDS[i],
        })?;
    }
    let bytes = BASE64
        .decode(msg.data.as_bytes())
        .map_err(ReadProblem::Base64)?;
    let s = stride as usize;
    if s == 0 || bytes.len() % s != 0 {
        return Err(ReadProblem::DataLength {
            len: bytes.len(),
            stride,
        });
    }
    let n = bytes.len() / s;
    let mut points = Vec::with_capacity(n);
    let mut colors: Vec<Rgb> = Vec::with_capacity(n);
    let f32_at =
        |rec: &[u8], o: usize| f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]);
    for (index, rec) in bytes.chunks_exact(s).enumerate() {
        let v = offsets.map(|o| f32_at(rec, o));
        if v[6].to_bits() != 1.0f32.to_bits() {
            return Err(ReadProblem::Alpha { index, value: v[6] });
        }
        points.push(Point3::new(v[0], v[1], v[2]));
        colors.push([v[3], v[4], v[5]]);
    }
    let labels = label.map(|(o, t)| {
        let recs = bytes.chunks_exact(s);
        if t == UINT16 {
            Labels::U16(recs.map(|r| u16::from_le_bytes([r[o], r[o + 1]])).collect())
        } else {
            Labels::U32(
                recs.map(|r| u32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]))
                    .collect(),
            )
        }
    });
    Ok(PointCloud::try_new(points, colors, labels)?)
}

fn assemble(parts: DemoParts) -> Result<Demonstration, (String, ReadProblem)> {
    let meta = parts.meta;
    let [pick, place] = parts.steps;
    let mut steps = Vec::with_capacity(2);
    for (kind, s) in StepKind::ALL.into_iter().zip([pick, place]) {
        let missing = |slot| (topic_of(slot).to_string(), ReadProblem::MissingMessage);
        let scene = s.scene.ok_or_else(|| missing(Slot::Scene(kind)))?;
        let grasp = s.grasp.ok_or_else(|| missing(Slot::Grasp(kind)))?;
        let poses = s.poses.ok_or_else(|| missing(Slot::Poses(kind)))?;
        let tf = s.tf.ok_or_else(|| missing(Slot::Tf(kind)))?;
        let poses_topic = topic_of(Slot::Poses(kind)).to_string();
        let step = DemoStep::try_new(scene, grasp, poses)
            .and_then(|st| st.with_modes(s.modes))
            .map_err(|e| (poses_topic, ReadProblem::Demo(e)))?;
        if pose::to_vec7(&step.target_poses()[0]).map(f64::to_bits) != tf.map(f64::to_bits) {
            return Err((
                TOPICS[6].to_string(),
                ReadProblem::TransformMismatch {
                    frame: tcp_frame(kind),
                },
            ));
        }
        steps.push(step);
    }
    let place = steps.pop().expect("two steps");
    let pick = steps.pop().expect("two steps");
    Ok(Demonstration { meta, pick, place })
}

fn take<'m>(m: &'m BTreeMap<String, String>, key: &str) -> Result<&'m str, ReadProblem> {
    m.get(key)
        .map(String::as_str)
        .ok_or(ReadProblem::MissingKey {
            key: key.to_string(),
        })
}

fn take_u64(m: &BTreeMap<String, String>, key: &str) -> Result<u64, ReadProblem> {
    let v = take(m, key)?;
    // Canonical decimal only, so that reading then writing gives the same bytes.
    match v.parse::<u64>() {
        Ok(n) if n.to_string() == v => Ok(n),
        _ => Err(ReadProblem::BadValue {
            key: key.to_string(),
            value: v.to_string(),
            expected: "an unsigned decimal integer without sign or leading zeros",
        }),
    }
}

fn extras(
    m: &BTreeMap<String, String>,
    known: &[&str],
) -> Result<BTreeMap<String, String>, ReadProblem> {
    let mut extra = BTreeMap::new();
    for (k, v) in m {
        if let Some(rest) = k.strip_prefix("extra.") {
            extra.insert(rest.to_string(), v.clone());
        } else if !known.contains(&k.as_str()) {
            return Err(ReadProblem::UnexpectedKey { key: k.clone() });
        }
    }
    Ok(extra)
}

fn parse_dataset_metadata(m: &BTreeMap<String, String>) -> Result<(DatasetMeta, u64), ReadProblem> {
    let format = take(m, "format")?;
    let version = take(m, "version")?;
    if format != FORMAT || version != FORMAT_VERSION.to_string() {
        return Err(ReadProblem::UnsupportedFormat {
            format: format.to_string(),
            version: version.to_string(),
        });
    }
    let name = take(m, "name")?.to_string();
    let demos = take_u64(m, "demos")?;
    if demos > u64::from(u32::MAX) {
        return Err(ReadProblem::BadValue {
            key: "demos".to_string(),
            value: demos.to_string(),
            expected: "at most 4294967295",
        });
    }
    let extra = extras(m, &["format", "version", "name", "demos"])?;
    Ok((DatasetMeta { name, extra }, demos))
}

type DemoMetaParts = (u64, DemoMeta, [Vec<String>; 2]);

fn parse_demo_metadata(
    m: &BTreeMap<String, String>,
    expected: u64,
) -> Result<DemoMetaParts, ReadProblem> {
    let index = take_u64(m, "index")?;
    if index != expected {
        return Err(ReadProblem::DemoOrder {
            found: index,
            expected,
        });
    }
    let meta = DemoMeta {
        task: take(m, "task")?.to_string(),
        scenario: take(m, "scenario")?.to_string(),
        split: take(m, "split")?.to_string(),
        episode: take_u64(m, "episode")?,
        instance: take_u64(m, "instance")?,
        seed: take_u64(m, "seed")?,
        extra: extras(
            m,
            &[
                "index",
                "task",
                "scenario",
                "split",
                "episode",
                "instance",
                "seed",
                "pick.modes",
                "place.modes",
            ],
        )?,
    };
    let mut modes: [Vec<String>; 2] = [Vec::new(), Vec::new()];
    for (s, kind) in StepKind::ALL.into_iter().enumerate() {
        let key = format!("{kind}.modes");
        let v = take(m, &key)?;
        modes[s] = serde_json::from_str(v).map_err(|_| ReadProblem::BadValue {
            key,
            value: v.to_string(),
            expected: "a JSON array of strings",
        })?;
    }
    Ok((index, meta, modes))
}
