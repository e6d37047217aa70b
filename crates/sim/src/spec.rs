//! Episode specifications: tasks, scenarios, splits, and the seeded derivation of a
//! serializable [`EpisodeSpec`] from `(task, scenario, split, index)`.
//!
//! **Seeds.** Demonstration episodes use ChaCha seeds `index` (`index < 10 000`), evaluation
//! episodes `10 000 + index`, so the two never overlap (docs/BENCHMARK_DESIGN.md §3.3). The ChaCha *stream*
//! separates tasks, scenarios and the two random sources of an episode: the instance stream
//! (object parameters and colours; demonstrations `2k` and `2k + 1` share instance `k`, "five
//! instances × two") and the pose stream (placements, distractors).

use crate::geometry::{Part, min_z, pose};
use crate::objects::bottle::{self, BottleParams};
use crate::objects::bowl::BowlParams;
use crate::objects::dish::DishParams;
use crate::objects::distractor::DistractorParams;
use crate::objects::hanger::{self, HangerParams};
use crate::objects::mesh_mug::MugSemantics;
use crate::objects::mug::{self, MugParams};
use crate::objects::shelf::{self, ShelfParams};
use crate::objects::{InstanceBox, ObjectGeometry, jitter_color};
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_3, FRAC_PI_8, PI, TAU};
use std::fmt;
use std::str::FromStr;
use thiserror::Error;

/// Table top is at z = 0; the table is this big (x, y, thickness).
pub const TABLE_SIZE: [f64; 3] = [1.2, 0.8, 0.05];
/// Height of the floor half-space.
pub const FLOOR_Z: f64 = -0.75;
/// First evaluation seed; demonstration seeds are below it.
pub const EVAL_SEED_OFFSET: u64 = 10_000;
/// The largest evaluation index: its seed `EVAL_SEED_OFFSET + index` is `u64::MAX` (a larger
/// index would wrap around into the demonstration seeds).
pub const MAX_EVAL_INDEX: u64 = u64::MAX - EVAL_SEED_OFFSET;
/// Table colour (wood brown).
pub const TABLE_COLOR: [f32; 3] = [0.55, 0.4, 0.25];
/// Pedestal colour.
pub const PEDESTAL_COLOR: [f32; 3] = [0.6, 0.6, 0.62];
/// Total clearance a peg needs inside the handle loop of its mug (m): 2 mm on each side.
pub const PEG_LOOP_MARGIN: f64 = 0.004;
/// Pedestal footprint (15 × 15 cm).
pub const PEDESTAL_HALF: f64 = 0.075;

/// Errors of the specification layer.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SpecError {
    /// A task name that is not one of the three.
    #[error("unknown task {0:?} (expected mug-on-hanger, bowls-on-dishes or bottles-on-shelf)")]
    UnknownTask(String),
    /// A scenario name that is not one of the seven.
    #[error(
        "unknown scenario {0:?} (expected default, unseen-instances, unseen-instances-mesh, unseen-poses (or its alias unseen-poses-lying), unseen-poses-pedestal, unseen-distractors or combined)"
    )]
    UnknownScenario(String),
    /// A split name that is not demo or eval.
    #[error("unknown split {0:?} (expected demo or eval)")]
    UnknownSplit(String),
    /// A demonstration index that would reach into the evaluation seeds.
    #[error("demonstration index {0} is out of range (expected < {EVAL_SEED_OFFSET})")]
    DemoIndexOutOfRange(u64),
    /// An evaluation index whose seed would wrap around into the demonstration seeds.
    #[error("evaluation index {0} is out of range (expected at most {MAX_EVAL_INDEX})")]
    EvalIndexOutOfRange(u64),
    /// The placement sampler found no collision-free layout.
    #[error("no collision-free layout for {0} after {1} attempts")]
    NoLayout(String, usize),
    /// A mesh scenario's asset file is absent (the row is skipped, never fetched).
    #[error("{scenario}: {reason}")]
    MissingAsset {
        /// The scenario.
        scenario: String,
        /// Which file is missing and how to fetch it.
        reason: String,
    },
    /// A mesh scenario's asset could not be read or measured.
    #[error("{scenario}: {reason}")]
    BadAsset {
        /// The scenario.
        scenario: String,
        /// The mesh error.
        reason: String,
    },
    /// A mesh scenario for a task that has no mesh asset.
    #[error(
        "{scenario} has no {task} episodes: no mesh asset ships for {task} (mesh instances exist for mug-on-hanger only, from pybullet's mug)"
    )]
    NoMeshAsset {
        /// The scenario.
        scenario: String,
        /// The task.
        task: String,
    },
}

impl SpecError {
    /// Whether the error says that a scenario's episodes cannot exist on this machine or for
    /// this task (a missing asset, or no mesh asset for the task): a report skips that row
    /// with the message.
    pub fn is_unavailable(&self) -> bool {
        matches!(
            self,
            SpecError::MissingAsset { .. } | SpecError::NoMeshAsset { .. }
        )
    }
}

/// Range of the per-episode uniform scale of a mesh mug in [`Scenario::UnseenInstancesMesh`]:
/// pybullet's mug (rim radius 41 mm, 100 mm tall, 8.3 mm wall, handle 11 mm thick with a
/// 33 mm opening) becomes 33–49 mm in radius and 80–120 mm tall, the unseen box's range of
/// procedural mugs; its wall (6.7–10 mm) and handle (9–13 mm) stay far inside the gripper's
/// 80 mm opening, and its loop (26–40 mm) takes every peg with the 2 mm margins.
pub const MESH_MUG_SCALE: [f64; 2] = [0.8, 1.2];

/// Whether the episodes of `task` in `scenario` can be generated here: `Ok` for every
/// procedural scenario; for [`Scenario::UnseenInstancesMesh`], [`SpecError::NoMeshAsset`] for
/// a task without a mesh asset, [`SpecError::MissingAsset`] when the asset files are absent.
///
/// # Errors
/// As described.
pub fn check_available(task: Task, scenario: Scenario) -> Result<(), SpecError> {
    if scenario != Scenario::UnseenInstancesMesh {
        return Ok(());
    }
    if task != Task::MugOnHanger {
        return Err(SpecError::NoMeshAsset {
            scenario: scenario.name().to_owned(),
            task: task.name().to_owned(),
        });
    }
    crate::assets::pybullet_object(crate::objects::mesh_mug::PYBULLET_MUG_FILE).map_err(|e| {
        SpecError::MissingAsset {
            scenario: scenario.name().to_owned(),
            reason: e.to_string(),
        }
    })?;
    Ok(())
}

/// A benchmark task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Pick a mug, hang it by its handle on a peg of a mug tree.
    MugOnHanger,
    /// Three coloured bowls, each onto the dish of its colour, in the order red, green, blue.
    BowlsOnDishes,
    /// Pick a bottle, stand it upright on a shelf board.
    BottlesOnShelf,
}

impl Task {
    /// All tasks.
    pub const ALL: [Task; 3] = [Task::MugOnHanger, Task::BowlsOnDishes, Task::BottlesOnShelf];

