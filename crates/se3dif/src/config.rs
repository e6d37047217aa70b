//! Configuration structs (serde) and the `paper` and `cpu` presets.
//!
//! Lengths named `*_m` are metres. Everything else that is a length is in the model's internal
//! unit, metres × [`Se3DifConfig::coord_scale`] (the reference scales its ACRONYM meshes,
//! clouds, SDF values and grasp translations by 8; we scale metres by the same 8, so the
//! reference's noise schedule, SDF clip and sampler step sizes apply unchanged in internal
//! units).

use serde::{Deserialize, Serialize};

use crate::error::{Result, Se3DifError};

/// How far (m, along z) the reference's end-effector frame (the Panda hand frame of ACRONYM)
/// sits behind our TCP frame (`fixtures/gripper`: TCP 0.105 m in front of the palm). The same
/// constant as `edf-model`'s `REFERENCE_HAND_TO_TCP_CM`, repeated here so this crate does not
/// depend on `edf-model`.
pub const REFERENCE_HAND_TO_TCP_M: f64 = 0.105;

/// The VN-ResNet-PointNet encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Neighbours of the kNN graph (the point itself included, as `topk` does in the reference).
    pub k: usize,
    /// Vector channels of the first layer `conv_pos` (128 in the reference).
    pub conv_channels: usize,
    /// Hidden vector channels of the ResNet blocks (`hidden_dim`, 128 in the reference).
    pub hidden: usize,
    /// Number of VN ResNet blocks (5 in the reference).
    pub blocks: usize,
    /// Vector channels of the latent (44: a latent of 44 × 3 = 132 numbers).
    pub latent_channels: usize,
}

/// The DeepSDF-style feature network `ψ(x, t, z)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureNetConfig {
    /// Width of the hidden layers (512).
    pub hidden: usize,
    /// Number of hidden layers (8).
    pub layers: usize,
    /// The hidden layer whose input is re-concatenated with the network input (4).
    pub latent_in: usize,
    /// Width of the position and time embeddings (`enc_dim`, 132).
    pub embed_dim: usize,
    /// Standard deviation of the fixed Gaussian-Fourier frequencies (30).
    pub fourier_scale: f64,
    /// Output channels per point; channel 0 is the SDF (7).
    pub out_dim: usize,
    /// Dropout after every hidden layer during training (0.2).
    pub dropout: f64,
    /// Dropout of the latent rows during training (0.2, hard-coded in the reference).
    pub latent_dropout: f64,
    /// Weight normalization of the hidden layers (true).
    pub weight_norm: bool,
}

/// The energy head `30 × 7 → hidden → LayerNorm → ReLU → 1`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnergyHeadConfig {
    /// Hidden width (512).
    pub hidden: usize,
}

/// The gripper query points `q_j`, mapped to the scene by the pose: `x_j = R q_j + t`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QueryConfig {
    /// Number of points (30).
    pub count: usize,
    /// Centre of the box they are drawn in, TCP frame, metres.
    pub center_m: [f64; 3],
    /// Half extents of that box, metres.
    pub half_extent_m: [f64; 3],
    /// Seed of the uniform draw (the points are a fixed function of the configuration).
    pub seed: u64,
}

/// The variance-exploding noise schedule `σ(t)² = (b^{2t} − 1) / (2 ln b)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseConfig {
    /// The base `b` (0.5).
    pub base: f64,
    /// Smallest training time (1e-5); `t ~ U(t_min, 1)`.
    pub t_min: f64,
}

/// The whole model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Se3DifConfig {
    /// Internal unit = metres × this (8).
    pub coord_scale: f64,
    /// The scene encoder (and, for place, the grasp-cloud encoder).
    pub encoder: EncoderConfig,
    /// The feature network.
    pub feature: FeatureNetConfig,
    /// The energy head.
    pub energy: EnergyHeadConfig,
    /// The gripper query points.
    pub queries: QueryConfig,
    /// The noise schedule.
    pub noise: NoiseConfig,
    /// Place variant (our adaptation): a second encoder of the grasp cloud, in the gripper
    /// frame, whose latent is concatenated to the scene latent.
    pub place: bool,
}

