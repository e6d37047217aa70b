//! The asset cache (`cargo xtask assets` fills it): where the real meshes are looked for.
//!
//! The cache is `$EDF_ASSETS`, else `$HOME/.cache/diffusion-edfs` (as in `xtask`); pybullet's
//! objects lie in its `pybullet/objects/`. Nothing here downloads: a missing file is an
//! [`AssetError::Missing`] that names it and the command that fetches it.

use std::path::PathBuf;
use thiserror::Error;

/// The command that fetches the assets.
pub const FETCH_COMMAND: &str = "cargo xtask assets";

/// Errors finding an asset.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum AssetError {
    /// Neither `EDF_ASSETS` nor `HOME` is set.
    #[error("neither EDF_ASSETS nor HOME is set (expected one to name the asset cache)")]
    NoCache,
    /// An asset file is absent.
    #[error("asset {path} is missing (run `{FETCH_COMMAND}` to fetch it, or set EDF_ASSETS)")]
    Missing {
        /// The file looked for.
        path: String,
    },
}

/// The asset cache: `$EDF_ASSETS`, else `$HOME/.cache/diffusion-edfs`.
///
/// # Errors
/// [`AssetError::NoCache`] when neither variable is set.
pub fn cache_dir() -> Result<PathBuf, AssetError> {
    if let Some(d) = std::env::var_os("EDF_ASSETS") {
        return Ok(PathBuf::from(d));
    }
    let home = std::env::var_os("HOME").ok_or(AssetError::NoCache)?;
    Ok(PathBuf::from(home).join(".cache").join("diffusion-edfs"))
}

/// pybullet's objects in the cache (`<cache>/pybullet/objects`).
///
/// # Errors
/// Those of [`cache_dir`].
pub fn pybullet_objects_dir() -> Result<PathBuf, AssetError> {
    Ok(cache_dir()?.join("pybullet").join("objects"))
}

/// The path of `name` in pybullet's objects, if the file is there.
///
/// # Errors
/// [`AssetError::Missing`] naming the file when it is absent, and those of [`cache_dir`].
pub fn pybullet_object(name: &str) -> Result<PathBuf, AssetError> {
    let p = pybullet_objects_dir()?.join(name);
    if p.is_file() {
        Ok(p)
    } else {
        Err(AssetError::Missing {
            path: p.display().to_string(),
        })
    }
}
