//! Sampler configuration: the piecewise log-spaced schedule, the annealing exponents, the
//! initial-pose policy and the named presets of docs/METHOD.md §2.7.

use edf_lie::{Se3, So3};
use nalgebra::Vector3;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::ConfigError;
use crate::times::{self, TimeRange};

/// Default step-size exponent `k1` (`time_exponent_alpha` of the reference).
pub const DEFAULT_K1: f64 = 0.5;
/// Default temperature exponent `k2` (`time_exponent_temp` that every reference caller passes).
pub const DEFAULT_K2: f64 = 1.0;

/// One piece of a schedule: `steps` diffusion times log-spaced from `t_max` down to `t_min`
/// (both included; `t_max == t_min` repeats exactly that time), all with step scale `dtau` (`Δτ`, the
/// reference's `timestep`) and base temperature `temperature` (`T_base`; 0 = noise-free).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Piece {
    /// First (largest) diffusion time of the piece.
    pub t_max: f64,
    /// Last (smallest) diffusion time of the piece, `0 < t_min ≤ t_max`.
    pub t_min: f64,
    /// Number of Langevin steps, at least 1.
    pub steps: usize,
    /// `Δτ > 0`.
    pub dtau: f64,
    /// `T_base ≥ 0`.
    pub temperature: f64,
}

impl Piece {
    /// A piece `[t_max → t_min] × steps` with `Δτ = dtau` and `T_base = temperature`.
    pub fn new(t_max: f64, t_min: f64, steps: usize, dtau: f64, temperature: f64) -> Self {
        Self {
            t_max,
            t_min,
            steps,
            dtau,
            temperature,
        }
    }

    /// A piece over the time range `[t_max, t_min]` (see [`crate::times`]).
    pub fn over([t_max, t_min]: TimeRange, steps: usize, dtau: f64, temperature: f64) -> Self {
        Self::new(t_max, t_min, steps, dtau, temperature)
    }

    /// A noise-free refinement piece (`T_base = 0`) at the fixed time `t`.
    pub fn refinement(t: f64, steps: usize, dtau: f64) -> Self {
        Self::new(t, t, steps, dtau, 0.0)
    }

    /// The diffusion time of step `i < steps`: `exp(ln t_max + i/(steps−1) · (ln t_min − ln
    /// t_max))` (`torch.logspace`), exactly `t_max` at `i = 0` and `t_min` at the last step.
    pub fn time(&self, i: usize) -> f64 {
        if self.steps <= 1 || i == 0 || self.t_max == self.t_min {
            self.t_max
        } else if i + 1 >= self.steps {
            self.t_min
        } else {
            let f = i as f64 / (self.steps - 1) as f64;
            (self.t_max.ln() + f * (self.t_min.ln() - self.t_max.ln())).exp()
        }
    }

    /// All diffusion times of the piece, in order.
    pub fn times(&self) -> Vec<f64> {
        (0..self.steps).map(|i| self.time(i)).collect()
    }

    fn validate(&self, at: &str) -> Result<(), ConfigError> {
        positive(format!("{at}.t_max"), self.t_max)?;
        positive(format!("{at}.t_min"), self.t_min)?;
        if self.t_min > self.t_max {
            return Err(ConfigError::InvalidValue {
                field: format!("{at}.t_min"),
                value: self.t_min,
                expected: "t_min ≤ t_max (a piece runs from t_max down to t_min)",
            });
        }
        if self.steps == 0 {
            return Err(ConfigError::InvalidCount {
                field: format!("{at}.steps"),
                value: 0,
                expected: "at least 1 step",
            });
        }
        positive(format!("{at}.dtau"), self.dtau)?;
        if !(self.temperature.is_finite() && self.temperature >= 0.0) {
            return Err(ConfigError::InvalidValue {
                field: format!("{at}.temperature"),
                value: self.temperature,
                expected: "a finite number ≥ 0",
            });
        }
        Ok(())
    }
}

/// The pieces one score field (one stage of the cascade) runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageSchedule {
    /// A name for messages and trajectories (for example `"low_res"`).
    pub name: String,
    /// The pieces, in order; within a stage `t` never goes back up.
    pub pieces: Vec<Piece>,
}

impl StageSchedule {
    /// A named stage.
    pub fn new(name: impl Into<String>, pieces: Vec<Piece>) -> Self {
        Self {
            name: name.into(),
            pieces,
        }
    }

    /// Total number of steps.
    pub fn steps(&self) -> usize {
        self.pieces.iter().map(|p| p.steps).sum()
    }

    /// Every diffusion time of the stage, in order.
    pub fn times(&self) -> Vec<f64> {
        self.pieces.iter().flat_map(|p| p.times()).collect()
    }