impl Se3DifConfig {
    /// The reference's PoiNt-SE(3)-DiF hyperparameters (`multiobject_p_graspdif`), in our frame
    /// and units: encoder width 128 × 5 blocks, latent 44 × 3, feature net 8 × 512 with the
    /// latent re-injected at layer 4, head 512, 30 query points in the reference's box
    /// `loc (0, 0, 0.5)`, `scale (0.7, 0.5, 0.7)` (internal units), i.e. centre 0.0625 m in front
    /// of the hand frame = 0.0425 m behind the TCP.
    pub fn paper(place: bool) -> Self {
        let s = 8.0;
        Self {
            coord_scale: s,
            encoder: EncoderConfig {
                k: 20,
                conv_channels: 128,
                hidden: 128,
                blocks: 5,
                latent_channels: 44,
            },
            feature: FeatureNetConfig {
                hidden: 512,
                layers: 8,
                latent_in: 4,
                embed_dim: 132,
                fourier_scale: 30.0,
                out_dim: 7,
                dropout: 0.2,
                latent_dropout: 0.2,
                weight_norm: true,
            },
            energy: EnergyHeadConfig { hidden: 512 },
            queries: QueryConfig {
                count: 30,
                // 0.5 / 8 − 0.105, written out so that the JSON config round-trips exactly.
                center_m: [0.0, 0.0, -0.0425],
                half_extent_m: [0.7 / s, 0.5 / s, 0.7 / s],
                seed: 0,
            },
            noise: NoiseConfig {
                base: 0.5,
                t_min: 1e-5,
            },
            place,
        }
    }

    /// A smaller model for CPU training: encoder width 64, feature net 4 × 256 (4 × 384 for
    /// place, whose input `264 + 64 + 3` must fit under the width for the latent
    /// re-injection), latent at layer 2, embeddings 64, head 256. Everything else as
    /// [`Se3DifConfig::paper`].
    pub fn cpu(place: bool) -> Self {
        let mut c = Self::paper(place);
        c.encoder.conv_channels = 64;
        c.encoder.hidden = 64;
        c.feature.hidden = if place { 384 } else { 256 };
        c.feature.layers = 4;
        c.feature.latent_in = 2;
        c.feature.embed_dim = 64;
        c.energy.hidden = 256;
        c
    }

    /// Numbers of the latent: `latent_channels × 3`, twice for place.
    pub fn latent_dim(&self) -> usize {
        let one = self.encoder.latent_channels * 3;
        if self.place { 2 * one } else { one }
    }

    /// Checks the configuration.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(Se3DifError::Config(m.to_string()));
        if !(self.coord_scale.is_finite() && self.coord_scale > 0.0) {
            return bad("coord_scale must be positive");
        }
        let e = &self.encoder;
        if e.k == 0 || e.conv_channels == 0 || e.hidden == 0 || e.blocks == 0 {
            return bad("encoder sizes must be positive");
        }
        if e.latent_channels == 0 {
            return bad("latent_channels must be positive");
        }
        let f = &self.feature;
        if f.hidden == 0 || f.layers < 2 || f.embed_dim < 2 || !f.embed_dim.is_multiple_of(2) {
            return bad("feature net: hidden > 0, layers ≥ 2, embed_dim even ≥ 2");
        }
        if f.latent_in == 0 || f.latent_in >= f.layers {
            return bad("feature net: 0 < latent_in < layers");
        }
        if f.hidden <= self.feature_input_dim() {
            return bad("feature net: hidden must exceed the input width (latent re-injection)");
        }
        if f.out_dim == 0 {
            return bad("feature net: out_dim must be positive");
        }
        if !(0.0..1.0).contains(&f.dropout) || !(0.0..1.0).contains(&f.latent_dropout) {
            return bad("dropout rates must lie in [0, 1)");
        }
        if self.energy.hidden == 0 || self.queries.count == 0 {
            return bad("energy head and query count must be positive");
        }
        let n = &self.noise;
        if !(n.base > 0.0 && n.base < 1.0 && n.t_min > 0.0 && n.t_min < 1.0) {
            return bad("noise: 0 < base < 1 and 0 < t_min < 1");
        }
        Ok(())
    }

    /// Width of the feature net's input `[z, embed(x) + embed(t), x]`.
    pub fn feature_input_dim(&self) -> usize {
        self.latent_dim() + self.feature.embed_dim + 3
    }
}

