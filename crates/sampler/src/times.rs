//! The diffusion-time ranges of the reference's models (docs/METHOD.md §2.8–2.9), defined once:
//! the models are trained on them (`edf-model`'s `TrainConfig::time_intervals`) and the
//! simulation schedule ([`SchedulePreset::Simulation`](crate::SchedulePreset::Simulation)) runs
//! exactly over them.

/// A diffusion-time range `[t_max, t_min]` with `t_max ≥ t_min > 0`: largest time first, as a
/// schedule piece runs and as the training configs write it.
pub type TimeRange = [f64; 2];

/// The real-robot low-resolution models: `[1, 0.15]` and `[0.15, 0.01]`.
pub const REAL_LOW_RES: [TimeRange; 2] = [[1.0, 0.15], [0.15, 0.01]];

/// The simulation low-resolution models: `[1, 0.15]` and `[0.15, 0.05]`.
pub const SIM_LOW_RES: [TimeRange; 2] = [[1.0, 0.15], [0.15, 0.05]];

/// The high-resolution models, real robot and simulation: `[0.1, 0.03]` and `[0.03, 0.003]`.
pub const HIGH_RES: [TimeRange; 2] = [[0.1, 0.03], [0.03, 0.003]];

/// The (mug) energy critic's one fixed time, `[0.03, 0.03]`.
pub const CRITIC: TimeRange = [0.03, 0.03];
