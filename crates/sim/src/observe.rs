//! What a policy observes, rendered the same way for demonstrations and evaluation: the scene
//! workspace crop of a task, the grasp cloud (the gripper, and the held object, in the TCP
//! frame) and the finger opening of a held object.
//!
//! Part of the world layer (docs/ARCHITECTURE.md): it reads scenes, objects, the gripper and
//! the cameras, and knows nothing of physics or of the scripted oracle.

use crate::camera::{CameraError, CameraRig, CropBox, RayScene, RenderConfig};
use crate::geometry::{Part, RenderPart};
use crate::gripper::Gripper;
use crate::scene::{Scene, SceneObject};
use crate::spec::{EpisodeSpec, Task, TaskStep};
use edf_data::PointCloud;
use nalgebra::{Isometry3, Vector3};
use std::cell::OnceCell;

/// The scene workspace crop of a task (z up to 0.6 m; 0.8 m for the shelf, whose top board
/// can stand higher).
pub fn workspace(task: Task) -> CropBox {
    match task {
        Task::BottlesOnShelf => CropBox::workspace(0.8),
        _ => CropBox::workspace(0.6),
    }
}

/// The grasp cameras' default rendering: [`RenderConfig::default`] cropped to a 0.2 m cube
/// around the TCP.
pub fn grasp_render_config() -> RenderConfig {
    RenderConfig {
        crop: Some(CropBox::cube(0.2)),
        ..RenderConfig::default()
    }
}

/// Label of gripper points in grasp clouds; held-object points carry label 1.
pub const GRIPPER_LABEL: usize = 0;

/// The grasp cloud (TCP frame): the gripper at `opening`, plus the held object at `tcp_obj`.
///
/// # Errors
/// [`CameraError`] if a shape cannot be built.
pub fn grasp_cloud(
    gripper: &Gripper,
    opening: f64,
    held: Option<(&SceneObject, &Isometry3<f64>)>,
    cfg: &RenderConfig,
) -> Result<PointCloud, CameraError> {
    let mut parts: Vec<(usize, RenderPart)> = gripper
        .render_parts(opening)
        .into_iter()
        .map(|r| (GRIPPER_LABEL, r))
        .collect();
    if let Some((o, tcp_obj)) = held {
        for r in &o.geometry.render {
            let mut r = r.clone();
            r.part.pose = tcp_obj * r.part.pose;
            parts.push((1, r));
        }
    }
    let rs = RayScene::new(&parts)?;
    let rig = CameraRig::grasp(cfg.width, cfg.height);
    crate::camera::fuse(&rig.render(&rs, cfg), cfg.crop.as_ref())
}

/// The finger opening when closed on the held object at `tcp_obj` (object pose in the TCP
/// frame): rays from both finger pads at full opening toward each other, over a 7 × 7 grid of
/// the pad area,
/// give how far each finger travels before it touches the object; the fingers stop there.
/// Falls back to the fully closed opening when the object is not between the pads.
///
/// The evaluator measures the finger joints after the pick ([`Grasp::finger_opening`]), but
/// the place observation is rendered at this opening, recomputed from the geometry,
/// identically for demonstrations and evaluation ([`place_observation`]). For a centred grasp
/// it reproduces the planned contact width. The measured joints read 4.3–6.7 mm less on a mug
/// rim (the evaluator's fingers sink into the 5 mm wall), and policies trained and evaluated on
/// grasp clouds rendered at them placed fewer unseen mugs (docs/BENCHMARK.md, "Diagnosis of
/// the place stage"), so the observation shows the fingers where a camera would see them.
///
/// # Errors
/// [`CameraError`] if the object's shapes cannot be built.
pub fn closed_opening(
    gripper: &Gripper,
    object: &SceneObject,
    tcp_obj: &Isometry3<f64>,
) -> Result<f64, CameraError> {
    // The collision shapes: what the evaluator's fingers close on.
    let parts: Vec<_> = object
        .geometry
        .collision
        .iter()
        .map(|p| {
            let part = Part {
                shape: p.shape.clone(),
                pose: tcp_obj * p.pose,
            };
            (
                1,
                RenderPart {
                    part,
                    color: [0.5; 3],
                },
            )
        })
        .collect();
    let rs = RayScene::new(&parts)?;
    let max = gripper.max_opening();
    let min = gripper.left.limits.0 + gripper.right.limits.0;
    let [l, r] = gripper.pad_centers(max);
    let gap = (r - l).norm();
    if gap <= 0.0 {
        return Ok(min);
    }
    let dir = (r - l) / gap;
    // The pad area: the finger's extent across (x) and along (z) the TCP frame, whose axes the
    // finger frames share.
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    for (a, b) in gripper.left.collision.iter().filter_map(|p| p.bounds()) {
        lo = lo.inf(&a.coords);
        hi = hi.sup(&b.coords);
    }
    if !(lo.x < hi.x && lo.z < hi.z) {
        lo = Vector3::zeros();
        hi = Vector3::zeros();
    }
    let (mut dl, mut dr) = (gap, gap);
    const N: usize = 7;
    for i in 0..N {
        for j in 0..N {
            let s = |k: usize| 0.05 + 0.9 * k as f64 / (N - 1) as f64;
            let dx = lo.x + (hi.x - lo.x) * s(i) - 0.5 * (lo.x + hi.x);
            let dz = lo.z + (hi.z - lo.z) * s(j) - 0.5 * (lo.z + hi.z);
            let off = Vector3::new(dx, 0.0, dz);
            if let Some(h) = rs.cast(&(l + off), &dir, gap) {
                dl = dl.min(h.t);
            }
            if let Some(h) = rs.cast(&(r + off), &-dir, gap) {
                dr = dr.min(h.t);
            }
        }
    }
    if dl + dr >= gap {
        return Ok(min);
    }
    Ok((max - dl - dr).clamp(min, max))
}

