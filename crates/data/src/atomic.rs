//! Durable atomic file writes: a temporary file in the target's directory, fsync, rename,
//! fsync of the directory. The one writer every file of the workspace goes through.
//!
//! A reader sees either the old file or the complete new one, never a partial write: the data
//! goes to `.<name>.<pid>.<n>.tmp` beside the target, is flushed and `fsync`ed, then renamed
//! over the target (atomic on POSIX file systems), and the directory is `fsync`ed so the rename
//! survives a power loss. On any error the temporary file is removed; a process killed between
//! the creation of the temporary file and the rename leaves it behind, and
//! [`remove_orphaned_temp_files`] deletes such leftovers in a directory the caller owns.
//!
//! - [`write_file`]: a byte buffer.
//! - [`write_atomically`]: a closure that streams into a buffered writer on the temporary file.
//! - [`write_via_path`]: a closure that writes the temporary file by path (for encoders that
//!   only take a path, such as `candle_core::safetensors::save`).
//! - [`create_file`]: a byte buffer, only if the file does not exist yet (a hard link instead
//!   of the rename, so that of several processes creating one file exactly one wins).

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// What failed during an atomic write: an I/O step, or the caller's own writer.
#[derive(Debug)]
pub enum AtomicError<E> {
    /// An I/O step failed; `action` says which.
    Io {
        /// `"create temporary file"`, `"sync"`, `"rename temporary file onto"`, ...
        action: &'static str,
        /// The temporary or final path involved.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// The caller's writer closure failed.
    Inner(E),
}

impl<E: std::fmt::Display> std::fmt::Display for AtomicError<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            AtomicError::Io {
                action,
                path,
                source,
            } => write!(f, "could not {action} {}: {source}", path.display()),
            AtomicError::Inner(e) => e.fmt(f),
        }
    }
}

impl<E: std::error::Error + 'static> std::error::Error for AtomicError<E> {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            AtomicError::Io { source, .. } => Some(source),
            AtomicError::Inner(e) => Some(e),
        }
    }
}

/// An I/O failure of [`write_file`]: the step that failed, the file, and the OS error.
#[derive(Debug, thiserror::Error)]
#[error("could not {action} {}: {source}", path.display())]
pub struct AtomicWriteError {
    /// `"create temporary file"`, `"write"`, `"sync"`, `"rename temporary file onto"`, ...
    pub action: &'static str,
    /// The temporary or final path involved.
    pub path: PathBuf,
    /// The OS error.
    #[source]
    pub source: io::Error,
}

/// Writes `bytes` to `path` durably and atomically (see the module doc).
///
/// # Errors
/// [`AtomicWriteError`] naming the step and the file; the target is then untouched.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), AtomicWriteError> {
    write_atomically(path, |w| w.write_all(bytes)).map_err(|e| write_error(path, e))
}

/// An [`AtomicError`] of a plain byte write as the [`AtomicWriteError`] naming its step (a
/// failed write of the bytes themselves is the `write` step on `path`).
fn write_error(path: &Path, e: AtomicError<io::Error>) -> AtomicWriteError {
    match e {
        AtomicError::Io {
            action,
            path,
            source,
        } => AtomicWriteError {
            action,
            path,
            source,
        },
        AtomicError::Inner(source) => AtomicWriteError {
            action: "write",
            path: path.to_path_buf(),
            source,
        },
    }
}

fn dir_and_name<E>(path: &Path) -> Result<(PathBuf, String), AtomicError<E>> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| AtomicError::Io {
            action: "take the file name of",
            path: path.to_path_buf(),
            source: io::Error::new(io::ErrorKind::InvalidInput, "path has no file name"),
        })?;
    Ok((dir, name))
}

/// Writes `path` atomically with `write`, which gets a buffered writer on the temporary file.
///
/// # Errors
/// [`AtomicError::Inner`] with the closure's error, or [`AtomicError::Io`] naming the step and
/// the file; the target is then untouched.
pub fn write_atomically<E>(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), AtomicError<E>> {
    let (dir, name) = dir_and_name(path)?;
    let (tmp_path, file) = create_temp(&dir, &name)?;
    let result = finish(path, &tmp_path, file, write);
    if result.is_err() {
        // Best effort: the temporary file is garbage now.
        let _ = fs::remove_file(&tmp_path);
    }
    result
}

