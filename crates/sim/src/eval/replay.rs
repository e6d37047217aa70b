//! MCAP replays of an evaluated step: object and gripper poses over time, their geometry and
//! the scene cloud, with Foxglove's well-known schemas (JSON encoding), so Foxglove's 3D panel
//! plays them.
//!
//! Written with `edf-data`'s Foxglove writer ([`edf_data::foxglove`], which owns the schemas
//! and the channel and message plumbing). Layout: topic `/tf` (`foxglove.FrameTransform`, one
//! message per body and frame, parent `world`, child = the object's name or `palm`,
//! `left_finger`, `right_finger`), topics `/scene` and `/scene/collision`
//! (`foxglove.SceneUpdate`, one message each at t = 0: every body's render, resp. collision,
//! geometry as one frame-locked entity in the body's `/tf` frame, see [`crate::foxglove`]),
//! topic `/scene_cloud` (`foxglove.PointCloud`, frame `world`, one message at t = 0; fields
//! `x, y, z, red, green, blue, alpha` as `FLOAT32`) and topic `/phase` (schemaless JSON
//! `{"phase": ...}` at each phase change). Log times are the simulated times in nanoseconds;
//! MCAP sequences count the messages from 1.

use super::EvalError;
use super::world::Trace;
use crate::foxglove::{GRIPPER_FRAMES, Layer, scene_updates};
use crate::gripper::Gripper;
use crate::scene::Scene;
use edf_data::PointCloud;
use edf_data::foxglove::{FoxgloveWriter, Schema, json};
use std::io::{Seek, Write};
use std::path::Path;

/// Writes a replay of `trace` (recorded by [`super::Evaluator::evaluate_step`]) into any
/// seekable writer; `gripper` is the evaluator's ([`super::Evaluator::gripper`]), whose links
/// the trace moves.
///
/// # Errors
/// [`EvalError::Replay`] when the MCAP writer fails; [`EvalError::Convert`] for a shape that
/// cannot be drawn.
pub fn encode_replay<W: Write + Seek>(
    w: W,
    scene: &Scene,
    gripper: &Gripper,
    cloud: &PointCloud,
    trace: &Trace,
) -> Result<(), EvalError> {
    let err = |e: mcap::McapError| EvalError::Replay {
        path: "<writer>".to_owned(),
        message: e.to_string(),
    };
    let mut m = FoxgloveWriter::new(w).map_err(err)?;
    m.add_schema(Schema::FrameTransform).map_err(err)?;
    m.add_schema(Schema::PointCloud).map_err(err)?;
    m.add_channel("/tf", Some(Schema::FrameTransform))
        .map_err(err)?;
    m.add_channel("/scene_cloud", Some(Schema::PointCloud))
        .map_err(err)?;
    m.add_channel("/phase", None).map_err(err)?;
    for layer in Layer::ALL {
        m.add_channel(layer.topic(), Some(Schema::SceneUpdate))
            .map_err(err)?;
    }
    let write = |m: &mut FoxgloveWriter<W>, topic: &str, t: f64, v: &serde_json::Value| {
        m.log(topic, t, v.to_string().as_bytes())
    };
    let points = cloud
        .points()
        .iter()
        .zip(cloud.colors())
        .map(|(p, c)| [p.x, p.y, p.z, c[0], c[1], c[2]]);
    write(
        &mut m,
        "/scene_cloud",
        0.0,
        &json::point_cloud(0.0, "world", points),
    )
    .map_err(err)?;
    for (topic, update) in scene_updates(0.0, scene, gripper)? {
        write(&mut m, topic, 0.0, &update).map_err(err)?;
    }
    let mut last_phase = "";
    for f in &trace.frames {
        if f.phase != last_phase {
            write(
                &mut m,
                "/phase",
                f.time,
                &serde_json::json!({ "phase": f.phase }),
            )
            .map_err(err)?;
            last_phase = f.phase;
        }
        for (o, p) in scene.objects.iter().zip(&f.objects) {
            write(
                &mut m,
                "/tf",
                f.time,
                &json::frame_transform(f.time, &o.name, p),
            )
            .map_err(err)?;
        }
        if let Some(g) = &f.gripper {
            for (name, p) in GRIPPER_FRAMES.iter().zip(g) {
                write(
                    &mut m,
                    "/tf",
                    f.time,
                    &json::frame_transform(f.time, name, p),
                )
                .map_err(err)?;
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
    gripper: &Gripper,
    cloud: &PointCloud,
    trace: &Trace,
) -> Result<(), EvalError> {
    let err = |m: String| EvalError::Replay {
        path: path.display().to_string(),
        message: m,
    };
    edf_data::atomic::write_atomically(path, |w| encode_replay(w, scene, gripper, cloud, trace))
        .map_err(|e| err(e.to_string()))
}
