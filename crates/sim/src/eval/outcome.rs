//! What the evaluator reports: the failure labels and the outcomes of the pick, the place,
//! the legacy z-drop, a step and an episode.

use serde::{Deserialize, Serialize};

/// Why a pick failed (docs/BENCHMARK_DESIGN.md §3.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PickFailure {
    /// A gripper collider penetrates the scene by more than 2 mm at the pre-grasp pose.
    PregraspCollision,
    /// The gripper penetrates the fixed environment by more than 5 mm on the approach.
    ApproachCollision,
    /// Not both fingers on the target after closing.
    NoGrasp,
    /// Both fingers on another object.
    WrongObject,
    /// Lost during the lift.
    DroppedLift,
    /// Lost during the shake.
    DroppedShake,
    /// Held, but moved in the hand beyond the slip thresholds.
    Slipped,
}

impl PickFailure {
    /// The snake-case label.
    pub fn label(self) -> &'static str {
        match self {
            PickFailure::PregraspCollision => "pregrasp_collision",
            PickFailure::ApproachCollision => "approach_collision",
            PickFailure::NoGrasp => "no_grasp",
            PickFailure::WrongObject => "wrong_object",
            PickFailure::DroppedLift => "dropped_lift",
            PickFailure::DroppedShake => "dropped_shake",
            PickFailure::Slipped => "slipped",
        }
    }
}

/// Why a place failed (docs/BENCHMARK_DESIGN.md §3.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaceFailure {
    /// Object or gripper more than 5 mm inside the environment at the place pose.
    PlacePenetration,
    /// The object left with the retreating gripper.
    StuckInGripper,
    /// Still moving or creeping at the end of the settle.
    Unstable,
    /// Touches the table, the floor or a pedestal.
    Fell,
    /// Rests on a distractor, another object or another target.
    WrongSupport,
    /// Mug: not touching a peg, or the peg does not pass through the handle loop.
    NotByHandle,
    /// Bowl: tilted against the dish normal or upside down.
    Orientation,
    /// Bowl: centre farther than half the dish radius from the dish centre.
    OffCenter,
    /// Bowl: less than 80 % of the bowl–dish normal impulse is vertical.
    Leaning,
    /// Bowl or bottle: not touching its target.
    NotOnTarget,
    /// Bottle: more than 15° from upright, or upside down.
    Tilt,
    /// Bottle: base centre not inside a board with a 1 cm margin.
    OffBoard,
    /// Bottle: touches a second board.
    WrongLevel,
}

impl PlaceFailure {
    /// The snake-case label.
    pub fn label(self) -> &'static str {
        match self {
            PlaceFailure::PlacePenetration => "place_penetration",
            PlaceFailure::StuckInGripper => "stuck_in_gripper",
            PlaceFailure::Unstable => "unstable",
            PlaceFailure::Fell => "fell",
            PlaceFailure::WrongSupport => "wrong_support",
            PlaceFailure::NotByHandle => "not_by_handle",
            PlaceFailure::Orientation => "orientation",
            PlaceFailure::OffCenter => "off_center",
            PlaceFailure::Leaning => "leaning",
            PlaceFailure::NotOnTarget => "not_on_target",
            PlaceFailure::Tilt => "tilt",
            PlaceFailure::OffBoard => "off_board",
            PlaceFailure::WrongLevel => "wrong_level",
        }
    }
}

/// Result of the pick test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PickOutcome {
    /// `None` on success.
    pub failure: Option<PickFailure>,
    /// Deepest gripper penetration at the pre-grasp pose (m).
    pub pregrasp_penetration: f64,
    /// Deepest gripper–environment penetration on the approach (m).
    pub approach_penetration: f64,
    /// In-hand slip between the end of the lift and the end of the shake (m; NaN when the
    /// test stopped earlier).
    pub slip_translation: f64,
    /// In-hand slip (rad; NaN when the test stopped earlier).
    pub slip_rotation: f64,
    /// Arm mode: the smallest clearance of the arm's motion from the scene's true geometry
    /// (m; [`ArmSweep`](super::ArmSweep); absent with a floating gripper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_clearance: Option<f64>,
    /// Arm mode: how the simulated arm followed its trajectory to the pre-grasp
    /// ([`ArmMotion`](super::ArmMotion); absent with a floating gripper).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_tracking: Option<super::ArmTracking>,
}

impl PickOutcome {
    /// Whether the pick succeeded.
    pub fn success(&self) -> bool {
        self.failure.is_none()
    }
}

/// Result of the legacy z-drop test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZDropOutcome {
    /// The object stayed above the table top with table, floor, pedestals and gripper gone.
    pub success: bool,
    /// Height of the object origin after 2 s (m).
    pub final_z: f64,
}

