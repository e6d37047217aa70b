//! Checkpoints: a directory with `config.json` (the [`Se3DifConfig`]) and `model.safetensors`
//! (every parameter by its path), both written atomically and durably (temporary file, fsync,
//! rename, fsync of the directory; this crate does not depend on `edf-data`, whose `atomic`
//! writer the rest of the workspace uses).

use std::path::{Path, PathBuf};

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

fn tmp_name(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

/// Syncs the temporary file `tmp` and renames it onto `path`.
fn commit(tmp: &Path, path: &Path) -> Result<()> {
    std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .map_err(io(tmp))?;
    std::fs::rename(tmp, path).map_err(io(path))
}

/// Makes the renames in `dir` durable (file systems that cannot sync a directory are accepted:
/// the files themselves are synced).
fn sync_dir(dir: &Path) -> Result<()> {
    match std::fs::File::open(dir).and_then(|d| d.sync_all()) {
        Err(e)
            if e.kind() != std::io::ErrorKind::InvalidInput
                && e.kind() != std::io::ErrorKind::Unsupported =>
        {
            Err(io(dir)(e))
        }
        _ => Ok(()),
    }
}

/// Writes `cfg` and the parameters of `store` to `dir` (created if missing).
pub fn save(dir: &Path, cfg: &Se3DifConfig, store: &ParamStore) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let tpath = dir.join(TENSORS_FILE);
    let ttmp = tmp_name(&tpath);
    candle_core::safetensors::save(&store.tensors(), &ttmp)?;
    commit(&ttmp, &tpath)?;
    let cpath = dir.join(CONFIG_FILE);
    let ctmp = tmp_name(&cpath);
    let json = serde_json::to_string_pretty(cfg).map_err(|source| Se3DifError::Json {
        path: cpath.clone(),
        source,
    })?;
    std::fs::write(&ctmp, json).map_err(io(&ctmp))?;
    commit(&ctmp, &cpath)?;
    sync_dir(dir)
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
