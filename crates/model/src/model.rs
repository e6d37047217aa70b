//! The bi-equivariant score model (docs/METHOD.md §2.6, §3.5): scene EDF, grasp side, score head and
//! the batched score API.

use candle_core::{D, DType, Device, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use edf_equivariant::Irreps;
use edf_equivariant::nn::inference::{no_grad, param};
use edf_equivariant::nn::kernels::EdgeIndex;
use edf_equivariant::nn::{
    DepthwiseTp, EquivariantLinear, Gate, ScalarLayerNorm, ScalarLinear, TpWeights, gate_irreps,
};
use edf_equivariant::pointcloud::{farthest_point_sampling, fps_count};
use edf_lie::{Se3, Se3Kernel, Twist};
use nalgebra::Vector3;
use rand::Rng;

use crate::config::{BoxBounds, ModelConfig, OrbitalLever, QueryConfig};
use crate::encoder::{MultiscaleEncoder, parse_irreps, positions_tensor};
use crate::error::ModelError;
use crate::field::{FieldSources, TensorField};
use crate::preprocess::Cloud;

/// The encoded scene: the multiscale featured points the scene field reads from.
#[derive(Debug, Clone)]
pub struct EncodedScene {
    sources: FieldSources,
}

impl EncodedScene {
    /// Number of points per scale.
    pub fn counts(&self) -> Vec<usize> {
        self.sources.counts()
    }

    /// The same encoding detached from the encoder's graph (no gradient reaches the encoder).
    fn detached(&self) -> Self {
        Self {
            sources: self.sources.detached(),
        }
    }
}

/// The encoded grasp side: query points `q` (end-effector frame, internal units), their features
/// `ψ(q)` `(Q, dim)` and weights `w(q)` `(Q,)`.
#[derive(Debug, Clone)]
pub struct EncodedGrasp {
    points: Vec<[f64; 3]>,
    features: Tensor,
    weights: Tensor,
    irreps: Irreps,
}

impl EncodedGrasp {
    /// Query points.
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// Features `(Q, dim)`.
    pub fn features(&self) -> &Tensor {
        &self.features
    }

    /// Weights `(Q,)`.
    pub fn weights(&self) -> &Tensor {
        &self.weights
    }

    /// The same encoding detached from the grasp encoder's graph.
    fn detached(&self) -> Self {
        Self {
            features: self.features.detach(),
            weights: self.weights.detach(),
            ..self.clone()
        }
    }

    /// The query set moved by `Δg`: points `Δg·q`, features `D(ΔR)ψ`, weights unchanged. For a
    /// grasp encoder this equals encoding the moved grasp cloud (equivariance); for static
    /// queries it is how the right action of Proposition 5 is tested.
    pub fn transformed(&self, dg: &Se3) -> Result<Self> {
        let points = self
            .points
            .iter()
            .map(|p| {
                let v = dg.transform_point(&Vector3::from(*p));
                [v.x, v.y, v.z]
            })
            .collect();
        let features = rotate_features(&self.features, &self.irreps, &[*dg])?;
        Ok(Self {
            points,
            features,
            weights: self.weights.clone(),
            irreps: self.irreps.clone(),
        })
    }
}

/// `D(R_b)ψ_j` for every pose `b` and query `j`: `(B·Q, dim)`, pose-major.
fn rotate_features(feats: &Tensor, irreps: &Irreps, poses: &[Se3]) -> Result<Tensor> {
    let (q, dim) = feats.dims2()?;
    let b = poses.len();
    let dev = feats.device();
    let dtype = feats.dtype();
    let mats: Vec<nalgebra::Matrix3<f64>> = poses.iter().map(|g| g.rotation().matrix()).collect();
    let mut parts = Vec::new();
    let mut off = 0;
    for blk in irreps.iter() {
        let d = blk.ir.dim();
        let l = blk.ir.l();
        let x = feats.narrow(1, off, blk.mul * d)?;
        off += blk.mul * d;
        if l == 0 {
            parts.push(x.unsqueeze(0)?.broadcast_as((b, q, blk.mul * d))?);
            continue;
        }
        // Row form of ψ' = D ψ is ψ'ᵀ = ψᵀ Dᵀ.
        let mut dt = Vec::with_capacity(b * d * d);
        for r in &mats {
            let dm = edf_equivariant::wigner::wigner_d(l, r);
            for i in 0..d {
                for j in 0..d {
                    dt.push(dm[(j, i)]);
                }
            }
        }
        let dt = Tensor::from_vec(dt, (b, d, d), dev)?.to_dtype(dtype)?;
        let xr = x
            .reshape((1, q * blk.mul, d))?
            .broadcast_as((b, q * blk.mul, d))?
            .contiguous()?;
        parts.push(xr.matmul(&dt)?.reshape((b, q, blk.mul * d))?);
    }
    Tensor::cat(&parts, 2)?.reshape((b * q, dim))
}

/// `G_k ψ` for every query feature (per block, `G_k` the e3nn so(3) generator of degree `l`).
fn generator_apply(feats: &Tensor, irreps: &Irreps, k: usize) -> Result<Tensor> {
    let q = feats.dim(0)?;
    let mut parts = Vec::new();
    let mut off = 0;
    for blk in irreps.iter() {
        let d = blk.ir.dim();
        let x = feats.narrow(1, off, blk.mul * d)?;
        off += blk.mul * d;
        if blk.ir.l() == 0 {
            parts.push(x.zeros_like()?);
            continue;
        }
        let g = &edf_equivariant::wigner::so3_generators(blk.ir.l())[k];
        let mut gt = Vec::with_capacity(d * d);
        for i in 0..d {
            for j in 0..d {
                gt.push(g[(j, i)]);
            }
        }
        let gt = Tensor::from_vec(gt, (d, d), feats.device())?.to_dtype(feats.dtype())?;
        parts.push(
            x.reshape((q * blk.mul, d))?
                .matmul(&gt)?
                .reshape((q, blk.mul * d))?,
        );
    }
    Tensor::cat(&parts, 1)
}

/// Cross product of `(…, 3)` tensors (broadcasting).
fn cross(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let c = |t: &Tensor, i: usize| t.narrow(D::Minus1, i, 1);
    let (ax, ay, az) = (c(a, 0)?, c(a, 1)?, c(a, 2)?);
    let (bx, by, bz) = (c(b, 0)?, c(b, 1)?, c(b, 2)?);
    Tensor::cat(
        &[
            (ay.broadcast_mul(&bz)? - az.broadcast_mul(&by)?)?,
            (az.broadcast_mul(&bx)? - ax.broadcast_mul(&bz)?)?,
            (ax.broadcast_mul(&by)? - ay.broadcast_mul(&bx)?)?,
        ],
        D::Minus1,
    )
}

/// One score-head branch (`SeparableFCTP`, docs/METHOD.md §2.6 step 3): depthwise TP of the scene
/// feature with the rotated query feature (shared weights), linear, gate to
/// `1x0e + n×1e`, and the mean of the `n` vectors.
struct VectorHead {
    dtp: DepthwiseTp,
    lin: EquivariantLinear,
    gate: Gate,
    n: usize,
}

impl VectorHead {
    fn new(phi: &Irreps, psi: &Irreps, n: usize, vb: VarBuilder) -> Result<Self> {
        let out: Irreps = format!("1x0e+{n}x1e").parse().expect("valid irreps");
        let dtp = DepthwiseTp::new(phi, psi, &out, TpWeights::Shared, vb.pp("dtp"))?;
        let (s, g, gd) = gate_irreps(&out);
        let gate = Gate::new(&s, &g, &gd)?;
        let lin = EquivariantLinear::new(dtp.irreps_out(), &gate.irreps_in(), true, vb.pp("lin"))?;
        Ok(Self { dtp, lin, gate, n })
    }

    /// `(rows, dim_φ)`, `(rows, dim_ψ)` → `(rows, 3)`.
    fn forward(&self, phi: &Tensor, psi: &Tensor) -> Result<Tensor> {
        let rows = phi.dim(0)?;
        let h = self
            .dtp
            .forward(phi, psi, None, &EdgeIndex::identity(rows))?;
        let g = self.gate.forward(&self.lin.forward(&h)?)?;
        g.narrow(1, 1, 3 * self.n)?
            .reshape((rows, self.n, 3))?
            .mean(1)
    }
}

enum GraspSide {
    Static {
        points: Vec<[f64; 3]>,
        features: Tensor,
        logits: Tensor,
    },
    Encoded(Box<GraspEncoder>),
}

struct GraspEncoder {
    crop: Option<BoxBounds>,
    fps_ratio: f64,
    encoder: MultiscaleEncoder,
    keypoints: KeypointHead,
}

/// Features `ψ(q)` and weights `w(q) = sigmoid(Linear(SiLU(LayerNorm(w_emb(q)))))` of keypoints
/// read from fields over an encoded cloud (the reference's `KeypointExtractor`, docs/METHOD.md §3.5).
struct KeypointHead {
    psi: TensorField,
    weight_field: TensorField,
    weight_norm: ScalarLayerNorm,
    weight_lin: ScalarLinear,
}

impl KeypointHead {
    /// Parameters `psi`, `w`, `w_post.{0,2}` under `vb`.
    fn new(
        field: &crate::config::FieldConfig,
        weight_emb_dim: usize,
        irreps_src: &Irreps,
        lmax: usize,
        vb: VarBuilder,
    ) -> std::result::Result<Self, ModelError> {
        let psi = TensorField::new(field, irreps_src, lmax, vb.pp("psi"))?;
        let wcfg = crate::config::FieldConfig {
            irreps_out: format!("{weight_emb_dim}x0e"),
            ..field.clone()
        };
        let weight_field = TensorField::new(&wcfg, irreps_src, lmax, vb.pp("w"))?;
        let weight_norm = ScalarLayerNorm::new(weight_emb_dim, vb.pp("w_post").pp(0))?;
        let weight_lin = ScalarLinear::new(weight_emb_dim, 1, true, vb.pp("w_post").pp(2))?;
        Ok(Self {
            psi,
            weight_field,
            weight_norm,
            weight_lin,
        })
    }

    /// Features `(M, dim)` and weights `(M,)` at `points`.
    fn evaluate(
        &self,
        sources: &FieldSources,
        points: &[[f64; 3]],
        dtype: DType,
        device: &Device,
    ) -> Result<(Tensor, Tensor)> {
        let qp = positions_tensor(points, dtype, device)?;
        let features = self.psi.forward(sources, points, &qp, None)?;
        let w = self.weight_field.forward(sources, points, &qp, None)?;
        let w = self
            .weight_lin
            .forward(&candle_nn::ops::silu(&self.weight_norm.forward(&w)?)?)?;
        Ok((features, candle_nn::ops::sigmoid(&w.squeeze(1)?)?))
    }
}

/// The scene keypoints of a `PointAttentiveScoreModel` (see [`crate::SceneKeypointConfig`]).
struct SceneKeypoints {
    fps_ratio: f64,
    head: KeypointHead,
}

/// `n` FPS points of `cloud` (random start from `rng`).
fn fps_points(cloud: &Cloud, ratio: f64, rng: &mut impl Rng) -> Result<Vec<[f64; 3]>> {
    let m = fps_count(cloud.len(), ratio);
    let idx = farthest_point_sampling(cloud.positions(), m, rng)
        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    Ok(idx.iter().map(|&i| cloud.positions()[i as usize]).collect())
}

/// The Diffusion-EDFs score model `ŝ(g | O_s, O_e, t)` (dimensionless, docs/METHOD.md §2.5–2.6).
///
/// Per pose `g = (R, p)` and query `q` with feature `ψ_q` and weight `w_q`: the scene field is
/// read at `x = Rq + p`, both head branches take `φ_t(x) ⊗ D(R)ψ_q` to a world vector, which
/// `R⁻¹` brings to the body frame (`v_q`, `u_q`; equal to `ψ ⊗ D(R⁻¹)φ_t(gq)` by equivariance),
/// and `ŝ_ν = Σ_q w_q v_q`, `ŝ_ω = Σ_q w_q (λ q × v_q + u_q)` with the lever `λ = A/L` (default)
/// or `1/L` (reference).
pub struct EdfModel {
    cfg: ModelConfig,
    encoder: MultiscaleEncoder,
    scene_keypoints: Option<SceneKeypoints>,
    field: TensorField,
    grasp: GraspSide,
    head_nu: VectorHead,
    head_omega: VectorHead,
    psi_irreps: Irreps,
    dtype: DType,
    device: Device,
}

impl EdfModel {
    /// Validates `cfg` and builds the model under `vb` (parameter paths `scene.encoder`,
    /// `scene.field`, `query.*`, `head.{nu,omega}`).
    pub fn new(cfg: &ModelConfig, vb: VarBuilder) -> std::result::Result<Self, ModelError> {
        cfg.validate()?;
        let lmax = cfg.sh_lmax;
        let encoder = MultiscaleEncoder::new(&cfg.encoder, lmax, vb.pp("scene").pp("encoder"))?;
        let scene_keypoints = match &cfg.scene_keypoints {
            Some(k) => Some(SceneKeypoints {
                fps_ratio: k.fps_ratio,
                head: KeypointHead::new(
                    &k.field,
                    k.weight_emb_dim,
                    encoder.irreps_out(),
                    lmax,
                    vb.pp("scene").pp("keypoints"),
                )?,
            }),
            None => None,
        };
        let field_src = match &scene_keypoints {
            Some(k) => k.head.psi.irreps_out().clone(),
            None => encoder.irreps_out().clone(),
        };
        let field = TensorField::new(&cfg.field, &field_src, lmax, vb.pp("scene").pp("field"))?;
        let phi = field.irreps_out().clone();
        let vq = vb.pp("query");
        let (grasp, psi_irreps) = match &cfg.query {
            QueryConfig::Static { points } => {
                let q = points.len();
                let d = phi.dim();
                let features = vq.get_with_hints(
                    (q, d),
                    "features",
                    Init::Randn {
                        mean: 0.0,
                        stdev: 1.0,
                    },
                )?;
                let logits = vq.get_with_hints(q, "weight_logits", Init::Const(0.0))?;
                (
                    GraspSide::Static {
                        points: points.clone(),
                        features,
                        logits,
                    },
                    phi.clone(),
                )
            }
            QueryConfig::Grasp {
                crop,
                fps_ratio,
                encoder: ecfg,
                field: fcfg,
                weight_emb_dim,
            } => {
                let genc = MultiscaleEncoder::new(ecfg, lmax, vq.pp("encoder"))?;
                let keypoints =
                    KeypointHead::new(fcfg, *weight_emb_dim, genc.irreps_out(), lmax, vq.clone())?;
                let psi_irreps = keypoints.psi.irreps_out().clone();
                (
                    GraspSide::Encoded(Box::new(GraspEncoder {
                        crop: *crop,
                        fps_ratio: *fps_ratio,
                        encoder: genc,
                        keypoints,
                    })),
                    psi_irreps,
                )
            }
        };
        let n = cfg.head.n_vectors;
        let head_nu = VectorHead::new(&phi, &psi_irreps, n, vb.pp("head").pp("nu"))?;
        let head_omega = VectorHead::new(&phi, &psi_irreps, n, vb.pp("head").pp("omega"))?;
        let _ = parse_irreps("field.irreps_out", &cfg.field.irreps_out)?;
        Ok(Self {
            cfg: cfg.clone(),
            encoder,
            scene_keypoints,
            field,
            grasp,
            head_nu,
            head_omega,
            psi_irreps,
            dtype: vb.dtype(),
            device: vb.device().clone(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// The kernel scales `(L, A)` in internal units.
    pub fn kernel(&self) -> Se3Kernel {
        Se3Kernel::new(self.cfg.lin_mult, self.cfg.ang_mult).expect("validated config")
    }

    /// The orbital lever `λ` (per internal length unit).
    pub fn lever(&self) -> f64 {
        match self.cfg.head.lever {
            OrbitalLever::AngMultOverLinMult => self.cfg.ang_mult / self.cfg.lin_mult,
            OrbitalLever::Reference => 1.0 / self.cfg.lin_mult,
        }
    }

    /// Encodes a preprocessed scene cloud (world frame, internal units). With scene keypoints,
    /// they are drawn by FPS (random start from `rng`) after the encoder and carry the features
    /// and weights of their fields.
    pub fn encode_scene(&self, scene: &Cloud, rng: &mut impl Rng) -> Result<EncodedScene> {
        let scales = self.encoder.forward(scene, rng)?;
        let sources = FieldSources::new(&scales)?;
        let Some(k) = &self.scene_keypoints else {
            return Ok(EncodedScene { sources });
        };
        let positions = fps_points(scene, k.fps_ratio, rng)?;
        let (features, weights) =
            k.head
                .evaluate(&sources, &positions, self.dtype, &self.device)?;
        let keypoints = FieldSources::new(&[crate::encoder::FeaturedPoints {
            positions,
            features,
        }])?
        .with_point_weights(weights)?;
        Ok(EncodedScene { sources: keypoints })
    }

    /// Encodes the grasp side. Static (pick) queries ignore `grasp` (the reference uses the
    /// gripper cloud only to choose diffusion origins); the grasp encoder (place) crops it,
    /// draws the query points by FPS (random start from `rng`) and evaluates `ψ` and `w`.
    pub fn encode_grasp(&self, grasp: &Cloud, rng: &mut impl Rng) -> Result<EncodedGrasp> {
        match &self.grasp {
            GraspSide::Static {
                points,
                features,
                logits,
            } => Ok(EncodedGrasp {
                points: points.clone(),
                features: features.clone(),
                weights: candle_nn::ops::sigmoid(logits)?,
                irreps: self.psi_irreps.clone(),
            }),
            GraspSide::Encoded(ge) => {
                let GraspEncoder {
                    crop,
                    fps_ratio,
                    encoder,
                    keypoints,
                } = &**ge;
                let cloud = match crop {
                    Some(b) => grasp
                        .filtered("grasp cloud", |p| b.contains(p))
                        .map_err(|e| candle_core::Error::Msg(e.to_string()))?,
                    None => grasp.clone(),
                };
                let scales = encoder.forward(&cloud, rng)?;
                let sources = FieldSources::new(&scales)?;
                let points = fps_points(&cloud, *fps_ratio, rng)?;
                let (features, weights) =
                    keypoints.evaluate(&sources, &points, self.dtype, &self.device)?;
                Ok(EncodedGrasp {
                    points,
                    features,
                    weights,
                    irreps: self.psi_irreps.clone(),
                })
            }
        }
    }

    /// Dimensionless scores `ŝ = (ŝ_ω, ŝ_ν)` as a `(B, 6)` tensor for `poses` (internal units) at
    /// diffusion time `t` (rotation first). Differentiable in the parameters.
    pub fn scores(
        &self,
        scene: &EncodedScene,
        grasp: &EncodedGrasp,
        poses: &[Se3],
        t: f64,
    ) -> Result<Tensor> {
        let b = poses.len();
        let q = grasp.points.len();
        if b == 0 {
            return Tensor::zeros((0, 6), self.dtype, &self.device);
        }
        let mut x = Vec::with_capacity(b * q);
        for g in poses {
            for p in &grasp.points {
                let v = g.transform_point(&Vector3::from(*p));
                x.push([v.x, v.y, v.z]);
            }
        }
        let xt = positions_tensor(&x, self.dtype, &self.device)?;
        let phi = self.field.forward(&scene.sources, &x, &xt, Some(t))?;
        let psi = rotate_features(&param(&grasp.features), &grasp.irreps, poses)?;
        // World vectors (B, Q, 3) → body frame: row form vᵀ = hᵀ R.
        let mut rm = Vec::with_capacity(b * 9);
        for g in poses {
            let m = g.rotation().matrix();
            for i in 0..3 {
                for j in 0..3 {
                    rm.push(m[(i, j)]);
                }
            }
        }
        let rm = Tensor::from_vec(rm, (b, 3, 3), &self.device)?.to_dtype(self.dtype)?;
        let v = self
            .head_nu
            .forward(&phi, &psi)?
            .reshape((b, q, 3))?
            .matmul(&rm)?;
        let u = self
            .head_omega
            .forward(&phi, &psi)?
            .reshape((b, q, 3))?
            .matmul(&rm)?;
        let w = param(&grasp.weights).reshape((1, q, 1))?;
        let qs = positions_tensor(&grasp.points, self.dtype, &self.device)?
            .affine(self.lever(), 0.0)?
            .unsqueeze(0)?;
        let s_nu = v.broadcast_mul(&w)?.sum(1)?;
        let s_omega = (cross(&qs, &v)? + u)?.broadcast_mul(&w)?.sum(1)?;
        Tensor::cat(&[s_omega, s_nu], 1)
    }

    /// [`EdfModel::scores`] as dimensionless twists (f64).
    pub fn score_twists(
        &self,
        scene: &EncodedScene,
        grasp: &EncodedGrasp,
        poses: &[Se3],
        t: f64,
    ) -> Result<Vec<Twist>> {
        let s = self
            .scores(scene, grasp, poses, t)?
            .to_dtype(DType::F64)?
            .to_vec2::<f64>()?;
        Ok(s.iter()
            .map(|r| {
                Twist::new(
                    Vector3::new(r[0], r[1], r[2]),
                    Vector3::new(r[3], r[4], r[5]),
                )
            })
            .collect())
    }

    /// The energy critic on the same encoders (docs/METHOD.md §2.9):
    /// `E(g) = (1/dim_φ) Σ_q w_q ‖φ_t(Rq + p) − D(R)ψ_q‖²` for every pose, `(B,)`.
    /// `t` is passed to the scene field (ignored when it is time-independent, as the reference
    /// critic's). Requires the field's and the queries' irreps to agree.
    pub fn energies(
        &self,
        scene: &EncodedScene,
        grasp: &EncodedGrasp,
        poses: &[Se3],
        t: f64,
    ) -> Result<Tensor> {
        self.energy_graph(scene, grasp, poses, t, None)
    }

    /// Energies and their scores `−∂E` along the body-frame directions `g·exp(ξ)`, by candle's
    /// autodiff: the pose enters to first order in `ξ = (ω, ν)` at `ξ = 0`,
    /// `x = R(q + ω × q + ν) + p` and `D(R)(I + Σ_k ω_k G_k)ψ` (`G_k` the so(3) generators of each
    /// degree), which has the exact first derivative. Returns the energies and the dimensionless
    /// scores `(A·(−∂_ω E), L·(−∂_ν E))` of the reference's critic (`score_head_ebm.py`).
    ///
    /// Training the critic with the DSM loss also needs the gradient of this score with respect
    /// to the parameters (a second derivative): see [`EdfModel::critic_loss_terms`].
    pub fn energy_scores(
        &self,
        scene: &EncodedScene,
        grasp: &EncodedGrasp,
        poses: &[Se3],
        t: f64,
    ) -> Result<(Vec<f64>, Vec<Twist>)> {
        let b = poses.len();
        let xi = candle_core::Var::zeros((b, 6), self.dtype, &self.device)?;
        let e = self.energy_graph(scene, grasp, poses, t, Some(xi.as_tensor()))?;
        let grads = e.sum_all()?.backward()?;
        let g = grads
            .get(xi.as_tensor())
            .cloned()
            .unwrap_or(xi.as_tensor().zeros_like()?)
            .to_dtype(DType::F64)?
            .to_vec2::<f64>()?;
        let (a, l) = (self.cfg.ang_mult, self.cfg.lin_mult);
        let scores = g
            .iter()
            .map(|r| {
                Twist::new(
                    Vector3::new(-r[0], -r[1], -r[2]) * a,
                    Vector3::new(-r[3], -r[4], -r[5]) * l,
                )
            })
            .collect();
        let e = e.to_dtype(DType::F64)?.to_vec1::<f64>()?;
        Ok((e, scores))
    }

    /// The critic's DSM loss terms (docs/METHOD.md §2.9) for `poses` against the dimensionless
    /// target scores `targets` (rotation first, one row per pose).
    ///
    /// Returns the residuals `r_b = ŝ_b − s*_b` of the exact autodiff scores of
    /// [`EdfModel::energy_scores`], and a scalar tensor `G` whose gradient with respect to the
    /// parameters is `∇_θ Σ_b ‖ŝ_b − s*_b‖²` to `O(h²)`. That gradient needs the mixed second
    /// derivative `∂²E/∂ξ∂θ`, which candle's first-order backward passes (and the fused kernels')
    /// do not give; it is the parameter gradient of the directional derivative of `E` along
    /// `u_b = c ⊙ r_b` (`c = (A, A, A, L, L, L)`):
    ///
    /// ```text
    /// ∇_θ ‖ŝ_b − s*_b‖² = −2 ∇_θ ∂_ε E_b(ε u_b) ≈ −(‖u_b‖ / h) ∇_θ [E_b(h û_b) − E_b(−h û_b)]
    /// ```
    ///
    /// with `û_b = u_b/‖u_b‖` and the pose entering to first order in `ξ` as in
    /// [`EdfModel::energy_scores`]. So the loss value is exact, and its gradient is a central
    /// difference along one direction per pose (two energy evaluations per pose, against twelve
    /// for differencing all six score components). `h` is in radians / internal units.
    pub fn critic_loss_terms(
        &self,
        scene: &EncodedScene,
        grasp: &EncodedGrasp,
        poses: &[Se3],
        targets: &[[f64; 6]],
        t: f64,
        h: f64,
    ) -> Result<(Vec<[f64; 6]>, Tensor)> {
        if targets.len() != poses.len() {
            candle_core::bail!(
                "critic loss: {} target scores for {} poses",
                targets.len(),
                poses.len()
            );
        }
        let b = poses.len();
        if b == 0 {
            return Ok((Vec::new(), Tensor::zeros((), self.dtype, &self.device)?));
        }
        // The residuals are values only: their pass need not reach the encoders.
        let (_, scores) = self.energy_scores(&scene.detached(), &grasp.detached(), poses, t)?;
        let (a, l) = (self.cfg.ang_mult, self.cfg.lin_mult);
        let c = [a, a, a, l, l, l];
        let mut residuals = Vec::with_capacity(b);
        let mut xi = vec![0.0; 2 * b * 6];
        let mut weights = vec![0.0; b];
        for (i, (s, target)) in scores.iter().zip(targets).enumerate() {
            let s = s.to_rot_first();
            let r: [f64; 6] = std::array::from_fn(|k| s[k] - target[k]);
            let u: [f64; 6] = std::array::from_fn(|k| c[k] * r[k]);
            let norm = u.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > 0.0 && norm.is_finite() {
                for k in 0..6 {
                    xi[i * 6 + k] = h * u[k] / norm;
                    xi[(b + i) * 6 + k] = -h * u[k] / norm;
                }
                weights[i] = -norm / h;
            } else if !norm.is_finite() {
                weights[i] = f64::NAN;
            }
            residuals.push(r);
        }
        let both: Vec<Se3> = poses.iter().chain(poses).copied().collect();
        let xi = Tensor::from_vec(xi, (2 * b, 6), &self.device)?.to_dtype(self.dtype)?;
        let e = self.energy_graph(scene, grasp, &both, t, Some(&xi))?;
        let diff = (e.narrow(0, 0, b)? - e.narrow(0, b, b)?)?;
        let w = Tensor::from_vec(weights, b, &self.device)?.to_dtype(self.dtype)?;
        Ok((residuals, (diff * w)?.sum_all()?))
    }

    fn energy_graph(
        &self,
        scene: &EncodedScene,
        grasp: &EncodedGrasp,
        poses: &[Se3],
        t: f64,
        xi: Option<&Tensor>,
    ) -> Result<Tensor> {
        if self.field.irreps_out() != &grasp.irreps {
            candle_core::bail!(
                "energy critic: field irreps {} differ from query irreps {}",
                self.field.irreps_out(),
                grasp.irreps
            );
        }
        let b = poses.len();
        let q = grasp.points.len();
        let dim = grasp.irreps.dim();
        let mut x = Vec::with_capacity(b * q);
        for g in poses {
            for p in &grasp.points {
                let v = g.transform_point(&Vector3::from(*p));
                x.push([v.x, v.y, v.z]);
            }
        }
        let mut xt = positions_tensor(&x, self.dtype, &self.device)?;
        let features = param(&grasp.features);
        let mut psi = rotate_features(&features, &grasp.irreps, poses)?;
        if let Some(xi) = xi {
            let omega = xi.narrow(1, 0, 3)?.unsqueeze(1)?; // (B, 1, 3)
            let nu = xi.narrow(1, 3, 3)?.unsqueeze(1)?;
            let qs = positions_tensor(&grasp.points, self.dtype, &self.device)?.unsqueeze(0)?;
            let local = (cross(&omega, &qs)?.broadcast_add(&nu))?; // (B, Q, 3) body frame
            let mut rt = Vec::with_capacity(b * 9);
            for g in poses {
                let m = g.rotation().matrix();
                for i in 0..3 {
                    for j in 0..3 {
                        rt.push(m[(j, i)]);
                    }
                }
            }
            let rt = Tensor::from_vec(rt, (b, 3, 3), &self.device)?.to_dtype(self.dtype)?;
            xt = (xt + local.matmul(&rt)?.reshape((b * q, 3))?)?;
            for k in 0..3 {
                let gk = generator_apply(&features, &grasp.irreps, k)?;
                let rotated = rotate_features(&gk, &grasp.irreps, poses)?.reshape((b, q, dim))?;
                let wk = xi.narrow(1, k, 1)?.unsqueeze(2)?; // (B, 1, 1)
                psi = (psi + rotated.broadcast_mul(&wk)?.reshape((b * q, dim))?)?;
            }
        }
        let phi = self.field.forward(&scene.sources, &x, &xt, Some(t))?;
        let d2 = (phi - psi)?.sqr()?.sum(1)?.reshape((b, q))?;
        let w = param(&grasp.weights).reshape((1, q))?;
        let e = (d2.broadcast_mul(&w)?.sum(1)? / dim as f64)?;
        Ok(e)
    }

    /// An [`edf_sampler::EnergyField`] over this model's critic at the fixed time `t`.
    pub fn energy_field<'a>(
        &'a self,
        scene: EncodedScene,
        grasp: EncodedGrasp,
        t: f64,
    ) -> ModelEnergyField<'a> {
        ModelEnergyField {
            model: self,
            scene,
            grasp,
            t,
        }
    }

    /// A [`edf_sampler::ScoreField`] over this model with the scene and grasp encoded once.
    pub fn score_field<'a>(
        &'a self,
        scene: EncodedScene,
        grasp: EncodedGrasp,
    ) -> ModelScoreField<'a> {
        ModelScoreField {
            model: self,
            scene,
            grasp,
        }
    }
}

/// The model as the sampler's score field: poses in metres in, physical scores in metres out
/// (`s_ν[m⁻¹] = unit_per_metre · s_ν[unit⁻¹]`), kernel `L` reported in metres.
pub struct ModelScoreField<'a> {
    model: &'a EdfModel,
    scene: EncodedScene,
    grasp: EncodedGrasp,
}

