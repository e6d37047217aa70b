//! A process-wide count of the floating-point operations the main fused kernels perform: the
//! tensor products, the equivariant linear maps and the radial MLPs, forward and backward (the
//! three kernels that take most of a training step, docs/PERFORMANCE.md). It is the arithmetic
//! the maps need, two operations per multiply-add of their definition (the nonzero
//! Clebsch–Gordan entries of a path, each weight of a linear map or MLP layer once per row), not
//! the kernels' own instruction count; every other op (radial basis, attention glue, norms,
//! candle's elementwise ops) is left out, so the count is a lower bound on a step's work.
//!
//! The count is one relaxed atomic add per kernel call. [`flops`] reads it; differences of two
//! reads bracket a piece of work (the bench `cargo xtask bench` reports GFLOP per training step
//! and the rate against the cores' peak).

use std::sync::atomic::{AtomicU64, Ordering};

static FLOPS: AtomicU64 = AtomicU64::new(0);

/// Adds `n` operations to the count.
#[inline]
pub(crate) fn add(n: u64) {
    FLOPS.fetch_add(n, Ordering::Relaxed);
}

/// Operations counted since the process started (see the module docs for what is counted).
pub fn flops() -> u64 {
    FLOPS.load(Ordering::Relaxed)
}
