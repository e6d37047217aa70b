//! The checkpoint shipped in `fixtures/checkpoints/` loads with the current code, and its
//! configurations are exactly what its `run.json` implies (so `cargo xtask eval` on a fresh
//! clone evaluates models this version can rebuild; a preset change must retrain it).

use std::path::Path;

use edf_cli::checkpoint::{ModelSet, read_manifest};
use edf_cli::run::{ModelId, RunDir};
use edf_cli::train::model_configs;
use edf_sim::spec::Task;

/// Every checkpoint under `fixtures/checkpoints/` (the shipped policy of each task, and the
/// candidates kept beside them).
fn shipped() -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/checkpoints");
    let mut all: Vec<_> = std::fs::read_dir(&dir)
        .expect("fixtures/checkpoints")
        .map(|e| e.expect("fixtures/checkpoints entry").path())
        .filter(|p| p.join("run.json").is_file())
        .collect();
    all.sort();
    all
}

#[test]
fn shipped_checkpoints_load_and_match_their_run_descriptions() {
    let all = shipped();
    for task in Task::ALL.map(|t| t.name()) {
        assert!(
            all.iter().any(|p| p.ends_with(format!("{task}-cpu"))),
            "fixtures/checkpoints/{task}-cpu is missing (cargo xtask eval --task {task} needs it)"
        );
    }
    for root in all {
        let name = root.file_name().unwrap().to_string_lossy().into_owned();
        let run = RunDir::new(&root);
        let info = run
            .read_info()
            .unwrap_or_else(|e| panic!("fixtures/checkpoints/{name}/run.json: {e}"));
        assert!(
            name.starts_with(&format!("{}-{}", info.task.name(), info.preset.name())),
            "{name}: named after another task or preset than its run.json's"
        );
        for id in ModelId::all() {
            let m = read_manifest(&run.model_dir(id)).unwrap();
            let (model, train) = model_configs(&info, id, m.train.checkpoint_every);
            assert_eq!(
                m.model, model,
                "{name} {id}: model configuration differs from the preset's"
            );
            assert_eq!(
                m.train, train,
                "{name} {id}: training configuration differs"
            );
            assert_eq!(
                m.step, train.steps,
                "{name} {id}: fully trained to the run's step count"
            );
        }
        ModelSet::load(&run).unwrap_or_else(|e| panic!("{name}: every model loads: {e}"));
    }
}