impl edf_sampler::ScoreField for ModelScoreField<'_> {
    fn kernel(&self) -> Se3Kernel {
        let c = &self.model.cfg;
        Se3Kernel::new(c.lin_mult / c.preprocess.unit_per_metre, c.ang_mult)
            .expect("validated config")
    }

    fn score(
        &mut self,
        poses: &[Se3],
        t: f64,
        out: &mut [Twist],
    ) -> std::result::Result<(), edf_sampler::FieldError> {
        if out.len() != poses.len() {
            return Err(format!(
                "score: out has {} entries for {} poses",
                out.len(),
                poses.len()
            )
            .into());
        }
        let s = self.model.cfg.preprocess.unit_per_metre;
        let internal: Vec<Se3> = poses
            .iter()
            .map(|g| Se3::new(*g.rotation(), g.translation() * s))
            .collect();
        let hat = no_grad(|| {
            self.model
                .score_twists(&self.scene, &self.grasp, &internal, t)
        })?;
        let k = self.model.kernel();
        for (o, h) in out.iter_mut().zip(&hat) {
            let p = k.to_physical(t, h)?;
            *o = Twist::new(p.omega, p.nu * s);
        }
        Ok(())
    }
}

/// The critic as the sampler's energy field (poses in metres), at a fixed diffusion time.
pub struct ModelEnergyField<'a> {
    model: &'a EdfModel,
    scene: EncodedScene,
    grasp: EncodedGrasp,
    t: f64,
}

