//! The trained policy: preprocess and encode the observation with each model of a stage, run
//! the low → high-resolution Langevin cascade, rank the final samples with the critic, and (for
//! the place) execute the first ranked sample whose grasp cloud does not collide with the
//! observed scene cloud (`edf_model::feasibility`).

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use edf_data::PointCloud;
use edf_lie::Se3;
use edf_model::feasibility::{first_feasible, observed_collisions, push_out};
use edf_model::{EdfModel, EncodedGrasp, EncodedScene, preprocess_grasp, preprocess_scene};
use edf_sampler::{RankConfig, RankedPose, Sampler, ScoreField, Trajectory, rank_by_energy};
use nalgebra::Isometry3;
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::run::{Role, Stage};

/// The encoder [`Policy::sample_with`] calls: a model's role, the model and the sampler's
/// stream to the scene and grasp encodings.
pub type EncodeFn<'f, R> =
    dyn FnMut(Role, &EdfModel, &mut R) -> Result<(EncodedScene, EncodedGrasp)> + 'f;

/// The three models of one stage.
pub struct StageModels<'a> {
    /// Low-resolution score model (first cascade stage).
    pub low: &'a EdfModel,
    /// High-resolution score model (second cascade stage).
    pub high: &'a EdfModel,
    /// Energy critic.
    pub critic: &'a EdfModel,
    /// The critic's diffusion time (its training time).
    pub critic_t: f64,
}

/// Everything needed to turn an observation into a pose.
pub struct Policy<'a> {
    /// Pick models.
    pub pick: StageModels<'a>,
    /// Place models.
    pub place: StageModels<'a>,
    /// The cascade (two stages: low, then high).
    pub sampler: Sampler,
    /// Pick samples per step.
    pub pick_samples: usize,
    /// Place samples per step.
    pub place_samples: usize,
    /// Critic ranking.
    pub rank: RankConfig,
    /// Radius (metres) of the observed point-cloud collision check of the place samples
    /// (`None`: execute the critic's first choice).
    pub place_collision_radius: Option<f64>,
    /// Push the chosen place pose out of the observed scene by translation
    /// (`edf_model::feasibility::push_out`), at most this far (metres); `None`: no push.
    pub place_push_out: Option<f64>,
}

/// Repulsion radius of the place push-out: grasp points closer than this to the observed
/// scene push (metres).
pub const PUSH_OUT_RADIUS: f64 = 3e-3;
/// Step of the place push-out (metres).
pub const PUSH_OUT_STEP: f64 = 0.5e-3;

/// What the report keeps of an arm-mode pick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmRecord {
    /// `decoupled` or `joint`.
    pub planner: String,
    /// The kept candidate the executed plan started from (position in `kept`).
    pub candidate: usize,
    /// Planning time (s): the planner, and for `joint` the critic's encoding of the observation
    /// it optimizes on.
    pub plan_s: f64,
    /// Trajectory optimizations run.
    pub optimizations: usize,
    /// The TCP's path length (m).
    pub tcp_path_m: f64,
    /// The joint-space path length (rad).
    pub joint_path_rad: f64,
    /// The smallest clearance from the observed scene (m).
    pub min_clearance_m: f64,
    /// The critic's energy at the executed grasp (`joint`: on the planner's encoding;
    /// `decoupled`: the ranking's energy of the candidate planned to).
    pub energy: f64,
    /// The joint waypoints `q_0 … q_T` (rad).
    pub waypoints: Vec<Vec<f64>>,
}

/// The samples of one stage and the chosen pose.
#[derive(Debug, Clone)]
pub struct StageSample {
    /// Final poses of every sample (world frame, metres).
    pub poses: Vec<Se3>,
    /// The kept samples by ascending critic energy.
    pub kept: Vec<RankedPose>,
    /// Per sample (as `poses`): grasp points within the collision radius of the observed
    /// scene; empty when the stage runs no collision check.
    pub collisions: Vec<usize>,
    /// Position in `kept` of the executed sample (the first one free of observed collisions,
    /// else the one with the fewest; the lowest energy without the check).
    pub chosen: usize,
    /// The chosen TCP pose (after the push-out, if any).
    pub best: Isometry3<f64>,
    /// How far the push-out moved the chosen sample (metres; `None`: no push-out).
    pub pushed: Option<f64>,
    /// The recorded denoising trajectory, if asked for.
    pub trajectory: Option<Trajectory>,
    /// Preprocessing and encoding time.
    pub encode_time: Duration,
    /// Langevin sampling time.
    pub sample_time: Duration,
    /// Critic ranking time.
    pub rank_time: Duration,
    /// The arm's plan of an arm-mode pick (`edf eval --arm`).
    pub arm: Option<ArmRecord>,
}

impl StageSample {
    /// A pose that was not sampled (the scripted oracle's): no samples, no ranking.
    pub fn scripted(pose: Isometry3<f64>) -> Self {
        Self {
            poses: Vec::new(),
            kept: Vec::new(),
            collisions: Vec::new(),
            chosen: 0,
            best: pose,
            pushed: None,
            trajectory: None,
            encode_time: Duration::ZERO,
            sample_time: Duration::ZERO,
            rank_time: Duration::ZERO,
            arm: None,
        }
    }

    /// Encoding, sampling and ranking together.
    pub fn total_time(&self) -> Duration {
        self.encode_time + self.sample_time + self.rank_time
    }
}

