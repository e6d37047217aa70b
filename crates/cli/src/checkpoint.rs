//! Loading trained models from checkpoint directories, and exporting parameter-only copies.
//!
//! A checkpoint directory holds `checkpoint.json` ([`CheckpointManifest`]: the full model and
//! training configuration, the step count and the name of the tensor file) and a safetensors
//! file. Training checkpoints carry the parameters as `model.<path>` plus the Adam state, and,
//! when the training keeps a moving average of the parameters (`TrainConfig::ema_decay`), that
//! average as `ema.<path>`: a loaded model runs on the average. [`export`] writes the weights a
//! loaded model runs on alone, as `model.<path>`, which is what `fixtures/checkpoints/` ships.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use candle_core::{DType, Device, Tensor, Var};
use edf_equivariant::nn::SeededVarMap;
use edf_model::train::{CheckpointManifest, MANIFEST};
use edf_model::{EdfModel, ModelConfig};

use crate::run::{ModelId, RunDir};
use edf_data::atomic::write_file;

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

/// What a checkpoint's tensor file must hold besides the parameters `model.<path>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Contents {
    /// Parameters only, or parameters and Adam state (a loadable model).
    Parameters,
    /// Parameters and the complete Adam state: `adam.{m,v,vmax}.<path>` of each parameter's
    /// shape and the step counter `adam.t` (a resumable training checkpoint).
    Training,
}

/// The parameters the model of `cfg` has, by path, with their shapes.
fn parameter_shapes(cfg: &ModelConfig) -> Result<BTreeMap<String, Vec<usize>>> {
    let vars = SeededVarMap::new(0);
    EdfModel::new(cfg, vars.var_builder(DType::F32, &Device::Cpu))
        .context("building the model of the checkpoint's configuration")?;
    let data = vars.varmap.data().lock().expect("varmap lock");
    Ok(data
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().dims().to_vec()))
        .collect())
}

/// Reads the tensor file of a checkpoint and checks it against the model of its manifest:
/// every parameter present with its shape and finite values, no tensor the model does not
/// have, and with [`Contents::Training`] the Adam state complete and finite as well.
///
/// # Errors
/// A missing, truncated or unreadable file, or the first tensor that is missing, extra,
/// mis-shaped or not finite; the message names the file and the tensor.
pub fn verify_tensors(
    dir: &Path,
    manifest: &CheckpointManifest,
    contents: Contents,
) -> Result<std::collections::HashMap<String, Tensor>> {
    let tpath = dir.join(&manifest.tensors);
    let tensors = candle_core::safetensors::load(&tpath, &Device::Cpu).with_context(|| {
        format!(
            "reading {} (missing, truncated or not a safetensors file)",
            tpath.display()
        )
    })?;
    let shapes = parameter_shapes(&manifest.model)?;
    let has_adam = tensors.keys().any(|k| k.starts_with("adam."));
    let has_ema = tensors.keys().any(|k| k.starts_with("ema."))
        || (contents == Contents::Training && manifest.train.ema_decay.is_some());
    let mut expected: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (name, shape) in &shapes {
        expected.insert(format!("model.{name}"), shape.clone());
        if has_ema {
            expected.insert(format!("ema.{name}"), shape.clone());
        }
        if contents == Contents::Training || has_adam {
            for part in ["m", "v", "vmax"] {
                expected.insert(format!("adam.{part}.{name}"), shape.clone());
            }
        }
    }
    if contents == Contents::Training || has_adam {
        expected.insert("adam.t".into(), vec![1]);
    }
    if let Some(extra) = tensors.keys().filter(|k| !expected.contains_key(*k)).min() {
        bail!(
            "{}: tensor `{extra}` is not part of the model of {} (written by another version \
             or another model)",
            tpath.display(),
            dir.join(MANIFEST).display()
        );
    }
    for (key, shape) in &expected {
        let t = tensors
            .get(key)
            .with_context(|| format!("{}: tensor `{key}` is missing", tpath.display()))?;
        if t.dims() != shape.as_slice() {
            bail!(
                "{}: tensor `{key}` has shape {:?}, the model expects {shape:?}",
                tpath.display(),
                t.dims()
            );
        }
        if key == "adam.t" {
            if t.dtype() != DType::I64 {
                bail!(
                    "{}: tensor `adam.t` is {:?}, expected i64",
                    tpath.display(),
                    t.dtype()
                );
            }
            continue;
        }
        let finite = t
            .to_dtype(DType::F32)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f32>())
            .with_context(|| format!("{}: reading tensor `{key}`", tpath.display()))?
            .iter()
            .all(|v| v.is_finite());
        if !finite {
            bail!(
                "{}: tensor `{key}` holds NaN or infinite values",
                tpath.display()
            );
        }
    }
    Ok(tensors)
}

