//! `edf eval` end to end on a tiny untrained run (one episode, three samples, two Langevin
//! steps per schedule piece), its error messages, and the place stage's observation.

use std::path::Path;

mod common;
use common::tiny_run;

use edf_cli::eval::report::{REPORT_CSV, REPORT_JSON, REPORT_MD, Report};
use edf_cli::eval::{EvalArgs, run};
use edf_cli::run::{ModelId, PresetName, RunDir};
use edf_sim::spec::Task;

fn quick(run: &Path, out: &Path) -> EvalArgs {
    EvalArgs {
        record_every: 2,
        ..common::quick_eval(run, out)
    }
}

#[test]
fn eval_writes_a_report_that_parses_runs_both_stages_and_refuses_bad_inputs() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    tiny_run(&run_dir);
    scripted_pick_runs_the_place_stage(&run_dir, &tmp.path().join("scripted"));
    oracle_policy_is_the_scripted_oracle(&run_dir, &tmp.path().join("oracle"));
    let out = tmp.path().join("report");
    run(&quick(&run_dir, &out)).unwrap();

    let report: Report =
        serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap();
    assert_eq!(report.scenarios.len(), 1);
    assert!(report.complete);
    let sc = &report.scenarios[0];
    assert_eq!((sc.scenario.as_str(), sc.episodes), ("default", 1));
    assert_eq!(sc.pick.trials, 1);
    let ep = &report.episodes[0][0];
    assert_eq!(ep.result.index, 0);
    assert_eq!(ep.steps.len(), 1);
    let pick = &ep.steps[0].pick;
    assert_eq!(pick.samples.len(), 3);
    assert_eq!(pick.kept.len(), 1, "3 samples, 1 dropped at each end");
    assert!(pick.samples.iter().flatten().all(|v| v.is_finite()));
    assert_eq!(pick.chosen, pick.samples[pick.kept[0].0]);
    // Success and failure are consistent with the evaluator's verdict.
    assert_eq!(ep.result.pick_success, ep.steps[0].outcome.pick_success);
    assert_eq!(ep.result.failure.is_none(), ep.result.success);
    assert_eq!(ep.steps[0].place.is_some(), ep.result.pick_success);
    assert_eq!(report.settings.langevin_steps, 8);

    let csv = std::fs::read_to_string(out.join(REPORT_CSV)).unwrap();
    assert_eq!(csv.lines().count(), 2);
    assert!(
        csv.lines().nth(1).unwrap().starts_with("default,1,"),
        "{csv}"
    );
    let md = std::fs::read_to_string(out.join(REPORT_MD)).unwrap();
    assert!(md.contains("| default | 1 |"), "{md}");

    // The PNG of the pick samples: two 480 × 360 panels.
    let png = out.join("default/episode_0000_step_0_pick.png");
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&png).unwrap()));
    let info = dec.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (960, 360));
    // The MCAP log: every topic of the pick and the physics replay is there.
    let bytes = std::fs::read(out.join("default/episode_0000.mcap")).unwrap();
    let mut topics = std::collections::BTreeMap::<String, usize>::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        assert!(v.is_object());
        *topics.entry(m.channel.topic.clone()).or_default() += 1;
    }
    for t in [
        "/pick/scene_cloud",
        "/pick/grasp_cloud",
        "/pick/samples",
        "/pick/chosen",
        "/tf",
    ] {
        assert!(topics.contains_key(t), "{t} missing: {topics:?}");
    }
    // 2 steps per piece × 4 pieces, recorded every 2 steps: the initial poses and 4 frames.
    assert_eq!(topics["/pick/trajectory"], 5, "{topics:?}");
    // The bodies' geometry, once per layer.
    assert_eq!(
        (topics["/scene"], topics["/scene/collision"]),
        (1, 1),
        "{topics:?}"
    );
    assert!(topics["/tf"] > 10 && topics["/phase"] >= 1, "{topics:?}");
    // Nothing half-written.
    for e in walk(&out) {
        assert!(!e.ends_with(".tmp"), "{e}");
    }

    // --resume keeps the episodes of the report and runs none again.
    let mut a = quick(&run_dir, &out);
    a.resume = true;
    run(&a).unwrap();
    let resumed: Report =
        serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap();
    assert_eq!(resumed, report);
    a.pick_samples = 4;
    let e = format!("{:#}", run(&a).unwrap_err());
    assert!(
        e.contains("--resume") && e.contains("other settings"),
        "{e}"
    );

    // Errors name what is wrong and what to run.
    let err = |a: &EvalArgs| format!("{:#}", run(a).unwrap_err());
    let mut a = quick(&run_dir, &out);
    a.scenario = "kitchen".into();
    let e = err(&a);
    assert!(
        e.contains("kitchen") && e.contains("unseen-poses") && e.contains("all"),
        "{e}"
    );
    let mut a = quick(&run_dir, &out);
    a.task = Some(Task::BowlsOnDishes);
    let e = err(&a);
    assert!(
        e.contains("mug-on-hanger") && e.contains("cargo xtask train --task bowls-on-dishes"),
        "{e}"
    );
    let e = err(&quick(&tmp.path().join("nothing"), &out));
    assert!(
        e.contains("run.json") && e.contains("cargo xtask train"),
        "{e}"
    );
    let e = err(&quick(&run_dir, &tmp.path().join("fixtures/x")));
    assert!(e.contains("fixtures"), "{e}");
    let mut a = quick(&run_dir, &out);
    a.pick_samples = 2;
    let e = err(&a);
    assert!(
        e.contains("--pick-samples 2") && e.contains("at least 3"),
        "{e}"
    );
    let mut a = quick(&run_dir, &out);
    a.schedule = "fast".into();
    assert!(err(&a).contains("real-server"));
    // A run description that does not match its checkpoints (another preset).
    let run = RunDir::new(&run_dir);
    let mut info = run.read_info().unwrap();
    info.preset = PresetName::Reference;
    run.write_info(&info).unwrap();
    let e = err(&quick(&run_dir, &out));
    assert!(
        e.contains("pick-low") && e.contains("checkpoint.json") && e.contains("cargo xtask train"),
        "{e}"
    );
    // A corrupt manifest.
    info.preset = PresetName::Cpu;
    run.write_info(&info).unwrap();
    std::fs::write(
        run.model_dir(ModelId::all()[4]).join("checkpoint.json"),
        b"{ not json",
    )
    .unwrap();
    let e = err(&quick(&run_dir, &out));
    assert!(e.contains("place-high") && e.contains("corrupt"), "{e}");
    // A corrupt tensor file (an earlier model than the broken manifest).
    let dir = run.model_dir(ModelId::all()[1]);
    let tensors = edf_cli::checkpoint::read_manifest(&dir).unwrap().tensors;
    std::fs::write(dir.join(&tensors), b"not safetensors").unwrap();
    let e = err(&quick(&run_dir, &out));
    assert!(e.contains("pick-high") && e.contains(&tensors), "{e}");
    // The report of the successful run above was not touched by the failed ones.
    let again: Report =
        serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap();
    assert_eq!(again, report);
}