/// Training hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Adam learning rate of the encoder(s) (5e-4).
    pub lr_encoder: f64,
    /// Adam learning rate of the feature net (1e-3).
    pub lr_feature: f64,
    /// Adam learning rate of the energy head (1e-3).
    pub lr_head: f64,
    /// Noisy poses per step (200 per object in the reference).
    pub poses_per_step: usize,
    /// SDF samples per step (1000 per object in the reference).
    pub sdf_points_per_step: usize,
    /// Scene points fed to the encoder per step, drawn without replacement (1000).
    pub cloud_points: usize,
    /// SDF clip, internal units (0.6).
    pub sdf_clip: f64,
    /// Factor on the denoising loss (the reference divides it by 10).
    pub score_loss_scale: f64,
    /// Factor on the SDF loss (1).
    pub sdf_loss_weight: f64,
    /// Rotate each step's scene, poses and SDF samples by a Haar-random rotation about the
    /// scene centroid.
    pub augment_rotation: bool,
}

impl TrainConfig {
    /// The reference's values.
    pub fn paper() -> Self {
        Self {
            lr_encoder: 5e-4,
            lr_feature: 1e-3,
            lr_head: 1e-3,
            poses_per_step: 200,
            sdf_points_per_step: 1000,
            cloud_points: 1000,
            sdf_clip: 0.6,
            score_loss_scale: 0.1,
            sdf_loss_weight: 1.0,
            augment_rotation: true,
        }
    }

    /// The CPU preset: 64 noisy poses and 500 SDF samples per step.
    pub fn cpu() -> Self {
        Self {
            poses_per_step: 64,
            sdf_points_per_step: 500,
            ..Self::paper()
        }
    }

    /// Checks the configuration.
    pub fn validate(&self) -> Result<()> {
        let ok = [self.lr_encoder, self.lr_feature, self.lr_head]
            .iter()
            .all(|l| l.is_finite() && *l >= 0.0);
        if !ok {
            return Err(Se3DifError::Config("learning rates must be ≥ 0".into()));
        }
        if self.poses_per_step == 0 || self.cloud_points == 0 {
            return Err(Se3DifError::Config(
                "poses_per_step and cloud_points must be positive".into(),
            ));
        }
        if !(self.sdf_clip.is_finite() && self.score_loss_scale >= 0.0) {
            return Err(Se3DifError::Config("bad loss constants".into()));
        }
        Ok(())
    }
}

/// Annealed Langevin sampling (the reference's `Grasp_AnnealedLD`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LangevinConfig {
    /// Annealed steps `T` (70): phase `τ_i = (T − i)/T + ε`.
    pub annealed_steps: usize,
    /// Noise-free steps at `τ = ε` afterwards (50).
    pub final_steps: usize,
    /// Langevin updates per step (2).
    pub inner_steps: usize,
    /// `α` of the step `c_i = α σ(τ_i)² / σ(ε)²` (1e-3).
    pub alpha: f64,
    /// `ε` (1e-3).
    pub eps: f64,
    /// Step size of the noise-free steps (0.003 in the reference code).
    pub final_step: f64,
    /// Scale of the Langevin noise, `√c · noise_std · n` (0.5).
    pub noise_std: f64,
    /// Standard deviation of the initial translations about the scene centroid, internal units
    /// (1, the reference's `randn`).
    pub init_translation_std: f64,
}

impl Default for LangevinConfig {
    fn default() -> Self {
        Self {
            annealed_steps: 70,
            final_steps: 50,
            inner_steps: 2,
            alpha: 1e-3,
            eps: 1e-3,
            final_step: 3e-3,
            noise_std: 0.5,
            init_translation_std: 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_round_trip_through_json() {
        for place in [false, true] {
            for c in [Se3DifConfig::paper(place), Se3DifConfig::cpu(place)] {
                c.validate().unwrap();
                let back: Se3DifConfig =
                    serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
                assert_eq!(back, c);
            }
        }
        let p = Se3DifConfig::paper(false);
        assert_eq!(p.latent_dim(), 132);
        assert_eq!(Se3DifConfig::paper(true).latent_dim(), 264);
        assert!((p.queries.center_m[2] - (0.5 / 8.0 - REFERENCE_HAND_TO_TCP_M)).abs() < 1e-15);
        TrainConfig::paper().validate().unwrap();
        TrainConfig::cpu().validate().unwrap();
    }

    #[test]
    fn validation_rejects_inconsistent_sizes() {
        let mut c = Se3DifConfig::cpu(false);
        c.feature.latent_in = c.feature.layers;
        assert!(c.validate().is_err());
        let mut c = Se3DifConfig::cpu(false);
        c.feature.hidden = c.feature_input_dim();
        assert!(c.validate().is_err());
        let mut c = Se3DifConfig::cpu(false);
        c.noise.base = 1.5;
        assert!(c.validate().is_err());
    }
}
