//! # edf-sampler
//!
//! Annealed Langevin sampling on SE(3) (Diffusion-EDFs, Supp. Eq. 77) as the reference
//! implementation runs it, the low→high-resolution cascade, and energy-critic ranking.
//!
//! **What it owns.** The piecewise log-spaced schedule and its named presets
//! ([`SchedulePreset`], docs/METHOD.md §2.7), the Langevin update ([`StepCoefficients`],
//! [`first_order_update`]), the cascade of stages ([`Sampler`]), trajectory recording
//! ([`Trajectory`]), ranking by a critic ([`rank_by_energy`]), the [`ScoreField`] and
//! [`EnergyField`] traits, and closed-form fields for testing ([`closed_form`]).
//!
//! **What it is not for.** It knows nothing of networks, point clouds or tensors, and never
//! depends on candle or on the model crate: the model implements [`ScoreField`]. It does no
//! file IO.
//!
//! **Key design decision.** The field returns **physical** scores (∇ log p_t in the poses'
//! units) and reports its kernel scales `(L, A)`; the sampler owns every step-size and
//! temperature decision. So the sampler can be checked against exactly known diffused
//! densities, and the network's dimensionless output never leaks in (the model converts it
//! with [`edf_lie::Se3Kernel::to_physical`]; see [`field`] for the units contract).
//!
//! ## The update (docs/METHOD.md §2.7, `ScoreModelBase.sample`)
//!
//! Each stage runs its pieces `[t_max → t_min] × N` (log-spaced, both ends included), each with
//! its own `Δτ` and base temperature `T_base`. At every step, with the field's scales `A`
//! (dimensionless) and `L` (length) and its physical score `s = (s_ω, s_ν)`:
//!
//! ```text
//! α_ω = A² t^{k1} Δτ        α_ν = L² t^{k1} Δτ        Temp = T_base t^{k2}
//! Δω  = (α_ω/2) s_ω + √(Temp α_ω) z_ω
//! Δν  = (α_ν/2) s_ν + √(Temp α_ν) z_ν                  z ~ N(0, I₃), independent
//! q   ← normalize(q + ½ q ⊗ (0, Δω))
//! p   ← p + R(q_old) Δν                                (rotation before the update)
//! ```
//!
//! with `k1 = 0.5`, `k2 = 1.0` by default. The stationary law of a fixed-`t` step is
//! `p_t^{1/Temp}`: with `k2 = 1` the sampler sharpens the density as `t` falls, which also
//! sharpens mode weights (`k2 = 0` samples `p_t` itself). A piece with `T_base = 0` is a
//! noise-free refinement (gradient ascent). Between stages the next field continues from the
//! last poses; `t` may jump back up there (the notebooks go from 0.05 to 0.09).
//!
//! **Conventions.** Poses are [`edf_lie::Se3`] in metres (any unit works if the field's `L`
//! and scores use it too); twists and scores are body-frame and rotation first, `(ω, ν)`.
//! Randomness comes from one `&mut impl Rng`; each sample then owns a ChaCha8 stream, so
//! results do not depend on the number of threads.
//!
//! ```
//! use edf_lie::{Se3, Se3Kernel, So3};
//! use edf_sampler::closed_form::{Component, DiffusedMixture};
//! use edf_sampler::{
//!     InitialPoses, Piece, RankConfig, Sampler, SamplerConfig, ScoreField, StageSchedule,
//!     rank_by_energy,
//! };
//! use nalgebra::Vector3;
//! use rand::SeedableRng;
//!
//! // A target whose diffused score is known exactly: one pose, kernel L = 0.15 m, A = 2.5.
//! let target = Se3::new(So3::exp(&Vector3::new(0.0, 0.0, 1.0)), Vector3::new(0.1, 0.0, 0.3));
//! let kernel = Se3Kernel::new(0.15, 2.5)?;
//! let mut field = DiffusedMixture::new(kernel, vec![Component::new(1.0, target)])?;
//!
//! let mut config = SamplerConfig::new(vec![StageSchedule::new(
//!     "single",
//!     vec![
//!         Piece::new(1.0, 0.01, 60, 0.05, 1.0),
//!         Piece::refinement(0.01, 40, 0.05),
//!     ],
//! )]);
//! config.initial = InitialPoses::reference_real();
//! config.record_every = Some(10);
//! let sampler = Sampler::new(config)?;
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
//! let out = sampler.sample(&mut [&mut field as &mut dyn ScoreField], 8, &mut rng)?;
//! for g in &out.poses {
//!     assert!((g.translation() - target.translation()).norm() < 1e-3);
//!     assert!((target.rotation().inverse() * *g.rotation()).angle() < 1e-2);
//! }
//! assert_eq!(out.trajectory.unwrap().frames.len(), 11);
//!
//! let mut critic = field.energy_at(0.01)?;
//! let ranked = rank_by_energy(&out.poses, &mut critic, &RankConfig::default())?;
//! assert_eq!(ranked.len(), 3);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod closed_form;
mod config;
mod error;
pub mod field;
mod rank;
mod sampler;
pub mod times;

pub use config::{
    DEFAULT_K1, DEFAULT_K2, InitialPoses, Piece, SamplerConfig, SchedulePreset, StageSchedule,
    TranslationPrior,
};
pub use error::{ConfigError, RankError, SampleError};
pub use field::{EnergyField, FieldError, ScoreField};
pub use rank::{RankConfig, RankedPose, rank_by_energy, rank_energies};
pub use sampler::{
    Frame, SampleStats, Sampler, Samples, StepCoefficients, Trajectory, first_order_update,
};