fn walk(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p.display().to_string());
        }
    }
    out
}

/// `--scripted-pick`: the place stage runs from the measured in-hand pose.
/// `--policy oracle` runs the scripted oracle through the same runner: its verdict is the
/// oracle episode's, its stages are scripted, and the report says which policy ran.
fn oracle_policy_is_the_scripted_oracle(run_dir: &Path, out: &Path) {
    use edf_sim::eval::{EvalParams, Evaluator};
    use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split};
    let mut a = quick(run_dir, out);
    a.policy = edf_cli::eval::policies::PolicyKind::Oracle;
    run(&a).unwrap();
    let report: Report =
        serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap();
    assert_eq!(report.settings.policy, "oracle");
    let ep = &report.episodes[0][0];
    let spec = EpisodeSpec::generate(
        EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 0).unwrap(),
    )
    .unwrap();
    let expected = Evaluator::new(Task::MugOnHanger, EvalParams::default())
        .oracle_episode(&spec, &Default::default())
        .unwrap();
    assert_eq!(ep.result.success, expected.place_success());
    assert_eq!(ep.result.failure.as_deref(), expected.failure_label());
    let step = &ep.steps[0];
    assert_eq!(step.pick.source, "scripted");
    let place = step
        .place
        .as_ref()
        .expect("the oracle's pick holds the mug");
    assert_eq!(place.source, "scripted");
    assert_eq!(
        step.outcome.final_pose,
        expected.steps[0].place.as_ref().map(|p| p.final_pose)
    );
    assert!(out.join("default/episode_0000.mcap").exists());
    assert!(out.join("default/episode_0000_step_0_place.png").exists());
}