impl ModelEnergyField<'_> {
    /// The energies of `poses` (metres) and their exact gradients along the body-frame
    /// directions `g·exp(ξ)`, `ξ = (ω [rad], ν [m])`, by autodiff ([`EdfModel::energy_scores`]):
    /// `E(g·exp(ξ)) ≈ E(g) + ⟨∇E, ξ⟩`.
    ///
    /// # Errors
    /// When the model's evaluation fails.
    pub fn energies_and_gradients(&self, poses: &[Se3]) -> Result<(Vec<f64>, Vec<Twist>)> {
        let s = self.model.cfg.preprocess.unit_per_metre;
        let internal: Vec<Se3> = poses
            .iter()
            .map(|g| Se3::new(*g.rotation(), g.translation() * s))
            .collect();
        let (e, scores) = self
            .model
            .energy_scores(&self.scene, &self.grasp, &internal, self.t)?;
        let (a, l) = (self.model.cfg.ang_mult, self.model.cfg.lin_mult);
        // scores = (A·(−∂_ω E), L·(−∂_ν' E)) with ν' = s ν the internal translation.
        let grads = scores
            .iter()
            .map(|sc| Twist::new(sc.omega * (-1.0 / a), sc.nu * (-s / l)))
            .collect();
        Ok((e, grads))
    }
}

impl edf_sampler::EnergyField for ModelEnergyField<'_> {
    fn energy(
        &mut self,
        poses: &[Se3],
        out: &mut [f64],
    ) -> std::result::Result<(), edf_sampler::FieldError> {
        if out.len() != poses.len() {
            return Err(format!(
                "energy: out has {} entries for {} poses",
                out.len(),
                poses.len()
            )
            .into());
        }
        let s = self.model.cfg.preprocess.unit_per_metre;
        let internal: Vec<Se3> = poses
            .iter()
            .map(|g| Se3::new(*g.rotation(), g.translation() * s))
            .collect();
        let e = no_grad(|| {
            self.model
                .energies(&self.scene, &self.grasp, &internal, self.t)?
                .to_dtype(DType::F64)?
                .to_vec1::<f64>()
        })?;
        out.copy_from_slice(&e);
        Ok(())
    }
}
