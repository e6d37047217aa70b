//! The MCAP log of one episode for Foxglove: observations (the clouds as the models see them:
//! cropped and voxel-downsampled, in metres), sampled poses, denoising
//! trajectories and the physics replay, with Foxglove's well-known schemas in JSON encoding
//! (the schema texts `edf-data` bundles, as `edf_sim::eval::replay` uses them).
//!
//! Timeline, per task step `k` starting at `T_k` (log times in nanoseconds):
//!
//! | topic | schema | when |
//! |---|---|---|
//! | `/step` | JSON `{step, object, phase}` | `T_k` |
//! | `/pick/scene_cloud`, `/place/scene_cloud` | `foxglove.PointCloud` (frame `world`) | `T_k` |
//! | `/pick/grasp_cloud`, `/place/grasp_cloud` | `foxglove.PointCloud` (frames `pick_tcp`, `place_tcp`) | `T_k`, `T_k + 1 s` |
//! | `/pick/trajectory`, `/place/trajectory` | `foxglove.PosesInFrame` (all samples) | spread over `[T_k, T_k + 1 s)`, `[T_k + 1 s, T_k + 2 s)` |
//! | `/pick/samples`, `/place/samples` | `foxglove.PosesInFrame` (final samples) | `T_k + 1 s`, `T_k + 2 s` |
//! | `/pick/chosen`, `/place/chosen` | `foxglove.PosesInFrame` (the executed pose) | as the samples |
//! | `/tf` | `foxglove.FrameTransform`: `world → pick_tcp / place_tcp` (chosen poses), then every object and `palm`, `left_finger`, `right_finger` over the physics replay | from `T_k + 2 s` |
//! | `/phase` | JSON `{phase}` | at each phase change of the replay |

use std::collections::BTreeMap;
use std::io::{Cursor, Seek, Write};
use std::path::Path;

use anyhow::{Context, Result};
use base64::Engine as _;
use edf_lie::Se3;
use edf_sim::eval::Trace;
use edf_sim::scene::Scene;
use mcap::records::MessageHeader;
use nalgebra::Isometry3;
use serde_json::{Value, json};

use super::policy::StageSample;
use edf_data::atomic::write_file;

const FRAME_TRANSFORM_SCHEMA: &str =
    include_str!("../../../data/src/schemas/foxglove.FrameTransform.json");
const POINT_CLOUD_SCHEMA: &str = include_str!("../../../data/src/schemas/foxglove.PointCloud.json");
const POSES_SCHEMA: &str = include_str!("../../../data/src/schemas/foxglove.PosesInFrame.json");

/// Time given to each stage's denoising trajectory in the log (s).
pub const SAMPLING_SPAN: f64 = 1.0;

/// A point cloud as the log stores it: what the models see (cropped and voxel-downsampled),
/// in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct LogCloud {
    /// Positions (m).
    pub points: Vec<[f64; 3]>,
    /// RGB in `[0, 1]`.
    pub colors: Vec<[f64; 3]>,
}

impl LogCloud {
    /// A model input cloud (`edf_model::Cloud`, internal units) in metres.
    pub fn from_model(c: &edf_model::Cloud, unit_per_metre: f64) -> Self {
        Self {
            points: c
                .positions()
                .iter()
                .map(|p| p.map(|v| v / unit_per_metre))
                .collect(),
            colors: c.colors().to_vec(),
        }
    }
}

/// What one task step contributes to the log.
pub struct StepLog {
    /// Step index.
    pub step: usize,
    /// Scene cloud of the pick (world frame).
    pub pick_scene: LogCloud,
    /// Grasp cloud of the pick (TCP frame).
    pub pick_grasp: LogCloud,
    /// Scene cloud of the place (without the held object).
    pub place_scene: LogCloud,
    /// Pick samples.
    pub pick: StageSample,
    /// Place samples and the in-hand grasp cloud they were sampled for.
    pub place: Option<(StageSample, LogCloud)>,
    /// The physics replay of the step.
    pub trace: Trace,
}

