//! Demonstration records (docs/METHOD.md §7): a pick step and a place step, each with a scene cloud,
//! a grasp cloud and one or more target end-effector poses; and datasets of them.

use std::collections::BTreeMap;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cloud::PointCloud;
use crate::pose::{self, PoseError};

/// Which step of a demonstration (docs/METHOD.md §1: two policies, pick then place).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StepKind {
    /// Step 0: grasp the object; the grasp cloud is the gripper alone.
    Pick,
    /// Step 1: put it down; the grasp cloud is the gripper plus the held object.
    Place,
}

impl StepKind {
    /// Both steps, in demonstration order.
    pub const ALL: [StepKind; 2] = [StepKind::Pick, StepKind::Place];

    /// `"pick"` or `"place"`, as in topic names.
    pub fn name(self) -> &'static str {
        match self {
            StepKind::Pick => "pick",
            StepKind::Place => "place",
        }
    }
}

impl std::fmt::Display for StepKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// An invalid demonstration step.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DemoError {
    /// The scene or grasp cloud has no points.
    #[error("{which} is empty (expected at least one point)")]
    EmptyCloud {
        /// `"scene_cloud"` or `"grasp_cloud"`.
        which: &'static str,
    },
    /// No target pose was given.
    #[error("target_poses is empty (expected at least one target end-effector pose)")]
    NoTargetPose,
    /// A target pose is invalid.
    #[error("target_poses[{index}]: {source}")]
    Pose {
        /// Index of the pose.
        index: usize,
        /// What is wrong with it.
        source: PoseError,
    },
    /// Mode labels do not match the target poses one to one.
    #[error("{modes} mode labels for {poses} target poses (expected one label per pose, or none)")]
    ModesLength {
        /// Number of target poses.
        poses: usize,
        /// Number of labels given.
        modes: usize,
    },
}

/// One step of a demonstration (edf_interface's `TargetPoseDemo`).
///
/// * `scene_cloud`: the scene in the **world** frame (metres, z up, table top at z = 0).
/// * `grasp_cloud`: the gripper (pick) or gripper plus held object (place) in the
///   **end-effector (TCP) frame**.
/// * `target_poses`: one or more target TCP poses `T_world_tcp` (several when the demonstrator
///   gives several valid modes), stored with `qw ≥ 0`.
/// * `modes`: optional latent-mode labels, one per target pose (for example `"rim"` or
///   `"handle"`), for coverage metrics; empty when unknown.
///
/// **Invariants:** both clouds non-empty, at least one target pose, every pose finite with a
/// unit quaternion and `qw ≥ 0`, `modes` empty or as long as `target_poses`.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoStep {
    scene_cloud: PointCloud,
    grasp_cloud: PointCloud,
    target_poses: Vec<Isometry3<f64>>,
    modes: Vec<String>,
}

impl DemoStep {
    /// Validates and builds a step without mode labels. Quaternions with `qw < 0` are negated to
    /// the canonical sign (the same rotation; no other bit changes).
    ///
    /// # Errors
    /// [`DemoError::EmptyCloud`], [`DemoError::NoTargetPose`], or [`DemoError::Pose`] for a
    /// non-finite pose or a quaternion whose norm is off by more than
    /// [`pose::UNIT_QUATERNION_TOLERANCE`].
    pub fn try_new(
        scene_cloud: PointCloud,
        grasp_cloud: PointCloud,
        target_poses: Vec<Isometry3<f64>>,
    ) -> Result<Self, DemoError> {
        if scene_cloud.is_empty() {
            return Err(DemoError::EmptyCloud {
                which: "scene_cloud",
            });
        }
        if grasp_cloud.is_empty() {
            return Err(DemoError::EmptyCloud {
                which: "grasp_cloud",
            });
        }
        if target_poses.is_empty() {
            return Err(DemoError::NoTargetPose);
        }
        let mut canonical = Vec::with_capacity(target_poses.len());
        for (index, p) in target_poses.iter().enumerate() {
            let c = pose::canonicalize(p);
            pose::validate(&c).map_err(|source| DemoError::Pose { index, source })?;
            canonical.push(c);
        }
        Ok(Self {
            scene_cloud,
            grasp_cloud,
            target_poses: canonical,
            modes: Vec::new(),
        })
    }

    /// The step with one latent-mode label per target pose (an empty vector clears them).
    ///
    /// # Errors
    /// [`DemoError::ModesLength`] when `modes` is neither empty nor as long as the target poses.
    pub fn with_modes(mut self, modes: Vec<String>) -> Result<Self, DemoError> {
        if !modes.is_empty() && modes.len() != self.target_poses.len() {
            return Err(DemoError::ModesLength {
                poses: self.target_poses.len(),
                modes: modes.len(),
            });
        }
        self.modes = modes;
        Ok(self)
    }

    /// The scene, world frame.
    pub fn scene_cloud(&self) -> &PointCloud {
        &self.scene_cloud
    }

