//! Serializable configuration of the model and of training, with the `reference` and `cpu`
//! presets (docs/METHOD.md §4–5).
//!
//! Lengths inside [`ModelConfig`] (radii, query points, `lin_mult`) are in the model's internal
//! unit, set by [`PreprocessConfig::unit_per_metre`] (100: centimetres, as the reference);
//! [`PreprocessConfig`] and [`TrainConfig::contact_radius_m`] are in metres, like the data.

use edf_sampler::times::{self, TimeRange};
use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// Which policy a model serves: the workspace's one pick/place kind, `edf-data`'s
/// [`StepKind`](edf_data::StepKind) (serialized `"pick"` / `"place"`). Picking: the grasp side
/// is a few learned static query points (docs/METHOD.md §3.5); placing: the grasp side is
/// encoded from the grasp cloud (gripper plus held object).
pub use edf_data::StepKind as Task;

/// Which stage of the low→high-resolution cascade a model serves (docs/METHOD.md §2.8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Resolution {
    /// Large diffusion times (coarse, global context).
    Low,
    /// Small diffusion times (fine, local).
    High,
}

/// Preset sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The reference implementation's real-robot sizes (docs/METHOD.md §4).
    Reference,
    /// Shrunk sizes for training on a 2-core CPU (see [`ModelConfig::preset`]).
    Cpu,
}

/// An axis-aligned box `[min, max]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoxBounds {
    /// Lower corner.
    pub min: [f64; 3],
    /// Upper corner.
    pub max: [f64; 3],
}

impl BoxBounds {
    /// Whether `p` lies in the closed box.
    pub fn contains(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }
}

/// Preprocessing of the scene and grasp clouds (docs/METHOD.md §1, §4 "preprocessing").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PreprocessConfig {
    /// Workspace box (metres, world frame) the scene cloud is cropped to; `None` keeps all.
    pub scene_crop_m: Option<BoxBounds>,
    /// Voxel size (metres) of the downsampling of both clouds; `None` skips it.
    pub voxel_size_m: Option<f64>,
    /// Internal length units per metre (100: the model works in centimetres, as the reference).
    pub unit_per_metre: f64,
}

/// The multiscale equivariant encoder of a point cloud (docs/METHOD.md §3.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Input feature irreps (`3x0e`: RGB).
    pub irreps_input: String,
    /// Embedding irreps per scale.
    pub irreps_emb: Vec<String>,
    /// Output irreps of every scale (the field's source features).
    pub irreps_out: String,
    /// FPS pooling ratio per scale (of the current points).
    pub pool_ratio: Vec<f64>,
    /// Graph radius per scale (internal units); `None` means `r_{n−1}/√pool_ratio[n]`.
    pub radius: Vec<Option<f64>>,
    /// Equiformer blocks per scale (the first one is the pooling block).
    pub n_layers: Vec<usize>,
    /// Blocks on the coarsest graph after the down path.
    pub n_layers_midstream: usize,
    /// Run the U-Net's up path (coarse-to-fine blocks and skips); `false` keeps the down path
    /// only (like the reference's `ForwardOnlyFeatureExtractor` for one scale).
    pub up_path: bool,
    /// Radial MLP widths per scale; the first entry is the number of radial basis functions.
    pub fc_neurons: Vec<Vec<usize>>,
    /// Attention heads.
    pub num_heads: usize,
    /// Feed-forward mid multiplier (`irreps_mlp_mid`).
    pub mlp_mid_mul: usize,
    /// Neighbour cap of the radius graphs.
    pub max_neighbors: usize,
}

/// Time conditioning of a tensor field (docs/METHOD.md §3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimeEmbeddingConfig {
    /// `time_emb_mlp`: sinusoidal width, then MLP widths (e.g. `[256, 128, 64]`).
    pub widths: Vec<usize>,
    /// `max_time` scaling the sinusoid.
    pub max_time: f64,
}

/// The multiscale tensor field evaluating features at arbitrary points (docs/METHOD.md §3.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FieldConfig {
    /// Bipartite radius per scale (internal units); `None`: connect to all points of the scale.
    pub r_cluster: Vec<Option<f64>>,
    /// Width of the length encoding.
    pub length_emb_dim: usize,
    /// `max_val` of the sinusoidal length encoding of infinite scales (internal units).
    pub infinite_length_max: f64,
    /// Radial MLP hidden widths after the edge-scalar width `F = length_emb_dim + time dim`.
    pub fc_hidden: Vec<usize>,
    /// Time conditioning of the edge scalars; `None` for time-independent fields.
    pub time: Option<TimeEmbeddingConfig>,
    /// `r_mincut_nonscalar_sh` (internal units): `l > 0` harmonics rise from `0.2·r` to `r`.
    pub r_mincut_nonscalar_sh: f64,
    /// Embedding irreps of the field's Equiformer block.
    pub irreps_emb: String,
    /// Output irreps.
    pub irreps_out: String,
    /// Attention heads.
    pub num_heads: usize,
    /// Feed-forward mid multiplier.
    pub mlp_mid_mul: usize,
    /// Neighbour cap of the bipartite search.
    pub max_neighbors: usize,
}

