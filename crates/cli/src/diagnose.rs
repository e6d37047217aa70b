//! `edf diagnose`: measurements that say why a trained policy misses, before anyone tunes it.
//!
//! * `recall` — each score model is started *at* a demonstrated pose and runs noise-free
//!   Langevin steps at its smallest training time. A model that has learned its data leaves the
//!   pose where it is; the drift (TCP millimetres and degrees, and for a place the largest
//!   displacement of the held object's points) measures how far its mode sits from the
//!   demonstration. On the run's own demonstrations that is under-fitting (4 mm or more means
//!   under-fit); on demonstrations of scenes it never saw, generalization. Beside it, the
//!   denoising score-matching loss for `t ∈ [t_min, 2·t_min)`, where the last Langevin steps
//!   run.
//! * `selection` — for the place stage of an evaluation report, the static penetration gate of
//!   every final sample (the gripper and the held object at the measured in-hand pose, placed
//!   rigidly; `Evaluator::static_place_penetration`): is there a passing sample among them, and
//!   which would the critic, a random choice and the medoid of the largest mode have executed?
//!
//! Both print a table and write it as JSON with `--out`. docs/BENCHMARK.md ("Learned policy")
//! has the numbers of the shipped checkpoint.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use edf_data::{Dataset, pose};
use edf_model::feasibility::{first_feasible, observed_collisions, push_out};
use edf_model::train::evaluate_loss;
use edf_model::{EdfModel, TrainingExample, preprocess_grasp, preprocess_scene};
use edf_sampler::{InitialPoses, Piece, Sampler, SamplerConfig, ScoreField, StageSchedule};
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::observe::{Grasp, Observer};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split};
use nalgebra::{Isometry3, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{LoadedModel, load_model};
use crate::eval::report::Report;
use crate::run::{ModelId, Role, RunDir, Stage};
use crate::train::generate_episodes;

/// Arguments of `edf diagnose`.
#[derive(Debug, Clone, clap::Args)]
pub struct DiagnoseArgs {
    /// What to measure.
    #[command(subcommand)]
    pub what: Diagnosis,
}

/// The diagnoses.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Diagnosis {
    /// Drift of each score model started at demonstrated poses (training and held-out).
    Recall(RecallArgs),
    /// Static penetration of every final place sample of an evaluation report.
    Selection(SelectionArgs),
}

/// Arguments of `edf diagnose recall`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecallArgs {
    /// The training run (its dataset and models).
    #[arg(long)]
    pub run: PathBuf,
    /// Demonstrations of scenes the run never saw: demo-split episodes from the run's
    /// demonstration count on, generated as the run's were.
    #[arg(long, default_value_t = 10)]
    pub held_out: u64,
    /// Noise-free Langevin steps at each model's smallest training time.
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Step scale Δτ of those steps (the simulation schedule's).
    #[arg(long, default_value_t = 0.02)]
    pub dtau: f64,
    /// Only these score models (comma-separated, e.g. `place-high`) [default: the four].
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Write the rows as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of the encoders' FPS starts and the loss draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Arguments of `edf diagnose selection`.
#[derive(Debug, Clone, clap::Args)]
pub struct SelectionArgs {
    /// An evaluation directory (its `report.json`).
    #[arg(long)]
    pub eval: PathBuf,
    /// Write the rows as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Seed of the random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Radii (mm, comma-separated) of the observed point-cloud collision check
    /// (`edf_model::feasibility`) to compare with the static gate.
    #[arg(long, value_delimiter = ',', default_values_t = [1.5, 3.0, 5.0])]
    pub radius_mm: Vec<f64>,
    /// Also push the first radius' choice out of the observed scene, at most this far (mm;
    /// `edf eval --push-out-mm`), and gate it; 0: no push-out.
    #[arg(long, default_value_t = 0.0)]
    pub push_out_mm: f64,
}

/// One model on one demonstration, started at its demonstrated pose.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RecallRow {
    /// The model (`pick-low`, …).
    pub model: String,
    /// `train` or `held-out`.
    pub set: String,
    /// The demonstration episode (demo split).
    pub episode: u64,
    /// Translation of the TCP after the steps (mm).
    pub tcp_mm: f64,
    /// Rotation of the TCP after the steps (degrees).
    pub tcp_deg: f64,
    /// Largest displacement of a held-object point of the grasp cloud (mm; a pick holds
    /// nothing: the TCP's).
    pub contact_mm: f64,
    /// Denoising score-matching loss for `t ∈ [t_min, 2·t_min)`.
    pub small_t_loss: f64,
}