    /// The kebab-case name.
    pub fn name(self) -> &'static str {
        match self {
            Task::MugOnHanger => "mug-on-hanger",
            Task::BowlsOnDishes => "bowls-on-dishes",
            Task::BottlesOnShelf => "bottles-on-shelf",
        }
    }

    fn id(self) -> u64 {
        self as u64
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Task {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        Task::ALL
            .into_iter()
            .find(|t| t.name() == s)
            .ok_or_else(|| SpecError::UnknownTask(s.to_owned()))
    }
}

/// An evaluation scenario (Table 1 of the paper, docs/BENCHMARK_DESIGN.md §3.3).
///
/// The discriminants are the scenarios' stream ids ([`Scenario::id`]): they pick every
/// episode's random streams, so they never change (a new scenario takes the next free one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    /// Train instances, upright, small pose ranges, no distractors.
    Default = 0,
    /// Unseen instances of the object and the target.
    UnseenInstances = 1,
    /// The lying kind of unseen pose: mugs and bottles on their side (on the table or a flat
    /// pedestal), bowls raised; wide target poses. Also accepted as `unseen-poses-lying`.
    #[serde(alias = "unseen-poses-lying")]
    UnseenPoses = 2,
    /// The pedestal kind of unseen pose (EDF's "pose" case): the object stands tilted by up to
    /// 45° on a 15 × 15 cm pedestal whose top is inclined under it, raised 0–7 cm; wide target
    /// poses as in [`Scenario::UnseenPoses`].
    UnseenPosesPedestal = 5,
    /// 2–4 unseen distractors.
    UnseenDistractors = 3,
    /// Unseen instances, the lying kind of unseen pose and distractors together.
    Combined = 4,
    /// Unseen instances whose mugs are real meshes (pybullet's mug, EDF's own, scaled
    /// per episode by [`MESH_MUG_SCALE`]) with their semantic geometry measured on the mesh;
    /// hangers, poses and everything else as in [`Scenario::UnseenInstances`]. Only the mug
    /// task has mesh instances; the meshes come from the asset cache (`cargo xtask assets`).
    UnseenInstancesMesh = 6,
}

impl Scenario {
    /// All scenarios, in report order (the mesh instances beside the procedural unseen ones, the
    /// pedestal kind of unseen pose beside the lying one).
    pub const ALL: [Scenario; 7] = [
        Scenario::Default,
        Scenario::UnseenInstances,
        Scenario::UnseenInstancesMesh,
        Scenario::UnseenPoses,
        Scenario::UnseenPosesPedestal,
        Scenario::UnseenDistractors,
        Scenario::Combined,
    ];

    /// The kebab-case name.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Default => "default",
            Scenario::UnseenInstances => "unseen-instances",
            Scenario::UnseenInstancesMesh => "unseen-instances-mesh",
            Scenario::UnseenPoses => "unseen-poses",
            Scenario::UnseenPosesPedestal => "unseen-poses-pedestal",
            Scenario::UnseenDistractors => "unseen-distractors",
            Scenario::Combined => "combined",
        }
    }

    /// Other names accepted for the scenario when parsed.
    pub fn aliases(self) -> &'static [&'static str] {
        match self {
            Scenario::UnseenPoses => &["unseen-poses-lying"],
            _ => &[],
        }
    }

    /// The scenario's stream id (its discriminant: 0–4 for the five original scenarios in
    /// their original order, 5 for [`Scenario::UnseenPosesPedestal`], 6 for
    /// [`Scenario::UnseenInstancesMesh`]). Random streams derive
    /// from it, never from the position in [`Scenario::ALL`], so adding a scenario leaves
    /// every other scenario's episodes as they were.
    pub fn id(self) -> u64 {
        self as u64
    }

    /// Which parameter box the objects come from.
    pub fn instance_box(self) -> InstanceBox {
        match self {
            Scenario::UnseenInstances | Scenario::UnseenInstancesMesh | Scenario::Combined => {
                InstanceBox::Unseen
            }
            _ => InstanceBox::Train,
        }
    }

    /// Whether objects take unseen poses (either kind) and the targets wide poses.
    pub fn unseen_poses(self) -> bool {
        matches!(
            self,
            Scenario::UnseenPoses | Scenario::UnseenPosesPedestal | Scenario::Combined
        )
    }

    /// Whether distractors are present.
    pub fn distractors(self) -> bool {
        matches!(self, Scenario::UnseenDistractors | Scenario::Combined)
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Scenario {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        Scenario::ALL
            .into_iter()
            .find(|t| t.name() == s || t.aliases().contains(&s))
            .ok_or_else(|| SpecError::UnknownScenario(s.to_owned()))
    }
}

/// Demonstration or evaluation episodes (disjoint seed ranges).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// Demonstrations: seeds `0..10 000`.
    Demo,
    /// Evaluation: seeds from `10 000`.
    Eval,
}

impl Split {
    /// The name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Demo => "demo",
            Split::Eval => "eval",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Split {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        match s {
            "demo" => Ok(Split::Demo),
            "eval" => Ok(Split::Eval),
            _ => Err(SpecError::UnknownSplit(s.to_owned())),
        }
    }
}

/// The identity of an episode. Built by [`EpisodeId::try_new`], also when deserialized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "EpisodeIdFields")]
pub struct EpisodeId {
    /// Task.
    pub task: Task,
    /// Scenario.
    pub scenario: Scenario,
    /// Split.
    pub split: Split,
    /// Index within the split.
    pub index: u64,
}

fn eval_seed(index: u64) -> u64 {
    EVAL_SEED_OFFSET
        .checked_add(index)
        .expect("an evaluation index at most MAX_EVAL_INDEX (EpisodeId::try_new)")
}

/// The serialized form of an [`EpisodeId`], checked by [`EpisodeId::try_new`] when read.
#[derive(Deserialize)]
struct EpisodeIdFields {
    task: Task,
    scenario: Scenario,
    split: Split,
    index: u64,
}

impl TryFrom<EpisodeIdFields> for EpisodeId {
    type Error = SpecError;
    fn try_from(f: EpisodeIdFields) -> Result<Self, SpecError> {
        EpisodeId::try_new(f.task, f.scenario, f.split, f.index)
    }
}

impl EpisodeId {
    /// A validated episode id.
    ///
    /// # Errors
    /// [`SpecError::DemoIndexOutOfRange`] for a demonstration index ≥ 10 000,
    /// [`SpecError::EvalIndexOutOfRange`] for an evaluation index above [`MAX_EVAL_INDEX`].
    pub fn try_new(
        task: Task,
        scenario: Scenario,
        split: Split,
        index: u64,
    ) -> Result<Self, SpecError> {
        if split == Split::Demo && index >= EVAL_SEED_OFFSET {
            return Err(SpecError::DemoIndexOutOfRange(index));
        }
        if split == Split::Eval && index > MAX_EVAL_INDEX {
            return Err(SpecError::EvalIndexOutOfRange(index));
        }
        Ok(Self {
            task,
            scenario,
            split,
            index,
        })
    }

    /// The ChaCha seed of this episode (demo: `index`, eval: `10 000 + index`).
    ///
    /// # Panics
    /// For an id built by hand with an evaluation index above [`MAX_EVAL_INDEX`] (never one of
    /// [`EpisodeId::try_new`]), rather than wrap into the demonstration seeds.
    pub fn seed(&self) -> u64 {
        match self.split {
            Split::Demo => self.index,
            Split::Eval => eval_seed(self.index),
        }
    }