/// The grasp side: where the query points and their features come from (docs/METHOD.md §3.5).
// A config value built once per model; boxing would only complicate its JSON shape.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryConfig {
    /// Learned static query points (end-effector frame, internal units) with learned features
    /// (`N(0,1)` init) and weights `sigmoid(θ)` (pick).
    Static {
        /// The fixed query points.
        points: Vec<[f64; 3]>,
    },
    /// FPS query points of the grasp cloud with features and weights from a grasp encoder
    /// (place).
    Grasp {
        /// Box (end-effector frame, internal units) the grasp cloud is cropped to before FPS.
        crop: Option<BoxBounds>,
        /// FPS ratio giving the query points.
        fps_ratio: f64,
        /// The grasp-cloud encoder.
        encoder: EncoderConfig,
        /// The feature field ψ(q | O_e) (and, with a `64x0e`-style scalar output, the weight
        /// pre-embedding); must have `time: None`.
        field: FieldConfig,
        /// Width of the scalar weight pre-embedding.
        weight_emb_dim: usize,
    },
}

/// Scene keypoints, the scene side of the reference's `PointAttentiveScoreModel` (docs/METHOD.md
/// §3.6, its simulation low-resolution models): FPS keypoints of the scene cloud get features
/// and weights `w ∈ (0, 1)` from fields over the encoder's scales (as the place queries do from
/// the grasp cloud), and the score field reads from these keypoints alone, its attention weights
/// multiplied by the keypoints' weights after the softmax (`use_src_point_attn`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneKeypointConfig {
    /// FPS ratio of the scene cloud giving the keypoints (the reference's 0.05; bottle 0.01).
    pub fps_ratio: f64,
    /// The keypoint feature field over the encoder's scales (its weight field is the same with
    /// `weight_emb_dim`x0e output); must have `time: None`.
    pub field: FieldConfig,
    /// Width of the scalar weight pre-embedding.
    pub weight_emb_dim: usize,
}

/// The orbital lever of the angular score (docs/METHOD.md §2.6, §11 item 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OrbitalLever {
    /// `A·q/L`: the physical score is exactly right-equivariant for any `A` (default).
    AngMultOverLinMult,
    /// `q/L`, the reference code's behaviour (exact only for `A = 1`).
    Reference,
}

/// The score head (docs/METHOD.md §2.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeadConfig {
    /// Number of type-1 vectors each head averages (`n_irreps_prescore`, 32).
    pub n_vectors: usize,
    /// Orbital lever.
    pub lever: OrbitalLever,
}

/// The full model configuration; serialized beside every checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Pick or place.
    pub task: Task,
    /// Low- or high-resolution stage.
    pub resolution: Resolution,
    /// Preprocessing (metres).
    pub preprocess: PreprocessConfig,
    /// Scene encoder.
    pub encoder: EncoderConfig,
    /// Scene keypoints (the reference's `PointAttentiveScoreModel`); `None`: the score field
    /// reads the encoder's scales directly (`MultiscaleScoreModel`, every preset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_keypoints: Option<SceneKeypointConfig>,
    /// Scene tensor field φ_t (with scene keypoints: exactly one scale, over the keypoints).
    pub field: FieldConfig,
    /// Grasp side.
    pub query: QueryConfig,
    /// Score head.
    pub head: HeadConfig,
    /// `L` (`lin_mult`) in internal units.
    pub lin_mult: f64,
    /// `A` (`ang_mult`).
    pub ang_mult: f64,
    /// Spherical-harmonics degree of the edge attributes (2).
    pub sh_lmax: usize,
    /// Whether the model is trained as a score model or as an energy critic.
    pub kind: ModelKind,
}

/// What the model's output is trained as.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The score head `ŝ` (docs/METHOD.md §2.6).
    Score,
    /// The energy critic `E(g)` (docs/METHOD.md §2.9), trained on its exact autodiff Lie-derivative
    /// score `−∂E`; the loss's parameter gradient (a mixed second derivative) is a central
    /// difference of step `fd_step` (radians / internal units) along one body-frame direction
    /// per sample (see [`crate::EdfModel::critic_loss_terms`]).
    Critic {
        /// The central-difference step `h` of the loss gradient.
        fd_step: f64,
    },
}

