//! MCAP replays of an evaluated step: object and gripper poses over time plus the scene cloud,
//! with Foxglove's well-known schemas (JSON encoding), so Foxglove's 3D panel plays them.
//!
//! `edf-data`'s MCAP writer only writes demonstration datasets (fixed topics, one message set
//! per demonstration) and keeps its schema constants private, so this module writes the file
//! with the `mcap` crate directly, reusing `edf-data`'s bundled schema texts
//! (`crates/data/src/schemas/`). Layout: topic `/tf` (`foxglove.FrameTransform`, one message
//! per body and frame, parent `world`, child = the object's name or `palm`, `left_finger`,
//! `right_finger`), topic `/scene_cloud` (`foxglove.PointCloud`, frame `world`, one message at
//! t = 0; fields `x, y, z, red, green, blue, alpha` as `FLOAT32`) and topic `/phase`
//! (schemaless JSON `{"phase": ...}` at each phase change). Log times are the
//! simulated times in nanoseconds.

use super::EvalError;
use super::world::Trace;
use crate::scene::Scene;
use base64::Engine as _;
use edf_data::PointCloud;
use mcap::records::MessageHeader;
use nalgebra::Isometry3;
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::path::Path;

const FRAME_TRANSFORM_SCHEMA: &str =
    include_str!("../../../data/src/schemas/foxglove.FrameTransform.json");
const POINT_CLOUD_SCHEMA: &str = include_str!("../../../data/src/schemas/foxglove.PointCloud.json");

fn stamp(t: f64) -> serde_json::Value {
    let ns = (t.max(0.0) * 1e9).round() as u64;
    serde_json::json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn transform(t: f64, child: &str, p: &Isometry3<f64>) -> serde_json::Value {
    let q = p.rotation.quaternion();
    let v = p.translation.vector;
    serde_json::json!({
        "timestamp": stamp(t),
        "parent_frame_id": "world",
        "child_frame_id": child,
        "translation": { "x": v.x, "y": v.y, "z": v.z },
        "rotation": { "x": q.i, "y": q.j, "z": q.k, "w": q.w },
    })
}

fn cloud_message(cloud: &PointCloud) -> serde_json::Value {
    let mut data = Vec::with_capacity(cloud.len() * 28);
    for (p, c) in cloud.points().iter().zip(cloud.colors()) {
        for v in [p.x, p.y, p.z, c[0], c[1], c[2], 1.0] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    let fields: Vec<serde_json::Value> = ["x", "y", "z", "red", "green", "blue", "alpha"]
        .iter()
        .enumerate()
        .map(|(k, n)| serde_json::json!({ "name": n, "offset": 4 * k, "type": 7 }))
        .collect();
    serde_json::json!({
        "timestamp": stamp(0.0),
        "frame_id": "world",
        "pose": {
            "position": { "x": 0.0, "y": 0.0, "z": 0.0 },
            "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 },
        },
        "point_stride": 28,
        "fields": fields,
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    })
}

/// Writes a replay of `trace` (recorded by [`super::Evaluator::evaluate_step`]) into any
/// seekable writer.
///
/// # Errors
/// [`EvalError::Replay`] when the MCAP writer fails.
pub fn encode_replay<W: Write + Seek>(
    w: W,
    scene: &Scene,
    cloud: &PointCloud,
    trace: &Trace,
) -> Result<(), EvalError> {
    let err = |e: mcap::McapError| EvalError::Replay {
        path: "<writer>".to_owned(),
        message: e.to_string(),
    };
    let mut m = mcap::Writer::new(w).map_err(err)?;
    let tf_schema = m
        .add_schema(
            "foxglove.FrameTransform",
            "jsonschema",
            FRAME_TRANSFORM_SCHEMA.as_bytes(),
        )
        .map_err(err)?;
    let pc_schema = m
        .add_schema(
            "foxglove.PointCloud",
            "jsonschema",
            POINT_CLOUD_SCHEMA.as_bytes(),
        )
        .map_err(err)?;
    let none = BTreeMap::new();
    let tf = m
        .add_channel(tf_schema, "/tf", "json", &none)
        .map_err(err)?;
    let pc = m
        .add_channel(pc_schema, "/scene_cloud", "json", &none)
        .map_err(err)?;
    let phase = m.add_channel(0, "/phase", "json", &none).map_err(err)?;
    let mut seq = 0u32;
    let mut write = |m: &mut mcap::Writer<W>, ch: u16, t: f64, v: &serde_json::Value| {
        let ns = (t.max(0.0) * 1e9).round() as u64;
        seq += 1;
        m.write_to_known_channel(
            &MessageHeader {
                channel_id: ch,
                sequence: seq,
                log_time: ns,
                publish_time: ns,
            },
            v.to_string().as_bytes(),
        )
    };
    write(&mut m, pc, 0.0, &cloud_message(cloud)).map_err(err)?;
    let mut last_phase = "";
    for f in &trace.frames {
        if f.phase != last_phase {
            write(
                &mut m,
                phase,
                f.time,
                &serde_json::json!({ "phase": f.phase }),
            )
            .map_err(err)?;
            last_phase = f.phase;
        }
        for (o, p) in scene.objects.iter().zip(&f.objects) {
            write(&mut m, tf, f.time, &transform(f.time, &o.name, p)).map_err(err)?;
        }
        if let Some(g) = &f.gripper {
            for (name, p) in ["palm", "left_finger", "right_finger"].iter().zip(g) {
                write(&mut m, tf, f.time, &transform(f.time, name, p)).map_err(err)?;
            }
        }
    }
    m.finish().map_err(err)?;
    Ok(())
}

/// Writes a replay to `path` atomically (temporary file in the same folder, then rename).
///
/// # Errors
/// [`EvalError::Replay`] naming the file.
pub fn write_replay(
    path: &Path,
    scene: &Scene,
    cloud: &PointCloud,
    trace: &Trace,
) -> Result<(), EvalError> {
    let err = |m: String| EvalError::Replay {
        path: path.display().to_string(),
        message: m,
    };
    edf_data::atomic::write_atomically(path, |w| encode_replay(w, scene, cloud, trace))
        .map_err(|e| err(e.to_string()))
}