/// Writes `path` atomically with `write`, which gets the path of the (empty, already created)
/// temporary file and writes it by any means; the file is then synced, renamed and its
/// directory synced as by [`write_atomically`].
///
/// # Errors
/// As [`write_atomically`].
pub fn write_via_path<E>(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), AtomicError<E>> {
    let (dir, name) = dir_and_name(path)?;
    let (tmp_path, file) = create_temp(&dir, &name)?;
    drop(file);
    let result = (|| {
        write(&tmp_path).map_err(AtomicError::Inner)?;
        let file = File::open(&tmp_path).map_err(io_err("open", &tmp_path))?;
        file.sync_all().map_err(io_err("sync", &tmp_path))?;
        drop(file);
        fs::rename(&tmp_path, path).map_err(io_err("rename temporary file onto", path))?;
        sync_dir(path).map_err(io_err("sync the directory of", path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp_path);
    }
    result
}

/// Creates `path` with `bytes` durably and atomically unless it exists already: the data goes
/// to a synced temporary file as in [`write_file`], which is then hard-linked to `path` (a link
/// never replaces an existing file) and removed. Of several processes creating the same file
/// at once, exactly one gets `Ok(true)`; the others get `Ok(false)` and the file holds the
/// winner's bytes, complete. Returns whether this call created the file.
///
/// # Errors
/// [`AtomicWriteError`] naming the step and the file (a file system without hard links among
/// them); `path` is then untouched.
pub fn create_file(path: &Path, bytes: &[u8]) -> Result<bool, AtomicWriteError> {
    let as_write_error = |e: AtomicError<io::Error>| write_error(path, e);
    let (dir, name) = dir_and_name(path).map_err(as_write_error)?;
    let (tmp_path, file) = create_temp::<io::Error>(&dir, &name).map_err(as_write_error)?;
    let result = (|| -> Result<bool, AtomicWriteError> {
        let mut w = BufWriter::new(file);
        let werr = |source| AtomicWriteError {
            action: "write",
            path: tmp_path.clone(),
            source,
        };
        w.write_all(bytes).map_err(werr)?;
        let file = w.into_inner().map_err(|e| werr(e.into_error()))?;
        file.sync_all().map_err(|source| AtomicWriteError {
            action: "sync",
            path: tmp_path.clone(),
            source,
        })?;
        drop(file);
        match fs::hard_link(&tmp_path, path) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => return Ok(false),
            Err(source) => {
                return Err(AtomicWriteError {
                    action: "link the temporary file to",
                    path: path.to_path_buf(),
                    source,
                });
            }
        }
        sync_dir(path).map_err(|source| AtomicWriteError {
            action: "sync the directory of",
            path: path.to_path_buf(),
            source,
        })?;
        Ok(true)
    })();
    // The temporary name is garbage either way (after a link, `path` keeps the data).
    let _ = fs::remove_file(&tmp_path);
    result
}

/// Whether `name` is the name of a temporary file of this module (`.<name>.<...>.tmp`).
pub fn is_temp_file_name(name: &str) -> bool {
    name.len() > ".tmp".len() + 1 && name.starts_with('.') && name.ends_with(".tmp")
}

/// Removes the temporary files that interrupted writes left in `dir` (not recursive); returns
/// the paths removed. Only for a directory no other process writes at the same time (the
/// caller holds a lock on it): a live writer's temporary file would be removed too.
///
/// # Errors
/// [`AtomicWriteError`] naming the directory or the file that could not be removed.
pub fn remove_orphaned_temp_files(dir: &Path) -> Result<Vec<PathBuf>, AtomicWriteError> {
    let mut removed = Vec::new();
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(removed),
        Err(source) => {
            return Err(AtomicWriteError {
                action: "list",
                path: dir.to_path_buf(),
                source,
            });
        }
    };
    for e in entries {
        let e = e.map_err(|source| AtomicWriteError {
            action: "list",
            path: dir.to_path_buf(),
            source,
        })?;
        let name = e.file_name().to_string_lossy().into_owned();
        if is_temp_file_name(&name) && e.file_type().is_ok_and(|t| t.is_file()) {
            let p = e.path();
            fs::remove_file(&p).map_err(|source| AtomicWriteError {
                action: "remove the leftover temporary file",
                path: p.clone(),
                source,
            })?;
            removed.push(p);
        }
    }
    Ok(removed)
}