/// The place stage's grasp observation, built the same way for demonstrations and for
/// evaluation: the object held at `tcp_obj` (object pose in the TCP frame, as the evaluator
/// measured it after the pick), the fingers closed on it ([`closed_opening`]), rendered by the
/// grasp cameras. Returns the cloud and the opening.
///
/// # Errors
/// [`CameraError`] if a shape cannot be built.
pub fn place_observation(
    gripper: &Gripper,
    object: &SceneObject,
    tcp_obj: &Isometry3<f64>,
    cfg: &RenderConfig,
) -> Result<(PointCloud, f64), CameraError> {
    let opening = closed_opening(gripper, object, tcp_obj)?;
    let cloud = grasp_cloud(gripper, opening, Some((object, tcp_obj)), cfg)?;
    Ok((cloud, opening))
}

/// The held object as the evaluator measured it after the pick (the end of the shake).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    /// The object's pose in the TCP frame.
    pub tcp_obj: Isometry3<f64>,
    /// The finger opening read from the two finger joints when the grasp was executed in
    /// physics (m; `None` for a planned grasp). Informational: the place grasp cloud is
    /// rendered at [`closed_opening`] (see [`Observation::grasp_opening`]).
    pub finger_opening: Option<f64>,
}

/// How observations are rendered: the ceiling cameras over the task's workspace and the grasp
/// cameras around the TCP, as the demonstrations record them.
#[derive(Debug, Clone)]
pub struct Observer {
    rig: CameraRig,
    scene: RenderConfig,
    grasp: RenderConfig,
}

impl Observer {
    /// Scene renders with `scene` (its crop replaced by the task's [`workspace`]) and grasp
    /// renders with `grasp`.
    pub fn new(task: Task, scene: &RenderConfig, grasp: &RenderConfig) -> Self {
        Self {
            rig: CameraRig::ceiling(scene.width, scene.height),
            scene: RenderConfig {
                crop: Some(workspace(task)),
                ..scene.clone()
            },
            grasp: grasp.clone(),
        }
    }

    /// The demonstrations' default rendering ([`RenderConfig::default`] for the scene,
    /// [`grasp_render_config`] for the grasp).
    pub fn demonstrations(task: Task) -> Self {
        Self::new(task, &RenderConfig::default(), &grasp_render_config())
    }

    /// The place stage's scene cloud of step `step` (the scene without the step's object),
    /// as [`Observation::scene_cloud`] renders it.
    ///
    /// # Errors
    /// [`CameraError`] if a shape cannot be built.
    pub fn place_scene_cloud(
        &self,
        spec: &EpisodeSpec,
        scene: &Scene,
        step: usize,
    ) -> Result<PointCloud, CameraError> {
        let cfg = Self::salted(&self.scene, spec, step, 2);
        self.rig
            .scene_cloud(scene, &cfg, &[spec.steps[step].object])
    }

    /// The scene rendering (workspace crop included).
    pub fn scene_config(&self) -> &RenderConfig {
        &self.scene
    }

    /// The grasp rendering.
    pub fn grasp_config(&self) -> &RenderConfig {
        &self.grasp
    }

    /// The observation of step `step` of `spec` in `scene` (the spec's scene with the earlier
    /// steps' objects moved): the pick's when `grasp` is `None`, else the place's with the
    /// object held as `grasp` says. Nothing is rendered until asked for.
    pub fn observe<'a>(
        &'a self,
        gripper: &'a Gripper,
        spec: &'a EpisodeSpec,
        scene: &'a Scene,
        step: usize,
        grasp: Option<Grasp>,
    ) -> Observation<'a> {
        Observation {
            observer: self,
            gripper,
            spec,
            scene,
            step,
            grasp,
            scene_cloud: OnceCell::new(),
            grasp_cloud: OnceCell::new(),
            opening: OnceCell::new(),
        }
    }

    /// `cfg` with its depth-noise seed salted by the episode and the render (`j`: 0 pick
    /// scene, 1 pick grasp, 2 place scene, 3 place grasp of step `step`), so every render of an
    /// episode draws its own noise streams (when noise is on; without it the configuration is
    /// unchanged).
    fn salted(cfg: &RenderConfig, spec: &EpisodeSpec, step: usize, j: u64) -> RenderConfig {
        RenderConfig {
            noise_seed: cfg.noise_seed.map(|n| {
                n ^ spec.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    ^ (4 * step as u64 + j).wrapping_mul(0xD1B5_4A32_D192_ED03)
            }),
            ..cfg.clone()
        }
    }
}

