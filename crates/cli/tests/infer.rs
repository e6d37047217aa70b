//! `edf infer` end to end on a tiny untrained run: a PLY round trip for the pick (default
//! grasp cloud) and the place (given grasp cloud), determinism by seed, the MCAP log, and
//! every bad-cloud error naming the file.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::tiny_run;

use edf_cli::infer::{INFER_JSON, INFER_MCAP, InferReport, POSE_FORMAT};
use edf_data::{PlyFormat, PointCloud, write_ply};
use nalgebra::Point3;

/// A small table with a box on it (world frame, metres), scaled by `scale`.
fn scene(scale: f32) -> PointCloud {
    let mut points = Vec::new();
    let mut colors = Vec::new();
    for i in 0..20 {
        for j in 0..20 {
            let (x, y) = (-0.2 + 0.02 * i as f32, -0.2 + 0.02 * j as f32);
            points.push(Point3::new(x, y, 0.0) * scale);
            colors.push([0.8, 0.7, 0.6]);
            if i % 4 == 0 && j % 4 == 0 && x.abs() < 0.1 && y.abs() < 0.1 {
                points.push(Point3::new(x * 0.5, y * 0.5, 0.08) * scale);
                colors.push([0.9, 0.1, 0.1]);
            }
        }
    }
    PointCloud::try_new(points, colors, None).unwrap()
}

/// A held object's cloud below the fingertips and finger points (TCP frame, metres).
fn grasp() -> PointCloud {
    let mut points = Vec::new();
    for k in 0..60 {
        let a = k as f32 * 0.3;
        points.push(Point3::new(
            0.03 * a.cos(),
            0.03 * a.sin(),
            0.02 + 0.001 * k as f32,
        ));
        points.push(Point3::new(
            0.0,
            if k % 2 == 0 { 0.04 } else { -0.04 },
            -0.01 * (k % 5) as f32,
        ));
    }
    let n = points.len();
    PointCloud::try_new(points, vec![[0.3, 0.3, 0.9]; n], None).unwrap()
}