/// Runs `edf diagnose`.
///
/// # Errors
/// As the diagnosis run.
pub fn run(args: &DiagnoseArgs) -> Result<()> {
    let out = match &args.what {
        Diagnosis::Recall(a) => &a.out,
        Diagnosis::Selection(a) => &a.out,
    };
    if let Some(out) = out {
        crate::run::refuse_protected("--out", out)?;
    }
    match &args.what {
        Diagnosis::Recall(a) => {
            let rows = recall(a)?;
            print_recall(&rows);
            if let Some(out) = &a.out {
                edf_data::atomic::write_file(out, &serde_json::to_vec_pretty(&rows)?)?;
            }
        }
        Diagnosis::Selection(a) => {
            let rows = selection(a)?;
            print_selection(&rows);
            if let Some(out) = &a.out {
                edf_data::atomic::write_file(out, &serde_json::to_vec_pretty(&rows)?)?;
            }
        }
    }
    Ok(())
}

/// Preprocesses and encodes a demonstration step's scene and grasp clouds for `m`, without
/// gradients (what a sampler consumes).
///
/// # Errors
/// A cloud the model's preprocessing rejects, or a failing encoder.
pub fn encode(
    m: &EdfModel,
    step: &edf_data::DemoStep,
    rng: &mut ChaCha8Rng,
) -> Result<(edf_model::EncodedScene, edf_model::EncodedGrasp)> {
    let p = &m.config().preprocess;
    let s = preprocess_scene(step.scene_cloud(), p)?;
    let g = preprocess_grasp(step.grasp_cloud(), p)?;
    edf_equivariant::nn::no_grad(|| -> Result<_> {
        Ok((m.encode_scene(&s, rng)?, m.encode_grasp(&g, rng)?))
    })
}

/// The held-object points of a grasp cloud (label 1), in the TCP frame (m).
fn held_points(step: &edf_data::DemoStep) -> Vec<Point3<f64>> {
    let c = step.grasp_cloud();
    let Some(labels) = c.labels() else {
        return Vec::new();
    };
    c.points()
        .iter()
        .enumerate()
        .filter(|(i, _)| labels.get(*i) == Some(edf_sim::observe::GRIPPER_LABEL as u32 + 1))
        .map(|(_, p)| p.cast::<f64>())
        .collect()
}

/// The smallest diffusion time a model was trained at.
fn smallest_time(cfg: &edf_model::TrainConfig) -> f64 {
    cfg.time_intervals
        .iter()
        .map(|iv| iv[1])
        .fold(f64::INFINITY, f64::min)
}

/// Drift of `model` started at the demonstrated pose of `step`.
fn drift(
    model: &LoadedModel,
    step: &edf_data::DemoStep,
    args: &RecallArgs,
    rng: &mut ChaCha8Rng,
) -> Result<(f64, f64, f64)> {
    let t_min = smallest_time(&model.manifest.train);
    let target = step.target_poses()[0];
    let mut cfg = SamplerConfig::new(vec![StageSchedule::new(
        "recall",
        vec![Piece::refinement(t_min, args.steps, args.dtau)],
    )]);
    cfg.initial = InitialPoses::Fixed {
        pose: pose::to_vec7(&target),
    };
    cfg.record_every = None;
    let sampler = Sampler::new(cfg).map_err(|e| anyhow::anyhow!("sampler: {e}"))?;
    let (es, eg) = encode(&model.model, step, rng)?;
    let mut field = model.model.score_field(es, eg);
    let out = sampler.sample(&mut [&mut field as &mut dyn ScoreField], 1, rng)?;
    let end: Isometry3<f64> = out.poses[0].to_isometry();
    let tcp_mm = (end.translation.vector - target.translation.vector).norm() * 1e3;
    let tcp_deg = target.rotation.angle_to(&end.rotation).to_degrees();
    let held = held_points(step);
    let contact_mm = if held.is_empty() {
        tcp_mm
    } else {
        held.iter()
            .map(|p| (end * p - target * p).norm() * 1e3)
            .fold(0.0, f64::max)
    };
    Ok((tcp_mm, tcp_deg, contact_mm))
}