    /// The grasp cloud, end-effector (TCP) frame.
    pub fn grasp_cloud(&self) -> &PointCloud {
        &self.grasp_cloud
    }

    /// Target TCP poses `T_world_tcp`, at least one, `qw ≥ 0`.
    pub fn target_poses(&self) -> &[Isometry3<f64>] {
        &self.target_poses
    }

    /// Latent-mode labels, one per target pose, or empty.
    pub fn modes(&self) -> &[String] {
        &self.modes
    }

    /// Takes the step apart into `(scene_cloud, grasp_cloud, target_poses, modes)` without
    /// copying the clouds.
    pub fn into_parts(self) -> (PointCloud, PointCloud, Vec<Isometry3<f64>>, Vec<String>) {
        (
            self.scene_cloud,
            self.grasp_cloud,
            self.target_poses,
            self.modes,
        )
    }
}

/// Where a demonstration comes from. Free-form strings, written verbatim to the dataset file.
///
/// `extra` holds anything else the producer wants to keep (a serialized scene spec, the
/// simulator version, ...); keys are kept in sorted order, so files do not depend on insertion
/// order.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DemoMeta {
    /// Task name, for example `"mug_on_hanger"`.
    pub task: String,
    /// Scenario, for example `"default"`.
    pub scenario: String,
    /// Split, for example `"train"`.
    pub split: String,
    /// Episode index within `(task, scenario, split)`.
    pub episode: u64,
    /// Index of the object instance (procedural parameter set) used.
    pub instance: u64,
    /// Seed of the episode's RNG.
    pub seed: u64,
    /// Further key/value pairs.
    pub extra: BTreeMap<String, String>,
}

/// One demonstration: its provenance, a pick step and a place step.
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstration {
    /// Provenance.
    pub meta: DemoMeta,
    /// Step 0.
    pub pick: DemoStep,
    /// Step 1.
    pub place: DemoStep,
}

impl Demonstration {
    /// The step of the given kind.
    pub fn step(&self, kind: StepKind) -> &DemoStep {
        match kind {
            StepKind::Pick => &self.pick,
            StepKind::Place => &self.place,
        }
    }
}

/// Dataset-level metadata.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Dataset name, for example `"mug_on_hanger/train"`.
    pub name: String,
    /// Further key/value pairs (sorted by key).
    pub extra: BTreeMap<String, String>,
}

/// A list of demonstrations plus metadata; one MCAP file on disk (see [`crate::mcap_io`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dataset {
    /// Dataset-level metadata.
    pub meta: DatasetMeta,
    /// The demonstrations, in order.
    pub demos: Vec<Demonstration>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};

    fn cloud() -> PointCloud {
        PointCloud::try_new(vec![Point3::new(0.0, 0.0, 0.0)], vec![[0.5; 3]], None).unwrap()
    }

    #[test]
    fn step_validation() {
        let id = Isometry3::identity();
        assert_eq!(
            DemoStep::try_new(PointCloud::empty(), cloud(), vec![id]),
            Err(DemoError::EmptyCloud {
                which: "scene_cloud"
            })
        );
        assert_eq!(
            DemoStep::try_new(cloud(), PointCloud::empty(), vec![id]),
            Err(DemoError::EmptyCloud {
                which: "grasp_cloud"
            })
        );
        assert_eq!(
            DemoStep::try_new(cloud(), cloud(), vec![]),
            Err(DemoError::NoTargetPose)
        );
        let not_unit = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::new_unchecked(Quaternion::new(2.0, 0.0, 0.0, 0.0)),
        );
        assert!(matches!(
            DemoStep::try_new(cloud(), cloud(), vec![id, not_unit]),
            Err(DemoError::Pose {
                index: 1,
                source: PoseError::NotUnit { .. }
            })
        ));
        let step = DemoStep::try_new(cloud(), cloud(), vec![id, id]).unwrap();
        assert_eq!(
            step.clone().with_modes(vec!["rim".into()]),
            Err(DemoError::ModesLength { poses: 2, modes: 1 })
        );
        let step = step
            .with_modes(vec!["rim".into(), "handle".into()])
            .unwrap();
        assert_eq!(step.modes().len(), 2);
        let (scene, grasp, poses, modes) = step.into_parts();
        assert_eq!((scene.len(), grasp.len(), poses.len()), (1, 1, 2));
        assert_eq!(modes, ["rim", "handle"]);
    }

    #[test]
    fn step_canonicalizes_quaternion_sign() {
        let neg = Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            UnitQuaternion::new_unchecked(Quaternion::new(-0.6, 0.0, 0.8, 0.0)),
        );
        let step = DemoStep::try_new(cloud(), cloud(), vec![neg]).unwrap();
        let q = step.target_poses()[0].rotation.quaternion();
        assert_eq!((q.w, q.i, q.j, q.k), (0.6, -0.0, -0.8, -0.0));
    }
}
