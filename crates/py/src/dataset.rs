//! MCAP demonstration datasets (`edf_data::mcap_io`, docs/DATA_FORMAT.md) to and from plain
//! Python dicts of numpy arrays; `diffusion_edfs.dataset` turns them into dataclasses.
//!
//! A dataset dict: `name` (str), `extra` (dict of str), `demos` (list). A demonstration:
//! `meta` (`task`, `scenario`, `split`, `episode`, `instance`, `seed`, `extra`), `pick` and
//! `place`. A step: `scene_points`, `scene_colors`, `scene_labels`, `grasp_points`,
//! `grasp_colors`, `grasp_labels` (`(N, 3)` float32, labels 1-D `uint16`/`uint32` or `None`),
//! `target_poses` (`(K, 7)` float64, `(qw, qx, qy, qz, x, y, z)`), `modes` (list of str, empty
//! or one per target pose).

use std::collections::BTreeMap;
use std::path::PathBuf;

use edf_data::{
    Compression, Dataset, DatasetMeta, DemoMeta, DemoStep, Demonstration, WriteOptions,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::arrays::{cloud_arrays, cloud_with_labels, poses, poses_array};
use crate::errors::{Kind, from_anyhow, input};

/// Reads the MCAP dataset at `path` into a dict of numpy arrays.
#[pyfunction]
pub fn read_dataset<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyDict>> {
    let ds = py
        .detach(|| edf_data::read_dataset(&path))
        .map_err(|e| from_anyhow(Kind::Io, &anyhow::Error::new(e)))?;
    let d = PyDict::new(py);
    d.set_item("name", &ds.meta.name)?;
    d.set_item("extra", string_map(py, &ds.meta.extra)?)?;
    let demos = PyList::empty(py);
    for demo in &ds.demos {
        let m = &demo.meta;
        let meta = PyDict::new(py);
        meta.set_item("task", &m.task)?;
        meta.set_item("scenario", &m.scenario)?;
        meta.set_item("split", &m.split)?;
        meta.set_item("episode", m.episode)?;
        meta.set_item("instance", m.instance)?;
        meta.set_item("seed", m.seed)?;
        meta.set_item("extra", string_map(py, &m.extra)?)?;
        let e = PyDict::new(py);
        e.set_item("meta", meta)?;
        e.set_item("pick", step_dict(py, &demo.pick)?)?;
        e.set_item("place", step_dict(py, &demo.place)?)?;
        demos.append(e)?;
    }
    d.set_item("demos", demos)?;
    Ok(d)
}

fn string_map<'py>(py: Python<'py>, m: &BTreeMap<String, String>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in m {
        d.set_item(k, v)?;
    }
    Ok(d)
}

fn step_dict<'py>(py: Python<'py>, s: &DemoStep) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (prefix, c) in [("scene", s.scene_cloud()), ("grasp", s.grasp_cloud())] {
        let (p, k, l) = cloud_arrays(py, c)?;
        d.set_item(format!("{prefix}_points"), p)?;
        d.set_item(format!("{prefix}_colors"), k)?;
        d.set_item(format!("{prefix}_labels"), l)?;
    }
    d.set_item("target_poses", poses_array(py, s.target_poses())?)?;
    d.set_item("modes", s.modes().to_vec())?;
    Ok(d)
}

/// Writes the dataset dict `dataset` (the layout [`read_dataset`] returns) to `path`,
/// atomically, with chunk compression `compression` (`"zstd"`, `"lz4"` or `"none"`).
#[pyfunction]
#[pyo3(signature = (path, dataset, compression = "zstd"))]
pub fn write_dataset(
    py: Python<'_>,
    path: PathBuf,
    dataset: &Bound<'_, PyAny>,
    compression: &str,
) -> PyResult<()> {
    let compression = match compression {
        "zstd" => Compression::Zstd,
        "lz4" => Compression::Lz4,
        "none" => Compression::None,
        other => {
            return Err(input(format!(
                "compression: expected \"zstd\", \"lz4\" or \"none\", got {other:?}"
            )));
        }
    };
    let ds = dataset_from(dataset)?;
    py.detach(|| edf_data::write_dataset(&path, &ds, &WriteOptions { compression }))
        .map_err(|e| from_anyhow(Kind::Io, &anyhow::Error::new(e)))
}