fn create_temp<E>(dir: &Path, name: &str) -> Result<(PathBuf, File), AtomicError<E>> {
    loop {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = dir.join(format!(".{name}.{}.{n}.tmp", std::process::id()));
        match OpenOptions::new().write(true).create_new(true).open(&tmp) {
            Ok(f) => return Ok((tmp, f)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(source) => {
                return Err(AtomicError::Io {
                    action: "create temporary file",
                    path: tmp,
                    source,
                });
            }
        }
    }
}

fn io_err<E>(action: &'static str, p: &Path) -> impl FnOnce(io::Error) -> AtomicError<E> {
    let path = p.to_path_buf();
    move |source| AtomicError::Io {
        action,
        path,
        source,
    }
}

fn finish<E>(
    path: &Path,
    tmp_path: &Path,
    file: File,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), AtomicError<E>> {
    let mut w = BufWriter::with_capacity(1 << 20, file);
    write(&mut w).map_err(AtomicError::Inner)?;
    w.flush().map_err(io_err("write", tmp_path))?;
    let file = w
        .into_inner()
        .map_err(|e| io_err("write", tmp_path)(e.into_error()))?;
    file.sync_all().map_err(io_err("sync", tmp_path))?;
    drop(file);
    fs::rename(tmp_path, path).map_err(io_err("rename temporary file onto", path))?;
    sync_dir(path).map_err(io_err("sync the directory of", path))
}

/// Makes the rename durable: `fsync` of the directory that holds `path` (Unix). File systems
/// that cannot sync a directory (`EINVAL`) are accepted: the data itself is already synced.
fn sync_dir(path: &Path) -> io::Result<()> {
    #[cfg(unix)]
    {
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        match File::open(dir).and_then(|d| d.sync_all()) {
            Err(e)
                if e.kind() != io::ErrorKind::InvalidInput
                    && e.kind() != io::ErrorKind::Unsupported =>
            {
                return Err(e);
            }
            _ => {}
        }
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("edf-data-atomic-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    fn leftovers(path: &Path) -> Vec<String> {
        let stem = path.file_name().unwrap().to_string_lossy().into_owned();
        fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&format!(".{stem}.")))
            .collect()
    }

    #[test]
    fn replaces_content_and_leaves_no_temp_file() {
        let p = scratch("replace.bin");
        fs::write(&p, b"old").unwrap();
        write_atomically::<()>(&p, |w| {
            w.write_all(b"new content").unwrap();
            Ok(())
        })
        .unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"new content");
        assert!(leftovers(&p).is_empty());
    }

    #[test]
    fn failed_write_keeps_old_file_and_removes_temp() {
        let p = scratch("interrupted.bin");
        fs::write(&p, b"old").unwrap();
        let r = write_atomically(&p, |w| {
            w.write_all(b"half a dat").unwrap();
            Err("interrupted")
        });
        assert!(matches!(r, Err(AtomicError::Inner("interrupted"))));
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert!(leftovers(&p).is_empty());
    }

    #[test]
    fn missing_directory_is_an_io_error() {
        let p = scratch("no-such-dir").join("x.bin");
        let r = write_atomically::<()>(&p, |_| Ok(()));
        assert!(matches!(
            r,
            Err(AtomicError::Io {
                action: "create temporary file",
                ..
            })
        ));
    }

    #[test]
    fn write_file_and_write_via_path_replace_and_clean_up() {
        let p = scratch("bytes.bin");
        fs::write(&p, b"old").unwrap();
        write_file(&p, b"new").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"new");
        write_via_path::<io::Error>(&p, |tmp| fs::write(tmp, b"by path")).unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"by path");
        let r = write_via_path(&p, |tmp| {
            fs::write(tmp, b"half").unwrap();
            Err("encoder failed")
        });
        assert!(matches!(r, Err(AtomicError::Inner("encoder failed"))));
        assert_eq!(fs::read(&p).unwrap(), b"by path");
        assert!(leftovers(&p).is_empty());
        let err = write_file(&scratch("no-dir-2").join("x"), b"x").unwrap_err();
        assert_eq!(err.action, "create temporary file");
        assert!(err.to_string().contains("no-dir-2"), "{err}");
    }

    #[test]
    fn create_file_creates_once_and_never_replaces() {
        let p = scratch("created.json");
        let _ = fs::remove_file(&p);
        assert!(create_file(&p, b"first").unwrap());
        assert!(!create_file(&p, b"second").unwrap());
        assert_eq!(fs::read(&p).unwrap(), b"first");
        assert!(leftovers(&p).is_empty());
        // Of racing creators exactly one wins, and the file is the winner's, whole.
        let race = scratch("raced.json");
        let _ = fs::remove_file(&race);
        let contents: Vec<Vec<u8>> = (0..8u8).map(|i| vec![b'a' + i; 100_000]).collect();
        let won: Vec<bool> = std::thread::scope(|s| {
            let hs: Vec<_> = contents
                .iter()
                .map(|c| s.spawn(|| create_file(&race, c).unwrap()))
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(won.iter().filter(|w| **w).count(), 1, "{won:?}");
        let winner = won.iter().position(|w| *w).unwrap();
        assert_eq!(fs::read(&race).unwrap(), contents[winner]);
        assert!(leftovers(&race).is_empty());
        let err = create_file(&scratch("no-dir-3").join("x"), b"x").unwrap_err();
        assert_eq!(err.action, "create temporary file");
    }

    #[test]
    fn orphaned_temp_files_are_removed_and_nothing_else() {
        let dir = scratch("orphans");
        let _ = fs::remove_file(&dir);
        fs::create_dir_all(&dir).unwrap();
        for n in [
            ".step_00000002.safetensors.41.tmp",
            ".metrics.jsonl.41.3.tmp",
            "keep.tmp",
            ".hidden",
            "step_00000001.safetensors",
        ] {
            fs::write(dir.join(n), b"x").unwrap();
        }
        let mut removed: Vec<String> = remove_orphaned_temp_files(&dir)
            .unwrap()
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        removed.sort();
        assert_eq!(
            removed,
            [
                ".metrics.jsonl.41.3.tmp",
                ".step_00000002.safetensors.41.tmp"
            ]
        );
        let mut left: Vec<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, [".hidden", "keep.tmp", "step_00000001.safetensors"]);
        assert!(
            remove_orphaned_temp_files(&dir.join("missing"))
                .unwrap()
                .is_empty()
        );
    }
}
