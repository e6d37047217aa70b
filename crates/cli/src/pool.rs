//! Running the pipelines on a worker of a rayon pool.
//!
//! The fused kernels of `edf-equivariant` are rayon parallel loops. Called from a thread outside
//! every pool (a program's main thread, a Python thread, the serve worker), each call hands its
//! work to a pool worker and parks the caller until it is done: two context switches per kernel
//! call, even with `RAYON_NUM_THREADS=1`, and a sampling episode makes tens of thousands of
//! kernel calls (about a quarter of a one-thread evaluation episode's time, docs/PERFORMANCE.md,
//! "Commands on a pool worker"). Called from a worker, the loops of a one-thread pool run
//! inline, and a larger pool shares them with its other workers as before. The arithmetic is
//! the same either way.

use std::sync::OnceLock;

/// Stack of the pool's threads: the pipelines' deepest recursion (candle's backward pass over
/// a long op graph) runs on them, where it ran on the 8 MiB main thread before.
const STACK_BYTES: usize = 16 << 20;

static POOL: OnceLock<Result<rayon::ThreadPool, String>> = OnceLock::new();

/// A pool builder with the pipeline pool's settings (thread stack size), for a long-lived
/// service that needs workers of its own: a closure given to [`install`] that waits for other
/// [`install`] calls (a server loop feeding jobs to them) would hold a worker they need.
pub fn builder() -> rayon::ThreadPoolBuilder {
    rayon::ThreadPoolBuilder::new().stack_size(STACK_BYTES)
}

/// Runs `f` on a worker of this process's pipeline pool (rayon's default thread count:
/// `RAYON_NUM_THREADS`, else one per core), or in place when the caller already is a worker
/// of some rayon pool, and returns its result.
///
/// # Errors
/// `f`'s error, or the pool's threads cannot be started (the message says so).
pub fn install<R: Send>(f: impl FnOnce() -> anyhow::Result<R> + Send) -> anyhow::Result<R> {
    if rayon::current_thread_index().is_some() {
        return f();
    }
    let pool = POOL.get_or_init(|| {
        builder()
            .thread_name(|i| format!("edf-{i}"))
            .build()
            .map_err(|e| e.to_string())
    });
    match pool {
        Ok(p) => p.install(f),
        Err(e) => anyhow::bail!("starting the thread pool: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::install;

    #[test]
    fn install_runs_on_a_pool_worker_and_nests_in_place() {
        assert!(rayon::current_thread_index().is_none());
        let (outer, inner) = install(|| {
            let outer = rayon::current_thread_index();
            let inner = install(|| Ok(rayon::current_thread_index()))?;
            Ok((outer, inner))
        })
        .expect("install");
        assert!(outer.is_some(), "the closure ran outside the pool");
        assert_eq!(outer, inner, "a nested install left its worker");
        // The results are those of the closure, its errors included.
        assert_eq!(install(|| Ok(2 + 3)).expect("install"), 5);
        let err = install(|| -> anyhow::Result<()> { anyhow::bail!("inner failure") });
        assert_eq!(err.unwrap_err().to_string(), "inner failure");
    }
}