fn item<'py>(d: &Bound<'py, PyAny>, key: &str, what: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)
        .map_err(|_| input(format!("{what}: missing key {key:?}")))
}

fn extract<'py, T: for<'a> FromPyObject<'a, 'py>>(
    d: &Bound<'py, PyAny>,
    key: &str,
    what: &str,
    expected: &str,
) -> PyResult<T> {
    item(d, key, what)?
        .extract::<T>()
        .map_err(|_| input(format!("{what}.{key}: expected {expected}")))
}

fn dataset_from(d: &Bound<'_, PyAny>) -> PyResult<Dataset> {
    let what = "dataset";
    let meta = DatasetMeta {
        name: extract(d, "name", what, "a str")?,
        extra: extract(d, "extra", what, "a dict of str to str")?,
    };
    let list = item(d, "demos", what)?;
    let mut demos = Vec::new();
    for (i, demo) in list
        .try_iter()
        .map_err(|_| input("dataset.demos: expected a list of demonstrations"))?
        .enumerate()
    {
        let demo = demo?;
        let w = format!("dataset.demos[{i}]");
        let m = item(&demo, "meta", &w)?;
        let mw = format!("{w}.meta");
        let meta = DemoMeta {
            task: extract(&m, "task", &mw, "a str")?,
            scenario: extract(&m, "scenario", &mw, "a str")?,
            split: extract(&m, "split", &mw, "a str")?,
            episode: extract(&m, "episode", &mw, "a non-negative int")?,
            instance: extract(&m, "instance", &mw, "a non-negative int")?,
            seed: extract(&m, "seed", &mw, "a non-negative int")?,
            extra: extract(&m, "extra", &mw, "a dict of str to str")?,
        };
        let pick = step_from(&item(&demo, "pick", &w)?, &format!("{w}.pick"))?;
        let place = step_from(&item(&demo, "place", &w)?, &format!("{w}.place"))?;
        demos.push(Demonstration { meta, pick, place });
    }
    Ok(Dataset { meta, demos })
}

fn step_from(s: &Bound<'_, PyAny>, w: &str) -> PyResult<DemoStep> {
    let mut clouds = Vec::new();
    for prefix in ["scene", "grasp"] {
        let (pk, ck, lk) = (
            format!("{prefix}_points"),
            format!("{prefix}_colors"),
            format!("{prefix}_labels"),
        );
        let points = item(s, &pk, w)?;
        let colors = s.get_item(&ck).ok();
        let labels = s.get_item(&lk).ok();
        let (pn, cn, ln) = (
            format!("{w}.{pk}"),
            format!("{w}.{ck}"),
            format!("{w}.{lk}"),
        );
        clouds.push(cloud_with_labels(
            &pn,
            &points,
            &cn,
            colors.as_ref(),
            labels.as_ref().map(|l| (ln.as_str(), l)),
        )?);
    }
    let grasp = clouds.pop().expect("two clouds");
    let scene = clouds.pop().expect("two clouds");
    let targets = poses(&format!("{w}.target_poses"), &item(s, "target_poses", w)?)?;
    let modes: Vec<String> = match s.get_item("modes") {
        Ok(m) if !m.is_none() => m
            .extract()
            .map_err(|_| input(format!("{w}.modes: expected a list of str")))?,
        _ => Vec::new(),
    };
    DemoStep::try_new(scene, grasp, targets)
        .and_then(|st| st.with_modes(modes))
        .map_err(|e| input(format!("{w}: {e}")))
}
