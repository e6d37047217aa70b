//! Raising the exceptions of `diffusion_edfs.errors` (defined in Python, so that they can
//! also derive from `ValueError` and `OSError`): `EdfError` is the base, `InputError` a bad
//! argument, `EdfIOError` a file that cannot be read or written (or whose content is invalid),
//! `SamplingError`, `TrainingError` and `EvaluationError` a failure of the pipeline itself.

use pyo3::prelude::*;

/// Which exception of `diffusion_edfs.errors` to raise.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `InputError` (also a `ValueError`): an argument of the wrong shape, type or range.
    Input,
    /// `EdfIOError` (also an `OSError`): a file that cannot be read or written, or that does
    /// not hold what it should (a missing or corrupt checkpoint, a corrupt dataset).
    Io,
    /// `SamplingError`: preprocessing, a model or the sampler failed.
    Sampling,
    /// `TrainingError`: a training step or the training pipeline failed.
    Training,
    /// `EvaluationError`: an evaluation or a report merge failed or was refused.
    Evaluation,
}

impl Kind {
    /// The exception's class name in `diffusion_edfs.errors`.
    pub fn class_name(self) -> &'static str {
        match self {
            Kind::Input => "InputError",
            Kind::Io => "EdfIOError",
            Kind::Sampling => "SamplingError",
            Kind::Training => "TrainingError",
            Kind::Evaluation => "EvaluationError",
        }
    }
}

/// The Python exception of `kind` with `message`.
pub fn raise(kind: Kind, message: impl Into<String>) -> PyErr {
    let message = message.into();
    Python::attach(|py| {
        match py
            .import("diffusion_edfs.errors")
            .and_then(|m| m.getattr(kind.class_name()))
        {
            Ok(class) => match class.call1((message.clone(),)) {
                Ok(instance) => PyErr::from_value(instance),
                Err(e) => e,
            },
            // The native module imported without its package: a plain RuntimeError still
            // carries the message.
            Err(_) => pyo3::exceptions::PyRuntimeError::new_err(format!(
                "{}: {message}",
                kind.class_name()
            )),
        }
    })
}

/// An input error.
pub fn input(message: impl Into<String>) -> PyErr {
    raise(Kind::Input, message)
}

/// Whether a file operation failed somewhere in the chain of `e`.
pub fn is_io(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.is::<std::io::Error>() || c.is::<edf_data::ReadError>() || c.is::<edf_data::WriteError>()
    })
}

/// `e` as `kind`, or as `EdfIOError` when a file operation failed in its chain; the message is
/// the whole chain (`{:#}`: each context, then its cause).
pub fn from_anyhow(kind: Kind, e: &anyhow::Error) -> PyErr {
    let kind = if kind != Kind::Input && is_io(e) {
        Kind::Io
    } else {
        kind
    };
    raise(kind, format!("{e:#}"))
}
