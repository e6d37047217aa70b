//! `diffusion_edfs.load` and `Policy.sample`: a run's six models loaded into the inference
//! engine of `edf infer` and `edf serve` (`edf_cli::infer::engine::Engine`), sampling one stage
//! from numpy clouds with the same checks, crops and random streams, so a seed gives the same
//! poses from Python, `edf infer --seed` and `edf serve`.

use std::path::PathBuf;

use edf_cli::eval::EvalArgs;
use edf_cli::infer::engine::{Engine, SamplingArgs, SceneEncodings};
use edf_cli::run::{RunDir, RunInfo, Stage};
use edf_data::{PointCloud, RawCloud};
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task as SimTask};
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::arrays::{cloud, cloud_arrays, poses_array};
use crate::errors::{Kind, from_anyhow, input};

/// A loaded run: the inference engine of `edf infer` and `edf serve` over its six models, and
/// the sampling settings.
#[pyclass(module = "diffusion_edfs._native", frozen)]
pub struct Policy {
    root: PathBuf,
    info: RunInfo,
    engine: Engine,
    args: EvalArgs,
}

fn stage_of(stage: &str) -> PyResult<Stage> {
    match stage {
        "pick" => Ok(Stage::Pick),
        "place" => Ok(Stage::Place),
        other => Err(input(format!(
            "stage: expected \"pick\" or \"place\", got {other:?}"
        ))),
    }
}

/// `c` as the raw input `edf infer` reads from a file (positions in `f64`, colours kept).
fn raw(c: &PointCloud) -> RawCloud {
    RawCloud {
        points: c
            .points()
            .iter()
            .map(|p| [p.x, p.y, p.z].map(f64::from))
            .collect(),
        colors: Some(c.colors().to_vec()),
    }
}

/// Loads the run or exported checkpoint directory `run` with the sampling settings of
/// `edf eval` (the keyword arguments are its options, same defaults) into the engine of
/// `edf infer` / `edf serve` (`edf_cli::infer::engine::Engine`).
#[pyfunction]
#[pyo3(signature = (
    run, *, schedule = "simulation".to_owned(), langevin_steps = None, refine_steps = 0,
    initial_height = 0.3, pick_samples = 20, place_samples = 10, drop_lowest = None,
    drop_highest = None, collision_radius_mm = 1.5, push_out_mm = 15.0
))]
pub fn load(
    py: Python<'_>,
    run: PathBuf,
    schedule: String,
    langevin_steps: Option<usize>,
    refine_steps: usize,
    initial_height: f64,
    pick_samples: usize,
    place_samples: usize,
    drop_lowest: Option<usize>,
    drop_highest: Option<usize>,
    collision_radius_mm: f64,
    push_out_mm: f64,
) -> PyResult<Policy> {
    let args = EvalArgs {
        run: Some(run.clone()),
        schedule,
        langevin_steps,
        refine_steps,
        initial_height,
        pick_samples,
        place_samples,
        drop_lowest,
        drop_highest,
        collision_radius_mm,
        push_out_mm,
        // No trajectory is recorded.
        no_mcap: true,
        ..EvalArgs::defaults()
    };
    // The settings first (no file read for a bad one).
    edf_cli::eval::sampler_config(&args).map_err(|e| from_anyhow(Kind::Input, &e))?;
    edf_cli::eval::check_sampling_limits(&args).map_err(|e| from_anyhow(Kind::Input, &e))?;
    let sampling = SamplingArgs {
        run: run.clone(),
        schedule: args.schedule.clone(),
        langevin_steps,
        refine_steps,
        initial_height,
        drop_lowest,
        drop_highest,
        collision_radius_mm,
        push_out_mm,
    };
    py.detach(|| -> Result<Policy, (Kind, anyhow::Error)> {
        let info = RunDir::new(&run).read_info().map_err(|e| (Kind::Io, e))?;
        // The sample counts against the ranking, with `edf eval`'s message.
        edf_cli::eval::rank_config(&args, info.task).map_err(|e| (Kind::Input, e))?;
        let engine = Engine::load(&sampling).map_err(|e| (Kind::Io, e))?;
        Ok(Policy {
            root: run.clone(),
            info,
            engine,
            args,
        })
    })
    .map_err(|(k, e)| from_anyhow(k, &e))
}

