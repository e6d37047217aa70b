//! The repository's `fixtures/` (the shipped checkpoints and test data) is never written: every
//! command that takes an output path refuses one that resolves into a directory named
//! `fixtures`, by the path as written and by the path its symbolic links lead to.

use std::ffi::{OsStr, OsString};
use std::io;
use std::path::{Path, PathBuf};

/// Why an output path was refused or could not be checked.
#[derive(Debug, thiserror::Error)]
pub enum ProtectedPathError {
    /// The path lies inside `fixtures/`.
    #[error(
        "{flag} {}: resolves to {}, inside {}, which holds the shipped checkpoints and test \
         data and is never written; choose a directory under runs/",
        path.display(), resolved.display(), fixtures.display()
    )]
    Protected {
        /// The argument that named the path (`--out`).
        flag: String,
        /// The path as given.
        path: PathBuf,
        /// The path with its symbolic links followed.
        resolved: PathBuf,
        /// The protected directory.
        fixtures: PathBuf,
    },
    /// The path could not be resolved.
    #[error("{}: {problem}", path.display())]
    Unresolvable {
        /// The path as given.
        path: PathBuf,
        /// What failed.
        problem: String,
    },
}

fn unresolvable(p: &Path, problem: String) -> ProtectedPathError {
    ProtectedPathError::Unresolvable {
        path: p.to_path_buf(),
        problem,
    }
}

/// The path `p` resolves to, with every symbolic link of its existing part followed: the
/// longest existing ancestor is canonicalized and the rest appended (`..` in the rest is
/// resolved lexically).
///
/// # Errors
/// When the current directory or an existing ancestor cannot be read.
pub fn resolve_path(p: &Path) -> Result<PathBuf, ProtectedPathError> {
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir()
            .map_err(|e: io::Error| unresolvable(p, format!("reading the current directory: {e}")))?
            .join(p)
    };
    let mut rest: Vec<OsString> = Vec::new();
    let mut base = abs.as_path();
    loop {
        match base.canonicalize() {
            Ok(c) => {
                let mut out = c;
                for part in rest.iter().rev() {
                    if part.as_os_str() == OsStr::new("..") {
                        out.pop();
                    } else if part.as_os_str() != OsStr::new(".") {
                        out.push(part);
                    }
                }
                return Ok(out);
            }
            Err(_) => match (base.parent(), base.file_name()) {
                (Some(parent), Some(name)) => {
                    rest.push(name.to_owned());
                    base = parent;
                }
                (Some(parent), None) => base = parent,
                _ => return Err(unresolvable(p, "no part of this path exists".into())),
            },
        }
    }
}

/// The `fixtures/` directory (any directory named `fixtures`) that contains `p`, as written
/// or once symbolic links are followed, if any.
///
/// # Errors
/// As [`resolve_path`].
pub fn protected_ancestor(p: &Path) -> Result<Option<PathBuf>, ProtectedPathError> {
    let is_fixtures = |a: &Path| a.file_name() == Some(OsStr::new("fixtures"));
    if let Some(a) = p.ancestors().find(|a| is_fixtures(a)) {
        return Ok(Some(a.to_path_buf()));
    }
    let real = resolve_path(p)?;
    Ok(real
        .ancestors()
        .find(|a| is_fixtures(a))
        .map(Path::to_path_buf))
}

/// Refuses an output path inside the repository's `fixtures/`, by the path it resolves to, so
/// a symbolic link does not get around it.
///
/// # Errors
/// [`ProtectedPathError::Protected`] when `p` lies inside `fixtures/`, naming the argument
/// `flag` and both paths.
pub fn refuse_protected(flag: &str, p: &Path) -> Result<(), ProtectedPathError> {
    if let Some(fixtures) = protected_ancestor(p)? {
        return Err(ProtectedPathError::Protected {
            flag: flag.into(),
            path: p.to_path_buf(),
            resolved: resolve_path(p)?,
            fixtures,
        });
    }
    Ok(())
}