fn ns(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

fn stamp(t: f64) -> Value {
    let n = ns(t);
    json!({ "sec": n / 1_000_000_000, "nsec": n % 1_000_000_000 })
}

fn pose_json(p: &Isometry3<f64>) -> Value {
    let q = p.rotation.quaternion();
    let v = p.translation.vector;
    json!({
        "position": { "x": v.x, "y": v.y, "z": v.z },
        "orientation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
    })
}

fn transform(t: f64, child: &str, p: &Isometry3<f64>) -> Value {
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

fn poses(t: f64, ps: &[Isometry3<f64>]) -> Value {
    json!({
        "timestamp": stamp(t),
        "frame_id": "world",
        "poses": ps.iter().map(pose_json).collect::<Vec<_>>(),
    })
}

fn cloud(t: f64, frame: &str, c: &LogCloud) -> Value {
    let mut data = Vec::with_capacity(c.points.len() * 28);
    for (p, rgb) in c.points.iter().zip(&c.colors) {
        for v in [p[0], p[1], p[2], rgb[0], rgb[1], rgb[2], 1.0] {
            data.extend_from_slice(&(v as f32).to_le_bytes());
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
        "pose": pose_json(&Isometry3::identity()),
        "point_stride": 28,
        "fields": fields,
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    })
}

fn isos(ps: &[Se3]) -> Vec<Isometry3<f64>> {
    ps.iter().map(Se3::to_isometry).collect()
}

struct Log<W: Write + Seek> {
    m: mcap::Writer<W>,
    channels: BTreeMap<&'static str, u16>,
    seq: u32,
}

impl<W: Write + Seek> Log<W> {
    fn write(&mut self, topic: &'static str, t: f64, v: &Value) -> Result<()> {
        let ch = self.channels[topic];
        self.seq += 1;
        self.m.write_to_known_channel(
            &MessageHeader {
                channel_id: ch,
                sequence: self.seq,
                log_time: ns(t),
                publish_time: ns(t),
            },
            v.to_string().as_bytes(),
        )?;
        Ok(())
    }

    /// One stage: trajectory over `[t0, t0 + SAMPLING_SPAN)`, final samples and the chosen
    /// pose at the end.
    fn stage(&mut self, name: &str, t0: f64, s: &StageSample, grasp: &LogCloud) -> Result<f64> {
        let topic = |suffix: &str| -> &'static str {
            match (name, suffix) {
                ("pick", "trajectory") => "/pick/trajectory",
                ("pick", "samples") => "/pick/samples",
                ("pick", "chosen") => "/pick/chosen",
                ("pick", _) => "/pick/grasp_cloud",
                (_, "trajectory") => "/place/trajectory",
                (_, "samples") => "/place/samples",
                (_, "chosen") => "/place/chosen",
                _ => "/place/grasp_cloud",
            }
        };
        let frame = if name == "pick" {
            "pick_tcp"
        } else {
            "place_tcp"
        };
        self.write(topic("grasp_cloud"), t0, &cloud(t0, frame, grasp))?;
        if let Some(tr) = &s.trajectory {
            let n = tr.frames.len().max(1) as f64;
            for (i, f) in tr.frames.iter().enumerate() {
                let t = t0 + SAMPLING_SPAN * i as f64 / n;
                self.write(topic("trajectory"), t, &poses(t, &isos(&f.poses)))?;
            }
        }
        let t1 = t0 + SAMPLING_SPAN;
        self.write(topic("samples"), t1, &poses(t1, &isos(&s.poses)))?;
        self.write(topic("chosen"), t1, &poses(t1, &[s.best]))?;
        self.write("/tf", t1, &transform(t1, frame, &s.best))?;
        Ok(t1)
    }
}

/// Encodes the log of one episode into any seekable writer.
///
/// # Errors
/// When the MCAP writer fails.
pub fn encode_episode_log<W: Write + Seek>(w: W, scene: &Scene, steps: &[StepLog]) -> Result<()> {
    let mut m = mcap::Writer::new(w)?;
    let tf = m.add_schema(
        "foxglove.FrameTransform",
        "jsonschema",
        FRAME_TRANSFORM_SCHEMA.as_bytes(),
    )?;
    let pc = m.add_schema(
        "foxglove.PointCloud",
        "jsonschema",
        POINT_CLOUD_SCHEMA.as_bytes(),
    )?;
    let ps = m.add_schema(
        "foxglove.PosesInFrame",
        "jsonschema",
        POSES_SCHEMA.as_bytes(),
    )?;
    let none = BTreeMap::new();
    let mut channels = BTreeMap::new();
    for (topic, schema) in [
        ("/step", 0),
        ("/phase", 0),
        ("/tf", tf),
        ("/pick/scene_cloud", pc),
        ("/place/scene_cloud", pc),
        ("/pick/grasp_cloud", pc),
        ("/place/grasp_cloud", pc),
        ("/pick/trajectory", ps),
        ("/place/trajectory", ps),
        ("/pick/samples", ps),
        ("/place/samples", ps),
        ("/pick/chosen", ps),
        ("/place/chosen", ps),
    ] {
        channels.insert(topic, m.add_channel(schema, topic, "json", &none)?);
    }
    let mut log = Log {
        m,
        channels,
        seq: 0,
    };
    let mut t0 = 0.0;
    for s in steps {
        log.write("/step", t0, &json!({ "step": s.step, "phase": "sampling" }))?;
        log.write("/pick/scene_cloud", t0, &cloud(t0, "world", &s.pick_scene))?;
        log.write(
            "/place/scene_cloud",
            t0,
            &cloud(t0, "world", &s.place_scene),
        )?;
        let mut t = log.stage("pick", t0, &s.pick, &s.pick_grasp)?;
        if let Some((p, g)) = &s.place {
            t = log.stage("place", t, p, g)?;
        }
        let sim0 = t;
        let mut last_phase = "";
        let mut end = sim0;
        for f in &s.trace.frames {
            let ft = sim0 + f.time;
            if f.phase != last_phase {
                log.write("/phase", ft, &json!({ "phase": f.phase }))?;
                last_phase = f.phase;
            }
            for (o, p) in scene.objects.iter().zip(&f.objects) {
                log.write("/tf", ft, &transform(ft, &o.name, p))?;
            }
            if let Some(g) = &f.gripper {
                for (name, p) in ["palm", "left_finger", "right_finger"].iter().zip(g) {
                    log.write("/tf", ft, &transform(ft, name, p))?;
                }
            }
            end = ft;
        }
        t0 = end + 0.5;
    }
    log.m.finish()?;
    Ok(())
}

/// Writes the log of one episode to `path` atomically.
///
/// # Errors
/// When encoding or the write fails; the message names the file.
pub fn write_episode_log(path: &Path, scene: &Scene, steps: &[StepLog]) -> Result<()> {
    let mut buf = Cursor::new(Vec::new());
    encode_episode_log(&mut buf, scene, steps)
        .with_context(|| format!("encoding {}", path.display()))?;
    Ok(write_file(path, &buf.into_inner())?)
}
