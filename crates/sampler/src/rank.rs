//! Energy-critic ranking of final samples (docs/METHOD.md §2.9).

use edf_lie::Se3;
use serde::{Deserialize, Serialize};

use crate::error::RankError;
use crate::field::EnergyField;

/// How many samples to discard at each end after sorting by energy.
///
/// The critic has no contrastive term, so the lowest energies are outliers the notebooks drop
/// (the paper's "too-low-energy outliers"); the highest are the worst poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RankConfig {
    /// Lowest-energy samples to drop (reference: 2).
    pub drop_lowest: usize,
    /// Highest-energy samples to drop (reference: 3 for mugs and bowls, 2 for bottles).
    pub drop_highest: usize,
}

impl Default for RankConfig {
    /// The mug and bowl notebooks: drop the 2 lowest and the 3 highest.
    fn default() -> Self {
        Self {
            drop_lowest: 2,
            drop_highest: 3,
        }
    }
}

impl RankConfig {
    /// The bottle notebook: drop the 2 lowest and the 2 highest.
    pub fn bottle() -> Self {
        Self {
            drop_lowest: 2,
            drop_highest: 2,
        }
    }

    /// Keeps every sample (sort only).
    pub fn keep_all() -> Self {
        Self {
            drop_lowest: 0,
            drop_highest: 0,
        }
    }
}

/// A kept sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RankedPose {
    /// The pose.
    pub pose: Se3,
    /// Its critic energy.
    pub energy: f64,
    /// Its index in the input.
    pub index: usize,
}

/// The indices of `energies` sorted ascending (ties in input order), without the
/// `drop_lowest` first and `drop_highest` last.
pub fn rank_energies(energies: &[f64], config: &RankConfig) -> Result<Vec<usize>, RankError> {
    let n = energies.len();
    if n < config.drop_lowest + config.drop_highest + 1 {
        return Err(RankError::TooFewSamples {
            samples: n,
            drop_lowest: config.drop_lowest,
            drop_highest: config.drop_highest,
        });
    }
    if let Some(index) = energies.iter().position(|e| !e.is_finite()) {
        return Err(RankError::NonFiniteEnergy {
            index,
            value: energies[index],
        });
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| energies[a].total_cmp(&energies[b]));
    Ok(order[config.drop_lowest..n - config.drop_highest].to_vec())
}

/// Evaluates the critic on `poses` and returns the kept poses by ascending energy.
pub fn rank_by_energy(
    poses: &[Se3],
    critic: &mut dyn EnergyField,
    config: &RankConfig,
) -> Result<Vec<RankedPose>, RankError> {
    // Check the count before paying for the critic.
    if poses.len() < config.drop_lowest + config.drop_highest + 1 {
        return Err(RankError::TooFewSamples {
            samples: poses.len(),
            drop_lowest: config.drop_lowest,
            drop_highest: config.drop_highest,
        });
    }
    let mut energies = vec![0.0; poses.len()];
    critic
        .energy(poses, &mut energies)
        .map_err(|source| RankError::Field { source })?;
    let kept = rank_energies(&energies, config)?;
    Ok(kept
        .into_iter()
        .map(|index| RankedPose {
            pose: poses[index],
            energy: energies[index],
            index,
        })
        .collect())
}