#[pymethods]
impl Policy {
    /// Samples poses of `stage` ("pick" or "place") from the scene cloud (world frame,
    /// metres) and the grasp cloud (TCP frame, metres; for the pick it defaults to the open
    /// gripper's, what `edf eval` observes), as `edf infer` and `edf serve` do: the clouds
    /// checked and cropped by `Engine::check_scene` / `Engine::check_grasp`, then
    /// `Engine::infer` with `seed`. Returns a dict of numpy arrays and timings.
    #[pyo3(signature = (stage, scene, scene_colors = None, grasp = None, grasp_colors = None, seed = 0))]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        stage: &str,
        scene: &Bound<'py, PyAny>,
        scene_colors: Option<&Bound<'py, PyAny>>,
        grasp: Option<&Bound<'py, PyAny>>,
        grasp_colors: Option<&Bound<'py, PyAny>>,
        seed: u64,
    ) -> PyResult<Bound<'py, PyDict>> {
        let stage = stage_of(stage)?;
        let scene = cloud("scene", scene, "scene_colors", scene_colors)?;
        let scene = self
            .engine
            .check_scene(&raw(&scene), "scene")
            .map_err(|e| input(e.to_string()))?
            .cloud;
        let grasp = match grasp.filter(|g| !g.is_none()) {
            Some(g) => {
                let g = cloud("grasp", g, "grasp_colors", grasp_colors)?;
                self.engine
                    .check_grasp(stage, &raw(&g), "grasp")
                    .map_err(|e| input(e.to_string()))?
                    .cloud
            }
            None => match self.engine.default_grasp(stage) {
                Some(g) => {
                    if grasp_colors.is_some_and(|c| !c.is_none()) {
                        return Err(input(
                            "grasp_colors: given without grasp (the default pick grasp cloud \
                             has its own colours)",
                        ));
                    }
                    g.clone()
                }
                None => {
                    return Err(input(
                        "grasp: the place stage needs the grasp cloud (TCP frame, metres) of \
                         the gripper holding the object",
                    ));
                }
            },
        };
        let samples = match stage {
            Stage::Pick => self.args.pick_samples,
            Stage::Place => self.args.place_samples,
        };
        let out = py
            .detach(|| {
                // On a pool worker, as every pipeline (`edf_cli::pool`).
                edf_cli::pool::install(|| {
                    let mut encodings = SceneEncodings::new(scene);
                    self.engine
                        .infer(stage, &mut encodings, &grasp, seed, samples)
                        .map(|inf| inf.sample)
                })
            })
            .map_err(|e| from_anyhow(Kind::Sampling, &e))?;
        let d = PyDict::new(py);
        let poses: Vec<_> = out.poses.iter().map(edf_lie::Se3::to_isometry).collect();
        d.set_item("poses", poses_array(py, &poses)?)?;
        let kept: Vec<i64> = out.kept.iter().map(|k| k.index as i64).collect();
        let energies: Vec<f64> = out.kept.iter().map(|k| k.energy).collect();
        d.set_item("kept", PyArray1::from_vec(py, kept))?;
        d.set_item("energies", PyArray1::from_vec(py, energies))?;
        d.set_item("chosen", out.kept[out.chosen].index)?;
        d.set_item(
            "pose",
            PyArray1::from_slice(py, &edf_data::pose::to_vec7(&out.best)),
        )?;
        d.set_item("pushed_m", out.pushed)?;
        if out.collisions.is_empty() {
            d.set_item("collisions", py.None())?;
        } else {
            let c: Vec<i64> = out.collisions.iter().map(|&c| c as i64).collect();
            d.set_item("collisions", PyArray1::from_vec(py, c))?;
        }
        let t = PyDict::new(py);
        t.set_item("encode_s", out.encode_time.as_secs_f64())?;
        t.set_item("sample_s", out.sample_time.as_secs_f64())?;
        t.set_item("rank_s", out.rank_time.as_secs_f64())?;
        t.set_item("total_s", out.total_time().as_secs_f64())?;
        d.set_item("timings", t)?;
        Ok(d)
    }

    /// The pick stage's default grasp cloud: `(points, colors)`, `(N, 3)` float32 each (TCP
    /// frame, metres).
    fn pick_grasp_cloud<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let g = self
            .engine
            .default_grasp(Stage::Pick)
            .expect("the pick has a default grasp cloud");
        let (p, c, _) = cloud_arrays(py, g)?;
        Ok((p, c).into_pyobject(py)?.into_any())
    }

    /// The run directory.
    #[getter]
    fn run(&self) -> PathBuf {
        self.root.clone()
    }

    /// The run's benchmark task (`mug-on-hanger`, …).
    #[getter]
    fn task(&self) -> &'static str {
        self.info.task.name()
    }

    /// The run's model preset (`cpu` or `reference`).
    #[getter]
    fn preset(&self) -> &'static str {
        self.info.preset.name()
    }

    /// The run's description (`run.json`) as a dict.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let json = edf_cli_json(&self.info)?;
        py.import("json")?.call_method1("loads", (json,))
    }

    /// The sampling settings: the `edf eval` options this policy samples with.
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let a = &self.args;
        let d = PyDict::new(py);
        d.set_item("schedule", &a.schedule)?;
        d.set_item("langevin_steps", a.langevin_steps)?;
        d.set_item("refine_steps", a.refine_steps)?;
        d.set_item("initial_height", a.initial_height)?;
        d.set_item("pick_samples", a.pick_samples)?;
        d.set_item("place_samples", a.place_samples)?;
        let rank = edf_cli::eval::rank_config(a, self.info.task)
            .map_err(|e| from_anyhow(Kind::Input, &e))?;
        d.set_item("drop_lowest", rank.drop_lowest)?;
        d.set_item("drop_highest", rank.drop_highest)?;
        d.set_item("collision_radius_mm", a.collision_radius_mm)?;
        d.set_item("push_out_mm", a.push_out_mm)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "Policy(run={:?}, task={:?}, preset={:?})",
            self.root.display().to_string(),
            self.info.task.name(),
            self.info.preset.name()
        )
    }
}