/// Result of the place test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaceOutcome {
    /// `None` on success.
    pub failure: Option<PlaceFailure>,
    /// No collision-free pre-place sweep was found; the gripper was teleported to the place
    /// pose (not a failure by itself).
    pub no_free_approach: bool,
    /// Deepest object/gripper–environment penetration at the place pose (m).
    pub penetration: f64,
    /// The object's final pose, `(qw, qx, qy, qz, x, y, z)`.
    pub final_pose: [f64; 7],
    /// The task relation (step 6 of the place test) judged on the final state even when an
    /// earlier check (`unstable`, `fell`, `wrong_support`) failed first: `None` when it holds or
    /// was never judged (`place_penetration`, `stuck_in_gripper`). Diagnostic only; `failure`
    /// is the verdict.
    #[serde(default)]
    pub relation_failure: Option<PlaceFailure>,
    /// Legacy z-drop on the snapshot at the place pose.
    pub zdrop: ZDropOutcome,
}

impl PlaceOutcome {
    /// Whether the place succeeded.
    pub fn success(&self) -> bool {
        self.failure.is_none()
    }
}

/// One pick-and-place step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// The pick.
    pub pick: PickOutcome,
    /// The place (only when the pick succeeded).
    pub place: Option<PlaceOutcome>,
}

impl StepOutcome {
    /// Pick and place both succeeded.
    pub fn success(&self) -> bool {
        self.pick.success() && self.place.as_ref().is_some_and(PlaceOutcome::success)
    }

    /// The step's failure label (the pick's, else the place's), if any.
    pub fn failure_label(&self) -> Option<&'static str> {
        self.pick.failure.map(|f| f.label()).or_else(|| {
            self.place
                .as_ref()
                .and_then(|p| p.failure.map(|f| f.label()))
        })
    }
}

/// Every step of an episode (steps after a failed one are not run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Episode index.
    pub index: u64,
    /// Steps in order.
    pub steps: Vec<StepOutcome>,
    /// Number of steps the task has.
    pub n_steps: usize,
    /// The scripted oracle found no interference-free pose for a step (labelled
    /// `oracle_no_pose`; an oracle failure, not an evaluator one).
    pub oracle_infeasible: bool,
    /// An arm-mode policy found no trajectory for a step's pick (absent without an arm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arm_failure: Option<ArmFailure>,
}

/// Why an arm-mode policy could not execute a pose: the arm's failure labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmFailure {
    /// No candidate pose (or its pre-grasp) has an IK solution within the joint limits.
    IkInfeasible,
    /// Every trajectory found comes closer to the scene than allowed.
    ArmCollision,
    /// Every trajectory found leaves the joint position or velocity limits.
    JointLimit,
    /// The executed trajectory's arm penetrates a body of the scene's true geometry (the
    /// planner, which sees only the observed cloud, found it clear).
    ArmContact,
}

impl ArmFailure {
    /// Every arm failure, in declaration order.
    pub const ALL: [ArmFailure; 4] = [
        ArmFailure::IkInfeasible,
        ArmFailure::ArmCollision,
        ArmFailure::JointLimit,
        ArmFailure::ArmContact,
    ];

    /// The failure label of the report.
    pub fn label(self) -> &'static str {
        match self {
            ArmFailure::IkInfeasible => "ik_infeasible",
            ArmFailure::ArmCollision => "arm_collision",
            ArmFailure::JointLimit => "joint_limit",
            ArmFailure::ArmContact => "arm_contact",
        }
    }
}

impl EpisodeOutcome {
    /// Every step's pick succeeded.
    pub fn pick_success(&self) -> bool {
        self.steps.len() == self.n_steps && self.steps.iter().all(|s| s.pick.success())
    }

    /// Every step succeeded.
    pub fn place_success(&self) -> bool {
        self.steps.len() == self.n_steps && self.steps.iter().all(StepOutcome::success)
    }

    /// Every step's z-drop succeeded (the legacy metric).
    pub fn zdrop_success(&self) -> bool {
        self.steps.len() == self.n_steps
            && self
                .steps
                .iter()
                .all(|s| s.place.as_ref().is_some_and(|p| p.zdrop.success))
    }

    /// The first failure label, if any.
    pub fn failure_label(&self) -> Option<&'static str> {
        if self.steps.iter().all(StepOutcome::success) {
            if let Some(f) = self.arm_failure {
                return Some(f.label());
            }
            if self.oracle_infeasible {
                return Some("oracle_no_pose");
            }
        }
        self.steps.iter().find_map(StepOutcome::failure_label)
    }
}
