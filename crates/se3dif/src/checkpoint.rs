//! Checkpoints: a directory with `config.json` (the [`Se3DifConfig`]) and `model.safetensors`
//! (every parameter by its path), both written atomically and durably by the workspace's one
//! writer, [`edf_data::atomic`] (temporary file, fsync, rename, fsync of the directory).

use std::path::Path;

use candle_core::{DType, Device};

use crate::config::Se3DifConfig;
use crate::error::{Result, Se3DifError};
use crate::model::Se3DifModel;
use crate::params::ParamStore;

/// The configuration file's name.
pub const CONFIG_FILE: &str = "config.json";
/// The tensor file's name.
pub const TENSORS_FILE: &str = "model.safetensors";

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

/// Writes `cfg` and the parameters of `store` to `dir` (created if missing).
pub fn save(dir: &Path, cfg: &Se3DifConfig, store: &ParamStore) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let tpath = dir.join(TENSORS_FILE);
    edf_data::atomic::write_via_path(&tpath, |tmp| {
        candle_core::safetensors::save(&store.tensors(), tmp)
    })
    .map_err(|e| write_err(e, Se3DifError::from))?;
    let cpath = dir.join(CONFIG_FILE);
    let json = serde_json::to_string_pretty(cfg).map_err(|source| Se3DifError::Json {
        path: cpath.clone(),
        source,
    })?;
    edf_data::atomic::write_file(&cpath, json.as_bytes()).map_err(|e| Se3DifError::Io {
        path: e.path,
        source: e.source,
    })
}

/// Reads a checkpoint written by [`save`], building the model in `dtype`.
pub fn load(dir: &Path, dtype: DType) -> Result<(Se3DifModel, ParamStore)> {
    let cpath = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&cpath).map_err(io(&cpath))?;
    let cfg: Se3DifConfig = serde_json::from_str(&text).map_err(|source| Se3DifError::Json {
        path: cpath.clone(),
        source,
    })?;
    let tpath = dir.join(TENSORS_FILE);
    let tensors = candle_core::safetensors::load(&tpath, &Device::Cpu).map_err(|e| {
        Se3DifError::Checkpoint {
            path: dir.to_path_buf(),
            reason: e.to_string(),
        }
    })?;
    Se3DifModel::from_tensors(&cfg, tensors, dtype).map_err(|e| Se3DifError::Checkpoint {
        path: dir.to_path_buf(),
        reason: e.to_string(),
    })
}