    /// Which object instance the episode uses: demonstrations pair up (`index / 2`, five
    /// instances × two for the ten demos), evaluation episodes each get a fresh one.
    pub fn instance(&self) -> u64 {
        match self.split {
            Split::Demo => self.index / 2,
            Split::Eval => self.index,
        }
    }

    fn instance_seed(&self) -> u64 {
        match self.split {
            Split::Demo => self.instance(),
            Split::Eval => eval_seed(self.instance()),
        }
    }

    /// The instance random stream (parameters and colours).
    pub fn instance_rng(&self) -> ChaCha12Rng {
        let box_id = match self.scenario.instance_box() {
            InstanceBox::Train => 0,
            InstanceBox::Unseen => 1,
        };
        let mut rng = ChaCha12Rng::seed_from_u64(self.instance_seed());
        rng.set_stream(1000 + 10 * self.task.id() + box_id);
        rng
    }

    /// The pose random stream (placements, distractors, demonstration choices).
    pub fn pose_rng(&self) -> ChaCha12Rng {
        let mut rng = ChaCha12Rng::seed_from_u64(self.seed());
        rng.set_stream(10 * self.task.id() + self.scenario.id());
        rng
    }

    /// The scripted oracle's random stream: [`Self::pose_rng`] moved to word position
    /// [`ORACLE_WORD_POS`].
    ///
    /// The scene layout draws from the start of the pose stream; starting the oracle's
    /// choices (grasp and placement modes, demonstration noise) at a fixed, far offset keeps
    /// them independent of how many draws the layout sampler made, so the demonstrations, the
    /// calibration and the evaluator's oracle policy all see the same oracle for an episode.
    pub fn oracle_rng(&self) -> ChaCha12Rng {
        let mut rng = self.pose_rng();
        rng.set_word_pos(ORACLE_WORD_POS);
        rng
    }
}

/// Word position of the oracle's draws in an episode's pose stream ([`EpisodeId::oracle_rng`]):
/// 2⁴⁰ 32-bit words, far past anything the scene layout draws.
pub const ORACLE_WORD_POS: u128 = 1 << 40;

/// The three bowl / dish colours, in task order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BowlColor {
    /// Red, first.
    Red,
    /// Green, second.
    Green,
    /// Blue, third.
    Blue,
}

impl BowlColor {
    /// In task order.
    pub const ORDER: [BowlColor; 3] = [BowlColor::Red, BowlColor::Green, BowlColor::Blue];

    /// Bowl colour.
    pub fn bowl_rgb(self) -> [f32; 3] {
        match self {
            BowlColor::Red => [0.85, 0.15, 0.15],
            BowlColor::Green => [0.15, 0.7, 0.2],
            BowlColor::Blue => [0.15, 0.3, 0.85],
        }
    }

    /// Dish colour (a lighter shade of the same hue).
    pub fn dish_rgb(self) -> [f32; 3] {
        match self {
            BowlColor::Red => [0.95, 0.45, 0.45],
            BowlColor::Green => [0.5, 0.88, 0.5],
            BowlColor::Blue => [0.45, 0.6, 0.95],
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            BowlColor::Red => "red",
            BowlColor::Green => "green",
            BowlColor::Blue => "blue",
        }
    }
}

/// What an object is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "family")]
pub enum ObjectKind {
    /// The table (top at z = 0).
    Table,
    /// The floor half-space.
    Floor,
    /// A box standing on the table: a 15 × 15 cm pedestal under a raised object, or a plinth
    /// under a raised shelf.
    Pedestal {
        /// Half extents in x and y.
        half_extents: [f64; 2],
        /// Height.
        height: f64,
    },
    /// A 15 × 15 cm pedestal whose top is inclined (the pedestal kind of unseen pose): a box
    /// standing on the table, cut from above by the plane through `(0, 0, height)` (object
    /// frame) with normal `(sin tilt · cos azimuth, sin tilt · sin azimuth, cos tilt)`, and
    /// clipped at the table top where the plane goes below it.
    TiltedPedestal {
        /// Half extents in x and y.
        half_extents: [f64; 2],
        /// Height of the top plane above the table at the pedestal's centre.
        height: f64,
        /// Angle of the top plane from the horizontal (rad).
        tilt: f64,
        /// Direction in which the top falls, from world x (rad).
        azimuth: f64,
    },
    /// A mug.
    Mug(MugParams),
    /// A hanger.
    Hanger(HangerParams),
    /// A bowl.
    Bowl(BowlParams),
    /// A dish.
    Dish(DishParams),
    /// A bottle.
    Bottle(BottleParams),
    /// A shelf.
    Shelf(ShelfParams),
    /// A distractor.
    Distractor(DistractorParams),
    /// An object from OBJ meshes (convex collision parts and a render mesh, carried in the
    /// spec).
    Mesh(crate::objects::mesh::MeshParams),
    /// A mug from OBJ meshes, with its semantic geometry measured on the mesh
    /// ([`crate::objects::mesh_mug`]).
    MeshMug(crate::objects::mesh_mug::MeshMugParams),
}

impl ObjectKind {
    /// A mug's semantic geometry (procedural or measured), `None` for every other kind.
    pub fn mug(&self) -> Option<&dyn MugSemantics> {
        match self {
            ObjectKind::Mug(m) => Some(m),
            ObjectKind::MeshMug(m) => Some(&m.shape),
            _ => None,
        }
    }
}

/// The role an object plays in the task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// An object the robot picks (mug, bowl, bottle).
    Manipulated,
    /// Where an object goes (hanger, dish, shelf).
    Target,
    /// A distractor.
    Distractor,
    /// Table, floor, pedestals.
    Environment,
}

/// Rigid-body type for the physics evaluator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "type")]
pub enum BodyKind {
    /// Never moves (table, hanger, dish by default, shelf, pedestal, floor).
    Fixed,
    /// Moves under physics with this mass (kg).
    Dynamic {
        /// Mass.
        mass: f64,
    },
}

/// One object of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectSpec {
    /// Unique name within the episode (`"mug"`, `"bowl_red"`, `"distractor_1"`, ...).
    pub name: String,
    /// Family and parameters.
    pub kind: ObjectKind,
    /// Role.
    pub role: Role,
    /// Body type.
    pub body: BodyKind,
    /// Visual only: rendered, but no collisions with the gripper or the objects (EDF's
    /// distractors); false by default.
    pub visual_only: bool,
    /// Base colour.
    pub color: [f32; 3],
    /// Pose of the object frame in the world, `(qw, qx, qy, qz, x, y, z)`.
    #[serde(with = "edf_data::pose::serde_vec7")]
    pub pose: Isometry3<f64>,
    /// How the pose was chosen (`"upright"`, `"lying"`, `"raised"`, `"tilted"`; a manipulated
    /// object of the pedestal kind of unseen pose: `"tilted_pedestal"`).
    pub pose_mode: String,
}