fn edf(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_edf"))
        .args(args)
        .output()
        .expect("the edf binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `edf infer` with the quick settings; returns the output.
fn infer(
    run: &Path,
    stage: &str,
    scene: &Path,
    grasp: Option<&Path>,
    seed: u64,
    out: &Path,
) -> std::process::Output {
    let seed = seed.to_string();
    let mut a = vec![
        "infer",
        "--run",
        s(run),
        "--stage",
        stage,
        "--scene",
        s(scene),
        "--seed",
        &seed,
        "--samples",
        "4",
        "--drop-lowest",
        "1",
        "--drop-highest",
        "1",
        "--langevin-steps",
        "1",
        "--out",
        s(out),
    ];
    if let Some(g) = grasp {
        a.extend(["--grasp", s(g)]);
    }
    edf(&a)
}

fn report(out: &Path) -> (InferReport, serde_json::Value) {
    let bytes = std::fs::read(out.join(INFER_JSON)).unwrap();
    let r: InferReport = serde_json::from_slice(&bytes).unwrap();
    let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    // Everything but the wall times is a function of the inputs and the seed.
    v.as_object_mut().unwrap().remove("timings");
    (r, v)
}

fn ok(o: &std::process::Output) {
    assert!(
        o.status.success(),
        "edf infer failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn infer_round_trips_ply_clouds_deterministically() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    tiny_run(&run);
    let scene_ply = tmp.path().join("scene.ply");
    write_ply(&scene_ply, &scene(1.0), PlyFormat::Ascii).unwrap();
    let grasp_ply = tmp.path().join("grasp.ply");
    write_ply(&grasp_ply, &grasp(), PlyFormat::BinaryLittleEndian).unwrap();

    let outs: Vec<PathBuf> = ["a", "b", "c"].iter().map(|n| tmp.path().join(n)).collect();
    ok(&infer(&run, "pick", &scene_ply, None, 7, &outs[0]));
    ok(&infer(&run, "pick", &scene_ply, None, 7, &outs[1]));
    ok(&infer(&run, "pick", &scene_ply, None, 8, &outs[2]));
    let (r, a) = report(&outs[0]);
    let (_, b) = report(&outs[1]);
    let (_, c) = report(&outs[2]);
    assert_eq!(a, b, "the same seed gives the same JSON");
    assert_ne!(
        a["samples_all"], c["samples_all"],
        "another seed samples other poses"
    );
    assert_eq!(
        (r.seed, r.samples, r.pose_format.as_str()),
        (7, 4, POSE_FORMAT)
    );
    assert_eq!(r.scene.points, scene(1.0).len());
    assert_eq!(r.scene.points_in_crop, r.scene.points);
    assert!(r.grasp.source.starts_with("default:"), "{}", r.grasp.source);
    assert!(r.grasp.points > 0);
    assert_eq!(r.samples_all.len(), 4);
    assert_eq!(r.ranked.len(), 2, "4 samples, one dropped at each end");
    assert!(r.ranked.windows(2).all(|w| w[0].energy <= w[1].energy));
    for e in &r.ranked {
        assert_eq!(e.pose, r.samples_all[e.sample]);
        let q = &e.pose[..4];
        let norm: f64 = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-9 && q[0] >= 0.0, "{:?}", e.pose);
    }
    assert_eq!(
        r.chosen.pose, r.ranked[r.chosen.rank].pose,
        "no push-out at the pick"
    );
    assert!(r.timings.total_s >= r.timings.sample_s);
    let mcap = std::fs::read(outs[0].join(INFER_MCAP)).unwrap();
    let topics: Vec<String> = mcap::MessageStream::new(&mcap)
        .unwrap()
        .map(|m| m.unwrap().channel.topic.clone())
        .collect();
    assert_eq!(topics, edf_cli::infer::log::TOPICS.map(String::from));
    // The log's scene cloud reads back as the input (the PLY's f32 points).
    let back =
        edf_data::input::decode_mcap_cloud(&mcap, "infer.mcap", Some("/scene_cloud"), 0).unwrap();
    let input: Vec<[f64; 3]> = scene(1.0)
        .points()
        .iter()
        .map(|p| [p.x, p.y, p.z].map(f64::from))
        .collect();
    assert_eq!(back.points, input);

    // The place, with its grasp cloud, runs the collision check on every sample.
    let place = tmp.path().join("place");
    ok(&infer(
        &run,
        "place",
        &scene_ply,
        Some(&grasp_ply),
        1,
        &place,
    ));
    let (p, _) = report(&place);
    assert_eq!(p.grasp.source, grasp_ply.display().to_string());
    assert!(p.ranked.iter().all(|e| e.collisions.is_some()));
    assert!(p.chosen.pushed_m.is_some());
    // Same scene cloud, same digest.
    assert_eq!(p.scene_id, r.scene_id);
}

#[test]
fn bad_clouds_are_refused_with_the_file_and_the_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    tiny_run(&run);
    let good = tmp.path().join("good.ply");
    write_ply(&good, &scene(1.0), PlyFormat::Ascii).unwrap();
    let header = |n: usize| {
        format!(
            "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\n\
             property float z\nend_header\n"
        )
    };
    let cases: Vec<(&str, String, &[&str])> = vec![
        ("empty.ply", header(0), &["the scene cloud is empty"]),
        (
            "nan.ply",
            format!("{}0 0 0\n0.1 nan 0\n", header(2)),
            &["point 1", "non-finite"],
        ),
        (
            "cm.ply",
            String::new(),
            &["looks like centimetres", "divide by 100"],
        ),
        (
            "mm.ply",
            String::new(),
            &["looks like millimetres", "divide by 1000"],
        ),
        (
            "far.ply",
            format!("{}5 5 5\n5.1 5 5\n", header(2)),
            &["none of the 2 points", "world frame"],
        ),
        ("bad.ply", "ply\nformat ascii 1.0\n".into(), &["end_header"]),
    ];
    for (name, text, expect) in cases {
        let path = tmp.path().join(name);
        match name {
            "cm.ply" => write_ply(&path, &scene(100.0), PlyFormat::Ascii).unwrap(),
            "mm.ply" => write_ply(&path, &scene(1000.0), PlyFormat::BinaryLittleEndian).unwrap(),
            _ => std::fs::write(&path, text).unwrap(),
        }
        let o = infer(&run, "pick", &path, None, 0, &tmp.path().join("out"));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name} was accepted");
        assert!(err.contains(&path.display().to_string()), "{name}: {err}");
        for e in expect {
            assert!(err.contains(e), "{name}: expected {e:?} in {err}");
        }
        assert!(!tmp.path().join("out").join(INFER_JSON).exists());
    }
    // A grasp cloud with no point where the place encoder looks (behind the palm).
    let behind = tmp.path().join("behind.ply");
    std::fs::write(&behind, format!("{}0 0 -0.15\n0.01 0 -0.15\n", header(2))).unwrap();
    let o = infer(
        &run,
        "place",
        &good,
        Some(&behind),
        0,
        &tmp.path().join("out"),
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("behind.ply") && err.contains("grasp cloud") && err.contains("TCP frame"),
        "{err}"
    );
    // The place needs the held object's cloud.
    let o = infer(&run, "place", &good, None, 0, &tmp.path().join("out"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--grasp is required"),
        "{err}"
    );
}
