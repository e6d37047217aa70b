//! Loading trained models from checkpoint directories, and exporting parameter-only copies.
//!
//! A checkpoint directory holds `checkpoint.json` ([`CheckpointManifest`]: the full model and
//! training configuration, the step count and the name of the tensor file) and a safetensors
//! file. Training checkpoints carry the parameters as `model.<path>` plus the Adam state;
//! [`export`] writes the parameters alone, which is what `fixtures/checkpoints/` ships.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use candle_core::{DType, Device, Tensor, Var};
use edf_equivariant::nn::SeededVarMap;
use edf_model::train::{CheckpointManifest, MANIFEST};
use edf_model::{EdfModel, ModelConfig};

use crate::run::{ModelId, RunDir, write_atomic};

/// A model loaded for inference, with the manifest it came from.
pub struct LoadedModel {
    /// The model, parameters set from the checkpoint.
    pub model: EdfModel,
    /// The checkpoint's manifest (configs and step count).
    pub manifest: CheckpointManifest,
    /// The checkpoint directory.
    pub dir: PathBuf,
}

/// Reads `dir/checkpoint.json`.
///
/// # Errors
/// When the manifest is missing or unreadable; the message names the file and what to run.
pub fn read_manifest(dir: &Path) -> Result<CheckpointManifest> {
    let p = dir.join(MANIFEST);
    let text = std::fs::read(&p).with_context(|| {
        format!(
            "no checkpoint at {} (train one with `cargo xtask train`)",
            p.display()
        )
    })?;
    serde_json::from_slice(&text).with_context(|| {
        format!(
            "{}: not a checkpoint manifest (corrupt, or written by an incompatible version)",
            p.display()
        )
    })
}

/// Loads the model of the checkpoint in `dir`. With `expect`, the checkpoint's model
/// configuration must equal it.
///
/// # Errors
/// A missing or corrupt manifest or tensor file, a missing or mis-shaped parameter, or a
/// configuration that differs from `expect`; every message names the file.
pub fn load_model(dir: &Path, expect: Option<&ModelConfig>) -> Result<LoadedModel> {
    let manifest = read_manifest(dir)?;
    if let Some(cfg) = expect
        && &manifest.model != cfg
    {
        bail!(
            "{}: the checkpoint's model configuration differs from the one requested \
             (trained with another preset or version); retrain it with `cargo xtask train` \
             into a new --out directory",
            dir.join(MANIFEST).display()
        );
    }
    let tpath = dir.join(&manifest.tensors);
    let tensors = candle_core::safetensors::load(&tpath, &Device::Cpu)
        .with_context(|| format!("reading {}", tpath.display()))?;
    let vars = SeededVarMap::new(0);
    {
        let mut data = vars.varmap.data().lock().expect("varmap lock");
        for (k, t) in &tensors {
            if let Some(name) = k.strip_prefix("model.") {
                data.insert(name.to_owned(), Var::from_tensor(t)?);
            }
        }
    }
    let n_loaded = vars.varmap.data().lock().expect("varmap lock").len();
    let model = EdfModel::new(&manifest.model, vars.var_builder(DType::F32, &Device::Cpu))
        .with_context(|| format!("{}: parameters do not fit the model", tpath.display()))?;
    let n_model = vars.varmap.data().lock().expect("varmap lock").len();
    if n_model != n_loaded {
        bail!(
            "{}: {} of the model's {} parameters are missing from the checkpoint",
            tpath.display(),
            n_model - n_loaded,
            n_model
        );
    }
    Ok(LoadedModel {
        model,
        manifest,
        dir: dir.to_owned(),
    })
}

/// All six models of a run, loaded.
pub struct ModelSet {
    models: BTreeMap<ModelId, LoadedModel>,
}