impl ObjectSpec {
    /// Geometry in the object frame.
    pub fn geometry(&self) -> ObjectGeometry {
        use crate::geometry::{RenderPart, Shape};
        use crate::objects::Semantics;
        let boxed = |h: Vector3<f64>, c: Vector3<f64>, color| {
            let p = Part::at(Shape::Cuboid { half_extents: h }, c);
            ObjectGeometry {
                collision: vec![p.clone()],
                render: vec![RenderPart { part: p, color }],
                semantics: Semantics::None,
            }
        };
        match &self.kind {
            ObjectKind::Table => boxed(
                Vector3::new(
                    0.5 * TABLE_SIZE[0],
                    0.5 * TABLE_SIZE[1],
                    0.5 * TABLE_SIZE[2],
                ),
                Vector3::new(0.0, 0.0, -0.5 * TABLE_SIZE[2]),
                self.color,
            ),
            ObjectKind::Floor => ObjectGeometry {
                collision: vec![Part::at_origin(Shape::HalfSpace {
                    normal: Vector3::z(),
                })],
                render: Vec::new(),
                semantics: Semantics::None,
            },
            ObjectKind::Pedestal {
                half_extents,
                height,
            } => boxed(
                Vector3::new(half_extents[0], half_extents[1], 0.5 * height),
                Vector3::new(0.0, 0.0, 0.5 * height),
                self.color,
            ),
            ObjectKind::TiltedPedestal {
                half_extents,
                height,
                tilt,
                azimuth,
            } => {
                let p = Part::at_origin(Shape::ConvexHull {
                    points: tilted_pedestal_points(*half_extents, *height, *tilt, *azimuth),
                });
                ObjectGeometry {
                    collision: vec![p.clone()],
                    render: vec![RenderPart {
                        part: p,
                        color: self.color,
                    }],
                    semantics: Semantics::None,
                }
            }
            ObjectKind::Mug(p) => p.geometry(self.color),
            ObjectKind::Hanger(p) => p.geometry(self.color),
            ObjectKind::Bowl(p) => p.geometry(self.color),
            ObjectKind::Dish(p) => p.geometry(self.color),
            ObjectKind::Bottle(p) => p.geometry(self.color),
            ObjectKind::Shelf(p) => p.geometry(self.color),
            ObjectKind::Distractor(p) => p.geometry(),
            ObjectKind::Mesh(p) => p.geometry(self.color),
            ObjectKind::MeshMug(p) => p.geometry(self.color),
        }
    }
}

/// One pick-and-place step of the task: which object goes onto which target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskStep {
    /// Index of the manipulated object in [`EpisodeSpec::objects`].
    pub object: usize,
    /// Index of the target in [`EpisodeSpec::objects`].
    pub target: usize,
}

/// A complete, serializable episode: every parameter and pose. The same spec always builds
/// the same scene, bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSpec {
    /// Identity.
    pub id: EpisodeId,
    /// The ChaCha seed the spec was derived from.
    pub seed: u64,
    /// Instance index (shared by demonstrations `2k`, `2k + 1`).
    pub instance: u64,
    /// Objects, environment first.
    pub objects: Vec<ObjectSpec>,
    /// The task's pick-and-place steps, in order.
    pub steps: Vec<TaskStep>,
}

/// Attempts of the layout sampler.
const LAYOUT_ATTEMPTS: usize = 200;
/// Clearance between the footprints of task objects.
const OBJECT_GAP: f64 = 0.01;
/// Clearance between distractors and everything else (docs/BENCHMARK_DESIGN.md §3.3).
const DISTRACTOR_GAP: f64 = 0.08;

/// An object waiting for a pose: its kind, static data and the hull points of its collision
/// geometry (for footprints and resting heights).
struct Pending {
    spec: ObjectSpec,
    parts: Vec<Part>,
}

impl Pending {
    fn new(name: &str, kind: ObjectKind, role: Role, body: BodyKind, color: [f32; 3]) -> Self {
        let spec = ObjectSpec {
            name: name.to_owned(),
            kind,
            role,
            body,
            visual_only: false,
            color,
            pose: Isometry3::identity(),
            pose_mode: "upright".to_owned(),
        };
        let parts = spec.geometry().collision;
        Self { spec, parts }
    }

    /// Horizontal footprint for a rotation: the box `[x_lo, x_hi, y_lo, y_hi]` of the rotated
    /// hull points around the object origin, and the radius of the circle around the box centre
    /// that encloses them.
    fn footprint(&self, rot: &UnitQuaternion<f64>) -> Footprint {
        let mut pts = Vec::new();
        let mut b = [
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for p in &self.parts {
            for q in p.hull_points().unwrap_or_default() {
                let w = rot * (p.pose * q);
                b = [b[0].min(w.x), b[1].max(w.x), b[2].min(w.y), b[3].max(w.y)];
                pts.push(w);
            }
        }
        let (cx, cy) = (0.5 * (b[0] + b[1]), 0.5 * (b[2] + b[3]));
        let r = pts
            .iter()
            .map(|w| ((w.x - cx).powi(2) + (w.y - cy).powi(2)).sqrt())
            .fold(0.0, f64::max);
        Footprint {
            center: [cx, cy],
            radius: r,
            bounds: b,
        }
    }

    /// Rests the object with rotation `rot` at `(x, y)` on a surface at height `z0`.
    fn rest(&self, rot: UnitQuaternion<f64>, x: f64, y: f64, z0: f64) -> Isometry3<f64> {
        let lowest = min_z(&self.parts, &pose(rot, Vector3::zeros()));
        pose(rot, Vector3::new(x, y, z0 - lowest))
    }
}

fn yaw(a: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
}

fn sym(rng: &mut impl Rng, half: f64) -> f64 {
    rng.random_range(-half..=half)
}

/// A horizontal footprint relative to the object origin.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    center: [f64; 2],
    radius: f64,
    bounds: [f64; 4],
}

impl Footprint {
    /// Grows the footprint to cover a square of half side `h` around its own centre (the
    /// pedestal under a raised object).
    fn cover_square(mut self, h: f64) -> Self {
        let [cx, cy] = self.center;
        let b = self.bounds;
        self.bounds = [
            b[0].min(cx - h),
            b[1].max(cx + h),
            b[2].min(cy - h),
            b[3].max(cy + h),
        ];
        self.radius = self.radius.max(h * std::f64::consts::SQRT_2);
        self
    }
}

impl Footprint {
    /// Grows the footprint to cover a square of half side `h` centred at `at` (relative to
    /// the object origin): an inclined pedestal, centred under the tilted object's base.
    fn cover_square_at(self, at: [f64; 2], h: f64) -> Self {
        let b = self.bounds;
        let bounds = [
            b[0].min(at[0] - h),
            b[1].max(at[0] + h),
            b[2].min(at[1] - h),
            b[3].max(at[1] + h),
        ];
        let center = [0.5 * (bounds[0] + bounds[1]), 0.5 * (bounds[2] + bounds[3])];
        let dist = |p: [f64; 2]| ((p[0] - center[0]).powi(2) + (p[1] - center[1]).powi(2)).sqrt();
        Self {
            center,
            radius: (dist(self.center) + self.radius).max(dist(at) + h * std::f64::consts::SQRT_2),
            bounds,
        }
    }
}

/// Placed footprints: (centre, radius, is_distractor).
struct Layout {
    discs: Vec<(Point3<f64>, f64, bool)>,
}

