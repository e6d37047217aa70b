//! The checkpoint shipped in `fixtures/checkpoints/` loads with the current code, and its
//! configurations are exactly what its `run.json` implies (so `cargo xtask eval` on a fresh
//! clone evaluates models this version can rebuild; a preset change must retrain it).

use std::path::Path;

use edf_cli::checkpoint::{ModelSet, read_manifest};
use edf_cli::run::{ModelId, RunDir};
use edf_cli::train::model_configs;

#[test]
fn shipped_checkpoint_loads_and_matches_its_run_description() {
    let root =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/checkpoints/mug-on-hanger-cpu");
    let run = RunDir::new(&root);
    let info = run
        .read_info()
        .expect("fixtures/checkpoints/mug-on-hanger-cpu/run.json");
    for id in ModelId::all() {
        let m = read_manifest(&run.model_dir(id)).unwrap();
        let (model, train) = model_configs(&info, id, m.train.checkpoint_every);
        assert_eq!(
            m.model, model,
            "{id}: model configuration differs from the preset's"
        );
        assert_eq!(m.train, train, "{id}: training configuration differs");
        assert_eq!(
            m.step, train.steps,
            "{id}: fully trained to the run's step count"
        );
    }
    ModelSet::load(&run).expect("every shipped model loads");
}