/// Loads the model of the checkpoint in `dir`. With `expect`, the checkpoint's model
/// configuration must equal it.
///
/// # Errors
/// A missing or corrupt manifest or tensor file, a missing, extra, mis-shaped or non-finite
/// tensor, or a configuration that differs from `expect`; every message names the file (and
/// the tensor).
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
    let tensors = verify_tensors(dir, &manifest, Contents::Parameters)?;
    let prefix = weights_prefix(&tensors);
    let vars = SeededVarMap::new(0);
    {
        let mut data = vars.varmap.data().lock().expect("varmap lock");
        for (k, t) in &tensors {
            if let Some(name) = k.strip_prefix(prefix) {
                data.insert(name.to_owned(), Var::from_tensor(t)?);
            }
        }
    }
    let model = EdfModel::new(&manifest.model, vars.var_builder(DType::F32, &Device::Cpu))
        .with_context(|| format!("{}: parameters do not fit the model", tpath.display()))?;
    Ok(LoadedModel {
        model,
        manifest,
        dir: dir.to_owned(),
    })
}

/// The prefix of the weights a loaded model runs on: the parameters' moving average `ema.`
/// when the file holds one, else the parameters `model.`.
fn weights_prefix(tensors: &std::collections::HashMap<String, Tensor>) -> &'static str {
    if tensors.keys().any(|k| k.starts_with("ema.")) {
        "ema."
    } else {
        "model."
    }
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