fn irreps3(a: usize, b: usize, c: usize) -> String {
    format!("{a}x0e+{b}x1e+{c}x2e")
}

fn fill_radius(r0: f64, pool: &[f64]) -> Vec<f64> {
    let mut r = vec![r0];
    for n in 1..pool.len() {
        let prev = r[n - 1];
        r.push(prev / pool[n].sqrt());
    }
    r
}

/// How far (cm, along z) the reference's end-effector frame, the Panda hand frame, sits behind
/// the TCP frame our demonstrations, grasp clouds and poses use (`fixtures/gripper`: TCP
/// 0.105 m in front of the palm). The presets express the reference's e-frame constants (pick
/// query points at z = 10.5 cm, place crop z ≥ 8 cm) in the TCP frame by subtracting it, so the
/// query points sit between the fingertips and the crop removes the palm as in the reference.
pub const REFERENCE_HAND_TO_TCP_CM: f64 = 10.5;

impl ModelConfig {
    /// A preset for `task` and `resolution`.
    ///
    /// * `Reference`: the real-robot configs of docs/METHOD.md §4 (features `64x0e+32x1e+16x2e`,
    ///   embeddings `32/16/8` on the two fine scales and `64/32/16` on the two coarse ones,
    ///   4 heads, 4 scales, U-Net radius 3 cm, pool 0.2 (low-res) / 0.25 (high-res), key-field
    ///   radii 5, 10, 20, ∞ cm (low-res) or 3.5, 5, 6.5, 8 cm (high-res pick), time embedding
    ///   `[256, 128, 64]`, `L = 15 cm`, `A = 2.5`). End-effector-frame constants are shifted
    ///   into the TCP frame by [`REFERENCE_HAND_TO_TCP_CM`]: pick queries `(±0.5, ±0.5, 0)` cm,
    ///   place crop `z ∈ [−2.5, 89.5]` cm.
    /// * `Cpu`: the same method and scales with every width shrunk: features
    ///   `16x0e+8x1e+4x2e`, embeddings `8/4/2` and `16/8/4`, 2 heads, radial MLPs
    ///   `[16, 16]`/`[32, 16]` wide, time embedding `[32, 32, 16]`, length encoding 16, 8 averaged
    ///   vectors in the head, feed-forward multiplier 2; place queries FPS 0.03 of the grasp
    ///   cloud (the reference simulation's ratio, docs/METHOD.md §3.5, §4). These widths were chosen to
    ///   make a training step take well under a second on a 2-core CPU for ~10³-point scenes;
    ///   they were not tuned for accuracy.
    pub fn preset(preset: Preset, task: Task, resolution: Resolution) -> Self {
        Self::preset_widened(preset, task, resolution, 1)
    }