/// What a policy is given at one stage of one step. The clouds are rendered on first use
/// and kept.
///
/// A learned policy reads only [`Observation::scene_cloud`] and [`Observation::grasp_cloud`]
/// (and, if it wants, the step's identity); [`Observation::scene`] and [`Observation::grasp`]
/// are the ground truth, for scripted (privileged) policies such as the oracle.
#[derive(Debug)]
pub struct Observation<'a> {
    observer: &'a Observer,
    gripper: &'a Gripper,
    spec: &'a EpisodeSpec,
    scene: &'a Scene,
    step: usize,
    grasp: Option<Grasp>,
    scene_cloud: OnceCell<PointCloud>,
    grasp_cloud: OnceCell<PointCloud>,
    opening: OnceCell<f64>,
}

impl<'a> Observation<'a> {
    /// The episode.
    pub fn spec(&self) -> &'a EpisodeSpec {
        self.spec
    }

    /// The step index.
    pub fn step(&self) -> usize {
        self.step
    }

    /// The step's object and target.
    pub fn task_step(&self) -> TaskStep {
        self.spec.steps[self.step]
    }

    /// The scene at the start of the step (ground truth: privileged).
    pub fn scene(&self) -> &'a Scene {
        self.scene
    }

    /// The gripper.
    pub fn gripper(&self) -> &'a Gripper {
        self.gripper
    }

    /// The measured grasp (place stage only; ground truth: privileged).
    pub fn grasp(&self) -> Option<&Grasp> {
        self.grasp.as_ref()
    }

    /// The scene cloud (world frame): the whole scene for the pick, the scene without the held
    /// object for the place.
    ///
    /// # Errors
    /// [`CameraError`] if a shape cannot be built.
    pub fn scene_cloud(&self) -> Result<&PointCloud, CameraError> {
        if let Some(c) = self.scene_cloud.get() {
            return Ok(c);
        }
        let c = match self.grasp {
            None => {
                let cfg = Observer::salted(&self.observer.scene, self.spec, self.step, 0);
                self.observer.rig.scene_cloud(self.scene, &cfg, &[])?
            }
            Some(_) => self
                .observer
                .place_scene_cloud(self.spec, self.scene, self.step)?,
        };
        Ok(self.scene_cloud.get_or_init(|| c))
    }

    /// The finger opening the grasp cloud is rendered with (m): fully open for the pick,
    /// closed on the held object for the place ([`closed_opening`]).
    ///
    /// # Errors
    /// [`CameraError`] if the object's shapes cannot be built.
    pub fn grasp_opening(&self) -> Result<f64, CameraError> {
        if let Some(o) = self.opening.get() {
            return Ok(*o);
        }
        let o = match &self.grasp {
            None => self.gripper.max_opening(),
            Some(g) => closed_opening(
                self.gripper,
                &self.scene.objects[self.task_step().object],
                &g.tcp_obj,
            )?,
        };
        Ok(*self.opening.get_or_init(|| o))
    }

    /// The opening [`Observation::grasp_opening`] computed, if anything asked for it yet.
    pub fn rendered_opening(&self) -> Option<f64> {
        self.opening.get().copied()
    }

    /// The grasp cloud (TCP frame): the open gripper for the pick; for the place, the gripper
    /// at [`Observation::grasp_opening`] with the object held where the evaluator measured it.
    ///
    /// # Errors
    /// [`CameraError`] if a shape cannot be built.
    pub fn grasp_cloud(&self) -> Result<&PointCloud, CameraError> {
        if let Some(c) = self.grasp_cloud.get() {
            return Ok(c);
        }
        let opening = self.grasp_opening()?;
        let (held, j) = match &self.grasp {
            None => (None, 1),
            Some(g) => (
                Some((&self.scene.objects[self.task_step().object], &g.tcp_obj)),
                3,
            ),
        };
        let cfg = Observer::salted(&self.observer.grasp, self.spec, self.step, j);
        let c = grasp_cloud(self.gripper, opening, held, &cfg)?;
        Ok(self.grasp_cloud.get_or_init(|| c))
    }

    /// Renders whatever was not rendered yet and hands the clouds over.
    ///
    /// # Errors
    /// [`CameraError`] if a shape cannot be built.
    pub fn into_clouds(self) -> Result<ObservedClouds, CameraError> {
        self.scene_cloud()?;
        self.grasp_cloud()?;
        let opening = self.grasp_opening()?;
        Ok(ObservedClouds {
            scene: self.scene_cloud.into_inner().expect("rendered above"),
            grasp: self.grasp_cloud.into_inner().expect("rendered above"),
            opening,
        })
    }
}

/// The clouds of one observation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservedClouds {
    /// The scene cloud (world frame).
    pub scene: PointCloud,
    /// The grasp cloud (TCP frame).
    pub grasp: PointCloud,
    /// The finger opening of the grasp cloud (m).
    pub opening: f64,
}
