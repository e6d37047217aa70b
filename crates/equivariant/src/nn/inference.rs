//! Inference mode: evaluation without autodiff, and the forward-only CPU fast paths it enables.
//!
//! Inside [`no_grad`] (a per-thread flag), the layers of this module tree read their parameters
//! through [`param`], which detaches them, so no candle op builds a backprop graph or keeps its
//! inputs alive for a backward pass; and layers whose training path is a chain of small candle
//! ops switch to one forward-only loop over rows on the CPU ([`crate::nn::RadialMlp`], the value
//! aggregation of [`crate::nn::GraphAttention`]). The fast paths compute the same maps (only the
//! f32 summation order differs); `tests/nn_inference.rs` checks them against the training path.
//! Results computed inside [`no_grad`] carry no gradient, whatever the inputs.

use std::cell::Cell;

use candle_core::{DType, Device, Result, Storage, Tensor};

use super::kernels::Real;

thread_local! {
    static NO_GRAD: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` in inference mode on this thread (see the [module docs](self)); the previous mode is
/// restored afterwards, also when `f` panics.
pub fn no_grad<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            NO_GRAD.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(NO_GRAD.with(|c| c.replace(true)));
    f()
}

/// Whether this thread is inside [`no_grad`].
pub fn is_no_grad() -> bool {
    NO_GRAD.with(Cell::get)
}

/// A layer's view of a parameter (or of any tensor it must not differentiate through in
/// inference mode): detached inside [`no_grad`], the tensor itself otherwise. Detaching shares
/// the storage, so later in-place parameter updates stay visible.
pub fn param(t: &Tensor) -> Tensor {
    if is_no_grad() { t.detach() } else { t.clone() }
}

/// Whether the forward-only fast path may run on `x`: inference mode, CPU, f32 or f64.
pub(crate) fn fast_path(x: &Tensor) -> bool {
    is_no_grad() && x.device().is_cpu() && matches!(x.dtype(), DType::F32 | DType::F64)
}

/// The elements of `t` in row-major order as `T` (a copy).
pub(crate) fn to_vec<T: Real>(t: &Tensor) -> Result<Vec<T>> {
    t.flatten_all()?.to_dtype(T::DTYPE)?.to_vec1::<T>()
}

/// Calls `f` with the elements of `t` in row-major order as `T`: the tensor's own CPU storage
/// when it is a contiguous `T` tensor (no copy), else a converted copy as [`to_vec`] makes.
pub(crate) fn with_slice<T: Real, R>(t: &Tensor, f: impl FnOnce(&[T]) -> R) -> Result<R> {
    if t.dtype() == T::DTYPE && t.device().is_cpu() {
        let (storage, layout) = t.storage_and_layout();
        if let (Storage::Cpu(cpu), Some((a, b))) = (&*storage, layout.contiguous_offsets()) {
            return Ok(f(&cpu.as_slice::<T>()?[a..b]));
        }
    }
    Ok(f(&to_vec::<T>(t)?))
}

/// A CPU tensor of `shape` from row-major `data`.
pub(crate) fn from_vec<T: Real>(data: Vec<T>, shape: (usize, usize)) -> Result<Tensor> {
    Tensor::from_vec(data, shape, &Device::Cpu)
}
