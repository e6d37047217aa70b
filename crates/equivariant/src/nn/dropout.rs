//! Training-time dropout of the Equiformer layers (docs/METHOD.md §3.2 and §4: the reference trains
//! with `alpha_drop 0.1` and `proj_drop 0.1`), switched on per thread by [`with_dropout`].
//!
//! Outside a [`with_dropout`] scope, and always inside [`no_grad`](super::no_grad) (whichever
//! scope is the inner one), every dropout of this crate is the identity and draws nothing: the
//! layers compute exactly what they compute without this module (inference semantics). Inside a
//! scope, and not in `no_grad`, [`GraphAttention`](super::GraphAttention) and
//! [`FeedForward`](super::FeedForward) (and so both Equiformer blocks built on them) apply, where
//! the reference (`GraphAttentionMLP`/`GraphAttentionMLP2`, `FeedForwardNetwork`) does:
//!
//! * **alpha dropout** ([`alpha_dropout`], rate [`Dropout::alpha`]): standard dropout of the
//!   attention weights `α (E, H)` after the segment softmax (and after the optional per-edge post
//!   weight), before they weight the values: one Bernoulli(1 − p) draw per (edge, head), kept
//!   weights scaled by `1/(1 − p)`. The weights are invariant, so this keeps the layer
//!   equivariant for any mask.
//! * **projection dropout** ([`proj_dropout`], rate [`Dropout::proj`]): e3nn/Equiformer's
//!   `EquivariantDropout` on the output of the attention's output projection `proj` and on the
//!   output of the feed-forward network's second linear map (`fctp_2`): one Bernoulli(1 − p) draw
//!   per (node, irrep copy), shared by the `2l + 1` components of that copy and scaled by
//!   `1/(1 − p)`. A mask that is constant on each irrep copy commutes with the block-diagonal
//!   Wigner-D matrices, so the layer stays exactly equivariant for every fixed mask.
//!
//! The reference's stochastic depth (`drop_path_rate`) is 0 in all its configurations and is not
//! implemented.
//!
//! # Determinism
//!
//! A scope owns a [`ChaCha8Rng`] seeded with `seed`, and every mask is drawn from it in program
//! order on the calling thread: per layer call, the alpha mask (edge-major, `E·H` draws), then the
//! projection mask (node-major, then the irrep copies in irreps order, `N·num_irreps` draws);
//! within an [`EquiformerBlock`](super::EquiformerBlock) the attention's two masks come before
//! the feed-forward network's. A rate of 0 draws nothing. So the same seed, inputs and sequence
//! of layer calls give the same masks and bit-identical results, and the masks do not depend on
//! the values of the inputs, only on their shapes. Backward passes draw nothing. Like
//! [`no_grad`](super::no_grad), the scope is per thread: layers called on other threads (rayon
//! workers) inside the scope see no dropout. Scopes nest: an inner scope replaces the outer one
//! (its own rates and generator), and the outer one continues where it stopped on exit; the
//! previous state is restored also when the closure panics.
//!
//! # Example
//!
//! ```
//! use candle_core::{DType, Device, Tensor};
//! use edf_equivariant::irreps::Irreps;
//! use edf_equivariant::nn::dropout::{Dropout, proj_dropout, with_dropout};
//!
//! let irreps: Irreps = "2x0e+1x1o".parse().unwrap();
//! let x = Tensor::ones((4, irreps.dim()), DType::F32, &Device::Cpu)?;
//! // Outside a scope: the identity.
//! assert_eq!(proj_dropout(&x, &irreps)?.to_vec2::<f32>()?, x.to_vec2::<f32>()?);
//!
//! // A training step would run its forward and backward pass inside the scope, with a seed that
//! // changes per step, e.g. `with_dropout(Dropout::REFERENCE, seed ^ step, || ...)`.
//! let cfg = Dropout::new(0.5, 0.5)?;
//! let y = with_dropout(cfg, 7, || proj_dropout(&x, &irreps))?.to_vec2::<f32>()?;
//! let again = with_dropout(cfg, 7, || proj_dropout(&x, &irreps))?.to_vec2::<f32>()?;
//! assert_eq!(y, again); // same seed, same masks
//! for row in &y {
//!     // Each entry is 0 or 1/(1 − p) = 2; the three components of the 1o copy share one draw.
//!     assert!(row.iter().all(|&v| v == 0.0 || v == 2.0));
//!     assert!(row[2] == row[3] && row[3] == row[4]);
//! }
//! # Ok::<(), candle_core::Error>(())
//! ```

use std::cell::RefCell;

use candle_core::{Result, Tensor, bail};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::inference::is_no_grad;
use crate::irreps::Irreps;

/// Dropout rates of a [`with_dropout`] scope; each must lie in `[0, 1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dropout {
    /// Rate of the attention-weight dropout (the reference's `alpha_drop`).
    pub alpha: f64,
    /// Rate of the equivariant dropout on the attention projection and the feed-forward output
    /// (the reference's `proj_drop`).
    pub proj: f64,
}

impl Dropout {
    /// The rates of every released Diffusion-EDFs configuration: `alpha_drop 0.1`,
    /// `proj_drop 0.1` (docs/METHOD.md §4).
    pub const REFERENCE: Self = Self {
        alpha: 0.1,
        proj: 0.1,
    };

