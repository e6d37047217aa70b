//! The SE(3)-DiF baseline through the command line: a tiny `edf train --model se3dif` run
//! trains both models; the same run killed (SIGKILL) after a checkpoint and started again ends
//! with the same tensors and loss history; `edf eval --run` evaluates it with the SE(3)-DiF
//! policy and writes the report, renders and MCAP logs; arguments that do not apply to a model
//! are refused with messages that name them.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use candle_core::Device;
use edf_cli::run::{ModelKind, RunDir, RunInfo, Stage};

const EDF: &str = env!("CARGO_BIN_EXE_edf");

fn train(out: &Path) -> Command {
    let mut c = Command::new(EDF);
    c.args(["train", "--model", "se3dif", "--seed", "3", "--demos", "1"])
        .args(["--steps", "3", "--origins", "4", "--camera", "64x48"])
        .args(["--checkpoint-every", "1", "--quiet", "--out"])
        .arg(out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

/// One episode of `edf eval` on `run` with two samples per stage and two Langevin steps per
/// schedule piece, plus `extra`.
fn quick_eval(run: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(EDF);
    c.args(["eval", "--episodes", "1", "--langevin-steps", "2"])
        .args(["--pick-samples", "2", "--place-samples", "2", "--quiet"])
        .args(extra)
        .arg("--run")
        .arg(run)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn run_ok(mut c: Command) -> String {
    let o = c.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "command failed: {err}");
    err
}

fn run_err(mut c: Command) -> String {
    let o = c.output().unwrap();
    assert!(!o.status.success(), "command succeeded");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Every tensor of both models' checkpoints, as bits, and the loss columns of their
/// histories.
type Snapshot = (BTreeMap<String, Vec<u32>>, Vec<String>);

fn snapshot(run: &RunDir) -> Snapshot {
    let mut tensors = BTreeMap::new();
    let mut losses = Vec::new();
    for stage in Stage::ALL {
        let dir = run.se3dif_dir(stage);
        let t = candle_core::safetensors::load(
            dir.join(edf_se3dif::checkpoint::TENSORS_FILE),
            &Device::Cpu,
        )
        .unwrap();
        for (k, v) in t {
            let v = v
                .to_dtype(candle_core::DType::F32)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            tensors.insert(
                format!("{}/{k}", stage.name()),
                v.iter().map(|x| x.to_bits()).collect(),
            );
        }
        let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
        for line in text.lines() {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            losses.push(format!(
                "{} {} {} {} {} {}",
                stage.name(),
                v["step"],
                v["example"],
                v["loss"],
                v["score_loss"],
                v["sdf_loss"]
            ));
        }
    }
    (tensors, losses)
}

fn steps_of(run: &RunDir, stage: Stage) -> u64 {
    edf_se3dif::checkpoint::steps_of(&run.se3dif_dir(stage)).unwrap_or(0)
}

#[test]
fn tiny_run_trains_resumes_identically_after_a_kill_and_evaluates() {
    let tmp = tempfile::tempdir().unwrap();
    let whole = RunDir::new(tmp.path().join("whole"));
    run_ok(train(whole.root()));
    let info = whole.read_info().unwrap();
    assert_eq!(info.model, ModelKind::Se3dif);
    assert_eq!(info.segmentation, Some(true));
    assert_eq!((info.score_steps, info.steps_of(Stage::Place)), (3, 3));
    let json = std::fs::read_to_string(whole.info_path()).unwrap();
    assert!(json.contains("\"model\": \"se3dif\""), "{json}");
    for stage in Stage::ALL {
        assert_eq!(steps_of(&whole, stage), 3);
        assert!(whole.se3dif_dir(stage).join("loss.png").exists());
    }
    let expected = snapshot(&whole);
    assert_eq!(expected.1.len(), 6);
    // Adam moments and the step count are in the checkpoint.
    assert!(
        expected
            .0
            .keys()
            .any(|k| k.starts_with("place/adam.encoder.m."))
    );

    // Killed once the pick model has a checkpoint, then run again.
    let killed = RunDir::new(tmp.path().join("killed"));
    let mut child = train(killed.root()).spawn().unwrap();
    let start = Instant::now();
    while steps_of(&killed, Stage::Pick) < 1 {
        if let Some(s) = child.try_wait().unwrap() {
            panic!("edf train ended ({s}) before the first checkpoint");
        }
        assert!(start.elapsed() < Duration::from_secs(900), "no progress");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        steps_of(&killed, Stage::Place) < 3,
        "the kill came too late"
    );
    let again = run_ok(train(killed.root()));
    assert!(again.contains("pick-se3dif"), "{again}");
    assert_eq!(snapshot(&killed), expected);
    // A finished run is not trained again.
    let third = run_ok(train(killed.root()));
    assert!(third.contains("already trained"), "{third}");

    // One episode through `edf eval`, with renders and the MCAP log.
    let out = tmp.path().join("eval");
    run_ok(quick_eval(whole.root(), &out, &[]));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["settings"]["policy"], "se3dif");
    assert_eq!(report["settings"]["segmentation"], true);
    assert_eq!(report["settings"]["langevin_steps"], 4);
    let episode = &report["episodes"][0][0];
    let pick = &episode["steps"][0]["pick"];
    assert_eq!(pick["source"], "policy");
    assert_eq!(pick["samples"].as_array().unwrap().len(), 2);
    let kept = pick["kept"].as_array().unwrap();
    assert!(kept[0][1].as_f64().unwrap() <= kept[1][1].as_f64().unwrap());
    assert!(episode["result"]["success"].is_boolean());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("SE(3)-DiF baseline"), "{md}");
    assert!(
        md.contains("SE(3)-DiF's annealed Langevin (4 steps"),
        "{md}"
    );
    assert!(
        !md.contains("critic ranking drops") && !md.contains("cascade"),
        "{md}"
    );
    let dir = out.join("default");
    assert!(dir.join("episode_0000.mcap").exists());
    assert!(dir.join("episode_0000_step_0_pick.png").exists());

    // Arm mode: the joint planner optimizes with the SE(3)-DiF pick model's energy; the pick
    // either executes a planned grasp, its motion measured against the true scene, or ends
    // with an arm label.
    let out = tmp.path().join("arm");
    let arm = [
        "--arm",
        "joint",
        "--arm-base=-0.6,0,0",
        "--no-mcap",
        "--no-png",
    ];
    run_ok(quick_eval(whole.root(), &out, &arm));
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["settings"]["policy"], "se3dif");
    assert_eq!(
        report["settings"]["arm"],
        "joint base -0.6,0,0 through the pick"
    );
    let episode = &report["episodes"][0][0];
    match episode["steps"].as_array().unwrap().first() {
        Some(step) => {
            let arm = &step["pick"]["arm"];
            assert_eq!(arm["planner"], "joint");
            assert!(arm["energy"].as_f64().unwrap().is_finite());
            assert!(step["outcome"]["arm_clearance"].as_f64().unwrap() >= 0.0);
        }
        None => {
            let f = episode["result"]["failure"].as_str().unwrap();
            assert!(
                edf_sim::eval::ArmFailure::ALL
                    .iter()
                    .any(|a| a.label() == f),
                "{f}"
            );
        }
    }
}

