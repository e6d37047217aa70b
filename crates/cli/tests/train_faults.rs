//! Faults injected into `edf train`: a checkpoint prune that fails stops the training at
//! once, leftover temporary files of interrupted writes are removed, a torn last line of
//! `metrics.jsonl` (a kill while appending it) is dropped on resume, and a dataset that is not
//! the run's (other cameras, other seeds, other episodes) is refused.

use std::path::Path;

use edf_cli::run::{ModelId, PresetName, RunDir, Stage};
use edf_cli::train::{TrainArgs, run};
use edf_sim::spec::Task;

const PICK_LOW: ModelId = ModelId {
    stage: Stage::Pick,
    role: edf_cli::run::Role::Low,
};

fn args(out: &Path, steps: u64) -> TrainArgs {
    TrainArgs {
        task: Task::MugOnHanger,
        preset: PresetName::Cpu,
        out: Some(out.to_owned()),
        seed: 4,
        demos: Some(1),
        steps: Some(steps),
        place_steps: None,
        place_width: None,
        place_scale_augment: None,
        ema: None,
        critic_steps: Some(1),
        only: vec!["pick-low".into()],
        jobs: Some(1),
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

fn manifest_step(dir: &Path) -> u64 {
    edf_cli::checkpoint::read_manifest(dir).unwrap().step
}

fn metric_steps(dir: &Path) -> Vec<u64> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["step"]
                .as_u64()
                .unwrap()
        })
        .collect()
}

#[test]
fn training_faults_stop_early_lose_nothing_and_clean_up() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let r = RunDir::new(&out);
    let dir = r.model_dir(PICK_LOW);
    std::fs::create_dir_all(&dir).unwrap();
    // Leftovers of a process killed while writing, and a file the prune cannot remove (a
    // directory named like an old checkpoint).
    let orphans = [
        dir.join(".step_00000007.safetensors.4242.0.tmp"),
        dir.join(".metrics.jsonl.4242.1.tmp"),
    ];
    for o in &orphans {
        std::fs::write(o, b"half").unwrap();
    }
    let blocker = dir.join("step_00000099.safetensors");
    std::fs::create_dir_all(blocker.join("x")).unwrap();
    let e = format!("{:#}", run(&args(&out, 3)).unwrap_err());
    assert!(
        e.contains("step_00000099.safetensors") && e.contains("last good checkpoint"),
        "{e}"
    );
    for o in &orphans {
        assert!(!o.exists(), "{} left behind", o.display());
    }
    assert_eq!(manifest_step(&dir), 1, "stopped at the first failed prune");
    assert_eq!(metric_steps(&dir), [0]);

    // With the fault gone the run continues, and the history has every step once.
    std::fs::remove_dir_all(&blocker).unwrap();
    run(&args(&out, 3)).unwrap();
    assert_eq!(manifest_step(&dir), 3);
    assert_eq!(metric_steps(&dir), [0, 1, 2]);

    // A torn last line and a line of a step past the checkpoint are dropped on resume.
    let mpath = dir.join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&mpath).unwrap();
    text.push_str("{\"step\":3,\"example\":0,\"loss\":1.0,\"angular\":0.5,\"linear\":0.5,\"steps_per_second\":1.0}\n");
    text.push_str("{\"step\":4,\"exa");
    std::fs::write(&mpath, text).unwrap();
    run(&args(&out, 4)).unwrap();
    assert_eq!(manifest_step(&dir), 4);
    assert_eq!(metric_steps(&dir), [0, 1, 2, 3]);
    let last: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(&mpath)
            .unwrap()
            .lines()
            .last()
            .unwrap(),
    )
    .unwrap();
    assert_ne!(
        last["loss"], 1.0,
        "step 3 was trained again, not kept from the stale line"
    );

    // A second trainer of the model is refused while the first holds its lock.
    let lock = edf_cli::run::ModelLock::acquire(&dir).unwrap();
    let e = format!("{:#}", run(&args(&out, 5)).unwrap_err());
    assert!(
        e.contains("train.lock") && e.contains(&std::process::id().to_string()),
        "{e}"
    );
    drop(lock);
    assert_eq!(manifest_step(&dir), 4);

    // The dataset of this run, copied into runs it does not belong to.
    let ds = edf_data::read_dataset(&r.dataset_path()).unwrap();
    let copy_into = |name: &str, ds: &edf_data::Dataset| {
        let other = RunDir::new(tmp.path().join(name));
        std::fs::create_dir_all(other.dataset_path().parent().unwrap()).unwrap();
        edf_data::write_dataset(&other.dataset_path(), ds, &Default::default()).unwrap();
        other.root().to_owned()
    };
    let cam = copy_into("camera", &ds);
    let mut a = args(&cam, 1);
    a.camera = Some([80, 60]);
    let e = format!("{:#}", run(&a).unwrap_err());
    assert!(
        e.contains("demos.mcap") && e.contains("64x48") && e.contains("80x60"),
        "{e}"
    );
    let mut reseeded = ds.clone();
    reseeded.demos[0].meta.seed = 12345;
    let seed = copy_into("seed", &reseeded);
    let e = format!("{:#}", run(&args(&seed, 1)).unwrap_err());
    assert!(e.contains("demos.mcap") && e.contains("seed 12345"), "{e}");
    let mut shifted = ds.clone();
    for d in &mut shifted.demos {
        d.meta.episode = 1;
        d.meta.seed = 1;
    }
    let episodes = copy_into("episodes", &shifted);
    let e = format!("{:#}", run(&args(&episodes, 1)).unwrap_err());
    assert!(
        e.contains("demos.mcap") && e.contains("episodes 0 to 0"),
        "{e}"
    );
}