fn scripted_pick_runs_the_place_stage(run_dir: &Path, out: &Path) {
    let mut a = quick(run_dir, out);
    a.scripted_pick = true;
    a.no_png = true;
    a.place_samples = 5;
    run(&a).unwrap();
    let report: Report =
        serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap();
    assert!(report.settings.scripted_pick);
    let step = &report.episodes[0][0].steps[0];
    assert_eq!(step.pick.source, "scripted");
    assert!(step.pick.samples.is_empty() && step.pick.energy.is_none());
    // The oracle's pick of eval episode 0 holds the mug, so the place was sampled for the
    // measured in-hand pose and executed.
    assert!(step.outcome.pick_success, "{:?}", step.outcome);
    let place = step.place.as_ref().expect("a place stage");
    assert_eq!((place.source.as_str(), place.samples.len()), ("policy", 5));
    // The observed collision check (on by default) counted every sample, and the executed
    // one is the first kept sample with the fewest collisions.
    assert_eq!(report.settings.collision_radius_mm, 1.5);
    assert_eq!(place.collisions.len(), 5);
    let order: Vec<usize> = place.kept.iter().map(|k| k.0).collect();
    let expect = edf_model::feasibility::first_feasible(&order, &place.collisions).unwrap();
    // ... then pushed out of the observed scene by translation alone (15 mm at most).
    let pushed = place.pushed_m.expect("the push-out is on by default");
    assert!((0.0..=0.015).contains(&pushed), "{pushed}");
    let (c, e) = (place.chosen, place.samples[expect]);
    assert_eq!(c[..4], e[..4], "the push-out keeps the rotation");
    let d = ((c[4] - e[4]).powi(2) + (c[5] - e[5]).powi(2) + (c[6] - e[6]).powi(2)).sqrt();
    assert!((d - pushed).abs() < 1e-9, "moved {d}, recorded {pushed}");
    let chosen_energy = place.kept.iter().find(|k| k.0 == expect).unwrap().1;
    assert_eq!(place.energy, Some(chosen_energy));
    assert!(
        step.pick.collisions.is_empty(),
        "the pick runs no collision check"
    );
    assert!(step.in_hand.is_some() && step.grasp_opening.unwrap() > 0.0);
    assert!(step.outcome.place_success.is_some() && step.outcome.final_pose.is_some());
    let bytes = std::fs::read(out.join("default/episode_0000.mcap")).unwrap();
    let mut topics = std::collections::BTreeSet::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        topics.insert(m.unwrap().channel.topic.clone());
    }
    for t in [
        "/place/scene_cloud",
        "/place/grasp_cloud",
        "/place/trajectory",
        "/place/samples",
        "/place/chosen",
    ] {
        assert!(topics.contains(t), "{t} missing: {topics:?}");
    }
    let md = std::fs::read_to_string(out.join(REPORT_MD)).unwrap();
    assert!(md.contains("scripted oracle"), "{md}");
    assert!(md.contains("keeps 1.5 mm from"), "{md}");

    // Without the check, the critic's first choice is executed and nothing is counted.
    let mut off = a.clone();
    off.collision_radius_mm = 0.0;
    off.push_out_mm = 0.0;
    off.out = Some(out.with_extension("nocheck"));
    run(&off).unwrap();
    let report: Report = serde_json::from_slice(
        &std::fs::read(out.with_extension("nocheck").join(REPORT_JSON)).unwrap(),
    )
    .unwrap();
    let place = report.episodes[0][0].steps[0].place.clone().unwrap();
    assert!(place.collisions.is_empty() && place.pushed_m.is_none());
    assert_eq!(place.chosen, place.samples[place.kept[0].0]);
    let mut bad = a;
    bad.collision_radius_mm = -1.0;
    let e = run(&bad).unwrap_err().to_string();
    assert!(e.contains("--collision-radius-mm -1"), "{e}");
    bad.collision_radius_mm = 1.5;
    bad.push_out_mm = 51.0;
    let e = run(&bad).unwrap_err().to_string();
    assert!(e.contains("--push-out-mm 51"), "{e}");
}
