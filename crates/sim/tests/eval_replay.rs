//! MCAP replays of an evaluated step read back with the `mcap` crate.

use edf_data::foxglove::{Schema, validate};
use edf_sim::camera::{CameraRig, RenderConfig};
use edf_sim::demo::{DemoNoise, script_step};
use edf_sim::eval::replay::encode_replay;
use edf_sim::eval::{EvalParams, Evaluator, Trace};
use edf_sim::scene::Scene;
use edf_sim::spec::ObjectKind;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use std::collections::{BTreeMap, BTreeSet};

#[test]
fn replay_holds_every_recorded_pose_and_the_cloud() {
    let task = Task::BottlesOnShelf;
    let spec =
        EpisodeSpec::generate(EpisodeId::try_new(task, Scenario::Default, Split::Eval, 0).unwrap())
            .unwrap();
    let scene = Scene::build(&spec);
    let ev = Evaluator::new(task, EvalParams::default());
    let mut rng = spec.id.oracle_rng();
    let s = script_step(
        &spec,
        &scene,
        0,
        ev.gripper(),
        &DemoNoise::default(),
        &mut rng,
    )
    .unwrap();
    let mut trace = Trace::default();
    ev.evaluate_step(
        &spec,
        &scene,
        0,
        &s.pick_tcp,
        &s.place_tcp,
        Some(&mut trace),
    )
    .unwrap();
    assert!(trace.frames.len() > 100, "{} frames", trace.frames.len());
    let times: Vec<f64> = trace.frames.iter().map(|f| f.time).collect();
    assert!(times.windows(2).all(|w| w[0] < w[1]));
    let cfg = RenderConfig {
        width: 16,
        height: 12,
        ..RenderConfig::default()
    };
    let cloud = CameraRig::ceiling(16, 12)
        .scene_cloud(&scene, &cfg, &[])
        .unwrap();
    let mut buf = std::io::Cursor::new(Vec::new());
    encode_replay(&mut buf, &scene, ev.gripper(), &cloud, &trace).unwrap();
    let bytes = buf.into_inner();
    let mut per_topic: BTreeMap<String, usize> = BTreeMap::new();
    let mut tf_frames = BTreeSet::new();
    let mut updates = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if m.channel.topic == "/tf" {
            assert_eq!(v["parent_frame_id"], "world");
            tf_frames.insert(v["child_frame_id"].as_str().unwrap().to_owned());
        }
        if m.channel.topic.starts_with("/scene/") || m.channel.topic == "/scene" {
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(schema.name, "foxglove.SceneUpdate");
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(m.channel.message_encoding, "json");
            assert_eq!(m.log_time, 0);
            validate(Schema::SceneUpdate, &v).unwrap();
            updates.insert(m.channel.topic.clone(), v);
        }
        *per_topic.entry(m.channel.topic.clone()).or_insert(0) += 1;
    }
    // One entity per body with geometry (every object but the floor, then the three gripper
    // links), each in a frame that /tf moves.
    let drawn: Vec<&str> = scene
        .objects
        .iter()
        .filter(|o| o.kind != ObjectKind::Floor)
        .map(|o| o.name.as_str())
        .chain(["palm", "left_finger", "right_finger"])
        .collect();
    assert!(drawn.len() >= 6, "{drawn:?}");
    for topic in ["/scene", "/scene/collision"] {
        assert_eq!(per_topic[topic], 1, "{topic}");
        let entities = updates[topic]["entities"].as_array().unwrap();
        let ids: Vec<&str> = entities.iter().map(|e| e["id"].as_str().unwrap()).collect();
        assert_eq!(ids, drawn, "{topic}");
        for e in entities {
            let frame = e["frame_id"].as_str().unwrap();
            assert_eq!(frame, e["id"]);
            assert!(tf_frames.contains(frame), "{topic}: {frame} not in /tf");
            assert_eq!(e["frame_locked"], true);
            let n: usize = ["cubes", "spheres", "cylinders", "triangles"]
                .iter()
                .map(|k| e[k].as_array().unwrap().len())
                .sum();
            assert!(n > 0, "{topic}: {frame} draws nothing");
        }
    }
    // The palm is the URDF's two boxes (flange and hand body), in the palm frame.
    let palm = &updates["/scene"]["entities"][drawn.len() - 3];
    assert_eq!(palm["id"], "palm");
    let sizes: Vec<[f64; 3]> = palm["cubes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| ["x", "y", "z"].map(|k| c["size"][k].as_f64().unwrap()))
        .collect();
    assert_eq!(sizes.len(), 2);
    assert!((sizes[1][1] - 0.208).abs() < 1e-12 && (sizes[1][2] - 0.066).abs() < 1e-12);
    let with_gripper = trace.frames.iter().filter(|f| f.gripper.is_some()).count();
    assert_eq!(
        per_topic["/tf"],
        trace.frames.len() * scene.objects.len() + 3 * with_gripper
    );
    assert_eq!(per_topic["/scene_cloud"], 1);
    assert!(per_topic["/phase"] >= 5, "{per_topic:?}");
}

/// A whole episode can be recorded (every step, for `edf-calibrate --replay`): the three bowls'
/// frames follow one another on one clock, and recording does not change the outcome.
#[test]
fn a_whole_episode_is_traced_on_one_clock() {
    let task = Task::BowlsOnDishes;
    let spec =
        EpisodeSpec::generate(EpisodeId::try_new(task, Scenario::Default, Split::Eval, 0).unwrap())
            .unwrap();
    let ev = Evaluator::new(task, EvalParams::default());
    let mut trace = Trace::default();
    let traced = ev
        .oracle_episode_traced(&spec, &DemoNoise::default(), &mut trace)
        .unwrap();
    let plain = ev.oracle_episode(&spec, &DemoNoise::default()).unwrap();
    assert_eq!(traced, plain);
    assert_eq!(traced.steps.len(), 3);
    let times: Vec<f64> = trace.frames.iter().map(|f| f.time).collect();
    assert!(times.windows(2).all(|w| w[0] < w[1]), "times go back");
    // Every step's pregrasp phase shows up, one after another.
    let starts = trace
        .frames
        .windows(2)
        .filter(|w| w[0].phase != "pregrasp" && w[1].phase == "pregrasp")
        .count();
    assert!(starts >= 2, "{starts} later steps");
}
