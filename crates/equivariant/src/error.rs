//! The shape error shared by the batch kernels.

/// A buffer passed to a batch kernel has the wrong length.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what}: expected length {expected}, got {got}")]
pub struct ShapeError {
    /// Which argument (for example `"TensorProductPlan::forward: x1"`).
    pub what: &'static str,
    /// The length the kernel needs.
    pub expected: usize,
    /// The length it got.
    pub got: usize,
}

/// Returns `Err(ShapeError)` unless `got == expected`.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), ShapeError> {
    if expected == got {
        Ok(())
    } else {
        Err(ShapeError {
            what,
            expected,
            got,
        })
    }
}

/// How a batch kernel may use threads (passed in explicitly, like faer's `Par`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Parallelism {
    /// One thread, the caller's.
    #[default]
    Sequential,
    /// Split large batches over the current rayon pool (install a pool with
    /// `rayon::ThreadPool::install` to bound the threads).
    Rayon,
}