    /// [`ModelConfig::preset`] with every width multiplied by `width`: the feature and embedding
    /// multiplicities, the radial MLPs, the time embedding, the length encoding and the head's
    /// averaged vectors (the heads, scales, radii and query points stay). `width = 1` is the
    /// preset itself; `edf train --place-width` widens the place score models of the `cpu`
    /// preset this way (docs/PERFORMANCE.md, "Training recipe of the cpu preset").
    ///
    /// # Panics
    /// If `width` is 0.
    pub fn preset_widened(
        preset: Preset,
        task: Task,
        resolution: Resolution,
        width: usize,
    ) -> Self {
        assert!(width >= 1, "a width multiplier must be at least 1");
        let k = width;
        let cpu = preset == Preset::Cpu;
        let (f0, f1, f2) = if cpu { (16, 8, 4) } else { (64, 32, 16) };
        let (f0, f1, f2) = (f0 * k, f1 * k, f2 * k);
        let out = irreps3(f0, f1, f2);
        let fine = if cpu {
            irreps3(8 * k, 4 * k, 2 * k)
        } else {
            irreps3(32 * k, 16 * k, 8 * k)
        };
        let heads = if cpu { 2 } else { 4 };
        let mlp_mid = if cpu { 2 } else { 3 };
        let widen = |v: Vec<usize>| v.into_iter().map(|w| w * k).collect::<Vec<_>>();
        let (fc_fine, fc_coarse) = if cpu {
            (widen(vec![16, 8, 8]), widen(vec![16, 16, 16]))
        } else {
            (widen(vec![32, 16, 16]), widen(vec![64, 32, 32]))
        };
        let pool = match (task, resolution) {
            (Task::Pick, Resolution::High) => 0.25,
            _ => 0.2,
        };
        let pool_ratio = vec![pool; 4];
        let radius = fill_radius(3.0, &pool_ratio);
        let encoder = EncoderConfig {
            irreps_input: "3x0e".into(),
            irreps_emb: vec![fine.clone(), fine.clone(), out.clone(), out.clone()],
            irreps_out: out.clone(),
            pool_ratio,
            radius: radius.iter().map(|&r| Some(r)).collect(),
            n_layers: vec![2; 4],
            n_layers_midstream: 2,
            up_path: true,
            fc_neurons: vec![fc_fine.clone(), fc_fine, fc_coarse.clone(), fc_coarse],
            num_heads: heads,
            mlp_mid_mul: mlp_mid,
            max_neighbors: 1000,
        };
        let r_cluster = match (task, resolution) {
            (Task::Pick, Resolution::High) => vec![Some(3.5), Some(5.0), Some(6.5), Some(8.0)],
            _ => vec![Some(5.0), Some(10.0), Some(20.0), None],
        };
        let len_dim = if cpu { 16 } else { 64 } * k;
        let time = TimeEmbeddingConfig {
            widths: widen(if cpu {
                vec![32, 32, 16]
            } else {
                vec![256, 128, 64]
            }),
            max_time: 1.0,
        };
        let field = FieldConfig {
            r_cluster,
            length_emb_dim: len_dim,
            infinite_length_max: 100.0,
            fc_hidden: widen(if cpu { vec![32, 16] } else { vec![128, 64] }),
            time: Some(time),
            r_mincut_nonscalar_sh: 0.3,
            irreps_emb: out.clone(),
            irreps_out: out.clone(),
            num_heads: heads,
            mlp_mid_mul: mlp_mid,
            max_neighbors: 1000,
        };
        let query = match task {
            Task::Pick => QueryConfig::Static {
                points: vec![
                    [0.5, 0.5, 10.5 - REFERENCE_HAND_TO_TCP_CM],
                    [-0.5, -0.5, 10.5 - REFERENCE_HAND_TO_TCP_CM],
                ],
            },
            Task::Place => {
                let gpool = vec![0.25; 4];
                let gr = fill_radius(3.0, &gpool);
                QueryConfig::Grasp {
                    crop: Some(BoxBounds {
                        min: [-30.0, -30.0, 8.0 - REFERENCE_HAND_TO_TCP_CM],
                        max: [30.0, 30.0, 100.0 - REFERENCE_HAND_TO_TCP_CM],
                    }),
                    fps_ratio: if cpu { 0.03 } else { 0.1 },
                    encoder: EncoderConfig {
                        pool_ratio: gpool,
                        radius: gr.iter().map(|&r| Some(r)).collect(),
                        ..encoder.clone()
                    },
                    field: FieldConfig {
                        r_cluster: vec![Some(5.0), Some(10.0), Some(20.0), Some(40.0)],
                        fc_hidden: widen(if cpu { vec![16, 16] } else { vec![32, 32] }),
                        time: None,
                        ..field.clone()
                    },
                    weight_emb_dim: f0,
                }
            }
        };
        Self {
            task,
            resolution,
            preprocess: PreprocessConfig {
                scene_crop_m: None,
                voxel_size_m: Some(0.01),
                unit_per_metre: 100.0,
            },
            encoder,
            scene_keypoints: None,
            field,
            query,
            head: HeadConfig {
                n_vectors: if cpu { 8 } else { 32 } * k,
                lever: OrbitalLever::AngMultOverLinMult,
            },
            lin_mult: edf_lie::REFERENCE_LIN_MULT_CM,
            ang_mult: edf_lie::REFERENCE_ANG_MULT,
            sh_lmax: 2,
            kind: ModelKind::Score,
        }
    }

    /// This configuration as the reference's `PointAttentiveScoreModel` (docs/METHOD.md §3.6, the
    /// simulation low-resolution models): scene keypoints by FPS of `fps_ratio` of the scene
    /// cloud, their features from a time-independent field over the encoder's scales (this
    /// configuration's field radii and widths, without time, output = the encoder's irreps), and
    /// the score field reduced to one global (infinite-radius) scale over the keypoints, its
    /// time conditioning and widths kept. No preset uses it; `edf train` does not either.
    pub fn with_scene_keypoints(mut self, fps_ratio: f64) -> Self {
        let keypoint_field = FieldConfig {
            time: None,
            irreps_out: self.encoder.irreps_out.clone(),
            irreps_emb: self.encoder.irreps_out.clone(),
            r_cluster: self.field.r_cluster.clone(),
            ..self.field.clone()
        };
        let weight_emb_dim = keypoint_field
            .irreps_out
            .parse::<edf_equivariant::Irreps>()
            .ok()
            .and_then(|i| i.blocks().first().map(|b| b.mul))
            // Unparsable encoder irreps fail `validate` before this width is used.
            .unwrap_or(1);
        self.field.r_cluster = vec![None];
        self.scene_keypoints = Some(SceneKeypointConfig {
            fps_ratio,
            field: keypoint_field,
            weight_emb_dim,
        });
        self
    }

