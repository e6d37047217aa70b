//! `infer.mcap`: the input clouds and the ranked poses of one `edf infer` call, for Foxglove,
//! with Foxglove's well-known schemas in JSON encoding (`edf_data::foxglove`), all at time 0:
//!
//! | topic | schema | content |
//! |---|---|---|
//! | `/scene_cloud` | `foxglove.PointCloud` (frame `world`) | the scene cloud after the workspace crop |
//! | `/grasp_cloud` | `foxglove.PointCloud` (frame `tcp`) | the grasp cloud after its crop |
//! | `/samples` | `foxglove.PosesInFrame` | every final sample |
//! | `/ranked` | `foxglove.PosesInFrame` | the kept samples, lowest critic energy first |
//! | `/chosen` | `foxglove.PosesInFrame` | the executed pose |
//! | `/tf` | `foxglove.FrameTransform` | `world → tcp` at the chosen pose (the grasp cloud shows there) |
//! | `/ranking` | JSON `{stage, ranked: [{rank, sample, energy}], chosen}` | the energies |

use std::io::{Cursor, Seek, Write};
use std::path::Path;

use anyhow::{Context, Result};
use edf_data::PointCloud;
use edf_data::atomic::write_file;
use edf_data::foxglove::{FoxgloveWriter, Schema, json};
use nalgebra::Isometry3;
use serde_json::json;

use crate::eval::policy::StageSample;
use crate::run::Stage;

/// The topics of `infer.mcap`, in channel order.
pub const TOPICS: [&str; 7] = [
    "/scene_cloud",
    "/grasp_cloud",
    "/samples",
    "/ranked",
    "/chosen",
    "/tf",
    "/ranking",
];

fn cloud_points(c: &PointCloud) -> impl ExactSizeIterator<Item = [f32; 6]> + '_ {
    c.points()
        .iter()
        .zip(c.colors())
        .map(|(p, rgb)| [p.x, p.y, p.z, rgb[0], rgb[1], rgb[2]])
}

/// Encodes the log into `w`.
///
/// # Errors
/// The MCAP writer's.
pub fn encode_infer_log<W: Write + Seek>(
    w: W,
    stage: Stage,
    scene: &PointCloud,
    grasp: &PointCloud,
    s: &StageSample,
) -> Result<()> {
    let mut m = FoxgloveWriter::new(w)?;
    let schemas = [
        Some(Schema::PointCloud),
        Some(Schema::PointCloud),
        Some(Schema::PosesInFrame),
        Some(Schema::PosesInFrame),
        Some(Schema::PosesInFrame),
        Some(Schema::FrameTransform),
        None,
    ];
    for (t, sc) in TOPICS.iter().zip(schemas) {
        m.add_channel(t, sc)?;
    }
    let mut log = |topic: &str, v: serde_json::Value| -> Result<()> {
        m.log(topic, 0.0, v.to_string().as_bytes())?;
        Ok(())
    };
    log(
        "/scene_cloud",
        json::point_cloud(0.0, "world", cloud_points(scene)),
    )?;
    log(
        "/grasp_cloud",
        json::point_cloud(0.0, "tcp", cloud_points(grasp)),
    )?;
    let all: Vec<Isometry3<f64>> = s.poses.iter().map(|p| p.to_isometry()).collect();
    log("/samples", json::poses_in_frame(0.0, &all))?;
    let ranked: Vec<Isometry3<f64>> = s.kept.iter().map(|k| k.pose.to_isometry()).collect();
    log("/ranked", json::poses_in_frame(0.0, &ranked))?;
    log("/chosen", json::poses_in_frame(0.0, &[s.best]))?;
    log("/tf", json::frame_transform(0.0, "tcp", &s.best))?;
    let entries: Vec<serde_json::Value> = s
        .kept
        .iter()
        .enumerate()
        .map(|(rank, k)| json!({ "rank": rank, "sample": k.index, "energy": k.energy }))
        .collect();
    log(
        "/ranking",
        json!({ "stage": stage.name(), "ranked": entries, "chosen": s.chosen }),
    )?;
    m.finish()?;
    Ok(())
}

/// Writes the log to `path` atomically.
///
/// # Errors
/// Encoding or writing failing; the message names the file.
pub fn write_infer_log(
    path: &Path,
    stage: Stage,
    scene: &PointCloud,
    grasp: &PointCloud,
    s: &StageSample,
) -> Result<()> {
    let mut buf = Cursor::new(Vec::new());
    encode_infer_log(&mut buf, stage, scene, grasp, s)
        .with_context(|| format!("encoding {}", path.display()))?;
    Ok(write_file(path, &buf.into_inner())?)
}