impl Policy<'_> {
    /// Samples poses for `stage` from the scene cloud (world frame, metres) and the grasp cloud
    /// (TCP frame, metres), as the demonstrations record them.
    ///
    /// # Errors
    /// Preprocessing (e.g. an empty cloud after the crop), a model or the sampler failing, or
    /// too few samples for the ranking; the message names the stage.
    pub fn sample(
        &self,
        stage: Stage,
        scene: &PointCloud,
        grasp: &PointCloud,
        rng: &mut impl Rng,
    ) -> Result<StageSample> {
        let what = stage.name();
        self.sample_with(stage, scene, grasp, rng, &mut |_, m, rng| {
            encode(m, scene, grasp, what, rng)
        })
    }

    /// [`Policy::sample`] with the encodings supplied by `encode` (called with each model's
    /// role and the model, in the order low, high, critic, each after the last one's
    /// encodings are no longer needed, and the sampler's stream): `edf infer` and the server
    /// draw the encodings from streams of their own and cache them.
    ///
    /// # Errors
    /// As [`Policy::sample`], and `encode`'s.
    pub fn sample_with<R: Rng>(
        &self,
        stage: Stage,
        scene: &PointCloud,
        grasp: &PointCloud,
        rng: &mut R,
        encode: &mut EncodeFn<'_, R>,
    ) -> Result<StageSample> {
        let (models, n) = match stage {
            Stage::Pick => (&self.pick, self.pick_samples),
            Stage::Place => (&self.place, self.place_samples),
        };
        let what = stage.name();
        // One model's encodings at a time beside the cascade's two: the critic encodes after
        // the score models' encodings are dropped (lower peak memory).
        let t0 = Instant::now();
        let (es_low, eg_low) = encode(Role::Low, models.low, rng)?;
        let (es_high, eg_high) = encode(Role::High, models.high, rng)?;
        let mut encode_time = t0.elapsed();
        let t1 = Instant::now();
        let mut low = models.low.score_field(es_low, eg_low);
        let mut high = models.high.score_field(es_high, eg_high);
        let out = self
            .sampler
            .sample(&mut [&mut low as &mut dyn ScoreField, &mut high], n, rng)
            .with_context(|| format!("{what}: sampling {n} poses"))?;
        let sample_time = t1.elapsed();
        drop((low, high));
        let t2 = Instant::now();
        let (es_c, eg_c) = encode(Role::Critic, models.critic, rng)?;
        encode_time += t2.elapsed();
        let t3 = Instant::now();
        let mut critic = models.critic.energy_field(es_c, eg_c, models.critic_t);
        let kept = rank_by_energy(&out.poses, &mut critic, &self.rank)
            .with_context(|| format!("{what}: ranking {n} samples with the critic"))?;
        if kept.is_empty() {
            bail!("{what}: the ranking kept no sample");
        }
        let (collisions, chosen) = match (stage, self.place_collision_radius) {
            (Stage::Place, Some(radius)) => {
                let poses: Vec<Isometry3<f64>> = out.poses.iter().map(Se3::to_isometry).collect();
                let c = observed_collisions(scene, grasp, &poses, radius).with_context(|| {
                    format!("{what}: the observed collision check of {n} samples")
                })?;
                let order: Vec<usize> = kept.iter().map(|k| k.index).collect();
                let best = first_feasible(&order, &c).expect("kept is not empty");
                let chosen = kept
                    .iter()
                    .position(|k| k.index == best)
                    .expect("chosen among the kept");
                (c, chosen)
            }
            _ => (Vec::new(), 0),
        };
        let mut best = kept[chosen].pose.to_isometry();
        let mut pushed = None;
        if let (Stage::Place, Some(max_shift)) = (stage, self.place_push_out) {
            let (moved, shift) = push_out(
                scene,
                grasp,
                &best,
                PUSH_OUT_RADIUS,
                PUSH_OUT_STEP,
                max_shift,
            )
            .with_context(|| format!("{what}: pushing the chosen sample out of the scene"))?;
            best = moved;
            pushed = Some(shift);
        }
        let rank_time = t3.elapsed();
        Ok(StageSample {
            poses: out.poses,
            kept,
            collisions,
            chosen,
            pushed,
            best,
            trajectory: out.trajectory,
            encode_time,
            sample_time,
            rank_time,
            arm: None,
        })
    }
}

/// Preprocesses both clouds for `m` and encodes them, drawing from `rng`.
///
/// # Errors
/// Preprocessing or the model failing; the message names the stage (`what`).
pub fn encode(
    m: &EdfModel,
    scene: &PointCloud,
    grasp: &PointCloud,
    what: &str,
    rng: &mut impl Rng,
) -> Result<(EncodedScene, EncodedGrasp)> {
    let p = &m.config().preprocess;
    let s = preprocess_scene(scene, p).with_context(|| format!("{what}: scene cloud"))?;
    let g = preprocess_grasp(grasp, p).with_context(|| format!("{what}: grasp cloud"))?;
    // Inference mode: detached parameters, no backprop graph kept alive by the encodings.
    let (es, eg) = edf_equivariant::nn::no_grad(|| -> Result<_> {
        let es = m
            .encode_scene(&s, rng)
            .with_context(|| format!("{what}: encoding the scene"))?;
        let eg = m
            .encode_grasp(&g, rng)
            .with_context(|| format!("{what}: encoding the grasp"))?;
        Ok((es, eg))
    })?;
    Ok((es, eg))
}