#[test]
fn arguments_that_do_not_apply_to_the_model_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("r");
    let mut seg = Command::new(EDF);
    seg.args(["train", "--segmentation", "on", "--out"])
        .arg(&out);
    let e = run_err(seg);
    assert!(
        e.contains("--segmentation") && e.contains("--model se3dif"),
        "{e}"
    );
    let mut critic = Command::new(EDF);
    critic
        .args(["train", "--model", "se3dif", "--critic-steps", "2", "--out"])
        .arg(&out);
    let e = run_err(critic);
    assert!(e.contains("--critic-steps") && e.contains("se3dif"), "{e}");
    let mut bad = Command::new(EDF);
    bad.args(["train", "--model", "se3dif", "--segmentation", "maybe"]);
    let e = run_err(bad);
    assert!(e.contains("--segmentation") && e.contains("maybe"), "{e}");
    assert!(!out.exists(), "a refused command wrote {}", out.display());

    // An EDF run is not an SE(3)-DiF run, in either direction.
    let edf_run = common::tiny_run(&tmp.path().join("edf"));
    let mut eval = Command::new(EDF);
    eval.args(["eval", "--policy", "se3dif", "--episodes", "1", "--run"])
        .arg(edf_run.root());
    let e = run_err(eval);
    assert!(
        e.contains("--policy se3dif") && e.contains("--model se3dif"),
        "{e}"
    );
    let mut retrain = Command::new(EDF);
    retrain
        .args(["train", "--model", "se3dif", "--demos", "1", "--out"])
        .arg(edf_run.root());
    let e = run_err(retrain);
    assert!(e.contains("--model se3dif (run: edf)"), "{e}");

    let dif = RunDir::new(tmp.path().join("dif"));
    dif.write_info(&RunInfo {
        model: ModelKind::Se3dif,
        segmentation: Some(false),
        critic_steps: 0,
        ..common::tiny_info()
    })
    .unwrap();
    let mut seg_clash = Command::new(EDF);
    seg_clash
        .args([
            "train",
            "--model",
            "se3dif",
            "--segmentation",
            "on",
            "--demos",
            "1",
        ])
        .args(["--steps", "1", "--camera", "64x48", "--out"])
        .arg(dif.root());
    let e = run_err(seg_clash);
    assert!(e.contains("--segmentation on (run: off)"), "{e}");
    let mut drop = Command::new(EDF);
    drop.args(["eval", "--drop-lowest", "1", "--episodes", "1", "--run"])
        .arg(dif.root());
    let e = run_err(drop);
    assert!(
        e.contains("--drop-lowest") && e.contains("no critic"),
        "{e}"
    );
    // Recall measures Diffusion-EDFs score models: an SE(3)-DiF run is named as such.
    let mut recall = Command::new(EDF);
    recall.args(["diagnose", "recall", "--run"]).arg(dif.root());
    let e = run_err(recall);
    assert!(e.contains("an SE(3)-DiF run"), "{e}");
    // No trained models: the message names the missing checkpoint.
    let mut missing = Command::new(EDF);
    missing
        .args(["eval", "--episodes", "1", "--run"])
        .arg(dif.root())
        .arg("--out")
        .arg(tmp.path().join("e"));
    let e = run_err(missing);
    assert!(e.contains("pick-se3dif"), "{e}");
}

