//! End-to-end smoke run through the real code path: one scripted, physics-filtered
//! demonstration at a low camera resolution, one optimizer step for each of the six models, the
//! run's files, resume and the refusal of clashing settings, export and reload, then one
//! evaluation episode with the exported models (few samples, a short schedule).

use std::path::Path;

mod common;

use edf_cli::checkpoint::ModelSet;
use edf_cli::run::{ModelId, PresetName, RunDir};
use edf_cli::train::{ExportArgs, TrainArgs, export_run, run};
use edf_sim::spec::Task;

fn args(out: &Path) -> TrainArgs {
    TrainArgs {
        task: Task::MugOnHanger,
        preset: PresetName::Cpu,
        out: Some(out.to_owned()),
        seed: 7,
        demos: Some(1),
        steps: Some(1),
        place_steps: None,
        place_width: None,
        place_scale_augment: None,
        ema: None,
        critic_steps: Some(1),
        only: Vec::new(),
        jobs: None,
        lr: None,
        origins: None,
        place_origins: None,
        checkpoint_every: 1,
        camera: Some([64, 48]),
        quiet: true,
        model: edf_cli::run::ModelKind::Edf,
        segmentation: None,
    }
}

#[test]
fn train_one_step_per_model_then_resume_export_and_reload() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    run(&args(&out)).expect("training runs");
    let r = RunDir::new(&out);
    assert!(r.dataset_path().exists());
    let info = r.read_info().unwrap();
    assert_eq!((info.demos, info.camera), (1, [64, 48]));
    for id in ModelId::all() {
        let d = r.model_dir(id);
        for f in ["checkpoint.json", "metrics.jsonl", "loss.png"] {
            assert!(d.join(f).exists(), "{id}: {f} missing");
        }
        let metrics = std::fs::read_to_string(d.join("metrics.jsonl")).unwrap();
        assert_eq!(metrics.lines().count(), 1, "{id}: one step recorded");
        let line: serde_json::Value =
            serde_json::from_str(metrics.lines().next().unwrap()).unwrap();
        assert!(line["loss"].as_f64().unwrap().is_finite());
    }
    // A finished run resumes as a no-op; other settings are refused, naming run.json.
    run(&args(&out)).expect("resume of a finished run");
    let mut other = args(&out);
    other.seed = 8;
    let err = run(&other).unwrap_err().to_string();
    assert!(
        err.contains("run.json") && err.contains("--seed 8"),
        "{err}"
    );
    let mut other = args(&out);
    other.only = vec!["pick-medium".into()];
    assert!(run(&other).unwrap_err().to_string().contains("pick-medium"));
    // Export drops the optimizer state and still loads as a full model set.
    let shipped = dir.path().join("shipped");
    export_run(&ExportArgs {
        run: out.clone(),
        out: shipped.clone(),
        force: false,
    })
    .unwrap();
    let full = std::fs::metadata(
        r.model_dir(ModelId::all()[0])
            .join("step_00000001.safetensors"),
    )
    .unwrap()
    .len();
    let small = std::fs::metadata(
        RunDir::new(&shipped)
            .model_dir(ModelId::all()[0])
            .join("weights.safetensors"),
    )
    .unwrap()
    .len();
    assert!(
        small * 3 < full,
        "export keeps parameters only ({small} vs {full} bytes)"
    );
    ModelSet::load(&RunDir::new(&shipped)).expect("exported models load");

    let report = dir.path().join("report");
    edf_cli::eval::run(&common::quick_eval(&shipped, &report)).expect("one evaluation episode");
    let json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(report.join(edf_cli::eval::report::REPORT_JSON)).unwrap(),
    )
    .unwrap();
    assert_eq!(json["scenarios"][0]["episodes"], 1, "{json}");

    // The diagnoses run on the tiny run: recall on its demonstration and one held-out one,
    // selection on an episode whose pick is the oracle's (so that a place is sampled).
    let rows = edf_cli::diagnose::recall(&edf_cli::diagnose::RecallArgs {
        run: out.clone(),
        held_out: 1,
        steps: 2,
        dtau: 0.02,
        only: Vec::new(),
        out: None,
        seed: 0,
    })
    .expect("recall on the tiny run");
    assert_eq!(rows.len(), 8, "4 score models × (1 train + 1 held-out)");
    let recall_only = |only: &[&str]| {
        edf_cli::diagnose::recall(&edf_cli::diagnose::RecallArgs {
            run: out.clone(),
            held_out: 0,
            steps: 1,
            dtau: 0.02,
            only: only.iter().map(|s| s.to_string()).collect(),
            out: None,
            seed: 0,
        })
    };
    let place = recall_only(&["place-high"]).expect("recall of one model");
    assert_eq!(place.len(), 1, "{place:?}");
    assert_eq!(place[0].model, "place-high");
    let err = recall_only(&["place-critic"]).unwrap_err().to_string();
    assert!(err.contains("--only place-critic"), "{err}");
    assert!(rows.iter().any(|r| r.set == "held-out" && r.episode == 1));
    for r in &rows {
        assert!(
            r.tcp_mm.is_finite() && r.tcp_deg.is_finite() && r.small_t_loss.is_finite(),
            "{r:?}"
        );
        assert!(r.contact_mm >= 0.0, "{r:?}");
    }
    let scripted = dir.path().join("report-scripted");
    edf_cli::eval::run(&edf_cli::eval::EvalArgs {
        run: Some(RunDir::new(&out).root().to_owned()),
        out: Some(scripted.clone()),
        episodes: 1,
        langevin_steps: Some(2),
        place_samples: 3,
        drop_lowest: Some(1),
        drop_highest: Some(1),
        scripted_pick: true,
        no_mcap: true,
        no_png: true,
        quiet: true,
        ..edf_cli::eval::EvalArgs::defaults()
    })
    .expect("one evaluation episode with the oracle's pick");
    let sel = edf_cli::diagnose::selection(&edf_cli::diagnose::SelectionArgs {
        eval: scripted.clone(),
        out: None,
        seed: 0,
        radius_mm: vec![1.5, 5.0],
        push_out_mm: 10.0,
    })
    .expect("selection on the scripted-pick episode");
    assert_eq!(sel.len(), 1);
    assert_eq!(sel[0].sample_mm.len(), 3);
    assert!(sel[0].passing <= 3 && sel[0].critic_mm >= 0.0);
    // The re-rendered place observation is the one the evaluation saw: the same collision
    // counts at the evaluation's radius, and a larger radius never counts fewer.
    let report: edf_cli::eval::report::Report =
        serde_json::from_slice(&std::fs::read(scripted.join("report.json")).unwrap()).unwrap();
    let place = report.episodes[0][0].steps[0].place.clone().unwrap();
    assert_eq!(sel[0].collisions[0], place.collisions);
    assert!(
        sel[0].collisions[0]
            .iter()
            .zip(&sel[0].collisions[1])
            .all(|(a, b)| a <= b)
    );
    assert_eq!(sel[0].feasible_kept_mm.len(), 2);
    assert!(sel[0].push_shift_mm.unwrap() <= 10.0 && sel[0].pushed_mm.unwrap() >= 0.0);

    // Training longer continues the run; step counts never shrink.
    let mut longer = args(&out);
    longer.steps = Some(2);
    longer.only = vec!["pick-low".into()];
    run(&longer).expect("extending pick-low to two steps");
    let d = r.model_dir(ModelId::all()[0]);
    let metrics = std::fs::read_to_string(d.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 2);
    assert_eq!(r.read_info().unwrap().score_steps, 2);
    let err = run(&args(&out)).unwrap_err().to_string();
    assert!(err.contains("can only grow"), "{err}");
}
