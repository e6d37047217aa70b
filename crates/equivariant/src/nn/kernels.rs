//! Fused CPU kernels as candle custom ops with hand-written backward passes.
//!
//! * [`fused_tensor_product`]: per-edge tensor product of gathered source features with edge
//!   attributes and per-edge (or shared) weights, summed into destination nodes.
//! * [`segment_softmax`]: softmax over the incoming edges of every destination node.
//! * [`edge_spherical_harmonics`]: real spherical harmonics of edge vectors with their gradient.
//!
//! All run in f32 or f64 on the CPU, parallel over nodes or edges with rayon, and allocate only
//! their outputs and a few scratch rows per worker (never per edge). Backward passes are first
//! order: they are not themselves differentiable. On other devices the ops return an error; the
//! layers that use them are written against candle tensors so a GPU implementation of these three
//! ops is all a CUDA port needs.

pub mod attn;
mod common;
pub mod flops;
pub(crate) mod gate;
pub(crate) mod linear;
pub(crate) mod mlp;
pub(crate) mod norm;
pub(crate) mod rbf;
mod sh;
mod simd;
mod softmax;
mod tp;

pub(crate) use common::has_avx2;
pub use common::{EdgeIndex, EdgeIndexError, Real};
pub use sh::{MAX_SH_L, edge_spherical_harmonics, spherical_harmonics_f64};
#[cfg(target_arch = "x86_64")]
pub(crate) use simd::rows_times_w;
pub use softmax::segment_softmax;
pub use tp::{FusedTp, FusedTpError, KernelPath, PathMode, fused_tensor_product};

/// A raw pointer that may cross threads; users guarantee disjoint writes.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr<T>(pub(crate) *mut T);

// SAFETY: the kernels only write through the pointer at indices owned by one worker (each edge has
// one source and one destination), so sharing the pointer across threads cannot race.
unsafe impl<T> Send for SyncPtr<T> {}
// SAFETY: as above.
unsafe impl<T> Sync for SyncPtr<T> {}

impl<T> SyncPtr<T> {
    /// The pointer (a method, so closures capture the `Sync` wrapper, not the raw field).
    #[inline(always)]
    pub(crate) fn get(&self) -> *mut T {
        self.0
    }
}
