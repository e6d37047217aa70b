//! The loaded policy that `edf infer` and `edf serve` sample with: a run's six models, the
//! cascade and the ranking, the checks of a user's clouds against the regions the models were
//! trained on, and the scene encodings a caller may keep between requests.
//!
//! **Determinism.** Each model encodes a cloud with a ChaCha8 stream seeded by the cloud's
//! content ([`CloudId`]) and the model, not by the request: an encoding is a function of the
//! cloud and the model alone, so a cached encoding is the one a fresh request would compute,
//! and a request's poses depend only on its clouds, stage, seed and sample count. The
//! request's seed drives the Langevin cascade alone.

use std::fmt;

use anyhow::{Context, Result, bail};
use edf_data::{CheckedCloud, CloudCheckError, CloudLimits, PointCloud, RawCloud, check_cloud};
use edf_model::{EdfModel, EncodedScene, preprocess_grasp, preprocess_scene};
use edf_sampler::{RankConfig, Sampler};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::LoadedModel;
use crate::eval::policy::{Policy, StageSample};
use crate::eval::{
    EvalArgs, MAX_SAMPLES, check_sampling_limits, load_models, pick_grasp_cloud, rank_config,
    sampler_config, stage_models,
};
use crate::run::{ModelId, Role, RunDir, RunInfo, Stage};

/// The sampling settings of `edf infer` and `edf serve` (the same meaning and defaults as
/// `edf eval`'s options of the same names).
#[derive(Debug, Clone, clap::Args)]
pub struct SamplingArgs {
    /// The trained run directory (e.g. the shipped fixtures/checkpoints/mug-on-hanger-cpu).
    #[arg(long)]
    pub run: std::path::PathBuf,
    /// Sampler schedule: simulation, real-server, real-mug, real-bowl or real-bottle.
    #[arg(long, default_value = "simulation")]
    pub schedule: String,
    /// Langevin steps per schedule piece instead of the preset's (same time ranges).
    #[arg(long)]
    pub langevin_steps: Option<usize>,
    /// Noise-free refinement steps appended to the high-resolution stage.
    #[arg(long, default_value_t = crate::eval::DEFAULT_REFINE_STEPS)]
    pub refine_steps: usize,
    /// Height (metres above the table top, world z) of the pose every sample starts from.
    #[arg(long, default_value_t = crate::eval::DEFAULT_INITIAL_HEIGHT_M)]
    pub initial_height: f64,
    /// Lowest-energy samples the critic ranking drops [default: 2].
    #[arg(long)]
    pub drop_lowest: Option<usize>,
    /// Highest-energy samples the critic ranking drops [default: 3; 2 for bottles].
    #[arg(long)]
    pub drop_highest: Option<usize>,
    /// Radius (mm) of the observed collision check of the place samples (0: the critic's
    /// first choice).
    #[arg(long, default_value_t = crate::eval::DEFAULT_COLLISION_RADIUS_MM)]
    pub collision_radius_mm: f64,
    /// Push the chosen place pose out of the scene cloud by at most this far (mm; 0: none).
    #[arg(long, default_value_t = crate::eval::DEFAULT_PUSH_OUT_MM)]
    pub push_out_mm: f64,
}

impl SamplingArgs {
    /// The defaults for `run`.
    pub fn defaults(run: impl Into<std::path::PathBuf>) -> Self {
        let e = EvalArgs::defaults();
        Self {
            run: run.into(),
            schedule: e.schedule,
            langevin_steps: e.langevin_steps,
            refine_steps: e.refine_steps,
            initial_height: e.initial_height,
            drop_lowest: e.drop_lowest,
            drop_highest: e.drop_highest,
            collision_radius_mm: e.collision_radius_mm,
            push_out_mm: e.push_out_mm,
        }
    }
}

/// A 128-bit FNV-1a digest of a checked cloud's positions and colours (their `f32` bits):
/// the key of its encodings, and the `scene_id` of the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CloudId(pub u128);

impl CloudId {
    /// The digest of `cloud`.
    pub fn of(cloud: &PointCloud) -> Self {
        const OFFSET: u128 = 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d;
        const PRIME: u128 = 0x0000_0000_0100_0000_0000_0000_0000_013b;
        let mut h = OFFSET;
        let mut eat = |v: f32| {
            for b in v.to_le_bytes() {
                h ^= u128::from(b);
                h = h.wrapping_mul(PRIME);
            }
        };
        for (p, c) in cloud.points().iter().zip(cloud.colors()) {
            for v in [p.x, p.y, p.z, c[0], c[1], c[2]] {
                eat(v);
            }
        }
        Self(h)
    }