/// The small-time loss of `model` on `step`, averaged over 4 draws.
fn small_t_loss(model: &LoadedModel, name: &str, step: &edf_data::DemoStep) -> Result<f64> {
    let mut cfg = model.manifest.train.clone();
    let t_min = smallest_time(&cfg);
    cfg.time_intervals = vec![[2.0 * t_min, t_min]];
    let ex = TrainingExample::from_step(name, step, model.model.config())?;
    let mut sum = 0.0;
    const DRAWS: u64 = 4;
    for k in 0..DRAWS {
        // Score models only: their loss needs no gradient, so the fused kernels skip what a
        // backward pass would keep.
        sum += edf_equivariant::nn::no_grad(|| evaluate_loss(&model.model, &cfg, &ex, k))?.loss;
    }
    Ok(sum / DRAWS as f64)
}

/// `edf diagnose recall`: every score model on the run's demonstrations and `held_out` new
/// ones.
///
/// # Errors
/// A run without models or dataset, a demonstration that cannot be generated, or a failing
/// model.
pub fn recall(args: &RecallArgs) -> Result<Vec<RecallRow>> {
    let wanted = crate::train::parse_models("--only", &args.only)?;
    // Without --only, the critics in the list are skipped by the loop over the score roles.
    if !args.only.is_empty()
        && let Some(critic) = wanted.iter().find(|id| id.role == Role::Critic)
    {
        bail!("--only {critic}: recall measures score models (a critic has no sampler of its own)");
    }
    let run = RunDir::new(&args.run);
    let info = run.read_info()?;
    if info.model == crate::run::ModelKind::Se3dif {
        bail!(
            "--run {}: an SE(3)-DiF run (`edf train --model se3dif`); recall measures the \
             Diffusion-EDFs score models of a run and has no SE(3)-DiF counterpart",
            args.run.display()
        );
    }
    let limit = edf_sim::spec::EVAL_SEED_OFFSET;
    let Some(held_end) = info
        .demos
        .checked_add(args.held_out)
        .filter(|&end| end <= limit)
    else {
        bail!(
            "--held-out {}: the run has {} demonstrations and demonstration indices end below \
             {limit}, so at most {}",
            args.held_out,
            info.demos,
            limit.saturating_sub(info.demos)
        );
    };
    // A shipped checkpoint has no dataset: its demonstrations are generated again, as
    // `edf train` generated them (the same seeds; identical while the oracle is unchanged).
    let train = if run.dataset_path().exists() {
        edf_data::read_dataset(&run.dataset_path())
            .with_context(|| format!("reading {}", run.dataset_path().display()))?
    } else {
        eprintln!(
            "{} is missing: generating the run's {} demonstrations again",
            run.dataset_path().display(),
            info.demos
        );
        crate::train::generate_dataset(&info, true)?
    };
    let held: Dataset = generate_episodes(&info, info.demos..held_end, true)
        .context("generating the held-out demonstrations")?;
    let mut rows = Vec::new();
    for stage in Stage::ALL {
        let kind = stage;
        for role in [Role::Low, Role::High] {
            let id = ModelId { stage, role };
            if !wanted.contains(&id) {
                continue;
            }
            let model = load_model(&run.model_dir(id), None)
                .with_context(|| format!("loading the {id} model"))?;
            for (set, ds) in [("train", &train), ("held-out", &held)] {
                for d in &ds.demos {
                    let step = d.step(kind);
                    let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ d.meta.episode);
                    let (tcp_mm, tcp_deg, contact_mm) = drift(&model, step, args, &mut rng)?;
                    let name = format!("{set}/{}/{}", d.meta.episode, id.name());
                    rows.push(RecallRow {
                        model: id.name(),
                        set: set.into(),
                        episode: d.meta.episode,
                        tcp_mm,
                        tcp_deg,
                        contact_mm,
                        small_t_loss: small_t_loss(&model, &name, step)?,
                    });
                }
            }
        }
    }
    Ok(rows)
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn print_recall(rows: &[RecallRow]) {
    println!(
        "| model | set | n | TCP drift mm (median / max) | TCP drift ° (median / max) | contact drift mm (median / max) | loss t<2·t_min |"
    );
    println!("|---|---|---:|---|---|---|---:|");
    let mut keys: Vec<(String, String)> = rows
        .iter()
        .map(|r| (r.model.clone(), r.set.clone()))
        .collect();
    keys.dedup();
    for (model, set) in keys {
        let sel: Vec<&RecallRow> = rows
            .iter()
            .filter(|r| r.model == model && r.set == set)
            .collect();
        let col = |f: fn(&RecallRow) -> f64| {
            let v: Vec<f64> = sel.iter().map(|r| f(r)).collect();
            let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            format!("{:.1} / {:.1}", median(v), max)
        };
        println!(
            "| {model} | {set} | {} | {} | {} | {} | {:.3} |",
            sel.len(),
            col(|r| r.tcp_mm),
            col(|r| r.tcp_deg),
            col(|r| r.contact_mm),
            median(sel.iter().map(|r| r.small_t_loss).collect())
        );
    }
}