fn edf_cli_json(info: &RunInfo) -> PyResult<String> {
    serde_json::to_string(info).map_err(|e| input(format!("run.json: {e}")))
}

/// The scene cloud `edf eval` observes at the pick of an evaluation episode (world frame,
/// metres): `(points, colors)`, `(N, 3)` float32 each.
#[pyfunction]
#[pyo3(signature = (task = "mug-on-hanger", scenario = "default", episode = 0, camera = (320, 240)))]
pub fn observe_scene<'py>(
    py: Python<'py>,
    task: &str,
    scenario: &str,
    episode: u64,
    camera: (usize, usize),
) -> PyResult<Bound<'py, PyAny>> {
    let task: SimTask = task
        .parse()
        .map_err(|e: edf_sim::spec::SpecError| input(format!("task: {e}")))?;
    let scenario: Scenario = scenario
        .parse()
        .map_err(|e: edf_sim::spec::SpecError| input(format!("scenario: {e}")))?;
    edf_cli::run::check_camera([camera.0, camera.1])
        .map_err(|e| input(format!("camera: {e:#}")))?;
    let cloud = py
        .detach(|| -> anyhow::Result<PointCloud> {
            let id = EpisodeId::try_new(task, scenario, Split::Eval, episode)?;
            let spec = EpisodeSpec::generate(id)?;
            let mut cfg = edf_sim::demo::DemoConfig::default();
            [cfg.scene.width, cfg.scene.height] = [camera.0, camera.1];
            [cfg.grasp.width, cfg.grasp.height] = [camera.0, camera.1];
            let observer = edf_sim::observe::Observer::new(task, &cfg.scene, &cfg.grasp);
            let scene = edf_sim::scene::Scene::build(&spec);
            let gripper = edf_sim::gripper::Gripper::franka();
            let obs = observer.observe(&gripper, &spec, &scene, 0, None);
            Ok(obs.scene_cloud()?.clone())
        })
        .map_err(|e| from_anyhow(Kind::Input, &e))?;
    let (p, c, _) = cloud_arrays(py, &cloud)?;
    Ok((p, c).into_pyobject(py)?.into_any())
}
