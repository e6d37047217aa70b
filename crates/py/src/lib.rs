//! # edf-py
//!
//! The native part of the Python package `diffusion_edfs` (built by maturin from
//! `python/pyproject.toml`; the pure-Python part, the type stubs and the tests are in
//! `python/`). It exposes the pipelines of `edf-cli` to Python without re-implementing any:
//!
//! - [`policy`]: load a run or an exported checkpoint directory (as `edf eval --run` does) and
//!   sample pick or place poses from numpy point clouds with `edf_cli::eval::policy::Policy::sample`,
//!   drawing from the stream `edf eval --seed` gives (`edf_cli::eval::sample_rng`), so a seed
//!   gives the same poses from Python and from Rust;
//! - [`train`]: `edf train` on the demonstrations of an MCAP dataset file
//!   (`edf_cli::train::run_on_dataset`), with a progress callback;
//! - [`dataset`]: read and write MCAP demonstration datasets (`edf_data::mcap_io`) as numpy
//!   arrays.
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
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