    /// The seed of the encoding streams (the digest's two halves folded).
    fn seed(self) -> u64 {
        (self.0 as u64) ^ ((self.0 >> 64) as u64)
    }

    /// Parses the 32-digit hexadecimal form ([`fmt::Display`]).
    ///
    /// # Errors
    /// Not 32 hexadecimal digits.
    pub fn parse(s: &str) -> Result<Self> {
        if s.len() != 32 {
            bail!("scene_id {s:?}: expected 32 hexadecimal digits");
        }
        u128::from_str_radix(s, 16)
            .map(Self)
            .map_err(|_| anyhow::anyhow!("scene_id {s:?}: expected 32 hexadecimal digits"))
    }
}

impl fmt::Display for CloudId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:032x}", self.0)
    }
}

/// The encoding stream of the cloud `id` for model `m`.
fn encoding_rng(id: CloudId, m: ModelId, grasp: bool) -> ChaCha8Rng {
    let s = Stage::ALL
        .iter()
        .position(|&x| x == m.stage)
        .expect("a stage") as u64;
    let r = Role::ALL.iter().position(|&x| x == m.role).expect("a role") as u64;
    let mut rng = ChaCha8Rng::seed_from_u64(id.seed());
    rng.set_stream(2 * (3 * s + r) + u64::from(grasp));
    rng
}

/// A checked scene cloud and every encoding of it made so far, by model.
#[derive(Debug, Clone)]
pub struct SceneEncodings {
    id: CloudId,
    cloud: PointCloud,
    by_model: Vec<(ModelId, EncodedScene)>,
}

impl SceneEncodings {
    /// A scene with no encoding yet.
    pub fn new(cloud: PointCloud) -> Self {
        Self {
            id: CloudId::of(&cloud),
            cloud,
            by_model: Vec::new(),
        }
    }

    /// The cloud's digest.
    pub fn id(&self) -> CloudId {
        self.id
    }

    /// The (checked, cropped) scene cloud.
    pub fn cloud(&self) -> &PointCloud {
        &self.cloud
    }

    /// How many models' encodings are kept.
    pub fn encoded_models(&self) -> usize {
        self.by_model.len()
    }
}

/// What one [`Engine::infer`] call returns.
#[derive(Debug, Clone)]
pub struct Inference {
    /// The samples, the ranking and the chosen pose, with the encode, sample and rank times.
    pub sample: StageSample,
    /// Scene encodings taken from the cache instead of computed (0 to 3).
    pub cached_encodings: usize,
}

/// A run's models loaded once, with the sampler and the ranking.
pub struct Engine {
    run: RunDir,
    info: RunInfo,
    models: Vec<(ModelId, LoadedModel)>,
    sampler: Sampler,
    rank: RankConfig,
    collision_radius: Option<f64>,
    push_out: Option<f64>,
    scene_limits: CloudLimits,
    grasp_limits: CloudLimits,
    grasp_model_crop: [Option<CloudLimits>; 2],
    pick_grasp: PointCloud,
}

/// Pick poses sampled by default (`edf eval`'s `--pick-samples`).
pub const DEFAULT_PICK_SAMPLES: usize = 20;
/// Place poses sampled by default (`edf eval`'s `--place-samples`).
pub const DEFAULT_PLACE_SAMPLES: usize = 10;

fn stage_index(stage: Stage) -> usize {
    match stage {
        Stage::Pick => 0,
        Stage::Place => 1,
    }
}