    /// The energy-critic preset of docs/METHOD.md §4 (`pick_ebm` / `place_ebm`): the high-resolution
    /// pick architecture (pool 0.25, key-field radii 3.5–8 cm) or the place architecture, with
    /// the time encoding switched off, as a [`ModelKind::Critic`] with `h = 1e-3`.
    pub fn critic_preset(preset: Preset, task: Task) -> Self {
        let mut c = Self::preset(preset, task, Resolution::High);
        c.field.time = None;
        c.kind = ModelKind::Critic { fd_step: 1e-3 };
        c
    }

    /// Checks the structural constraints the layers need (per-scale lists of equal length,
    /// positive radii and ratios, ...).
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |field: &str, expected: &str| {
            Err(ModelError::Config {
                field: field.into(),
                expected: expected.into(),
            })
        };
        if !(self.lin_mult.is_finite() && self.lin_mult > 0.0) {
            return bad("lin_mult", "a positive finite length");
        }
        if !(self.ang_mult.is_finite() && self.ang_mult > 0.0) {
            return bad("ang_mult", "a positive finite number");
        }
        if !(self.preprocess.unit_per_metre.is_finite() && self.preprocess.unit_per_metre > 0.0) {
            return bad("preprocess.unit_per_metre", "a positive finite number");
        }
        if self.sh_lmax > 3 {
            return bad("sh_lmax", "at most 3");
        }
        if self.head.n_vectors == 0 {
            return bad("head.n_vectors", "at least 1");
        }
        if let ModelKind::Critic { fd_step } = self.kind {
            if !(fd_step.is_finite() && fd_step > 0.0) {
                return bad("kind.critic.fd_step", "a positive finite step");
            }
            if self.field.irreps_out != self.psi_irreps_string() {
                return bad(
                    "field.irreps_out",
                    "the same irreps as the query features (the critic compares them)",
                );
            }
        }
        self.encoder.validate("encoder")?;
        match &self.scene_keypoints {
            None => self
                .field
                .validate("field", self.encoder.irreps_emb.len())?,
            Some(k) => {
                if !(k.fps_ratio > 0.0 && k.fps_ratio <= 1.0) {
                    return bad("scene_keypoints.fps_ratio", "a ratio in (0, 1]");
                }
                k.field
                    .validate("scene_keypoints.field", self.encoder.irreps_emb.len())?;
                if k.field.time.is_some() {
                    return bad(
                        "scene_keypoints.field.time",
                        "null (the keypoint fields are time-independent)",
                    );
                }
                if k.weight_emb_dim == 0 {
                    return bad("scene_keypoints.weight_emb_dim", "at least 1");
                }
                self.field.validate("field", 1)?;
            }
        }
        match &self.query {
            QueryConfig::Static { points } => {
                if points.is_empty() {
                    return bad("query.points", "at least one static query point");
                }
            }
            QueryConfig::Grasp {
                fps_ratio,
                encoder,
                field,
                weight_emb_dim,
                ..
            } => {
                if !(*fps_ratio > 0.0 && *fps_ratio <= 1.0) {
                    return bad("query.fps_ratio", "a ratio in (0, 1]");
                }
                encoder.validate("query.encoder")?;
                field.validate("query.field", encoder.irreps_emb.len())?;
                if field.time.is_some() {
                    return bad(
                        "query.field.time",
                        "null (the grasp field is time-independent)",
                    );
                }
                if *weight_emb_dim == 0 {
                    return bad("query.weight_emb_dim", "at least 1");
                }
            }
        }
        Ok(())
    }
}

impl ModelConfig {
    fn psi_irreps_string(&self) -> String {
        match &self.query {
            QueryConfig::Static { .. } => self.field.irreps_out.clone(),
            QueryConfig::Grasp { field, .. } => field.irreps_out.clone(),
        }
    }
}

impl EncoderConfig {
    /// The per-scale radii with `None` filled as `r_{n−1}/√pool_ratio[n]`.
    pub fn radii(&self) -> Vec<f64> {
        let mut r: Vec<f64> = Vec::with_capacity(self.radius.len());
        for (n, v) in self.radius.iter().enumerate() {
            let x = match v {
                Some(x) => *x,
                None if n > 0 => r[n - 1] / self.pool_ratio[n].sqrt(),
                None => f64::NAN,
            };
            r.push(x);
        }
        r
    }

