//! The MCAP log of one episode for Foxglove: observations (the clouds as the models see them:
//! cropped and voxel-downsampled, in metres), sampled poses, denoising
//! trajectories and the physics replay, with Foxglove's well-known schemas in JSON encoding,
//! written with `edf-data`'s Foxglove writer ([`edf_data::foxglove`], as
//! `edf_sim::eval::replay` is).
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
//! | `/tf` | `foxglove.FrameTransform`: `world →` every object where the step starts (the first frame of its replay) | `T_k` |
//! | `/tf` | `foxglove.FrameTransform`: `world → pick_tcp / place_tcp` (chosen poses), then every object and `palm`, `left_finger`, `right_finger` over the physics replay | from `T_k + 1 s` |
//! | `/phase` | JSON `{phase}` | at each phase change of the replay |
//! | `/scene`, `/scene/collision` | `foxglove.SceneUpdate`: every body's render (resp. collision) geometry, one frame-locked entity per object and gripper link in its `/tf` frame ([`edf_sim::foxglove`]) | once, at 0 |
//! | `/arm` | `foxglove.SceneUpdate`: the arm's capsules, one entity per actuated link frame (`panda_link0 … panda_link7`; `edf_motion::Arm::frames`) (arm mode only) | once, at 0 |
//! | `/arm/joint_states` | JSON `{name, position}` (rad) at each waypoint of the planned trajectory (arm mode only) | spread over `[T_k + 2 s, T_k + 2 s + ARM_SPAN)`, before the physics replay |
//! | `/tf` | `foxglove.FrameTransform`: `world → panda_link0 … panda_link7` as the evaluator simulated the arm (arm mode only; `Frame::arm`) | over the physics replay's `arm` phase and, carried through the pick (`--arm-through pick`), the pick's phases |
//! | `/tf` | the same frames at each planned waypoint, for a replay without a simulated arm | as the joint states |

use std::io::{Cursor, Seek, Write};
use std::path::Path;

use anyhow::{Context, Result};
use edf_data::foxglove::{FoxgloveWriter, Schema, json};
use edf_lie::Se3;
use edf_motion::Arm;
use edf_sim::eval::Trace;
use edf_sim::foxglove::{GRIPPER_FRAMES, Layer, capsule_entities, scene_updates};
use edf_sim::gripper::Gripper;
use edf_sim::scene::Scene;
use nalgebra::Isometry3;
use serde_json::{Value, json};

use super::policy::StageSample;
use edf_data::atomic::write_file;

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

fn poses(t: f64, ps: &[Isometry3<f64>]) -> Value {
    json::poses_in_frame(t, ps)
}

fn transform(t: f64, child: &str, p: &Isometry3<f64>) -> Value {
    json::frame_transform(t, child, p)
}

fn cloud(t: f64, frame: &str, c: &LogCloud) -> Value {
    let points = c
        .points
        .iter()
        .zip(&c.colors)
        .map(|(p, rgb)| [p[0], p[1], p[2], rgb[0], rgb[1], rgb[2]].map(|v| v as f32));
    json::point_cloud(t, frame, points)
}

fn isos(ps: &[Se3]) -> Vec<Isometry3<f64>> {
    ps.iter().map(Se3::to_isometry).collect()
}

struct Log<W: Write + Seek> {
    m: FoxgloveWriter<W>,
}

