//! Equiformer layers on candle (f32, CPU kernels fused), docs/METHOD.md §3.1–3.4.
//!
//! Layer stack, bottom up:
//! * [`kernels`]: the fused custom ops — per-edge tensor product with gather/scatter, segment
//!   softmax, edge spherical harmonics — each with a hand-written backward pass.
//! * [`linear`], [`activation`], [`norm`], [`radial`]: equivariant linear maps, the Gate,
//!   equivariant layer norm, radial bases, sinusoidal/time embeddings and the radial MLP.
//! * [`tp`]: depthwise (`uvu`) and fully connected (`uvw`) tensor-product layers on the kernel.
//! * [`attention`]: Equiformer graph attention, the feed-forward block and the Equiformer block.
//! * [`dropout`]: training-time dropout ([`with_dropout`], the reference's `alpha_drop` and
//!   `proj_drop`), a seeded per-thread scope; the identity outside it and inside [`no_grad`].
//! * [`inference`]: [`no_grad`] evaluation (detached parameters, no backprop graph) and the
//!   forward-only CPU fast paths it switches on.
//!
//! Parameters are created through candle's `VarBuilder` under module paths that follow the
//! reference implementation (`ga.sep_act.dtp_rad.net.0.weight`, …), so safetensors checkpoints
//! are readable and stable; [`init::SeededVarMap`] initializes them deterministically from a seed.
//! Features are `(N, dim)` tensors in e3nn's mul-major layout.

pub mod activation;
pub mod attention;
pub mod dropout;
pub mod inference;
pub mod init;
pub mod kernels;
pub mod linear;
pub mod norm;
pub mod radial;
pub mod tp;

pub use activation::{Gate, smooth_leaky_relu};
pub use attention::{
    EdgeGraph, EquiformerBlock, EquiformerBlockConfig, FeedForward, GraphAttention,
    GraphAttentionConfig, UnetEquiformerBlock, edge_geometry, gate_irreps,
};
pub use dropout::{Dropout, with_dropout};
pub use inference::no_grad;
pub use init::SeededVarMap;
pub use linear::{EquivariantLinear, ScalarLinear};
pub use norm::EquivariantLayerNorm;
pub use radial::{
    GaussianRadialBasis, RadialBasisConfig, RadialMlp, ScalarLayerNorm, SinusoidalEmbedding,
    TimeEmbedding,
};
pub use tp::{DepthwiseTp, FullyConnectedTp, TpWeights, compile_plan};