    fn validate(&self, path: &str) -> Result<(), ModelError> {
        let s = self.irreps_emb.len();
        let bad = |field: String, expected: String| Err(ModelError::Config { field, expected });
        if s == 0 {
            return bad(format!("{path}.irreps_emb"), "at least one scale".into());
        }
        for (name, len) in [
            ("pool_ratio", self.pool_ratio.len()),
            ("radius", self.radius.len()),
            ("n_layers", self.n_layers.len()),
            ("fc_neurons", self.fc_neurons.len()),
        ] {
            if len != s {
                return bad(
                    format!("{path}.{name}"),
                    format!("{s} entries (one per scale), got {len}"),
                );
            }
        }
        for (n, r) in self.radii().iter().enumerate() {
            if !(r.is_finite() && *r > 0.0) {
                return bad(format!("{path}.radius[{n}]"), "a positive radius".into());
            }
        }
        for (n, p) in self.pool_ratio.iter().enumerate() {
            if !(*p > 0.0 && *p <= 1.0) {
                return bad(
                    format!("{path}.pool_ratio[{n}]"),
                    "a ratio in (0, 1]".into(),
                );
            }
        }
        for (n, l) in self.n_layers.iter().enumerate() {
            if *l == 0 {
                return bad(
                    format!("{path}.n_layers[{n}]"),
                    "at least 1 (the pooling block)".into(),
                );
            }
        }
        for (n, f) in self.fc_neurons.iter().enumerate() {
            if f.is_empty() || f.contains(&0) {
                return bad(
                    format!("{path}.fc_neurons[{n}]"),
                    "non-empty positive widths".into(),
                );
            }
        }
        if self.num_heads == 0 || self.mlp_mid_mul == 0 || self.max_neighbors == 0 {
            return bad(
                format!("{path}.num_heads/mlp_mid_mul/max_neighbors"),
                "positive".into(),
            );
        }
        Ok(())
    }
}

impl FieldConfig {
    fn validate(&self, path: &str, n_scales: usize) -> Result<(), ModelError> {
        let bad = |field: String, expected: String| Err(ModelError::Config { field, expected });
        if self.r_cluster.len() != n_scales {
            return bad(
                format!("{path}.r_cluster"),
                format!(
                    "{n_scales} entries (one per encoder scale), got {}",
                    self.r_cluster.len()
                ),
            );
        }
        for (n, r) in self.r_cluster.iter().enumerate() {
            if let Some(r) = r
                && !(r.is_finite() && *r > 0.0)
            {
                return bad(
                    format!("{path}.r_cluster[{n}]"),
                    "a positive radius or null".into(),
                );
            }
        }
        if self.length_emb_dim < 4 || !self.length_emb_dim.is_multiple_of(2) {
            return bad(
                format!("{path}.length_emb_dim"),
                "an even number >= 4".into(),
            );
        }
        if !(self.r_mincut_nonscalar_sh.is_finite() && self.r_mincut_nonscalar_sh > 0.0) {
            return bad(
                format!("{path}.r_mincut_nonscalar_sh"),
                "a positive length".into(),
            );
        }
        if let Some(t) = &self.time
            && (t.widths.len() < 2 || t.max_time.is_nan() || t.max_time <= 0.0)
        {
            return bad(
                format!("{path}.time"),
                "at least two widths and max_time > 0".into(),
            );
        }
        if self.num_heads == 0 || self.mlp_mid_mul == 0 || self.max_neighbors == 0 {
            return bad(
                format!("{path}.num_heads/mlp_mid_mul/max_neighbors"),
                "positive".into(),
            );
        }
        Ok(())
    }
}

/// Adam settings (docs/METHOD.md §5: `lr 3e-4, betas (0.9, 0.98), eps 1e-9, weight_decay 1e-4`
/// coupled L2, AMSGrad).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// `β₁`.
    pub beta1: f64,
    /// `β₂`.
    pub beta2: f64,
    /// `ε`.
    pub eps: f64,
    /// Coupled L2 weight decay (added to the gradient, as `torch.optim.Adam`).
    pub weight_decay: f64,
    /// AMSGrad (max of the second moments).
    pub amsgrad: bool,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.98,
            eps: 1e-9,
            weight_decay: 1e-4,
            amsgrad: true,
        }
    }
}