impl Engine {
    /// Loads the six models of `args.run` and checks the settings.
    ///
    /// # Errors
    /// A missing or incompatible run or checkpoint, or an invalid setting; the message names
    /// the option or the file.
    pub fn load(args: &SamplingArgs) -> Result<Self> {
        let mut e = EvalArgs::defaults();
        e.schedule.clone_from(&args.schedule);
        e.langevin_steps = args.langevin_steps;
        e.refine_steps = args.refine_steps;
        e.initial_height = args.initial_height;
        e.no_mcap = true;
        e.collision_radius_mm = args.collision_radius_mm;
        e.push_out_mm = args.push_out_mm;
        e.drop_lowest = args.drop_lowest;
        e.drop_highest = args.drop_highest;
        // Sample counts come with each request (`Engine::check_samples`); the largest one
        // here lets the shared checks judge only the ranking's drops.
        e.pick_samples = MAX_SAMPLES;
        e.place_samples = MAX_SAMPLES;
        let sampler_cfg = sampler_config(&e)?;
        check_sampling_limits(&e)?;
        let (r, push) = (args.collision_radius_mm, args.push_out_mm);
        let run = RunDir::new(&args.run);
        let info = run.read_info()?;
        let rank = rank_config(&e, info.task)?;
        let models = load_models(&run, &info)?;
        // The regions the models saw in training: the task's workspace crop of the scene
        // cameras (and any crop of the models), the grasp cameras' crop around the TCP (and,
        // for the place, the grasp encoder's crop).
        let demo = info.demo_config();
        let ws = edf_sim::observe::workspace(info.task);
        let mut scene_limits =
            CloudLimits::new(ws.min.coords.into(), ws.max.coords.into(), "world");
        let gc = demo
            .grasp
            .crop
            .unwrap_or(edf_sim::camera::CropBox::cube(0.2));
        let grasp_limits = CloudLimits::new(gc.min.coords.into(), gc.max.coords.into(), "TCP");
        let mut grasp_model_crop: [Option<CloudLimits>; 2] = [None, None];
        for (id, m) in &models {
            let cfg = m.model.config();
            if let Some(b) = &cfg.preprocess.scene_crop_m {
                scene_limits = scene_limits.intersect(b.min, b.max);
            }
            if let edf_model::QueryConfig::Grasp { crop: Some(b), .. } = &cfg.query {
                let s = cfg.preprocess.unit_per_metre;
                let l = grasp_model_crop[stage_index(id.stage)].get_or_insert(grasp_limits.clone());
                *l = l.intersect(b.min.map(|v| v / s), b.max.map(|v| v / s));
            }
        }
        let pick_grasp = pick_grasp_cloud(&info)?;
        Ok(Self {
            run,
            info,
            models,
            sampler: Sampler::new(sampler_cfg).map_err(|e| anyhow::anyhow!("sampler: {e}"))?,
            rank,
            collision_radius: (r > 0.0).then_some(r * 1e-3),
            push_out: (push > 0.0).then_some(push * 1e-3),
            scene_limits,
            grasp_limits,
            grasp_model_crop,
            pick_grasp,
        })
    }

    /// The run directory.
    pub fn run(&self) -> &RunDir {
        &self.run
    }

    /// The run's description.
    pub fn info(&self) -> &RunInfo {
        &self.info
    }

    /// The region (world frame, metres) a scene cloud is cropped to.
    pub fn scene_limits(&self) -> &CloudLimits {
        &self.scene_limits
    }

    /// The region (TCP frame, metres) a grasp cloud is cropped to (the grasp cameras' crop).
    pub fn grasp_limits(&self) -> &CloudLimits {
        &self.grasp_limits
    }

    /// The region (TCP frame, metres) the grasp encoder of `stage` keeps, if it crops (the
    /// place models drop the palm); a grasp cloud must have points in it.
    pub fn grasp_model_crop(&self, stage: Stage) -> Option<&CloudLimits> {
        self.grasp_model_crop[stage_index(stage)].as_ref()
    }

    /// The grasp cloud used when a request gives none: for the pick, the open gripper as the
    /// grasp cameras of the run's demonstrations render it (TCP frame, exactly what
    /// `edf eval` observes at the pick); for the place there is none (the held object's
    /// cloud must be given).
    pub fn default_grasp(&self, stage: Stage) -> Option<&PointCloud> {
        match stage {
            Stage::Pick => Some(&self.pick_grasp),
            Stage::Place => None,
        }
    }

    /// Checks a scene cloud ([`check_cloud`] against [`Engine::scene_limits`]) and crops it.
    ///
    /// # Errors
    /// [`CloudCheckError`] naming `source`.
    pub fn check_scene(
        &self,
        raw: &RawCloud,
        source: &str,
    ) -> Result<CheckedCloud, CloudCheckError> {
        check_cloud(raw, source, "scene cloud", &self.scene_limits)
    }

