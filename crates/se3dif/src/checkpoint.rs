//! Checkpoints: a directory with `config.json` (the [`Se3DifConfig`]) and `model.safetensors`
//! (every parameter by its path), both written atomically and durably by the workspace's one
//! writer, [`edf_data::atomic`] (temporary file, fsync, rename, fsync of the directory).
//!
//! A **training** checkpoint ([`save_training`]) adds `train.json` (the [`TrainConfig`]) and,
//! in the same `model.safetensors`, the optimizer moments (`adam.<group>.{m,v}.<parameter>`)
//! and the count of steps taken (`train.step`): the one file is the checkpoint's commit
//! point, so a process killed at any moment leaves the last complete checkpoint. [`load`]
//! reads either kind and ignores the training tensors.

use std::path::Path;

use candle_core::{DType, Device};

use std::collections::HashMap;

use candle_core::Tensor;

use crate::config::{Se3DifConfig, TrainConfig};
use crate::error::{Result, Se3DifError};
use crate::model::Se3DifModel;
use crate::params::ParamStore;
use crate::train::{OPTIMIZER_PREFIX, Trainer};

/// The configuration file's name.
pub const CONFIG_FILE: &str = "config.json";
/// The tensor file's name.
pub const TENSORS_FILE: &str = "model.safetensors";
/// The training configuration's file name (training checkpoints).
pub const TRAIN_FILE: &str = "train.json";
/// The tensor holding the count of steps taken (training checkpoints; one `f64`).
pub const STEP_TENSOR: &str = "train.step";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Se3DifError + '_ {
    move |source| Se3DifError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The error of the atomic writer: the failed I/O step's file, or the writer's own error.
fn write_err<E>(
    e: edf_data::atomic::AtomicError<E>,
    inner: impl FnOnce(E) -> Se3DifError,
) -> Se3DifError {
    match e {
        edf_data::atomic::AtomicError::Io { path, source, .. } => Se3DifError::Io { path, source },
        edf_data::atomic::AtomicError::Inner(e) => inner(e),
    }
}

fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let json = serde_json::to_string_pretty(value).map_err(|source| Se3DifError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    edf_data::atomic::write_file(path, json.as_bytes()).map_err(|e| Se3DifError::Io {
        path: e.path,
        source: e.source,
    })
}

fn write_tensors(dir: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let tpath = dir.join(TENSORS_FILE);
    edf_data::atomic::write_via_path(&tpath, |tmp| candle_core::safetensors::save(tensors, tmp))
        .map_err(|e| write_err(e, Se3DifError::from))
}

/// Writes `cfg` and the parameters of `store` to `dir` (created if missing).
pub fn save(dir: &Path, cfg: &Se3DifConfig, store: &ParamStore) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    write_tensors(dir, &store.tensors())?;
    write_json(&dir.join(CONFIG_FILE), cfg)
}

/// Writes a training checkpoint of `trainer` to `dir` (created if missing): the model's
/// configuration, the training configuration, and one tensor file with the parameters, the
/// optimizer moments and the step count. The configurations are written first; the tensor
/// file, written last, is the commit point.
pub fn save_training(dir: &Path, trainer: &Trainer) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    write_json(&dir.join(CONFIG_FILE), trainer.model().config())?;
    write_json(&dir.join(TRAIN_FILE), trainer.config())?;
    let mut tensors = trainer.store().tensors();
    tensors.extend(trainer.state());
    let step = Tensor::new(&[trainer.steps() as f64], &Device::Cpu)?;
    tensors.insert(STEP_TENSOR.to_owned(), step);
    write_tensors(dir, &tensors)
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|source| Se3DifError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Whether a tensor of a checkpoint is training state rather than a parameter.
fn is_training_state(name: &str) -> bool {
    name.starts_with(OPTIMIZER_PREFIX) || name == STEP_TENSOR
}

/// The configuration and every tensor of the checkpoint in `dir`.
fn read(dir: &Path) -> Result<(Se3DifConfig, HashMap<String, Tensor>)> {
    let cfg: Se3DifConfig = read_json(&dir.join(CONFIG_FILE))?;
    let tpath = dir.join(TENSORS_FILE);
    let tensors = candle_core::safetensors::load(&tpath, &Device::Cpu).map_err(|e| {
        Se3DifError::Checkpoint {
            path: tpath.clone(),
            reason: e.to_string(),
        }
    })?;
    Ok((cfg, tensors))
}

fn build(
    dir: &Path,
    cfg: &Se3DifConfig,
    tensors: &HashMap<String, Tensor>,
    dtype: DType,
) -> Result<(Se3DifModel, ParamStore)> {
    let params: HashMap<String, Tensor> = tensors
        .iter()
        .filter(|(k, _)| !is_training_state(k))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    Se3DifModel::from_tensors(cfg, params, dtype).map_err(|e| Se3DifError::Checkpoint {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Reads a checkpoint written by [`save`] or [`save_training`], building the model in
/// `dtype` (training state is ignored).
pub fn load(dir: &Path, dtype: DType) -> Result<(Se3DifModel, ParamStore)> {
    let (cfg, tensors) = read(dir)?;
    build(dir, &cfg, &tensors, dtype)
}

/// The number of steps a training checkpoint records (0 for a [`save`]d one).
pub fn steps_of(dir: &Path) -> Result<u64> {
    let (_, tensors) = read(dir)?;
    step_count(dir, &tensors)
}

fn step_count(dir: &Path, tensors: &HashMap<String, Tensor>) -> Result<u64> {
    let Some(t) = tensors.get(STEP_TENSOR) else {
        return Ok(0);
    };
    let bad = |reason: String| Se3DifError::Checkpoint {
        path: dir.join(TENSORS_FILE),
        reason,
    };
    let v = t
        .to_dtype(DType::F64)?
        .flatten_all()?
        .to_vec1::<f64>()
        .map_err(|e| bad(format!("`{STEP_TENSOR}`: {e}")))?;
    match v.as_slice() {
        [s] if s.is_finite() && *s >= 0.0 && s.fract() == 0.0 => Ok(*s as u64),
        _ => Err(bad(format!(
            "`{STEP_TENSOR}` is {v:?}, expected one non-negative whole number"
        ))),
    }
}

/// Resumes a training checkpoint written by [`save_training`]: the model in `dtype`, its
/// optimizer moments and step count, and the stored training configuration.
///
/// # Errors
/// A missing or unreadable file, a tensor missing, extra or of the wrong shape (the message
/// names the checkpoint and the tensor).
pub fn load_training(dir: &Path, dtype: DType) -> Result<Trainer> {
    let (cfg, tensors) = read(dir)?;
    let tcfg: TrainConfig = read_json(&dir.join(TRAIN_FILE))?;
    let steps = step_count(dir, &tensors)?;
    let (model, store) = build(dir, &cfg, &tensors, dtype)?;
    let mut trainer = Trainer::new(model, store, tcfg)?;
    trainer
        .restore(&tensors, steps)
        .map_err(|e| Se3DifError::Checkpoint {
            path: dir.join(TENSORS_FILE),
            reason: e.to_string(),
        })?;
    Ok(trainer)
}
