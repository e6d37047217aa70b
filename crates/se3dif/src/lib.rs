//! SE(3)-DiffusionFields (Urain, Funk, Peters, Chalvatzaki, ICRA 2023), the PoiNt-SE(3)-DiF
//! variant, on candle: a baseline for the Diffusion-EDFs benchmark (issue #22).
//!
//! # The model
//!
//! An energy `E(H, τ | O)` over end-effector poses `H = (R, t) ∈ SE(3)` given a point cloud
//! `O`, trained jointly on the object's signed distance and on denoising score matching:
//!
//! - **Encoder** ([`encoder::VnPointNet`]): VN-ResNet-PointNet, kNN graph features (`k = 20`),
//!   5 vector-neuron ResNet blocks of width 128, mean pooling, latent `z` of 44 vectors
//!   (132 numbers). SO(3)-equivariant; the rest of the model is not, hence the SO(3)
//!   augmentation in training.
//! - **Feature net** ([`feature::FeatureNet`]): DeepSDF-style, 8 × 512, latent re-injected at
//!   layer 4, Gaussian-Fourier time embedding; `ψ(x, τ, z) ∈ ℝ⁷`, channel 0 the SDF.
//! - **Energy**: 30 gripper points `q_j` mapped by `H` (`x_j = R q_j + t`), and
//!   `E = head([ψ(x_j, τ, z)]_j)`, head `210 → 512 → LayerNorm → ReLU → 1`.
//! - **Losses** ([`loss`]): `σ(τ) = sqrt((0.5^{2τ} − 1)/(2 ln 0.5))`, `τ ~ U(1e-5, 1)`; the
//!   projected denoising loss `mean |∂E/∂δ(H̃) − z/σ|/10` with `H̃ = (R exp(σ z_ω), t + σ z_ν)`;
//!   the SDF loss, L1 with both sides clipped at 0.6.
//! - **Sampling** ([`sampler`]): annealed Langevin, 70 annealed + 50 noise-free steps of 2
//!   updates, step `c = 1e-3 · σ_i²/σ_T²`.
//!
//! All lengths inside the network are metres × 8 (the reference's ×8 on ACRONYM data), so its
//! noise schedule, SDF clip and step sizes carry over unchanged; the public APIs take and
//! return metres ([`model::Frame`]).
//!
//! The place variant (our adaptation, [`Se3DifConfig::place`]) adds a second encoder of the
//! grasp cloud in the gripper frame and concatenates its latent to the scene latent.
//!
//! # Deviations from the paper and the public code
//!
//! Listed in full, with their reasons, in `docs/SE3DIF.md`. In short: metres ×8 instead of
//! ACRONYM units ×8 and our TCP frame for the query box; our own seeded draw of the 30 query
//! points; the score is the gradient with respect to a perturbation at the current pose
//! (`R exp(δ_ω)`, `t + δ_ν`) rather than with respect to global axis-angle coordinates, and the
//! Langevin update right-multiplies the rotation; noise is applied as `R exp(σ z_ω)` rather
//! than added to `log R`; the gradient's reverse pass is written by hand (candle has no
//! double backward); weight-norm gains start at `1/√3` rather than `‖v‖`; one scene per step
//! instead of two objects; a `cpu` preset.
//!
//! # In the benchmark
//!
//! `edf train --model se3dif` and `edf eval` wire it in from outside (`edf-cli`'s `se3dif`
//! module): one [`train::TrainingExample`] per demonstration step, with SDF samples from the
//! simulator's exact geometry, trained with the resumable [`Trainer::step_at`] and
//! [`checkpoint::save_training`]; at evaluation a policy calls [`Se3DifModel::encode`] on the
//! observation (optionally [`segment::select_by_label`]ed to the target object; for place
//! also the grasp cloud) and [`sampler::LangevinSampler::sample`], which returns world poses
//! (`edf_lie::Se3`, TCP frame) ranked by energy. See `docs/SE3DIF.md`.

pub mod checkpoint;
pub mod config;
pub mod encoder;
pub mod error;
pub mod feature;
pub mod loss;
pub mod model;
pub mod optim;
pub mod params;
pub mod sampler;
pub mod segment;
pub mod train;
pub mod vn;

pub use config::{LangevinConfig, Se3DifConfig, TrainConfig};
pub use error::{Result, Se3DifError};
pub use model::{Conditioning, Frame, Se3DifModel};
pub use params::ParamStore;
pub use sampler::LangevinSampler;
pub use train::{Trainer, TrainingExample};