impl ModelSet {
    /// Loads every model of `run`.
    ///
    /// # Errors
    /// As [`load_model`], for the first model that fails.
    pub fn load(run: &RunDir) -> Result<Self> {
        let mut models = BTreeMap::new();
        for id in ModelId::all() {
            let m = load_model(&run.model_dir(id), None)
                .with_context(|| format!("loading the {id} model of {}", run.root().display()))?;
            models.insert(id, m);
        }
        Ok(Self { models })
    }

    /// One model.
    pub fn get(&self, id: ModelId) -> &LoadedModel {
        &self.models[&id]
    }
}

/// Copies the checkpoint in `src` to `dst` with the parameters only (no optimizer state), as
/// `weights.safetensors` plus its manifest; returns the bytes written.
///
/// # Errors
/// As [`load_model`], or on I/O failure.
pub fn export(src: &Path, dst: &Path) -> Result<u64> {
    let mut manifest = read_manifest(src)?;
    let tpath = src.join(&manifest.tensors);
    let tensors = candle_core::safetensors::load(&tpath, &Device::Cpu)
        .with_context(|| format!("reading {}", tpath.display()))?;
    let params: std::collections::HashMap<String, Tensor> = tensors
        .into_iter()
        .filter(|(k, _)| k.starts_with("model."))
        .collect();
    if params.is_empty() {
        bail!("{}: holds no `model.*` parameters", tpath.display());
    }
    std::fs::create_dir_all(dst).with_context(|| format!("creating {}", dst.display()))?;
    let file = "weights.safetensors";
    let tmp = dst.join(format!(".{file}.{}.tmp", std::process::id()));
    candle_core::safetensors::save(&params, &tmp)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, dst.join(file))
        .with_context(|| format!("writing {}", dst.join(file).display()))?;
    manifest.tensors = file.into();
    write_atomic(&dst.join(MANIFEST), &serde_json::to_vec_pretty(&manifest)?)?;
    // The loss history travels with the weights (the report plots it).
    for extra in ["metrics.jsonl", "loss.png"] {
        let from = src.join(extra);
        if from.exists() {
            let bytes =
                std::fs::read(&from).with_context(|| format!("reading {}", from.display()))?;
            write_atomic(&dst.join(extra), &bytes)?;
        }
    }
    let mut total = 0;
    for e in std::fs::read_dir(dst)? {
        total += e?.metadata()?.len();
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use edf_model::{Preset, Resolution, Task, TrainConfig, Trainer};
    use rand::SeedableRng;

    #[test]
    fn exported_weights_reproduce_the_trained_models_scores() {
        let cfg = ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::Low);
        let tr = Trainer::new(&cfg, TrainConfig::sim(Resolution::Low, 1, 5)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (ck, ex) = (dir.path().join("ck"), dir.path().join("ex"));
        tr.save_checkpoint(&ck).unwrap();
        export(&ck, &ex).unwrap();
        let loaded = load_model(&ex, Some(&cfg)).unwrap();
        let scene = edf_model::Cloud::try_new(
            "scene",
            (0..40)
                .map(|i| [i as f64 * 0.7, (i % 5) as f64, 0.0])
                .collect(),
            vec![[0.5; 3]; 40],
        )
        .unwrap();
        let score = |m: &EdfModel| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let es = m.encode_scene(&scene, &mut rng).unwrap();
            let eg = m.encode_grasp(&scene, &mut rng).unwrap();
            let pose = edf_lie::Se3::from_translation(nalgebra::Vector3::new(3.0, 1.0, 2.0));
            m.score_twists(&es, &eg, &[pose], 0.3).unwrap()[0].to_rot_first()
        };
        assert_eq!(score(tr.model()), score(&loaded.model));
        // Another preset's config is refused with the file named.
        let other = ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::High);
        let err = load_model(&ex, Some(&other)).err().unwrap().to_string();
        assert!(err.contains("checkpoint.json"), "{err}");
        let err = load_model(&dir.path().join("none"), None)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("cargo xtask train"), "{err}");
    }
}