/// Denoising score-matching training (docs/METHOD.md §2.4–2.5, §2.8, §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Time intervals `[t_max, t_min]`; each step draws one `t` uniformly in each. The
    /// reference's are defined once in [`edf_sampler::times`], beside the schedules that sample
    /// over them.
    pub time_intervals: Vec<TimeRange>,
    /// Diffusion origins (noisy poses) per time sample (10).
    pub n_origins: usize,
    /// Contact radius (metres) for the diffusion-origin candidates.
    pub contact_radius_m: f64,
    /// Optimizer.
    pub adam: AdamConfig,
    /// Number of optimizer steps (one demonstration per step, cycling through the dataset).
    pub steps: u64,
    /// Seed of every random choice of training.
    pub seed: u64,
    /// Write a checkpoint every this many steps (and at the end); 0 disables periodic ones.
    pub checkpoint_every: u64,
    /// Training-time dropout of the attention weights (the reference's `alpha_drop`, 0.1 in
    /// every released config, docs/METHOD.md §4); 0 disables it. Absent in older checkpoints: 0.
    #[serde(default)]
    pub alpha_drop: f64,
    /// Training-time equivariant dropout of the attention projections and feed-forward outputs
    /// (the reference's `proj_drop`, 0.1); 0 disables it. Absent in older checkpoints: 0.
    #[serde(default)]
    pub proj_drop: f64,
    /// How each step's diffusion time is drawn within an interval. Absent in older
    /// checkpoints: uniform, the reference's.
    #[serde(default)]
    pub time_sampling: TimeSampling,
    /// The learning-rate schedule over the `steps` steps. Absent in older checkpoints:
    /// constant, the reference's.
    #[serde(default)]
    pub lr_schedule: LrSchedule,
    /// Scale augmentation `[lo, hi]`: each step multiplies the demonstration's scene and grasp
    /// clouds (before the voxel filter) and its target translations by one factor drawn
    /// log-uniformly in the range, about the world origin, so the demonstrated relation is
    /// seen at other object and target sizes (a uniform scale keeps a hang or a placement
    /// valid: rigid statics do not depend on size). Not in the reference. Absent (the
    /// default, and in older checkpoints): no augmentation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale_augment: Option<[f64; 2]>,
    /// An exponential moving average of the parameters with this decay: after each step the
    /// average moves to `d·avg + (1 − d)·θ` with `d = min(decay, (1 + k) / (10 + k))` at `k`
    /// steps done, and checkpoints carry it as `ema.<path>` beside the parameters; a loaded
    /// model uses the average (the optimizer keeps training the parameters themselves). Not in
    /// the reference. Absent (the default, and in older checkpoints): no average.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema_decay: Option<f64>,
}

/// How a training step draws its diffusion time `t` in an interval `[t_min, t_max]`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeSampling {
    /// `t ~ U(t_min, t_max)` (the reference, docs/METHOD.md §2.8).
    #[default]
    Uniform,
    /// `ln t ~ U(ln t_min, ln t_max)`: the density the sampler's log-spaced schedule visits
    /// the interval with (docs/METHOD.md §2.7), so the small times the last Langevin steps run at
    /// are trained as often as they are used. Over `[0.003, 0.03]` half the draws fall below
    /// 0.0095, against a quarter for the uniform draw.
    LogUniform,
}

impl TimeSampling {
    /// Draws `t` in `[t_min, t_max)` (exactly `t_min` when the interval is a point).
    pub fn draw(self, t_max: f64, t_min: f64, rng: &mut impl rand::Rng) -> f64 {
        if t_max <= t_min {
            return t_min;
        }
        match self {
            Self::Uniform => rng.random_range(t_min..t_max),
            Self::LogUniform => rng
                .random_range(t_min.ln()..t_max.ln())
                .exp()
                .clamp(t_min, t_max),
        }
    }
}

/// The learning rate of step `k` of `n` as a multiple of [`AdamConfig::lr`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The same rate at every step (the reference).
    #[default]
    Constant,
    /// A linear warm-up from `1/(warmup+1)` of the rate over the first `warmup` steps, then a
    /// half-cosine decay from the full rate at step `warmup` to `final_ratio` of it at the last
    /// step, so the last steps fine-tune the weights instead of jittering at the full rate.
    WarmupCosine {
        /// Warm-up steps.
        warmup: u64,
        /// The rate at the last step as a fraction of the full rate, in `[0, 1]`.
        final_ratio: f64,
    },
}

impl LrSchedule {
    /// The multiplier of step `k` (0-based) of `n` steps.
    pub fn factor(self, k: u64, n: u64) -> f64 {
        match self {
            Self::Constant => 1.0,
            Self::WarmupCosine {
                warmup,
                final_ratio,
            } => {
                if k < warmup {
                    return (k + 1) as f64 / (warmup + 1) as f64;
                }
                let span = n.saturating_sub(1).saturating_sub(warmup);
                if span == 0 {
                    return 1.0;
                }
                let u = ((k - warmup) as f64 / span as f64).min(1.0);
                final_ratio + (1.0 - final_ratio) * 0.5 * (1.0 + (std::f64::consts::PI * u).cos())
            }
        }
    }