impl Layout {
    /// Whether an object at `origin` with footprint `fp` fits; if so, records it.
    fn place(&mut self, origin: Point3<f64>, fp: Footprint, distractor: bool) -> bool {
        let (hx, hy) = (0.5 * TABLE_SIZE[0], 0.5 * TABLE_SIZE[1]);
        let b = fp.bounds;
        let c = Point3::new(origin.x + fp.center[0], origin.y + fp.center[1], 0.0);
        let r = fp.radius;
        if origin.x + b[0] < -hx
            || origin.x + b[1] > hx
            || origin.y + b[2] < -hy
            || origin.y + b[3] > hy
        {
            return false;
        }
        let ok = self.discs.iter().all(|(o, ro, d)| {
            let gap = if distractor || *d {
                DISTRACTOR_GAP
            } else {
                OBJECT_GAP
            };
            let dx = c.x - o.x;
            let dy = c.y - o.y;
            (dx * dx + dy * dy).sqrt() >= r + ro + gap
        });
        if ok {
            self.discs.push((c, r, distractor));
        }
        ok
    }
}

impl EpisodeSpec {
    /// Derives the episode from its id (deterministic: same id, same spec).
    ///
    /// # Errors
    /// [`SpecError::NoLayout`] if no collision-free layout is found (never observed with the
    /// benchmark's ranges).
    pub fn generate(id: EpisodeId) -> Result<Self, SpecError> {
        let mut irng = id.instance_rng();
        let mut prng = id.pose_rng();
        let which = id.scenario.instance_box();
        let table = Pending::new(
            "table",
            ObjectKind::Table,
            Role::Environment,
            BodyKind::Fixed,
            TABLE_COLOR,
        );
        let floor = Pending::new(
            "floor",
            ObjectKind::Floor,
            Role::Environment,
            BodyKind::Fixed,
            [0.5; 3],
        );
        let mut objects = vec![table.spec, floor.spec];
        objects[1].pose = pose(UnitQuaternion::identity(), Vector3::new(0.0, 0.0, FLOOR_Z));

        // Task objects: (pending, nominal xy, role).
        let mut movers: Vec<(Pending, [f64; 2])> = Vec::new();
        let mut targets: Vec<(Pending, [f64; 2], f64)> = Vec::new(); // nominal yaw
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        check_available(id.task, id.scenario)?;
        match id.task {
            Task::MugOnHanger if id.scenario == Scenario::UnseenInstancesMesh => {
                let base =
                    crate::objects::mesh_mug::pybullet_mug().map_err(|e| SpecError::BadAsset {
                        scenario: id.scenario.name().to_owned(),
                        reason: e.to_string(),
                    })?;
                let scale = irng.random_range(MESH_MUG_SCALE[0]..=MESH_MUG_SCALE[1]);
                let mass = mug::MASS.sample(&mut irng);
                let m = base.scaled(scale, mass);
                let collision = m.geometry(mug::COLOR).collision;
                // As for procedural mugs: the pegs fit the loop, and the mug can hang.
                let h = (0..crate::objects::MAX_REJECTIONS)
                    .map(|_| HangerParams::sample(which, &mut irng))
                    .find(|h| {
                        2.0 * h.peg_radius + PEG_LOOP_MARGIN <= m.shape.handle_clearance
                            && mug_hangs(&m.shape, &collision, h)
                    })
                    .ok_or_else(|| SpecError::BadAsset {
                        scenario: id.scenario.name().to_owned(),
                        reason: format!(
                            "{}: no hanger of the unseen box fits the mesh mug's handle loop \
                             ({:.1} mm inside at scale {scale:.3})",
                            m.mesh.source,
                            1000.0 * m.shape.handle_clearance
                        ),
                    })?;
                push_mug_and_hanger(
                    (&mut movers, &mut targets, &mut pairs),
                    ObjectKind::MeshMug(m),
                    mass,
                    h,
                    &mut irng,
                );
            }
            Task::MugOnHanger => {
                let m = MugParams::sample(which, &mut irng);
                // The pegs must fit through the handle loop with 2 mm to spare on each side
                // (rejection; never binds in the train boxes, where the clearance is at least
                // 22 mm and the pegs at most 18 mm thick). Unseen boxes drew 20 mm pegs for
                // 19 mm loops: episodes no hang could solve.
                // The mug must also hang from some peg without touching the hanger or the
                // table (rejection; never binds in the train boxes, tested). Tall unseen mugs
                // on short, steep or low pegs had no interference-free hang at all.
                let h = (0..crate::objects::MAX_REJECTIONS)
                    .map(|_| HangerParams::sample(which, &mut irng))
                    .find(|h| {
                        2.0 * h.peg_radius + PEG_LOOP_MARGIN <= m.handle_clearance
                            && mug_can_hang(&m, h)
                    })
                    .expect("hanger sampler: no peg fits the handle loop");
                let mass = m.mass;
                push_mug_and_hanger(
                    (&mut movers, &mut targets, &mut pairs),
                    ObjectKind::Mug(m),
                    mass,
                    h,
                    &mut irng,
                );
            }
            Task::BowlsOnDishes => {
                let bowls: Vec<BowlParams> = (0..3)
                    .map(|_| BowlParams::sample(which, &mut irng))
                    .collect();
                let min_flat = bowls.iter().map(|b| b.foot_radius()).fold(0.0, f64::max) + 0.01;
                let dishes: Vec<DishParams> = (0..3)
                    .map(|_| DishParams::sample(which, min_flat, &mut irng))
                    .collect();
                // Slots are shuffled so that colour, not position, tells which dish is whose.
                let bowl_slots = shuffled3(&mut prng);
                let dish_slots = shuffled3(&mut prng);
                for (k, c) in BowlColor::ORDER.iter().enumerate() {
                    let b = bowls[k];
                    let col = jitter_color(c.bowl_rgb(), 0.1, &mut irng);
                    movers.push((
                        Pending::new(
                            &format!("bowl_{}", c.name()),
                            ObjectKind::Bowl(b),
                            Role::Manipulated,
                            BodyKind::Dynamic { mass: b.mass },
                            col,
                        ),
                        [[-0.22, 0.0, 0.22][bowl_slots[k]], -0.20],
                    ));
                }
                for (k, c) in BowlColor::ORDER.iter().enumerate() {
                    let col = jitter_color(c.dish_rgb(), 0.1, &mut irng);
                    targets.push((
                        Pending::new(
                            &format!("dish_{}", c.name()),
                            ObjectKind::Dish(dishes[k]),
                            Role::Target,
                            BodyKind::Fixed,
                            col,
                        ),
                        [[-0.27, 0.0, 0.27][dish_slots[k]], 0.16],
                        0.0,
                    ));
                    pairs.push((k, k));
                }
            }
            Task::BottlesOnShelf => {
                let b = BottleParams::sample(which, &mut irng);
                let s = ShelfParams::sample(which, b.height() + 0.04, &mut irng);
                let bc = jitter_color(bottle::COLOR, 0.1, &mut irng);
                let sc = jitter_color(shelf::COLOR, 0.1, &mut irng);
                movers.push((
                    Pending::new(
                        "bottle",
                        ObjectKind::Bottle(b),
                        Role::Manipulated,
                        BodyKind::Dynamic { mass: b.mass },
                        bc,
                    ),
                    [0.0, -0.20],
                ));
                targets.push((
                    Pending::new(
                        "shelf",
                        ObjectKind::Shelf(s),
                        Role::Target,
                        BodyKind::Fixed,
                        sc,
                    ),
                    [0.0, 0.18],
                    0.0,
                ));
                pairs.push((0, 0));
            }
        }
        let distractors: Vec<DistractorParams> = if id.scenario.distractors() {
            let n = prng.random_range(2..=4);
            (0..n)
                .map(|_| DistractorParams::sample(&mut prng))
                .collect()
        } else {
            Vec::new()
        };

        for _ in 0..LAYOUT_ATTEMPTS {
            if let Some(mut placed) = try_layout(&id, &movers, &targets, &distractors, &mut prng) {
                let base = objects.len();
                let n_movers = movers.len();
                objects.append(&mut placed);
                let steps = pairs
                    .iter()
                    .map(|&(m, t)| TaskStep {
                        object: base + m,
                        target: base + n_movers + t,
                    })
                    .collect();
                return Ok(Self {
                    id,
                    seed: id.seed(),
                    instance: id.instance(),
                    objects,
                    steps,
                });
            }
        }
        Err(SpecError::NoLayout(
            id.task.name().to_owned(),
            LAYOUT_ATTEMPTS,
        ))
    }

