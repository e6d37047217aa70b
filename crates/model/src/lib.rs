//! # edf-model
//!
//! The bi-equivariant EDF score model of Diffusion-EDFs (Ryu et al., CVPR 2024) on candle, and
//! its denoising score-matching training (docs/METHOD.md §2.4–2.6, §2.8, §3, §5).
//!
//! **What it owns.** Preprocessing of scene and grasp clouds ([`preprocess`]), the multiscale
//! equivariant scene encoder ([`encoder`]), the multiscale tensor field `φ_t(x | O_s)`
//! ([`field`]), the grasp side (static pick queries or an encoded grasp cloud), the score head
//! and the batched score API ([`EdfModel`]), the energy critic on the same encoders
//! ([`EdfModel::energies`], [`EdfModel::energy_scores`]), the sampler adapters
//! ([`ModelScoreField`], [`ModelEnergyField`]), and DSM training with checkpoints ([`train`]).
//!
//! **Model classes.** Every preset is the reference's `MultiscaleScoreModel`: the field reads the
//! encoder's scales. [`ModelConfig::with_scene_keypoints`] gives its `PointAttentiveScoreModel`
//! (the reference's simulation low-resolution models): the field reads weighted FPS keypoints
//! of the scene. The one-scale `ForwardOnly` encoder of its simulation high-resolution models
//! is an [`EncoderConfig`] with one scale and `up_path: false`.
//!
//! **What it is not for.** Sampling (that is `edf-sampler`, which never sees candle), Lie-group
//! maths and the diffusion kernel (`edf-lie`), the irreps layers (`edf-equivariant`), datasets
//! on disk (`edf-data`) and pipelines (the CLI).
//!
//! **Key design decision.** The network outputs the *dimensionless* score
//! `ŝ = (A√t s_ω, L√t s_ν)`; only [`ModelScoreField`] converts it to physical units (with
//! [`edf_lie::Se3Kernel::to_physical`], and metres ↔ internal units), so training targets and
//! network outputs never mix units. The orbital lever defaults to `A·q/L`, which makes the
//! *physical* score exactly right-equivariant for any `A` (docs/METHOD.md §11 item 2); the
//! reference's `q/L` is [`OrbitalLever::Reference`].
//!
//! **Inference.** [`ModelScoreField`] and [`ModelEnergyField`] evaluate inside
//! [`edf_equivariant::nn::no_grad`] (detached parameters, no backprop graph, forward-only fast
//! paths; the same values as [`EdfModel::scores`] to f32 round-off). Callers that only sample can
//! also encode inside it (`no_grad(|| model.encode_scene(..))`) so the encoded scene holds no
//! graph of the encoder.
//!
//! **Conventions.** Poses `g = (R, p)` are [`edf_lie::Se3`]; scores are body-frame, rotation
//! first `(ω, ν)`. Inside the model, lengths are in the internal unit
//! (`PreprocessConfig::unit_per_metre`, 100 = cm as the reference); at the sampler boundary they
//! are metres. Features are e3nn mul-major irreps in f32.
//!
//! ```
//! use candle_core::{DType, Device};
//! use edf_equivariant::nn::SeededVarMap;
//! use edf_model::{Cloud, EdfModel, ModelConfig, Preset, Resolution, Task};
//! use edf_lie::Se3;
//! use rand::SeedableRng;
//!
//! let cfg = ModelConfig::preset(Preset::Cpu, Task::Pick, Resolution::Low);
//! let vars = SeededVarMap::new(0);
//! let model = EdfModel::new(&cfg, vars.var_builder(DType::F32, &Device::Cpu))?;
//! let scene = Cloud::try_new("scene cloud", vec![[0.0, 0.0, 0.0]; 1], vec![[0.5; 3]; 1])?;
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
//! let enc = model.encode_scene(&scene, &mut rng)?;
//! let grasp = model.encode_grasp(&scene, &mut rng)?;
//! let s = model.score_twists(&enc, &grasp, &[Se3::identity()], 0.5)?; // dimensionless (ω, ν)
//! assert!(s[0].to_rot_first().iter().all(|v| v.is_finite()));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod config;
pub mod encoder;
mod error;
pub mod feasibility;
pub mod field;
mod model;
pub mod preprocess;
pub mod train;

pub use config::{
    AdamConfig, BoxBounds, EncoderConfig, FieldConfig, HeadConfig, LrSchedule, ModelConfig,
    ModelKind, OrbitalLever, PreprocessConfig, Preset, QueryConfig, REFERENCE_HAND_TO_TCP_CM,
    Resolution, SceneKeypointConfig, Task, TimeEmbeddingConfig, TimeSampling, TrainConfig,
};
pub use error::{ModelError, TrainError};
pub use model::{EdfModel, EncodedGrasp, EncodedScene, ModelEnergyField, ModelScoreField};
pub use preprocess::{Cloud, RawCloud, preprocess_grasp, preprocess_scene};
pub use train::{StepLoss, StepTiming, TrainEvent, Trainer, TrainingExample};