/// One evaluated place step: the static gate of its final samples and of four choices.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SelectionRow {
    /// Scenario.
    pub scenario: String,
    /// Episode index (eval split).
    pub episode: u64,
    /// Whether the executed place passed the physics test.
    pub place_success: bool,
    /// Static penetration of every final sample (mm), in sample order.
    pub sample_mm: Vec<f64>,
    /// Samples at or under the gate.
    pub passing: usize,
    /// Static penetration of the critic's choice (the executed pose) (mm).
    pub critic_mm: f64,
    /// Of a uniformly random sample (mm).
    pub random_mm: f64,
    /// Of the medoid of the largest mode (mm): the sample with most others within 1 cm and
    /// 15°, ties broken by the smallest summed distance to them.
    pub medoid_mm: f64,
    /// The radii of the observed collision check (mm), as `--radius-mm`.
    pub radius_mm: Vec<f64>,
    /// Per radius, per sample: grasp points of the re-rendered place observation within the
    /// radius of the scene cloud at the sample's pose.
    pub collisions: Vec<Vec<usize>>,
    /// Per radius: static penetration (mm) of the first collision-free kept sample in critic
    /// order (else the kept sample with the fewest collisions).
    pub feasible_kept_mm: Vec<f64>,
    /// Per radius: the same over every sample (the kept ones in critic order, then the dropped
    /// ones in sample order).
    pub feasible_all_mm: Vec<f64>,
    /// With `--push-out-mm`: static penetration (mm) of the first radius' choice after the
    /// push-out.
    pub pushed_mm: Option<f64>,
    /// With `--push-out-mm`: how far the push-out moved it (mm).
    pub push_shift_mm: Option<f64>,
}

/// Distance used to group samples into modes: metres plus radians scaled by 1 cm / 15°.
fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
        + a.rotation.angle_to(&b.rotation) * (0.01 / 15f64.to_radians())
}

/// The index of the medoid of the largest group of poses within 1 cm (+15° scaled).
fn medoid_of_largest_mode(poses: &[Isometry3<f64>]) -> usize {
    let near = |i: usize| -> (usize, f64) {
        let d: Vec<f64> = poses.iter().map(|p| pose_distance(&poses[i], p)).collect();
        let close: Vec<f64> = d.into_iter().filter(|x| *x <= 0.01).collect();
        (close.len(), close.iter().sum())
    };
    (0..poses.len())
        .map(|i| (i, near(i)))
        .max_by(|a, b| a.1.0.cmp(&b.1.0).then(b.1.1.total_cmp(&a.1.1)))
        .map_or(0, |(i, _)| i)
}