    /// The index of the object called `name`.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.name == name)
    }
}

/// The movers, targets (with nominal yaw) and mover–target pairs an episode spec collects.
type TaskObjects<'a> = (
    &'a mut Vec<(Pending, [f64; 2])>,
    &'a mut Vec<(Pending, [f64; 2], f64)>,
    &'a mut Vec<(usize, usize)>,
);

/// The mug-on-hanger objects: the mug `kind` (procedural or mesh) of `mass` at its nominal place
/// and the hanger `h` facing it, their colours jittered from `irng` (mug first).
fn push_mug_and_hanger(
    (movers, targets, pairs): TaskObjects<'_>,
    kind: ObjectKind,
    mass: f64,
    h: HangerParams,
    irng: &mut impl Rng,
) {
    let mc = jitter_color(mug::COLOR, 0.1, irng);
    let hc = jitter_color(hanger::COLOR, 0.1, irng);
    movers.push((
        Pending::new(
            "mug",
            kind,
            Role::Manipulated,
            BodyKind::Dynamic { mass },
            mc,
        ),
        [-0.12, -0.10],
    ));
    targets.push((
        Pending::new(
            "hanger",
            ObjectKind::Hanger(h),
            Role::Target,
            BodyKind::Fixed,
            hc,
        ),
        [0.12, 0.10],
        PI,
    ));
    pairs.push((0, 0));
}

fn shuffled3(rng: &mut impl Rng) -> [usize; 3] {
    let mut s = [0, 1, 2];
    for i in (1..3).rev() {
        let j = rng.random_range(0..=i);
        s.swap(i, j);
    }
    s
}

/// One attempt at a full layout; `None` if footprints collide.
fn try_layout(
    id: &EpisodeId,
    movers: &[(Pending, [f64; 2])],
    targets: &[(Pending, [f64; 2], f64)],
    distractors: &[DistractorParams],
    rng: &mut impl Rng,
) -> Option<Vec<ObjectSpec>> {
    let wide = id.scenario.unseen_poses();
    let mut layout = Layout { discs: Vec::new() };
    let mut out = Vec::new();
    let mut extra = Vec::new();
    for (p, xy) in movers {
        let x = xy[0] + sym(rng, 0.05);
        let y = xy[1] + sym(rng, 0.05);
        let psi = rng.random_range(0.0..TAU);
        let mut spec = p.spec.clone();
        if id.scenario == Scenario::UnseenPosesPedestal {
            let t = tilted_on_pedestal(p, x, y, psi, rng)?;
            let origin = t.pose.translation.vector;
            if !layout.place(Point3::new(origin.x, origin.y, 0.0), t.footprint, false) {
                return None;
            }
            spec.pose = t.pose;
            spec.pose_mode = "tilted_pedestal".to_owned();
            extra.push(t.pedestal(&format!("pedestal_{}", spec.name)));
            out.push(spec);
            continue;
        }
        let (mut rot, mode, support) = if wide {
            unseen_object_pose(&spec.kind, psi, rng)
        } else {
            (yaw(psi), "upright".to_owned(), 0.0)
        };
        // A lying mug is pinched through its opening, the hand 10 cm back along the axis: with
        // the opening toward the hanger, every pre-grasp pose is inside the hanger (no pick
        // exists). Such a mug is turned half a turn about z (no extra draw, so every other
        // episode is unchanged).
        if mode == "lying"
            && matches!(spec.kind, ObjectKind::Mug(_))
            && let Some((_, txy, _)) = targets.first()
        {
            let axis = rot * Vector3::z();
            let to_target = Vector3::new(txy[0] - x, txy[1] - y, 0.0);
            if axis.dot(&to_target)
                > LYING_MUG_MAX_FACING.cos() * axis.xy().norm() * to_target.norm()
            {
                rot = yaw(PI) * rot;
            }
        }
        let mut fp = p.footprint(&rot);
        if support > 0.0 {
            fp = fp.cover_square(PEDESTAL_HALF);
        }
        let (px, py) = (x + fp.center[0], y + fp.center[1]);
        if !layout.place(Point3::new(x, y, 0.0), fp, false) {
            return None;
        }
        spec.pose = p.rest(rot, x, y, support);
        spec.pose_mode = mode;
        if support > 0.0 {
            extra.push(pedestal(
                &format!("pedestal_{}", spec.name),
                px,
                py,
                support,
            ));
        }
        out.push(spec);
    }
    for (p, xy, yaw0) in targets {
        let (dxy, dyaw) = if wide {
            (0.10, PI / 3.0)
        } else {
            (0.05, FRAC_PI_8)
        };
        // The hanger and shelf jitter in y only in the default scenario (EDF).
        let dx = if wide || matches!(p.spec.kind, ObjectKind::Dish(_)) {
            dxy
        } else {
            0.0
        };
        let x = xy[0] + sym(rng, dx);
        let y = xy[1] + sym(rng, dxy);
        let mut rot = yaw(yaw0 + sym(rng, dyaw));
        let mut spec = p.spec.clone();
        let mut raise = 0.0;
        if wide {
            match spec.kind {
                ObjectKind::Dish(_) => {
                    let tilt = rng.random_range(0.0..15.0f64.to_radians());
                    let axis = rng.random_range(0.0..TAU);
                    let ax = Vector3::new(axis.cos(), axis.sin(), 0.0);
                    rot = UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(ax), tilt)
                        * rot;
                    spec.pose_mode = "tilted".to_owned();
                }
                ObjectKind::Shelf(_) => {
                    raise = rng.random_range(0.0..0.05);
                    spec.pose_mode = "raised".to_owned();
                }
                _ => {}
            }
        }
        if !layout.place(Point3::new(x, y, 0.0), p.footprint(&rot), false) {
            return None;
        }
        spec.pose = p.rest(rot, x, y, raise);
        if let ObjectKind::Shelf(s) = &spec.kind
            && raise > 0.002
        {
            extra.push(plinth(&spec, s, raise));
        }
        out.push(spec);
    }
    for (k, d) in distractors.iter().enumerate() {
        let p = Pending::new(
            &format!("distractor_{k}"),
            ObjectKind::Distractor(d.clone()),
            Role::Distractor,
            BodyKind::Dynamic { mass: d.mass },
            d.color,
        );
        let mut placed = false;
        for _ in 0..50 {
            let x = rng.random_range(-0.5..0.5);
            let y = rng.random_range(-0.35..0.35);
            let rot = yaw(rng.random_range(0.0..TAU));
            if layout.place(Point3::new(x, y, 0.0), p.footprint(&rot), true) {
                let mut spec = p.spec.clone();
                spec.pose = p.rest(rot, x, y, 0.0);
                out.push(spec);
                placed = true;
                break;
            }
        }
        if !placed {
            return None;
        }
    }
    out.extend(extra);
    Some(out)
}

