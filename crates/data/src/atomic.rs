//! Atomic file writes: a temporary file in the target's directory, fsync, rename.
//!
//! A reader sees either the old file or the complete new one, never a partial write: the data
//! goes to `.<name>.<pid>.<n>.tmp` beside the target, is flushed and `fsync`ed, then renamed
//! over the target (atomic on POSIX file systems), and the directory is `fsync`ed so the rename
//! survives a crash. On any error the temporary file is removed.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// What failed during an atomic write, before the caller's own errors.
#[derive(Debug)]
pub(crate) enum AtomicError<E> {
    /// An I/O step failed; `action` says which.
    Io {
        /// `"create temporary file"`, `"sync"`, `"rename"`, ...
        action: &'static str,
        /// The temporary or final path involved.
        path: PathBuf,
        /// The OS error.
        source: io::Error,
    },
    /// The caller's writer closure failed.
    Inner(E),
}

/// Writes `path` atomically with `write`, which gets a buffered writer on the temporary file.
pub(crate) fn write_atomically<E>(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), AtomicError<E>> {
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
    let (tmp_path, file) = create_temp(&dir, &name)?;
    let result = finish(path, &tmp_path, file, write);
    if result.is_err() {
        // Best effort: the temporary file is garbage now.
        let _ = fs::remove_file(&tmp_path);
    }
    result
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
    sync_dir(path);
    Ok(())
}

/// Makes the rename durable where the platform allows opening a directory (Unix).
fn sync_dir(path: &Path) {
    if let Some(dir) = path.parent() {
        let dir = if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        };
        if let Ok(d) = File::open(dir) {
            // Not every file system supports it; the data itself is already synced.
            let _ = d.sync_all();
        }
    }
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
}