impl<W: Write + Seek> Log<W> {
    fn write(&mut self, topic: &'static str, t: f64, v: &Value) -> Result<()> {
        self.m.log(topic, t, v.to_string().as_bytes())?;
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

/// Encodes the log of one episode into any seekable writer; `gripper` is the evaluator's,
/// whose links the traces move.
///
/// # Errors
/// When the MCAP writer fails or a shape cannot be drawn.
pub fn encode_episode_log<W: Write + Seek>(
    w: W,
    scene: &Scene,
    gripper: &Gripper,
    arm: Option<&Arm>,
    steps: &[StepLog],
) -> Result<()> {
    let mut m = FoxgloveWriter::new(w)?;
    for schema in [
        Schema::FrameTransform,
        Schema::PointCloud,
        Schema::PosesInFrame,
        Schema::SceneUpdate,
    ] {
        m.add_schema(schema)?;
    }
    let (tf, pc, ps) = (
        Some(Schema::FrameTransform),
        Some(Schema::PointCloud),
        Some(Schema::PosesInFrame),
    );
    for (topic, schema) in [
        ("/step", None),
        ("/phase", None),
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
        m.add_channel(topic, schema)?;
    }
    for layer in Layer::ALL {
        m.add_channel(layer.topic(), Some(Schema::SceneUpdate))?;
    }
    if arm.is_some() {
        m.add_channel("/arm", Some(Schema::SceneUpdate))?;
        m.add_channel("/arm/joint_states", None)?;
    }
    let mut log = Log { m };
    if let Some(arm) = arm {
        log.write("/arm", 0.0, &json::scene_update(0.0, &arm_entities(arm)?))?;
    }
    // The bodies are the same over the episode (later steps move them, /tf follows): their
    // geometry is written once.
    for (topic, update) in scene_updates(0.0, scene, gripper)? {
        log.write(topic, 0.0, &update)?;
    }
    let mut t0 = 0.0;
    for s in steps {
        log.write("/step", t0, &json!({ "step": s.step, "phase": "sampling" }))?;
        log.write("/pick/scene_cloud", t0, &cloud(t0, "world", &s.pick_scene))?;
        log.write(
            "/place/scene_cloud",
            t0,
            &cloud(t0, "world", &s.place_scene),
        )?;
        // The objects where the step starts, so that they are drawn during the sampling too.
        if let Some(f) = s.trace.frames.first() {
            for (o, p) in scene.objects.iter().zip(&f.objects) {
                log.write("/tf", t0, &transform(t0, &o.name, p))?;
            }
        }
        let mut t = log.stage("pick", t0, &s.pick, &s.pick_grasp)?;
        if let Some((p, g)) = &s.place {
            t = log.stage("place", t, p, g)?;
        }
        // The simulated arm's links move on /tf over the physics replay; the planned
        // trajectory moves them beforehand only when the replay has no arm (a log written from
        // a plan the evaluator did not simulate).
        let simulated = s.trace.frames.iter().any(|f| f.arm.is_some());
        if let (Some(arm), Some(plan)) = (arm, &s.pick.arm) {
            let n = plan.waypoints.len().max(1) as f64;
            for (i, q) in plan.waypoints.iter().enumerate() {
                let tw = t + ARM_SPAN * i as f64 / n;
                let names: Vec<&str> = arm.joints.iter().map(|j| j.name.as_str()).collect();
                log.write(
                    "/arm/joint_states",
                    tw,
                    &json!({ "name": names, "position": q }),
                )?;
                if !simulated {
                    for (k, f) in arm.kinematics(q).frames.iter().enumerate() {
                        log.write("/tf", tw, &transform(tw, &arm.frames[k], &f.to_isometry()))?;
                    }
                }
            }
            t += ARM_SPAN;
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
                for (name, p) in GRIPPER_FRAMES.iter().zip(g) {
                    log.write("/tf", ft, &transform(ft, name, p))?;
                }
            }
            if let (Some(arm), Some(frames)) = (arm, &f.arm) {
                for (name, p) in arm.frames.iter().zip(frames) {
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

/// Log time the planned arm trajectory of an arm-mode pick takes (s).
pub const ARM_SPAN: f64 = 2.0;

/// The arm's capsules as entities, one per actuated frame, named by its link (the `/tf` frames
/// the log moves along the plan).
fn arm_entities(arm: &Arm) -> Result<Vec<edf_data::foxglove::scene::Entity>> {
    let links: Vec<(String, Vec<_>)> = arm
        .frames
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let caps = arm
                .capsules
                .iter()
                .filter(|c| c.frame == k)
                .map(|c| (c.a.into(), c.b.into(), c.radius))
                .collect();
            (name.clone(), caps)
        })
        .collect();
    Ok(capsule_entities(&links)?)
}

/// Writes the log of one episode to `path` atomically.
///
/// # Errors
/// When encoding or the write fails; the message names the file.
pub fn write_episode_log(
    path: &Path,
    scene: &Scene,
    gripper: &Gripper,
    arm: Option<&Arm>,
    steps: &[StepLog],
) -> Result<()> {
    let mut buf = Cursor::new(Vec::new());
    encode_episode_log(&mut buf, scene, gripper, arm, steps)
        .with_context(|| format!("encoding {}", path.display()))?;
    Ok(write_file(path, &buf.into_inner())?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use edf_data::foxglove::validate;
    use edf_sim::eval::Frame;
    use edf_sim::spec::{EpisodeId, EpisodeSpec, ObjectKind, Scenario, Split, Task};
    use std::collections::{BTreeMap, BTreeSet};
    use std::time::Duration;

    fn sample(best: Isometry3<f64>) -> StageSample {
        StageSample {
            poses: vec![Se3::from_isometry(&best)],
            kept: Vec::new(),
            collisions: Vec::new(),
            chosen: 0,
            best,
            pushed: None,
            trajectory: None,
            encode_time: Duration::ZERO,
            sample_time: Duration::ZERO,
            rank_time: Duration::ZERO,
            arm: None,
        }
    }

    #[test]
    fn the_log_draws_every_body_once_in_a_frame_that_tf_moves() {
        let id = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 0).unwrap();
        let scene = Scene::build(&EpisodeSpec::generate(id).unwrap());
        let gripper = Gripper::franka();
        let cloud = LogCloud {
            points: vec![[0.0, 0.0, 0.0]],
            colors: vec![[0.5; 3]],
        };
        let poses: Vec<Isometry3<f64>> = scene.objects.iter().map(|o| o.pose).collect();
        let frame = |time: f64, gripper: bool| Frame {
            time,
            phase: if gripper { "grasp" } else { "setup" },
            objects: poses.clone(),
            gripper: gripper.then(|| [Isometry3::translation(0.0, 0.0, 0.3); 3]),
            arm: None,
        };
        let tcp = Isometry3::translation(0.0, 0.0, 0.2);
        let steps = [StepLog {
            step: 0,
            pick_scene: cloud.clone(),
            pick_grasp: cloud.clone(),
            place_scene: cloud.clone(),
            pick: sample(tcp),
            place: Some((sample(tcp), cloud)),
            trace: Trace {
                frames: vec![frame(0.0, false), frame(0.1, true), frame(0.2, true)],
            },
        }];
        let mut buf = Cursor::new(Vec::new());
        encode_episode_log(&mut buf, &scene, &gripper, None, &steps).unwrap();
        let bytes = buf.into_inner();
        let mut tf = BTreeSet::new();
        let mut tf_at_start = BTreeSet::new();
        let mut updates = BTreeMap::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            if let Some(s) = m.channel.schema.as_ref() {
                let schema = Schema::of_name(&s.name).unwrap();
                validate(schema, &v).unwrap_or_else(|e| panic!("{}: {e}", m.channel.topic));
            }
            match m.channel.topic.as_str() {
                "/tf" => {
                    let f = v["child_frame_id"].as_str().unwrap().to_owned();
                    if m.log_time == 0 {
                        tf_at_start.insert(f.clone());
                    }
                    tf.insert(f);
                }
                t @ ("/scene" | "/scene/collision") => {
                    let s = m.channel.schema.as_ref().unwrap();
                    assert_eq!(
                        (s.name.as_str(), s.encoding.as_str()),
                        ("foxglove.SceneUpdate", "jsonschema")
                    );
                    assert_eq!(m.channel.message_encoding, "json");
                    assert_eq!(m.log_time, 0);
                    assert!(updates.insert(t.to_owned(), v).is_none(), "{t} twice");
                }
                _ => {}
            }
        }
        let bodies: Vec<&str> = scene
            .objects
            .iter()
            .filter(|o| o.kind != ObjectKind::Floor)
            .map(|o| o.name.as_str())
            .chain(GRIPPER_FRAMES)
            .collect();
        assert_eq!(updates.len(), 2);
        for (topic, u) in &updates {
            let entities = u["entities"].as_array().unwrap();
            let ids: Vec<&str> = entities.iter().map(|e| e["id"].as_str().unwrap()).collect();
            assert_eq!(ids, bodies, "{topic}");
            for e in entities {
                let f = e["frame_id"].as_str().unwrap();
                assert!(tf.contains(f), "{topic}: frame {f} is not in /tf ({tf:?})");
                // The objects are placed from the start, for the sampling stages.
                let object = !GRIPPER_FRAMES.contains(&f);
                assert_eq!(tf_at_start.contains(f), object, "{topic}: {f} at 0");
            }
        }
    }

    #[test]
    fn an_arm_mode_log_draws_the_arm_and_moves_its_links_along_the_plan() {
        let id = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 0).unwrap();
        let scene = Scene::build(&EpisodeSpec::generate(id).unwrap());
        let gripper = Gripper::franka();
        let arm = Arm::panda().with_base(crate::eval::arm::base_pose([-0.6, 0.0, 0.0]));
        let cloud = LogCloud {
            points: vec![[0.0, 0.0, 0.0]],
            colors: vec![[0.5; 3]],
        };
        let tcp = Isometry3::translation(0.0, 0.0, 0.2);
        let mut pick = sample(tcp);
        let q1: Vec<f64> = edf_motion::PANDA_READY.iter().map(|v| v + 0.1).collect();
        pick.arm = Some(crate::eval::policy::ArmRecord {
            planner: "joint".into(),
            candidate: 0,
            plan_s: 1.0,
            optimizations: 1,
            tcp_path_m: 0.1,
            joint_path_rad: 0.2,
            min_clearance_m: 0.05,
            energy: 1.0,
            waypoints: vec![edf_motion::PANDA_READY.to_vec(), q1.clone()],
        });
        let steps = [StepLog {
            step: 0,
            pick_scene: cloud.clone(),
            pick_grasp: cloud.clone(),
            place_scene: cloud,
            pick,
            place: None,
            trace: Trace { frames: vec![] },
        }];
        let mut buf = Cursor::new(Vec::new());
        encode_episode_log(&mut buf, &scene, &gripper, Some(&arm), &steps).unwrap();
        let bytes = buf.into_inner();
        let (mut entities, mut states, mut link7) = (Vec::new(), Vec::new(), Vec::new());
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            if let Some(s) = m.channel.schema.as_ref() {
                let schema = Schema::of_name(&s.name).unwrap();
                validate(schema, &v).unwrap_or_else(|e| panic!("{}: {e}", m.channel.topic));
            }
            match m.channel.topic.as_str() {
                "/arm" => {
                    entities = v["entities"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|e| e["frame_id"].as_str().unwrap().to_owned())
                        .collect();
                }
                "/arm/joint_states" => states.push(v),
                "/tf" if v["child_frame_id"] == "panda_link7" => {
                    let t = &v["translation"];
                    link7.push([
                        t["x"].as_f64().unwrap(),
                        t["y"].as_f64().unwrap(),
                        t["z"].as_f64().unwrap(),
                    ]);
                }
                _ => {}
            }
        }
        assert_eq!(entities, arm.frames, "one entity per link frame");
        assert_eq!(arm.frames[0], "panda_link0");
        assert_eq!(arm.frames[7], "panda_link7");
        assert_eq!(states.len(), 2);
        assert_eq!(states[1]["name"][6], "panda_joint7");
        let q: Vec<f64> = states[1]["position"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(q, q1);
        let expect = *arm.kinematics(&q1).frames[7].translation();
        assert_eq!(link7.len(), 2);
        assert!((nalgebra::Vector3::from(link7[1]) - expect).norm() < 1e-9);

        // With the arm simulated, its links move as the replay's frames say, not as planned.
        let poses: Vec<Isometry3<f64>> = scene.objects.iter().map(|o| o.pose).collect();
        let sim: Vec<Isometry3<f64>> = (0..8)
            .map(|k| Isometry3::translation(0.01 * k as f64, 0.5, 0.0))
            .collect();
        let mut steps = steps;
        steps[0].trace = Trace {
            frames: [0.0, 0.1, 0.2]
                .into_iter()
                .map(|time| Frame {
                    time,
                    phase: "arm",
                    objects: poses.clone(),
                    gripper: None,
                    arm: Some(sim.clone()),
                })
                .collect(),
        };
        let mut buf = Cursor::new(Vec::new());
        encode_episode_log(&mut buf, &scene, &gripper, Some(&arm), &steps).unwrap();
        let bytes = buf.into_inner();
        let mut link7 = Vec::new();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            if m.channel.topic == "/tf" && v["child_frame_id"] == "panda_link7" {
                link7.push(v["translation"]["x"].as_f64().unwrap());
            }
        }
        assert_eq!(link7, vec![0.01 * 7.0; 3]);
    }
}