/// Segmentation as the SE(3)-DiF policy applies it, on a rendered scene with distractors:
/// the whole cloud shows every distractor, and the pick's segmented cloud keeps points of the
/// target mug alone (checked against its exact geometry, not the labels); the
/// place's keeps the hanger.
#[test]
fn segmentation_by_label_keeps_the_target_alone_in_a_scene_with_distractors() {
    use edf_cli::se3dif::scene_points;
    use edf_sim::camera::RenderConfig;
    use edf_sim::observe::{Observer, grasp_render_config};
    use edf_sim::scene::Scene;
    use edf_sim::sdf::ObjectSdf;
    use edf_sim::spec::{EpisodeId, EpisodeSpec, Role, Scenario, Split, Task};
    use nalgebra::Point3;

    let task = Task::MugOnHanger;
    let id = EpisodeId::try_new(task, Scenario::UnseenDistractors, Split::Eval, 0).unwrap();
    let spec = EpisodeSpec::generate(id).unwrap();
    let scene = Scene::build(&spec);
    let cfg = RenderConfig {
        width: 128,
        height: 96,
        ..RenderConfig::default()
    };
    let observer = Observer::new(task, &cfg, &grasp_render_config());
    let gripper = edf_sim::gripper::Gripper::franka();
    let obs = observer.observe(&gripper, &spec, &scene, 0, None);
    let cloud = obs.scene_cloud().unwrap();
    let all: Vec<Point3<f64>> = cloud.points().iter().map(|p| p.cast()).collect();
    let step = obs.task_step();
    let near = |sdf: &ObjectSdf, p: &Point3<f64>| sdf.distance_and_closest(p).0 < 4e-3;

    let distractors: Vec<usize> = (0..spec.objects.len())
        .filter(|&i| spec.objects[i].role == Role::Distractor)
        .collect();
    assert!(distractors.len() >= 2, "{distractors:?}");
    let target = ObjectSdf::of_object(&scene.objects[step.object]).unwrap();
    for &d in &distractors {
        let sdf = ObjectSdf::of_object(&scene.objects[d]).unwrap();
        let seen = all
            .iter()
            .filter(|p| near(&sdf, p) && !near(&target, p))
            .count();
        assert!(
            seen >= 20,
            "distractor {d}: {seen} points in the whole cloud"
        );
    }

    let kept = scene_points(cloud, true, step.object).unwrap();
    assert!(kept.len() >= 100, "{} target points", kept.len());
    assert!(
        kept.len() < all.len() / 2,
        "{} of {}",
        kept.len(),
        all.len()
    );
    for p in &kept {
        let p = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let d = target.distance_and_closest(&p).0;
        // The rendered surface and the convex collision parts differ by a few millimetres at
        // the handle (measured: 99 % of the points within 0.5 mm, all within 9 mm); every
        // distractor of this episode is more than 15 cm from the mug.
        assert!(
            d.abs() < 1e-2,
            "kept point {p} is {d} m from the target mug"
        );
    }
    assert_eq!(
        scene_points(cloud, false, step.object).unwrap().len(),
        all.len()
    );

    // The place keeps the hanger's points (the held mug is not in the place scene cloud).
    let place = observer.place_scene_cloud(&spec, &scene, 0).unwrap();
    let hanger = scene_points(&place, true, step.target).unwrap();
    assert!(hanger.len() >= 100, "{} hanger points", hanger.len());
    assert!(hanger.len() < place.len() / 2);
}
