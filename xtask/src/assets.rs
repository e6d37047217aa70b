//! `cargo xtask assets`: the explicit set-up step that fetches the real meshes the benchmark
//! can use, into a cache outside the repository. Nothing fetches them at evaluation time.
//!
//! 1. `python3 -m pip download pybullet==3.2.7 --no-deps --only-binary=:all:` (the ordinary
//!    package client, from PyPI) into `CACHE/downloads/`.
//! 2. The wheel's `pybullet_data/objects/mug.obj` (visual mesh) and `mug_col.obj` (collision
//!    mesh, pre-split into convex `o`/`g` groups), EDF's default mug, extracted with Python's
//!    `zipfile` into `CACHE/pybullet/objects/`, each written to a temporary name and renamed
//!    (atomic), with `CACHE/pybullet/SOURCE.txt` recording the wheel, its sha256 and the
//!    licence (Bullet's zlib licence).
//!
//! `CACHE` is `$EDF_ASSETS`, else `$HOME/.cache/diffusion-edfs`. Files already there are kept
//! (`--force` fetches again). The interpreter is `python3` (`EDF_PYTHON` names another).

use std::path::{Path, PathBuf};
use std::process::Command;

/// The pinned pybullet release whose wheel holds the meshes.
pub const PYBULLET: &str = "pybullet==3.2.7";

/// The files taken from the wheel (paths inside it).
pub const FILES: [&str; 2] = [
    "pybullet_data/objects/mug.obj",
    "pybullet_data/objects/mug_col.obj",
];

/// The asset cache: `$EDF_ASSETS`, else `$HOME/.cache/diffusion-edfs`.
pub fn cache_dir() -> Result<PathBuf, String> {
    if let Some(d) = std::env::var_os("EDF_ASSETS") {
        return Ok(PathBuf::from(d));
    }
    let home = std::env::var_os("HOME")
        .ok_or("neither EDF_ASSETS nor HOME is set (expected one to name the asset cache)")?;
    Ok(PathBuf::from(home).join(".cache").join("diffusion-edfs"))
}

/// Runs `cargo xtask assets [--force]`.
pub fn run(args: &[String]) -> Result<(), String> {
    let mut force = false;
    for a in args {
        match a.as_str() {
            "--force" => force = true,
            "--help" | "-h" => {
                println!(
                    "cargo xtask assets [--force]\n\n\
                     Downloads the {PYBULLET} wheel from PyPI with pip and extracts\n\
                     {} into $EDF_ASSETS (default ~/.cache/diffusion-edfs)/pybullet/objects/.\n\
                     --force  fetch again even when the files are there",
                    FILES.join(" and ")
                );
                return Ok(());
            }
            other => {
                return Err(format!(
                    "assets: unknown argument {other:?} (expected --force or --help)"
                ));
            }
        }
    }
    let cache = cache_dir()?;
    let objects = cache.join("pybullet").join("objects");
    let have = FILES.iter().all(|f| {
        objects
            .join(Path::new(f).file_name().expect("a file name"))
            .is_file()
    });
    if have && !force {
        println!(
            "xtask: assets: already in {} (--force fetches again)",
            objects.display()
        );
        return Ok(());
    }
    let downloads = cache.join("downloads");
    std::fs::create_dir_all(&downloads)
        .map_err(|e| format!("creating {}: {e}", downloads.display()))?;
    std::fs::create_dir_all(&objects)
        .map_err(|e| format!("creating {}: {e}", objects.display()))?;
    let python = std::env::var("EDF_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let mut pip = Command::new(&python);
    pip.args([
        "-m",
        "pip",
        "download",
        "--disable-pip-version-check",
        "--no-deps",
        "--only-binary=:all:",
        PYBULLET,
        "-d",
    ])
    .arg(&downloads);
    eprintln!("xtask: {pip:?}");
    let status = pip
        .status()
        .map_err(|e| format!("could not start {python} (pip): {e}"))?;
    if !status.success() {
        return Err(format!(
            "pip download {PYBULLET} failed ({status}); the package index must be reachable \
             for this set-up step"
        ));
    }
    // Extract with Python's zipfile (xtask has no dependencies), atomically per file.
    let script = r#"
import hashlib, os, sys, zipfile, glob
downloads, objects, source = sys.argv[1], sys.argv[2], sys.argv[3]
files = sys.argv[4:]
wheels = sorted(glob.glob(os.path.join(downloads, "pybullet-3.2.7-*.whl")))
if not wheels:
    sys.exit("no pybullet-3.2.7 wheel in " + downloads)
wheel = wheels[-1]
with open(wheel, "rb") as f:
    digest = hashlib.sha256(f.read()).hexdigest()
with zipfile.ZipFile(wheel) as z:
    names = set(z.namelist())
    for member in files:
        if member not in names:
            sys.exit(wheel + ": no member " + member)
        out = os.path.join(objects, os.path.basename(member))
        tmp = out + ".tmp"
        with z.open(member) as src, open(tmp, "wb") as dst:
            dst.write(src.read())
            dst.flush()
            os.fsync(dst.fileno())
        os.replace(tmp, out)
text = (
    "Extracted by `cargo xtask assets` from the PyPI wheel\n"
    + os.path.basename(wheel) + "\nsha256 " + digest + "\n\n"
    + "\n".join(files) + "\n\n"
    + "Licence: pybullet_data is part of Bullet Physics (https://github.com/bulletphysics/bullet3),\n"
    + "distributed under the zlib licence. mug.obj is the default mug of EDF's PyBullet benchmark.\n"
    + "These files stay outside the repository; do not commit them.\n"
)
tmp = source + ".tmp"
with open(tmp, "w") as f:
    f.write(text)
    f.flush()
    os.fsync(f.fileno())
os.replace(tmp, source)
print(digest)
"#;
    let source = cache.join("pybullet").join("SOURCE.txt");
    let mut py = Command::new(&python);
    py.arg("-c")
        .arg(script)
        .arg(&downloads)
        .arg(&objects)
        .arg(&source)
        .args(FILES);
    let status = py
        .status()
        .map_err(|e| format!("could not start {python} (extraction): {e}"))?;
    if !status.success() {
        return Err(format!(
            "extracting {} from the wheel in {} failed ({status})",
            FILES.join(", "),
            downloads.display()
        ));
    }
    println!(
        "xtask: assets: {} in {} (licence and source: {})",
        FILES.join(", "),
        objects.display(),
        source.display()
    );
    Ok(())
}