/// Height a hung mug keeps above the table top in [`mug_can_hang`] (m).
pub const HANG_TABLE_CLEARANCE: f64 = 0.03;

/// Whether mug `m` can hang from hanger `h` (both in the hanger's frame, the table top at
/// z = 0): some peg, insertion (40, 55 or 70 % of its length), loop face and swing (0, ±20°)
/// of the oracle's hang poses ([`mug::hang_pose`]) leaves the mug clear of the hanger
/// and at least [`HANG_TABLE_CLEARANCE`] above the table.
pub fn mug_can_hang(m: &MugParams, h: &HangerParams) -> bool {
    mug_hangs(m, &m.geometry(mug::COLOR).collision, h)
}

/// [`mug_can_hang`] for any mug: its semantics `m` and its collision parts `mug`.
pub fn mug_hangs(m: &(impl MugSemantics + ?Sized), mug: &[Part], h: &HangerParams) -> bool {
    let hanger = h.geometry(hanger::COLOR);
    let Ok(world) = crate::collide::StaticWorld::from_parts(&hanger.collision) else {
        return false;
    };
    let crate::objects::Semantics::Hanger { pegs } = &hanger.semantics else {
        return false;
    };
    let swings = [0.0, 20f64.to_radians(), -20f64.to_radians()];
    pegs.iter().any(|s| {
        [0.55, 0.4, 0.7].iter().any(|&ins| {
            [1.0, -1.0].iter().any(|&flip| {
                swings.iter().any(|&swing| {
                    let at = mug::hang_pose(m, &s.a, &s.b, s.radius, ins, flip, swing);
                    min_z(mug, &at) >= HANG_TABLE_CLEARANCE
                        && world
                            .first_hit(&crate::geometry::placed(mug, &at))
                            .is_ok_and(|hit| hit.is_none())
                })
            })
        })
    })
}

/// A lying mug's opening (its axis, in the horizontal plane) keeps more than this angle from
/// the direction to its hanger's nominal position (rad).
pub const LYING_MUG_MAX_FACING: f64 = FRAC_PI_3;

/// Unseen poses of a manipulated object: `(rotation, mode, support height)`.
fn unseen_object_pose(
    kind: &ObjectKind,
    psi: f64,
    rng: &mut impl Rng,
) -> (UnitQuaternion<f64>, String, f64) {
    let lay = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
    let raise = if rng.random_bool(0.5) {
        rng.random_range(0.01..0.07)
    } else {
        0.0
    };
    match kind {
        ObjectKind::Mug(m) => {
            // Lying on its side at rest (on the table or a pedestal): on the lowest line of its
            // body and on the handle, either side. (EDF's "handle up ± 30°" is no rest pose:
            // the handle lifts the centre of mass above the line the body rests on, so the
            // mug rolled away before the gripper arrived.)
            let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            (yaw(psi) * lying_mug(m, side), "lying".to_owned(), raise)
        }
        ObjectKind::Bottle(_) => (
            yaw(psi) * lay * yaw(rng.random_range(0.0..TAU)),
            "lying".to_owned(),
            raise,
        ),
        // A bowl upside down could only be pinched by its foot ring and never be set upright
        // on a dish with one grasp, so unseen bowl poses raise it on a pedestal instead.
        ObjectKind::Bowl(_) => (yaw(psi), "raised".to_owned(), rng.random_range(0.02..0.07)),
        _ => (yaw(psi), "upright".to_owned(), 0.0),
    }
}

/// The rest pose (rotation) of a mug lying on its side: the axis tilted by the body's taper so
/// that the lowest line of the conical wall is horizontal, and turned about the axis until the
/// handle touches the support too (bisection on the handle's angle from straight down, on the
/// `side` = ±1 of the lowest line). The centre of mass then lies between the two supports.
fn lying_mug(m: &MugParams, side: f64) -> UnitQuaternion<f64> {
    let parts = m.geometry(mug::COLOR).collision;
    let (handle, body): (Vec<Part>, Vec<Part>) = parts
        .into_iter()
        .partition(|p| matches!(p.shape, crate::geometry::Shape::Capsule { .. }));
    let taper = (m.rim_radius - m.outer_radius(0.0)).atan2(m.height);
    let lay = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2 - taper);
    // The mug's +x (the handle) points at angle `spin` from world x in the x–z plane after
    // `lay`; straight down is −π/2.
    let rot = |beta: f64| lay * yaw(-FRAC_PI_2 + side * beta);
    let gap = |beta: f64| {
        let r = pose(rot(beta), Vector3::zeros());
        min_z(&handle, &r) - min_z(&body, &r)
    };
    // gap < 0 with the handle straight down, > 0 with it straight up.
    let (mut lo, mut hi) = (0.0, PI);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if gap(mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    rot(hi)
}

/// Largest tilt of an object standing on the inclined top of its pedestal (rad): 45° (the
/// EDF "pose" case, docs/BENCHMARK_DESIGN.md §3.3), less where the object would tip over.
pub const PEDESTAL_MAX_TILT: f64 = std::f64::consts::FRAC_PI_4;
/// Fraction of an object's tipping angle its tilt on an inclined pedestal stays within.
pub const PEDESTAL_TIP_FRACTION: f64 = 0.8;
/// Largest height of a tilted object's lowest point above the table (m): EDF raises its
/// support box by U[0, 7] cm.
pub const PEDESTAL_MAX_RAISE: f64 = 0.07;
/// Least height of an inclined pedestal's top under the object's base centre (m): a thinner
/// pedestal would be a sliver (the object is lifted with it).
pub const PEDESTAL_MIN_HEIGHT: f64 = 0.005;

/// The angle (rad) at which an object standing upright on an incline, its base flat on it,
/// would tip over: the smallest over 72 downhill directions of
/// `atan(reach / h)`, with `reach` the distance from the centre of mass to the far edge of
/// the base (the hull points within 1 mm of the lowest) along the direction and `h` the height
/// of the centre of mass above the base. The centre of mass is the collision compound's at
/// uniform density, as the evaluator's mass properties are. `None` when the parts do not
/// convert to a compound.
pub fn tipping_angle(parts: &[Part]) -> Option<f64> {
    let com = crate::convert::compound(parts)
        .ok()?
        .mass_properties(1.0)
        .local_com;
    let com = crate::convert::from_vector(com);
    let pts: Vec<Point3<f64>> = parts
        .iter()
        .flat_map(|p| {
            let pose = p.pose;
            p.hull_points()
                .unwrap_or_default()
                .into_iter()
                .map(move |q| pose * q)
        })
        .collect();
    let zmin = pts.iter().map(|q| q.z).fold(f64::INFINITY, f64::min);
    let base: Vec<&Point3<f64>> = pts.iter().filter(|q| q.z <= zmin + 1e-3).collect();
    let h = com.z - zmin;
    (0..72)
        .map(|k| {
            let a = TAU * k as f64 / 72.0;
            let d = Vector3::new(a.cos(), a.sin(), 0.0);
            let reach = base
                .iter()
                .map(|q| (q.coords - com).dot(&d))
                .fold(f64::NEG_INFINITY, f64::max);
            reach.atan2(h)
        })
        .reduce(f64::min)
}

