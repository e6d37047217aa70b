//! # edf-py
//!
//! The native part of the Python package `diffusion_edfs` (built by maturin from
//! `python/pyproject.toml`; the pure-Python part, the type stubs and the tests are in
//! `python/`). It exposes the pipelines of `edf-cli` to Python without re-implementing any:
//!
//! - [`policy`]: load a run or an exported checkpoint directory and sample pick or place
//!   poses from numpy point clouds with the engine of `edf infer` and `edf serve`
//!   (`edf_cli::infer::engine::Engine`: the same checks, crops and random streams), so a seed
//!   gives the same poses from Python, `edf infer --seed` and `edf serve`;
//! - [`train`]: `edf train` on the demonstrations of an MCAP dataset file
//!   (`edf_cli::train::run_on_dataset`), with a progress callback;
//! - [`dataset`]: read and write MCAP demonstration datasets (`edf_data::mcap_io`) as numpy
//!   arrays;
//! - [`eval`]: `edf eval` (a shard or the whole range) and `edf merge-reports` in the calling
//!   process (`edf_cli::eval::evaluate`, `edf_cli::eval::merge::merge`), what the Ray driver
//!   `diffusion_edfs.scale` fans out.
//!
//! **Boundary checks.** Every numpy argument is checked here ([`arrays`]): shape `(N, 3)`, a
//! floating-point dtype, finite entries, at least one point, colours in `[0, 1]`; the message
//! names the argument. Errors are raised as the exceptions of `diffusion_edfs.errors`
//! ([`errors`]), carrying the Rust error's whole chain of context.
//!
//! **Threads.** Sampling, training and dataset IO run with the GIL released; the training
//! callback takes it back for each call (and checks for Ctrl-C there).

pub mod arrays;
pub mod dataset;
pub mod errors;
pub mod eval;
pub mod policy;
pub mod train;

use pyo3::prelude::*;

/// The extension module `diffusion_edfs._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<policy::Policy>()?;
    m.add_function(wrap_pyfunction!(policy::load, m)?)?;
    m.add_function(wrap_pyfunction!(policy::observe_scene, m)?)?;
    m.add_function(wrap_pyfunction!(dataset::read_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(dataset::write_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(train::train, m)?)?;
    m.add_function(wrap_pyfunction!(eval::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(eval::merge_reports, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