    fn validate(&self, at: &str) -> Result<(), ConfigError> {
        if self.pieces.is_empty() {
            return Err(ConfigError::Empty {
                field: format!("{at}.pieces"),
                what: "piece",
            });
        }
        for (i, piece) in self.pieces.iter().enumerate() {
            let here = format!("{at}.pieces[{i}]");
            piece.validate(&here)?;
            if i > 0 {
                let prev = self.pieces[i - 1].t_min;
                if piece.t_max > prev {
                    return Err(ConfigError::TimeGoesUp {
                        field: format!("{here}.t_max"),
                        t_max: piece.t_max,
                        previous_t_min: prev,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Translation part of a broad prior draw, about a centre.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TranslationPrior {
    /// `p = centre + diag(std) z`, `z ~ N(0, I)`.
    Gaussian {
        /// Per-axis standard deviation (length unit of the poses), each `≥ 0`.
        std: [f64; 3],
    },
    /// `p` uniform in the box `centre ± half_extents`.
    Box {
        /// Per-axis half extent (length unit of the poses), each `≥ 0`.
        half_extents: [f64; 3],
    },
}

/// How the samples are initialized.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum InitialPoses {
    /// Every sample starts at one pose `(qw, qx, qy, qz, x, y, z)`, as the reference does
    /// (identity and `(0, 0, 0.3)` m on the real robot, `(0, 0, 0.8)` m in simulation); the
    /// noise of the first steps spreads them.
    Fixed {
        /// The pose 7-vector.
        pose: [f64; 7],
    },
    /// A broad prior: Haar-uniform rotation and a translation about `centre`.
    Prior {
        /// Centre of the translation prior.
        centre: [f64; 3],
        /// The translation distribution.
        translation: TranslationPrior,
    },
}

impl InitialPoses {
    /// The reference's real-robot seed: identity rotation at `(0, 0, 0.3)` m.
    pub fn reference_real() -> Self {
        Self::Fixed {
            pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3],
        }
    }

    /// The reference's simulation seed: identity rotation at `(0, 0, 0.8)` m.
    pub fn reference_sim() -> Self {
        Self::Fixed {
            pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.8],
        }
    }

    /// Draws one initial pose (no randomness is consumed for [`InitialPoses::Fixed`]).
    ///
    /// # Panics
    /// If the policy does not validate (a [`SamplerConfig`] validates it first).
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> Se3 {
        match self {
            Self::Fixed { pose } => Se3::try_from_vec7(pose).expect("validated initial pose"),
            Self::Prior {
                centre,
                translation,
            } => {
                let rotation = So3::sample_uniform(rng);
                let c = Vector3::from(*centre);
                let offset = match translation {
                    TranslationPrior::Gaussian { std } => Vector3::new(
                        std[0] * rng.sample::<f64, _>(StandardNormal),
                        std[1] * rng.sample::<f64, _>(StandardNormal),
                        std[2] * rng.sample::<f64, _>(StandardNormal),
                    ),
                    TranslationPrior::Box { half_extents } => Vector3::new(
                        half_extents[0] * (2.0 * rng.random::<f64>() - 1.0),
                        half_extents[1] * (2.0 * rng.random::<f64>() - 1.0),
                        half_extents[2] * (2.0 * rng.random::<f64>() - 1.0),
                    ),
                };
                Se3::new(rotation, c + offset)
            }
        }
    }

    fn validate(&self, at: &str) -> Result<(), ConfigError> {
        match self {
            Self::Fixed { pose } => {
                Se3::try_from_vec7(pose)
                    .map(|_| ())
                    .map_err(|source| ConfigError::InvalidPose {
                        field: format!("{at}.pose"),
                        source,
                    })
            }
            Self::Prior {
                centre,
                translation,
            } => {
                for (i, c) in centre.iter().enumerate() {
                    if !c.is_finite() {
                        return Err(ConfigError::InvalidValue {
                            field: format!("{at}.centre[{i}]"),
                            value: *c,
                            expected: "a finite number",
                        });
                    }
                }
                let (name, values) = match translation {
                    TranslationPrior::Gaussian { std } => ("std", std),
                    TranslationPrior::Box { half_extents } => ("half_extents", half_extents),
                };
                for (i, v) in values.iter().enumerate() {
                    if !(v.is_finite() && *v >= 0.0) {
                        return Err(ConfigError::InvalidValue {
                            field: format!("{at}.translation.{name}[{i}]"),
                            value: *v,
                            expected: "a finite number ≥ 0",
                        });
                    }
                }
                Ok(())
            }
        }
    }
}

/// The schedules the reference actually runs (docs/METHOD.md §2.7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SchedulePreset {
    /// `configs/panda_{mug,bowl,bottle}/server.yaml` (pick and place identical), 900 steps.
    RealServer,
    /// `notebooks/evaluate_real_mug.ipynb`, 650 steps.
    RealMugNotebook,
    /// `notebooks/evaluate_real_bowl.ipynb`, 750 steps.
    RealBowlNotebook,
    /// `notebooks/evaluate_real_bottle.ipynb`, 500 steps.
    RealBottleNotebook,
    /// `configs/sapien*/server.yaml` and `evaluate_sapien_sim.ipynb` (the models' training
    /// intervals), 1000 steps, no noise-free piece.
    Simulation,
}

impl SchedulePreset {
    /// All presets.
    pub const ALL: [SchedulePreset; 5] = [
        Self::RealServer,
        Self::RealMugNotebook,
        Self::RealBowlNotebook,
        Self::RealBottleNotebook,
        Self::Simulation,
    ];

    /// The low-resolution and high-resolution stages of the preset.
    pub fn stages(&self) -> Vec<StageSchedule> {
        let p = Piece::new;
        let (low, high) = match self {
            Self::RealServer => (
                vec![p(1.0, 0.15, 200, 0.04, 1.0), p(0.15, 0.09, 200, 0.04, 1.0)],
                vec![
                    p(0.09, 0.03, 200, 0.02, 1.0),
                    p(0.03, 0.012, 200, 0.02, 1.0),
                    Piece::refinement(0.012, 100, 0.01),
                ],
            ),
            Self::RealMugNotebook => real_notebook(150, 150, 100, 100, 150),
            Self::RealBowlNotebook => real_notebook(200, 200, 100, 100, 150),
            Self::RealBottleNotebook => real_notebook(100, 100, 100, 100, 100),
            Self::Simulation => {
                let over = |r: &TimeRange| Piece::over(*r, 250, 0.02, 1.0);
                (
                    times::SIM_LOW_RES.iter().map(over).collect(),
                    times::HIGH_RES.iter().map(over).collect(),
                )
            }
        };
        vec![
            StageSchedule::new("low_res", low),
            StageSchedule::new("high_res", high),
        ]
    }

    /// The initial-pose policy the reference uses with this preset.
    pub fn initial_poses(&self) -> InitialPoses {
        match self {
            Self::Simulation => InitialPoses::reference_sim(),
            _ => InitialPoses::reference_real(),
        }
    }
}

/// The evaluation notebooks' schedule: low-res `[1→0.15]`, `[0.15→0.05]` at Δτ 0.04; high-res
/// `[0.09→0.03]`, `[0.03→0.012]` at Δτ 0.02 and a noise-free `[0.012]` piece at Δτ 0.02. The
/// jump from 0.05 back up to 0.09 between the stages is the reference's (docs/METHOD.md §11.13).
fn real_notebook(a: usize, b: usize, c: usize, d: usize, e: usize) -> (Vec<Piece>, Vec<Piece>) {
    (
        vec![
            Piece::new(1.0, 0.15, a, 0.04, 1.0),
            Piece::new(0.15, 0.05, b, 0.04, 1.0),
        ],
        vec![
            Piece::new(0.09, 0.03, c, 0.02, 1.0),
            Piece::new(0.03, 0.012, d, 0.02, 1.0),
            Piece::refinement(0.012, e, 0.02),
        ],
    )
}

/// The full sampler configuration: one [`StageSchedule`] per score field of the cascade, the
/// annealing exponents, the initial-pose policy and optional trajectory recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SamplerConfig {
    /// The stages, run in order, each with its own score field.
    pub stages: Vec<StageSchedule>,
    /// Step-size exponent: `α = Δτ · scale² · t^{k1}`.
    pub k1: f64,
    /// Temperature exponent: `Temp = T_base · t^{k2}`.
    pub k2: f64,
    /// How samples start (ignored by [`crate::Sampler::sample_from`]).
    pub initial: InitialPoses,
    /// Record the poses every this many steps (`None`: no trajectory).
    pub record_every: Option<usize>,
}

impl SamplerConfig {
    /// A configuration with the given stages, default exponents, the reference's real-robot
    /// seed pose and no recording.
    pub fn new(stages: Vec<StageSchedule>) -> Self {
        Self {
            stages,
            k1: DEFAULT_K1,
            k2: DEFAULT_K2,
            initial: InitialPoses::reference_real(),
            record_every: None,
        }
    }

    /// A named preset of docs/METHOD.md §2.7 with its reference seed pose.
    pub fn preset(preset: SchedulePreset) -> Self {
        Self {
            initial: preset.initial_poses(),
            ..Self::new(preset.stages())
        }
    }

    /// Total number of Langevin steps over all stages.
    pub fn total_steps(&self) -> usize {
        self.stages.iter().map(StageSchedule::steps).sum()
    }

    /// Checks every field; errors name the offending one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.stages.is_empty() {
            return Err(ConfigError::Empty {
                field: "stages".into(),
                what: "stage",
            });
        }
        for (i, stage) in self.stages.iter().enumerate() {
            stage.validate(&format!("stages[{i}]"))?;
        }
        finite("k1".into(), self.k1)?;
        finite("k2".into(), self.k2)?;
        self.initial.validate("initial")?;
        if self.record_every == Some(0) {
            return Err(ConfigError::InvalidCount {
                field: "record_every".into(),
                value: 0,
                expected: "at least 1 (or none)",
            });
        }
        Ok(())
    }
}

fn positive(field: String, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::InvalidValue {
            field,
            value,
            expected: "a finite number > 0",
        })
    }
}

fn finite(field: String, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::InvalidValue {
            field,
            value,
            expected: "a finite number",
        })
    }
}