    /// Validated rates: an error unless `0 ≤ alpha < 1` and `0 ≤ proj < 1`.
    pub fn new(alpha: f64, proj: f64) -> Result<Self> {
        let d = Self { alpha, proj };
        d.validate()?;
        Ok(d)
    }

    /// An error naming the offending rate unless both lie in `[0, 1)` (NaN is rejected).
    pub fn validate(&self) -> Result<()> {
        for (name, p) in [("alpha", self.alpha), ("proj", self.proj)] {
            if !(0.0..1.0).contains(&p) {
                bail!("Dropout: {name} rate {p} is not in [0, 1)");
            }
        }
        Ok(())
    }
}

struct State {
    cfg: Dropout,
    rng: ChaCha8Rng,
}

thread_local! {
    static DROPOUT: RefCell<Option<State>> = const { RefCell::new(None) };
}

/// Runs `f` with training-time dropout at the rates `cfg` on this thread, drawing the masks from
/// a [`ChaCha8Rng`] seeded with `seed` (see the [module docs](self) for where dropout is applied
/// and in which order masks are drawn). The previous state (no dropout, or an outer scope with
/// its generator where it stopped) is restored afterwards, also when `f` panics. Inside
/// [`no_grad`](super::no_grad) dropout stays off.
///
/// # Panics
/// When `cfg` is invalid ([`Dropout::validate`]), before `f` runs; use [`Dropout::new`] to get
/// the error as a value.
pub fn with_dropout<R>(cfg: Dropout, seed: u64, f: impl FnOnce() -> R) -> R {
    if let Err(e) = cfg.validate() {
        panic!("with_dropout: {e}");
    }
    struct Restore(Option<State>);
    impl Drop for Restore {
        fn drop(&mut self) {
            let prev = self.0.take();
            DROPOUT.with(|s| *s.borrow_mut() = prev);
        }
    }
    let state = State {
        cfg,
        rng: ChaCha8Rng::seed_from_u64(seed),
    };
    let _restore = Restore(DROPOUT.with(|s| s.replace(Some(state))));
    f()
}

/// The rates in effect on this thread: `Some` inside a [`with_dropout`] scope that is not inside
/// (or around) a [`no_grad`](super::no_grad) scope, `None` otherwise (every dropout is the
/// identity).
pub fn active() -> Option<Dropout> {
    if is_no_grad() {
        return None;
    }
    DROPOUT.with(|s| s.borrow().as_ref().map(|st| st.cfg))
}

/// Draws `n` mask values from the scope's generator at the rate `rate(cfg)`: `0` with
/// probability `p`, `1/(1 − p)` otherwise. `None` (no draws) when dropout is off or `p = 0`.
fn draw(rate: fn(&Dropout) -> f64, n: usize) -> Option<Vec<f64>> {
    if is_no_grad() {
        return None;
    }
    DROPOUT.with(|s| {
        let mut s = s.borrow_mut();
        let st = s.as_mut()?;
        let p = rate(&st.cfg);
        if p == 0.0 {
            return None;
        }
        let keep = 1.0 / (1.0 - p);
        Some(
            (0..n)
                .map(|_| {
                    if st.rng.random::<f64>() >= p {
                        keep
                    } else {
                        0.0
                    }
                })
                .collect(),
        )
    })
}

/// Standard dropout at the scope's [`Dropout::alpha`] rate, one draw per element of `a` in
/// row-major order (for the attention weights `(E, H)`: per edge and head); the identity (the
/// same tensor, no draws) outside a scope or inside [`no_grad`](super::no_grad). An ordinary
/// candle multiply, so gradients flow through the kept entries.
pub fn alpha_dropout(a: &Tensor) -> Result<Tensor> {
    let Some(mask) = draw(|d| d.alpha, a.elem_count()) else {
        return Ok(a.clone());
    };
    let mask = Tensor::from_vec(mask, a.shape(), a.device())?.to_dtype(a.dtype())?;
    a * mask
}

/// e3nn/Equiformer's `EquivariantDropout` at the scope's [`Dropout::proj`] rate on features `x`
/// `(N, irreps.dim())` (mul-major): one draw per (row, irrep copy), node-major, shared by the
/// `2l + 1` components of the copy, kept copies scaled by `1/(1 − p)`; the identity (the same
/// tensor, no draws) outside a scope or inside [`no_grad`](super::no_grad). Equivariant for every
/// fixed mask.
pub fn proj_dropout(x: &Tensor, irreps: &Irreps) -> Result<Tensor> {
    let (n, dim) = x.dims2()?;
    if dim != irreps.dim() {
        bail!(
            "proj_dropout: features have {dim} columns, irreps {irreps} have dimension {}",
            irreps.dim()
        );
    }
    let Some(copies) = draw(|d| d.proj, n * irreps.num_irreps()) else {
        return Ok(x.clone());
    };
    let mut mask = Vec::with_capacity(n * dim);
    let mut draws = copies.into_iter();
    for _ in 0..n {
        for b in irreps.iter() {
            for _ in 0..b.mul {
                let m = draws.next().expect("one draw per irrep copy");
                mask.extend(std::iter::repeat_n(m, b.ir.dim()));
            }
        }
    }
    let mask = Tensor::from_vec(mask, (n, dim), x.device())?.to_dtype(x.dtype())?;
    x * mask
}