/// Copies the checkpoint in `src` to `dst` with the weights a loaded model runs on only (the
/// parameters, or their moving average when the checkpoint has one; no optimizer state), as
/// `model.<path>` in `weights.safetensors` plus its manifest; returns the bytes written.
///
/// # Errors
/// As [`load_model`], or on I/O failure.
pub fn export(src: &Path, dst: &Path) -> Result<u64> {
    let mut manifest = read_manifest(src)?;
    let tpath = src.join(&manifest.tensors);
    let tensors = candle_core::safetensors::load(&tpath, &Device::Cpu)
        .with_context(|| format!("reading {}", tpath.display()))?;
    let prefix = weights_prefix(&tensors);
    let params: std::collections::HashMap<String, Tensor> = tensors
        .into_iter()
        .filter_map(|(k, t)| Some((format!("model.{}", k.strip_prefix(prefix)?), t)))
        .collect();
    if params.is_empty() {
        bail!("{}: holds no `model.*` parameters", tpath.display());
    }
    std::fs::create_dir_all(dst).with_context(|| format!("creating {}", dst.display()))?;
    let file = "weights.safetensors";
    edf_data::atomic::write_via_path(&dst.join(file), |tmp| {
        candle_core::safetensors::save(&params, tmp)
    })
    .map_err(|e| anyhow::anyhow!("{e}"))
    .with_context(|| format!("writing {}", dst.join(file).display()))?;
    manifest.tensors = file.into();
    write_file(&dst.join(MANIFEST), &serde_json::to_vec_pretty(&manifest)?)?;
    // The loss history travels with the weights (the report plots it).
    for extra in ["metrics.jsonl", "loss.png"] {
        let from = src.join(extra);
        if from.exists() {
            let bytes =
                std::fs::read(&from).with_context(|| format!("reading {}", from.display()))?;
            write_file(&dst.join(extra), &bytes)?;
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

    /// One score of `m` on a fixed small scene: equal models give equal scores.
    fn score(m: &EdfModel) -> nalgebra::Vector6<f64> {
        let scene = edf_model::Cloud::try_new(
            "scene",
            (0..40)
                .map(|i| [i as f64 * 0.7, (i % 5) as f64, 0.0])
                .collect(),
            vec![[0.5; 3]; 40],
        )
        .unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let es = m.encode_scene(&scene, &mut rng).unwrap();
        let eg = m.encode_grasp(&scene, &mut rng).unwrap();
        let pose = edf_lie::Se3::from_translation(nalgebra::Vector3::new(3.0, 1.0, 2.0));
        m.score_twists(&es, &eg, &[pose], 0.3).unwrap()[0].to_rot_first()
    }

    #[test]
    fn exported_weights_reproduce_the_trained_models_scores() {
        let cfg = ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::Low);
        let tr = Trainer::new(&cfg, TrainConfig::sim(Resolution::Low, 1, 5)).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (ck, ex) = (dir.path().join("ck"), dir.path().join("ex"));
        tr.save_checkpoint(&ck).unwrap();
        export(&ck, &ex).unwrap();
        let loaded = load_model(&ex, Some(&cfg)).unwrap();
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

    /// A checkpoint with a moving average of the parameters loads and exports the average; a
    /// training checkpoint of such a run without it is refused by name.
    #[test]
    fn a_checkpoint_with_a_moving_average_runs_on_the_average() {
        let cfg = ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::Low);
        let mut tcfg = TrainConfig::sim(Resolution::Low, 1, 5);
        tcfg.ema_decay = Some(0.99);
        let tr = Trainer::new(&cfg, tcfg).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (ck, ex) = (dir.path().join("ck"), dir.path().join("ex"));
        tr.save_checkpoint(&ck).unwrap();
        // Make the average differ from the parameters (a fresh trainer's average is them).
        let manifest = read_manifest(&ck).unwrap();
        let tpath = ck.join(&manifest.tensors);
        let mut tensors = candle_core::safetensors::load(&tpath, &Device::Cpu).unwrap();
        for (k, t) in tensors.iter_mut() {
            if k.starts_with("ema.") {
                *t = ((&*t * 0.5).unwrap() + 0.25).unwrap();
            }
        }
        candle_core::safetensors::save(&tensors, &tpath).unwrap();
        export(&ck, &ex).unwrap();
        let exported =
            candle_core::safetensors::load(ex.join("weights.safetensors"), &Device::Cpu).unwrap();
        assert_eq!(exported.len(), tr.averaged_parameters().unwrap().len());
        for (k, t) in &exported {
            let name = k
                .strip_prefix("model.")
                .expect("only parameters are exported");
            let want = &tensors[&format!("ema.{name}")];
            let diff = (t - want).unwrap().abs().unwrap().flatten_all().unwrap();
            assert_eq!(diff.max(0).unwrap().to_scalar::<f32>().unwrap(), 0.0, "{k}");
        }
        // Loaded from the training checkpoint or from the export: the same (averaged) model,
        // not the trainer's parameters.
        let (from_ck, from_ex) = (
            score(&load_model(&ck, Some(&cfg)).unwrap().model),
            score(&load_model(&ex, Some(&cfg)).unwrap().model),
        );
        assert_eq!(from_ck, from_ex);
        assert_ne!(from_ck, score(tr.model()));
        // Without its average, the training checkpoint is incomplete.
        tensors.retain(|k, _| !k.starts_with("ema."));
        candle_core::safetensors::save(&tensors, &tpath).unwrap();
        let err = verify_tensors(&ck, &manifest, Contents::Training)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("`ema."), "{err}");
    }
}