/// `edf diagnose selection`: the place steps of an evaluation report (first step of each
/// episode; a later bowls step's scene depends on the physics of the earlier ones).
///
/// # Errors
/// A missing or unreadable report, or an evaluator failure.
pub fn selection(args: &SelectionArgs) -> Result<Vec<SelectionRow>> {
    let path = args.eval.join("report.json");
    let text = std::fs::read(&path)
        .with_context(|| format!("reading {} (run edf eval)", path.display()))?;
    let report: Report = serde_json::from_slice(&text)
        .with_context(|| format!("{}: not an evaluation report", path.display()))?;
    let task = report.settings.task.parse().map_err(|e| {
        anyhow::anyhow!(
            "{}: settings.task {:?}: {e}",
            path.display(),
            report.settings.task
        )
    })?;
    let ev = Evaluator::new(task, EvalParams::default());
    let gate = EvalParams::default().max_penetration;
    for r in &args.radius_mm {
        if !(r.is_finite() && *r > 0.0) {
            bail!("--radius-mm {r}: each radius must be a positive number of millimetres");
        }
    }
    let push = args.push_out_mm;
    if !(push.is_finite() && (0.0..=crate::eval::MAX_PUSH_OUT_MM).contains(&push)) {
        bail!(
            "--push-out-mm {push}: expected 0 (none) to {} millimetres",
            crate::eval::MAX_PUSH_OUT_MM
        );
    }
    // The place observation as `edf eval` renders it (noise-free cameras: reproducible).
    let mut demo = edf_sim::demo::DemoConfig::default();
    [demo.scene.width, demo.scene.height] = report.settings.camera;
    [demo.grasp.width, demo.grasp.height] = report.settings.camera;
    let observer = Observer::new(task, &demo.scene, &demo.grasp);
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut rows = Vec::new();
    for (sc, episodes) in report.scenarios.iter().zip(&report.episodes) {
        let scenario: Scenario = sc
            .scenario
            .parse()
            .map_err(|e| anyhow::anyhow!("{}: scenario {:?}: {e}", path.display(), sc.scenario))?;
        for ep in episodes {
            let Some(step) = ep.steps.first() else {
                continue;
            };
            let (Some(place), Some(in_hand), Some(opening)) =
                (&step.place, step.in_hand, step.grasp_opening)
            else {
                continue;
            };
            if place.samples.is_empty() {
                continue;
            }
            let id = EpisodeId::try_new(task, scenario, Split::Eval, ep.result.index)?;
            let spec = EpisodeSpec::generate(id)?;
            let scene = Scene::build(&spec);
            let decode = |what: &str, v: [f64; 7]| {
                pose::try_from_vec7(v).with_context(|| {
                    format!("{}: episode {}: {what}", path.display(), ep.result.index)
                })
            };
            let poses = place
                .samples
                .iter()
                .enumerate()
                .map(|(i, v)| decode(&format!("place.samples[{i}]"), *v))
                .collect::<Result<Vec<Isometry3<f64>>>>()?;
            let in_hand = decode("in_hand", in_hand)?;
            let mut all = poses.clone();
            all.push(decode("place.chosen", place.chosen)?);
            let mm: Vec<f64> = ev
                .static_place_penetration(&scene, spec.steps[0].object, &in_hand, opening, &all)?
                .into_iter()
                .map(|d| d * 1e3)
                .collect();
            let critic_mm = mm[poses.len()];
            let sample_mm = mm[..poses.len()].to_vec();
            // The place observation `edf eval` showed the policy.
            let obs = observer.observe(
                ev.gripper(),
                &spec,
                &scene,
                0,
                Some(Grasp {
                    tcp_obj: in_hand,
                    finger_opening: None,
                }),
            );
            let place_scene = obs
                .scene_cloud()
                .with_context(|| format!("episode {}: rendering the scene", ep.result.index))?;
            let grasp = obs
                .grasp_cloud()
                .with_context(|| format!("episode {}: rendering the grasp", ep.result.index))?;
            let kept: Vec<usize> = place.kept.iter().map(|k| k.0).collect();
            let mut all_order = kept.clone();
            all_order.extend((0..poses.len()).filter(|i| !kept.contains(i)));
            let mut collisions = Vec::new();
            let (mut feasible_kept_mm, mut feasible_all_mm) = (Vec::new(), Vec::new());
            for r in &args.radius_mm {
                let c = observed_collisions(place_scene, grasp, &poses, r * 1e-3)?;
                let pick =
                    |order: &[usize]| first_feasible(order, &c).map_or(f64::NAN, |i| sample_mm[i]);
                feasible_kept_mm.push(pick(&kept));
                feasible_all_mm.push(pick(&all_order));
                collisions.push(c);
            }
            // The evaluation's choice (the check at its first radius), pushed out.
            let pushed = if args.push_out_mm > 0.0 {
                let c = &collisions[0];
                let ch = first_feasible(&kept, c).expect("kept samples");
                let (moved, shift) = push_out(
                    place_scene,
                    grasp,
                    &poses[ch],
                    crate::eval::policy::PUSH_OUT_RADIUS,
                    crate::eval::policy::PUSH_OUT_STEP,
                    args.push_out_mm * 1e-3,
                )?;
                let mm = ev.static_place_penetration(
                    &scene,
                    spec.steps[0].object,
                    &in_hand,
                    opening,
                    &[moved],
                )?[0];
                Some((mm * 1e3, shift * 1e3))
            } else {
                None
            };
            rows.push(SelectionRow {
                scenario: sc.scenario.clone(),
                episode: ep.result.index,
                place_success: step.outcome.place_success == Some(true),
                passing: sample_mm.iter().filter(|d| **d <= gate * 1e3).count(),
                critic_mm,
                random_mm: sample_mm[rng.random_range(0..sample_mm.len())],
                medoid_mm: sample_mm[medoid_of_largest_mode(&poses)],
                sample_mm,
                radius_mm: args.radius_mm.clone(),
                collisions,
                feasible_kept_mm,
                feasible_all_mm,
                pushed_mm: pushed.map(|p| p.0),
                push_shift_mm: pushed.map(|p| p.1),
            });
        }
    }
    if rows.is_empty() {
        bail!(
            "{}: no episode with a sampled place (run edf eval on a trained run)",
            path.display()
        );
    }
    Ok(rows)
}