/// The largest tilt drawn for an object on an inclined pedestal (rad):
/// [`PEDESTAL_MAX_TILT`], or [`PEDESTAL_TIP_FRACTION`] × its [`tipping_angle`] where that is
/// smaller.
pub fn pedestal_max_tilt(parts: &[Part]) -> Option<f64> {
    Some(PEDESTAL_MAX_TILT.min(PEDESTAL_TIP_FRACTION * tipping_angle(parts)?))
}

/// An object standing tilted on an inclined pedestal: its pose, its footprint with the
/// pedestal's, and the pedestal.
struct TiltedRest {
    pose: Isometry3<f64>,
    footprint: Footprint,
    center: [f64; 2],
    height: f64,
    tilt: f64,
    azimuth: f64,
}

impl TiltedRest {
    fn pedestal(&self, name: &str) -> ObjectSpec {
        ObjectSpec {
            name: name.to_owned(),
            kind: ObjectKind::TiltedPedestal {
                half_extents: [PEDESTAL_HALF, PEDESTAL_HALF],
                height: self.height,
                tilt: self.tilt,
                azimuth: self.azimuth,
            },
            role: Role::Environment,
            body: BodyKind::Fixed,
            visual_only: false,
            color: PEDESTAL_COLOR,
            pose: pose(
                UnitQuaternion::identity(),
                Vector3::new(self.center[0], self.center[1], 0.0),
            ),
            pose_mode: "tilted".to_owned(),
        }
    }
}

/// The pedestal kind of unseen pose: the object's base centre at `(x, y)`, its axis tilted
/// by U[0, [`pedestal_max_tilt`]] toward a uniform azimuth and turned by `psi` about itself,
/// standing with its base flat on the top of a 15 × 15 cm pedestal inclined by the same tilt
/// and centred under the base centre; the object's lowest point U[0, 7 cm] above the table
/// (the pedestal at least [`PEDESTAL_MIN_HEIGHT`] under the base centre). `None` when the
/// parts do not convert (the layout then fails).
fn tilted_on_pedestal(
    p: &Pending,
    x: f64,
    y: f64,
    psi: f64,
    rng: &mut impl Rng,
) -> Option<TiltedRest> {
    let max_tilt = pedestal_max_tilt(&p.parts)?;
    let tilt = rng.random_range(0.0..=max_tilt);
    let azimuth = rng.random_range(0.0..TAU);
    let raise = rng.random_range(0.0..=PEDESTAL_MAX_RAISE);
    let n = Vector3::new(
        tilt.sin() * azimuth.cos(),
        tilt.sin() * azimuth.sin(),
        tilt.cos(),
    );
    let rot = crate::geometry::z_to(&n) * yaw(psi);
    let pts: Vec<Point3<f64>> = p
        .parts
        .iter()
        .flat_map(|q| {
            let pose = q.pose;
            q.hull_points()
                .unwrap_or_default()
                .into_iter()
                .map(move |v| pose * v)
        })
        .collect();
    let zmin = pts.iter().map(|q| q.z).fold(f64::INFINITY, f64::min);
    // Lowest extent along the normal (the base, `zmin`, unless something reaches below it)
    // and lowest world height of the rotated object.
    let dmin = pts
        .iter()
        .map(|q| n.dot(&(rot * q.coords)))
        .fold(f64::INFINITY, f64::min);
    let low = pts
        .iter()
        .map(|q| (rot * q.coords).z)
        .fold(f64::INFINITY, f64::min);
    let base = rot * Vector3::new(0.0, 0.0, zmin);
    // Origin t = c − base − n (dmin − zmin) for the base centre c = (x, y, zc) on the plane;
    // its lowest point is then at low + t.z = raise.
    let zc = (raise - low + base.z + n.z * (dmin - zmin)).max(PEDESTAL_MIN_HEIGHT);
    let c = Vector3::new(x, y, zc);
    let t = c - base - n * (dmin - zmin);
    let fp = p
        .footprint(&rot)
        .cover_square_at([c.x - t.x, c.y - t.y], PEDESTAL_HALF);
    Some(TiltedRest {
        pose: pose(rot, t),
        footprint: fp,
        center: [c.x, c.y],
        height: zc,
        tilt,
        azimuth,
    })
}

/// Hull points of an inclined pedestal (object frame: the table top at z = 0): the square
/// `± half` clipped to where the top plane is above the table, at z = 0 and on the plane.
pub fn tilted_pedestal_points(
    half: [f64; 2],
    height: f64,
    tilt: f64,
    azimuth: f64,
) -> Vec<Point3<f64>> {
    let slope = tilt.tan();
    let top = |x: f64, y: f64| height - slope * (azimuth.cos() * x + azimuth.sin() * y);
    let square = [
        (-half[0], -half[1]),
        (half[0], -half[1]),
        (half[0], half[1]),
        (-half[0], half[1]),
    ];
    // Sutherland–Hodgman against top(x, y) >= 0.
    let mut poly = Vec::new();
    for k in 0..4 {
        let (a, b) = (square[k], square[(k + 1) % 4]);
        let (za, zb) = (top(a.0, a.1), top(b.0, b.1));
        if za >= 0.0 {
            poly.push(a);
        }
        if (za >= 0.0) != (zb >= 0.0) {
            let s = za / (za - zb);
            poly.push((a.0 + s * (b.0 - a.0), a.1 + s * (b.1 - a.1)));
        }
    }
    let mut pts = Vec::with_capacity(2 * poly.len());
    for (x, y) in poly {
        pts.push(Point3::new(x, y, 0.0));
        let z = top(x, y);
        if z > 1e-6 {
            pts.push(Point3::new(x, y, z));
        }
    }
    pts
}

fn pedestal(name: &str, x: f64, y: f64, height: f64) -> ObjectSpec {
    ObjectSpec {
        name: name.to_owned(),
        kind: ObjectKind::Pedestal {
            half_extents: [PEDESTAL_HALF, PEDESTAL_HALF],
            height,
        },
        role: Role::Environment,
        body: BodyKind::Fixed,
        visual_only: false,
        color: PEDESTAL_COLOR,
        pose: pose(UnitQuaternion::identity(), Vector3::new(x, y, 0.0)),
        pose_mode: "upright".to_owned(),
    }
}

/// A plinth under a raised shelf: a box the size of the shelf footprint.
fn plinth(shelf_spec: &ObjectSpec, s: &ShelfParams, height: f64) -> ObjectSpec {
    let t = shelf_spec.pose.translation.vector;
    ObjectSpec {
        name: "plinth_shelf".to_owned(),
        kind: ObjectKind::Pedestal {
            half_extents: [0.5 * s.width + s.thickness, 0.5 * s.depth + s.thickness],
            height,
        },
        role: Role::Environment,
        body: BodyKind::Fixed,
        visual_only: false,
        color: PEDESTAL_COLOR,
        pose: Isometry3::from_parts(
            nalgebra::Translation3::new(t.x, t.y, 0.0),
            shelf_spec.pose.rotation,
        ),
        pose_mode: "upright".to_owned(),
    }
}