    /// Checks a grasp cloud of `stage` against [`Engine::grasp_limits`] and crops it to them
    /// (as the grasp cameras do), and checks that points are left inside the grasp encoder's
    /// crop ([`Engine::grasp_model_crop`]).
    ///
    /// # Errors
    /// [`CloudCheckError`] naming `source`.
    pub fn check_grasp(
        &self,
        stage: Stage,
        raw: &RawCloud,
        source: &str,
    ) -> Result<CheckedCloud, CloudCheckError> {
        let what = "grasp cloud";
        let checked = check_cloud(raw, source, what, &self.grasp_limits)?;
        if let Some(crop) = self.grasp_model_crop(stage) {
            let inner = RawCloud {
                points: checked
                    .cloud
                    .points()
                    .iter()
                    .map(|p| [p.x, p.y, p.z].map(f64::from))
                    .collect(),
                colors: None,
            };
            check_cloud(&inner, source, what, crop).map_err(|e| match e {
                CloudCheckError::NothingInCrop {
                    source_name,
                    what,
                    region,
                    bounds,
                    ..
                } => CloudCheckError::NothingInCrop {
                    source_name,
                    what,
                    points: raw.points.len(),
                    region,
                    bounds,
                },
                other => other,
            })?;
        }
        Ok(checked)
    }

    /// The default sample count of `stage`.
    pub fn default_samples(stage: Stage) -> usize {
        match stage {
            Stage::Pick => DEFAULT_PICK_SAMPLES,
            Stage::Place => DEFAULT_PLACE_SAMPLES,
        }
    }

    /// The critic ranking.
    pub fn rank(&self) -> &RankConfig {
        &self.rank
    }

    /// Checks a sample count against the ranking and [`MAX_SAMPLES`].
    ///
    /// # Errors
    /// Too few samples for the ranking's drops, or more than [`MAX_SAMPLES`]; `what` names
    /// the option or field.
    pub fn check_samples(&self, what: &str, n: usize) -> Result<()> {
        let least = self.rank.drop_lowest + self.rank.drop_highest + 1;
        if n < least || n > MAX_SAMPLES {
            bail!(
                "{what} {n}: expected {least} to {MAX_SAMPLES} samples (the critic ranking drops \
                 the {} lowest and {} highest)",
                self.rank.drop_lowest,
                self.rank.drop_highest
            );
        }
        Ok(())
    }

    /// Samples `samples` poses of `stage` for the scene in `scene` (its encodings are reused
    /// and extended) and `grasp` (TCP frame, metres, checked), ranks them with the critic and
    /// chooses one, as `edf eval` does; `seed` seeds the cascade.
    ///
    /// # Errors
    /// An invalid sample count, or the models or the sampler failing.
    pub fn infer(
        &self,
        stage: Stage,
        scene: &mut SceneEncodings,
        grasp: &PointCloud,
        seed: u64,
        samples: usize,
    ) -> Result<Inference> {
        self.check_samples("samples", samples)?;
        let policy = Policy {
            pick: stage_models(&self.models, Stage::Pick)?,
            place: stage_models(&self.models, Stage::Place)?,
            sampler: self.sampler.clone(),
            pick_samples: samples,
            place_samples: samples,
            rank: self.rank,
            place_collision_radius: self.collision_radius,
            place_push_out: self.push_out,
        };
        let what = stage.name();
        let grasp_id = CloudId::of(grasp);
        let scene_id = scene.id;
        let cloud = &scene.cloud;
        let by_model = &mut scene.by_model;
        let mut hits = 0usize;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sample = policy.sample_with(stage, cloud, grasp, &mut rng, &mut |role, m, _| {
            let id = ModelId { stage, role };
            let es = match by_model.iter().find(|(k, _)| *k == id) {
                Some((_, e)) => {
                    hits += 1;
                    e.clone()
                }
                None => {
                    let e = encode_scene(m, cloud, &mut encoding_rng(scene_id, id, false), what)?;
                    by_model.push((id, e.clone()));
                    e
                }
            };
            let p = &m.config().preprocess;
            let g = preprocess_grasp(grasp, p).with_context(|| format!("{what}: grasp cloud"))?;
            let eg = edf_equivariant::nn::no_grad(|| {
                m.encode_grasp(&g, &mut encoding_rng(grasp_id, id, true))
            })
            .with_context(|| format!("{what}: encoding the grasp"))?;
            Ok((es, eg))
        })?;
        Ok(Inference {
            sample,
            cached_encodings: hits,
        })
    }
}

fn encode_scene(
    m: &EdfModel,
    scene: &PointCloud,
    rng: &mut ChaCha8Rng,
    what: &str,
) -> Result<EncodedScene> {
    let s = preprocess_scene(scene, &m.config().preprocess)
        .with_context(|| format!("{what}: scene cloud"))?;
    let e = edf_equivariant::nn::no_grad(|| m.encode_scene(&s, rng))
        .with_context(|| format!("{what}: encoding the scene"))?;
    Ok(e)
}