    fn validate(self) -> Result<(), crate::TrainError> {
        if let Self::WarmupCosine { final_ratio, .. } = self
            && !(0.0..=1.0).contains(&final_ratio)
        {
            return Err(crate::TrainError::Config {
                field: "lr_schedule.final_ratio".into(),
                expected: "a fraction of the learning rate in [0, 1]".into(),
            });
        }
        Ok(())
    }
}

impl TrainConfig {
    /// The training intervals of docs/METHOD.md §2.8 for a real-robot model of `resolution`
    /// (low: `[1, 0.15], [0.15, 0.01]`; high: `[0.1, 0.03], [0.03, 0.003]`), 10 origins,
    /// contact radius 2 cm, reference Adam, the reference's dropout (`alpha_drop` and
    /// `proj_drop` 0.1), `steps` steps.
    pub fn reference(resolution: Resolution, steps: u64, seed: u64) -> Self {
        let time_intervals = match resolution {
            Resolution::Low => times::REAL_LOW_RES.to_vec(),
            Resolution::High => times::HIGH_RES.to_vec(),
        };
        Self {
            time_intervals,
            n_origins: 10,
            contact_radius_m: 0.02,
            adam: AdamConfig::default(),
            steps,
            seed,
            checkpoint_every: 0,
            alpha_drop: 0.1,
            proj_drop: 0.1,
            time_sampling: TimeSampling::Uniform,
            lr_schedule: LrSchedule::Constant,
            scale_augment: None,
            ema_decay: None,
        }
    }

    /// The simulation configs' intervals (docs/METHOD.md §2.8: low `[1, 0.15], [0.15, 0.05]`, high
    /// `[0.1, 0.03], [0.03, 0.003]`) with the sim pick contact radius 5 cm; otherwise as
    /// [`TrainConfig::reference`].
    pub fn sim(resolution: Resolution, steps: u64, seed: u64) -> Self {
        let mut c = Self::reference(resolution, steps, seed);
        if resolution == Resolution::Low {
            c.time_intervals = times::SIM_LOW_RES.to_vec();
        }
        c.contact_radius_m = 0.05;
        c
    }

    /// The critic's fixed time `[0.03, 0.03]` (docs/METHOD.md §2.9).
    pub fn critic(steps: u64, seed: u64) -> Self {
        Self {
            time_intervals: vec![times::CRITIC],
            ..Self::reference(Resolution::High, steps, seed)
        }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), crate::TrainError> {
        let bad = |field: &str, expected: &str| {
            Err(crate::TrainError::Config {
                field: field.into(),
                expected: expected.into(),
            })
        };
        if self.time_intervals.is_empty() {
            return bad("time_intervals", "at least one interval");
        }
        for (i, [a, b]) in self.time_intervals.iter().enumerate() {
            if !(a.is_finite() && b.is_finite() && *b > 0.0 && a >= b) {
                return bad(
                    &format!("time_intervals[{i}]"),
                    "[t_max, t_min] with t_max >= t_min > 0",
                );
            }
        }
        if self.n_origins == 0 {
            return bad("n_origins", "at least 1");
        }
        if !(self.contact_radius_m.is_finite() && self.contact_radius_m > 0.0) {
            return bad("contact_radius_m", "a positive length in metres");
        }
        let a = &self.adam;
        if !(a.lr > 0.0 && (0.0..1.0).contains(&a.beta1) && (0.0..1.0).contains(&a.beta2)) {
            return bad("adam", "lr > 0 and betas in [0, 1)");
        }
        if !(a.eps > 0.0 && a.weight_decay >= 0.0) {
            return bad("adam", "eps > 0 and weight_decay >= 0");
        }
        for (field, p) in [
            ("alpha_drop", self.alpha_drop),
            ("proj_drop", self.proj_drop),
        ] {
            if !(0.0..1.0).contains(&p) {
                return bad(field, "a dropout rate in [0, 1)");
            }
        }
        if let Some([lo, hi]) = self.scale_augment
            && !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi)
        {
            return bad("scale_augment", "[lo, hi] with 0 < lo <= hi");
        }
        if let Some(d) = self.ema_decay
            && !(d > 0.0 && d < 1.0)
        {
            return bad("ema_decay", "a decay in (0, 1)");
        }
        self.lr_schedule.validate()
    }
}