fn print_selection(rows: &[SelectionRow]) {
    let gate = EvalParams::default().max_penetration * 1e3;
    let failed: Vec<&SelectionRow> = rows.iter().filter(|r| !r.place_success).collect();
    let pass = |f: fn(&SelectionRow) -> f64, set: &[&SelectionRow]| {
        set.iter().filter(|r| f(r) <= gate).count()
    };
    println!(
        "{} place steps, {} failed; static gate {gate:.0} mm",
        rows.len(),
        failed.len()
    );
    println!("| set | n | some sample passes | critic passes | random passes | medoid passes |");
    println!("|---|---:|---:|---:|---:|---:|");
    let all: Vec<&SelectionRow> = rows.iter().collect();
    for (name, set) in [("all", &all), ("failed", &failed)] {
        println!(
            "| {name} | {} | {} | {} | {} | {} |",
            set.len(),
            set.iter().filter(|r| r.passing > 0).count(),
            pass(|r| r.critic_mm, set),
            pass(|r| r.random_mm, set),
            pass(|r| r.medoid_mm, set),
        );
    }
    if let Some(first) = rows.first() {
        println!();
        println!("observed collision check (first collision-free sample, else fewest collisions):");
        println!(
            "| radius mm | set | kept in critic order passes | all samples passes | colliding samples | of them passing |"
        );
        println!("|---:|---|---:|---:|---:|---:|");
        for (k, r) in first.radius_mm.iter().enumerate() {
            for (name, set) in [("all", &all), ("failed", &failed)] {
                let colliding: Vec<(usize, f64)> = set
                    .iter()
                    .flat_map(|row| {
                        row.collisions[k]
                            .iter()
                            .zip(&row.sample_mm)
                            .map(|(c, mm)| (*c, *mm))
                    })
                    .filter(|(c, _)| *c > 0)
                    .collect();
                println!(
                    "| {r} | {name} | {} | {} | {} | {} |",
                    set.iter()
                        .filter(|row| row.feasible_kept_mm[k] <= gate)
                        .count(),
                    set.iter()
                        .filter(|row| row.feasible_all_mm[k] <= gate)
                        .count(),
                    colliding.len(),
                    colliding.iter().filter(|(_, mm)| *mm <= gate).count(),
                );
            }
        }
    }
    if rows.iter().all(|r| r.pushed_mm.is_some()) {
        for (name, set) in [("all", &all), ("failed", &failed)] {
            println!(
                "pushed out ({name}): {} of {} pass, median shift {:.1} mm",
                set.iter()
                    .filter(|r| r.pushed_mm.unwrap_or(f64::NAN) <= gate)
                    .count(),
                set.len(),
                median(set.iter().filter_map(|r| r.push_shift_mm).collect())
            );
        }
    }
    println!(
        "median static penetration of all samples: {:.1} mm",
        median(
            rows.iter()
                .flat_map(|r| r.sample_mm.iter().copied())
                .collect()
        )
    );
}
