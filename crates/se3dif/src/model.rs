//! The model: encoders, feature network, energy head, and the energy, score and SDF APIs.
//!
//! # Frames and units
//!
//! The network works in an *internal frame*: world metres, centred on the scene cloud's
//! centroid `c`, (in training) rotated by an augmentation `R_a`, and scaled by
//! `s = coord_scale`: `x ↦ s R_a (x − c)`; a pose `(R, t) ↦ (R_a R, s R_a (t − c))`
//! ([`Frame`]). The place variant's grasp cloud stays in the gripper (TCP) frame, scaled by `s`.
//!
//! # Energy and score
//!
//! For a pose `H = (R, t)` the query points are `x_j = R q_j + t` and
//! `E(H, τ) = head([ψ(x_j, τ, z)]_j)`. The score the denoising loss trains and the sampler
//! follows is the gradient of `E` with respect to a perturbation `δ = (δ_ω, δ_ν)` of
//! `R³ × SO(3)` at `H`: `H(δ) = (R exp([δ_ω]×), t + δ_ν)`, rotation body-frame, translation
//! world-frame, ordered rotation first. By the chain rule
//! `∂E/∂δ_ν = Σ_j ∂E/∂x_j` and `∂E/∂δ_ω = Σ_j q_j × (Rᵀ ∂E/∂x_j)`.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use edf_lie::Se3;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::Se3DifConfig;
use crate::encoder::VnPointNet;
use crate::error::{Result, Se3DifError};
use crate::feature::{EnergyHead, FeatureNet};
use crate::params::ParamStore;

/// The internal frame: `x ↦ s R_a (x − c)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The centre `c` (world, metres): the scene cloud's centroid.
    pub center: Vector3<f64>,
    /// The rotation `R_a` (identity outside training).
    pub rotation: Matrix3<f64>,
    /// The scale `s`.
    pub scale: f64,
}

impl Frame {
    /// The frame centred on the centroid of `scene` (metres), unrotated.
    pub fn centered_on(scene: &[[f32; 3]], scale: f64) -> Result<Self> {
        if scene.is_empty() {
            return Err(Se3DifError::Input("empty scene cloud".into()));
        }
        let mut c = Vector3::zeros();
        for p in scene {
            c += Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        }
        c /= scene.len() as f64;
        if !c.iter().all(|v| v.is_finite()) {
            return Err(Se3DifError::Input(
                "the scene cloud has a non-finite point".into(),
            ));
        }
        Ok(Self {
            center: c,
            rotation: Matrix3::identity(),
            scale,
        })
    }

    /// A world point (metres) in the internal frame.
    pub fn point_in(&self, p: &[f32; 3]) -> [f64; 3] {
        let v = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let x = self.rotation * (v - self.center) * self.scale;
        [x[0], x[1], x[2]]
    }

    /// A world pose in the internal frame: `(R_a R, s R_a (t − c))`.
    pub fn pose_in(&self, g: &Se3) -> (Matrix3<f64>, Vector3<f64>) {
        let r = self.rotation * g.rotation().matrix();
        let t = self.rotation * (g.translation() - self.center) * self.scale;
        (r, t)
    }

    /// An internal pose back in the world (metres).
    pub fn pose_out(&self, r: &Matrix3<f64>, t: &Vector3<f64>) -> Result<Se3> {
        let rw = self.rotation.transpose() * r;
        let tw = self.rotation.transpose() * t / self.scale + self.center;
        let rot = edf_lie::So3::try_from_matrix(&rw)
            .map_err(|e| Se3DifError::Input(format!("sampled rotation is invalid: {e}")))?;
        Ok(Se3::new(rot, tw))
    }
}

/// An encoded observation: the latent and the frame it was encoded in.
#[derive(Clone, Debug)]
pub struct Conditioning {
    /// The latent `(1, latent_dim)`: scene latent, then (place) the grasp-cloud latent.
    pub latent: Tensor,
    /// The internal frame of the scene.
    pub frame: Frame,
}

/// Rotations and translations of a batch of internal poses as tensors `(B, 3, 3)`, `(B, 3)`.
pub fn pose_tensors(
    poses: &[(Matrix3<f64>, Vector3<f64>)],
    dtype: DType,
    dev: &Device,
) -> Result<(Tensor, Tensor)> {
    let b = poses.len();
    let mut r = Vec::with_capacity(9 * b);
    let mut t = Vec::with_capacity(3 * b);
    for (rm, tv) in poses {
        for i in 0..3 {
            for j in 0..3 {
                r.push(rm[(i, j)]);
            }
            t.push(tv[i]);
        }
    }
    Ok((
        Tensor::from_vec(r, (b, 3, 3), dev)?.to_dtype(dtype)?,
        Tensor::from_vec(t, (b, 3), dev)?.to_dtype(dtype)?,
    ))
}

/// The gripper query points of a configuration (TCP frame, metres): `count` points drawn
/// uniformly in the box `center ± half_extent` from `ChaCha8(seed)`.
pub fn query_points_m(cfg: &Se3DifConfig) -> Vec<[f64; 3]> {
    let q = &cfg.queries;
    let mut rng = ChaCha8Rng::seed_from_u64(q.seed);
    (0..q.count)
        .map(|_| {
            let mut p = [0.0; 3];
            for a in 0..3 {
                let u: f64 = rng.random::<f64>() * 2.0 - 1.0;
                p[a] = q.center_m[a] + q.half_extent_m[a] * u;
            }
            p
        })
        .collect()
}

/// SE(3)-DiffusionFields. Parameter tree: `encoder.*`, `grasp_encoder.*` (place only),
/// `feature.*`, `energy_head.*`.
#[derive(Clone, Debug)]
pub struct Se3DifModel {
    cfg: Se3DifConfig,
    dtype: DType,
    device: Device,
    encoder: VnPointNet,
    grasp_encoder: Option<VnPointNet>,
    feature: FeatureNet,
    head: EnergyHead,
    /// Query points, internal units, `(Q, 3)`.
    queries: Tensor,
    /// `K[(3j + b), a] = ([q_j]×)_{ab}`, so that `Σ_j [q_j]× l_j = vec(l) K`, `(3Q, 3)`.
    cross: Tensor,
}

impl Se3DifModel {
    /// Builds the model under `vb` (fresh or from a checkpoint's tensors).
    pub fn new(cfg: &Se3DifConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let dtype = vb.dtype();
        let device = vb.device().clone();
        let encoder = VnPointNet::new(&cfg.encoder, vb.pp("encoder"))?;
        let grasp_encoder = if cfg.place {
            Some(VnPointNet::new(&cfg.encoder, vb.pp("grasp_encoder"))?)
        } else {
            None
        };
        let feature = FeatureNet::new(&cfg.feature, cfg.latent_dim(), vb.pp("feature"))?;
        let head = EnergyHead::new(
            cfg.queries.count * cfg.feature.out_dim,
            cfg.energy.hidden,
            vb.pp("energy_head"),
        )?;
        let qm = query_points_m(cfg);
        let s = cfg.coord_scale;
        let qv: Vec<f64> = qm.iter().flatten().map(|v| v * s).collect();
        let queries = Tensor::from_vec(qv, (qm.len(), 3), &device)?.to_dtype(dtype)?;
        let mut k = vec![0.0f64; qm.len() * 9];
        for (j, q) in qm.iter().enumerate() {
            let q = Vector3::new(q[0] * s, q[1] * s, q[2] * s);
            let m = edf_lie::hat(&q);
            for b in 0..3 {
                for a in 0..3 {
                    k[(3 * j + b) * 3 + a] = m[(a, b)];
                }
            }
        }
        let cross = Tensor::from_vec(k, (3 * qm.len(), 3), &device)?.to_dtype(dtype)?;
        Ok(Self {
            cfg: cfg.clone(),
            dtype,
            device,
            encoder,
            grasp_encoder,
            feature,
            head,
            queries,
            cross,
        })
    }

    /// A freshly initialized model and its parameters, deterministic by `seed`.
    pub fn init(cfg: &Se3DifConfig, seed: u64, dtype: DType) -> Result<(Self, ParamStore)> {
        let store = ParamStore::new(seed);
        let model = Self::new(cfg, store.var_builder(dtype, &Device::Cpu))?;
        Ok((model, store))
    }

    /// A model over loaded tensors; every parameter must be present and no tensor left over.
    pub fn from_tensors(
        cfg: &Se3DifConfig,
        tensors: HashMap<String, Tensor>,
        dtype: DType,
    ) -> Result<(Self, ParamStore)> {
        let names: Vec<String> = tensors.keys().cloned().collect();
        // Convert before wrapping, so the variables themselves have the model's dtype.
        let tensors = tensors
            .into_iter()
            .map(|(k, t)| Ok((k, t.to_dtype(dtype)?)))
            .collect::<candle_core::Result<HashMap<_, _>>>()?;
        let store = ParamStore::from_tensors(tensors)?;
        let model = Self::new(cfg, store.var_builder(dtype, &Device::Cpu))?;
        // `from_tensors` is strict, so every parameter came from the file; check the converse.
        let probe = ParamStore::new(0);
        Self::new(cfg, probe.var_builder(dtype, &Device::Cpu))?;
        let expected: std::collections::BTreeSet<String> =
            probe.named_vars().into_iter().map(|(k, _)| k).collect();
        if let Some(extra) = names.iter().find(|n| !expected.contains(*n)) {
            return Err(Se3DifError::Input(format!(
                "tensor `{extra}` is not a parameter of this configuration"
            )));
        }
        Ok((model, store))
    }

    /// The configuration.
    pub fn config(&self) -> &Se3DifConfig {
        &self.cfg
    }

    /// The parameters' data type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The scene encoder.
    pub fn encoder(&self) -> &VnPointNet {
        &self.encoder
    }

    /// The query points, internal units, `(Q, 3)`.
    pub fn queries(&self) -> &Tensor {
        &self.queries
    }

    /// The latent `(1, latent_dim)` of a centred scene cloud and (place) a grasp cloud, both in
    /// internal units.
    pub fn encode_internal(
        &self,
        scene: &[[f64; 3]],
        grasp: Option<&[[f64; 3]]>,
    ) -> Result<Tensor> {
        let z = self.encoder.forward(scene, self.dtype, &self.device)?;
        match (&self.grasp_encoder, grasp) {
            (None, None) => Ok(z),
            (Some(enc), Some(g)) => {
                let zg = enc.forward(g, self.dtype, &self.device)?;
                Ok(Tensor::cat(&[&z, &zg], 1)?)
            }
            (None, Some(_)) => Err(Se3DifError::Input(
                "a grasp cloud was given to a pick model".into(),
            )),
            (Some(_), None) => Err(Se3DifError::Input(
                "a place model needs the grasp cloud".into(),
            )),
        }
    }

    /// Encodes an observation in metres: the scene cloud (world frame) and, for place, the grasp
    /// cloud (gripper frame).
    pub fn encode(&self, scene: &[[f32; 3]], grasp: Option<&[[f32; 3]]>) -> Result<Conditioning> {
        let frame = Frame::centered_on(scene, self.cfg.coord_scale)?;
        let pts: Vec<[f64; 3]> = scene.iter().map(|p| frame.point_in(p)).collect();
        let g: Option<Vec<[f64; 3]>> = grasp.map(|g| self.grasp_internal(g));
        let latent = self.encode_internal(&pts, g.as_deref())?;
        Ok(Conditioning { latent, frame })
    }

    /// A grasp cloud (gripper frame, metres) in internal units (scaled only).
    pub fn grasp_internal(&self, grasp: &[[f32; 3]]) -> Vec<[f64; 3]> {
        let s = self.cfg.coord_scale;
        grasp
            .iter()
            .map(|p| {
                [
                    f64::from(p[0]) * s,
                    f64::from(p[1]) * s,
                    f64::from(p[2]) * s,
                ]
            })
            .collect()
    }

    /// Query points of a batch of poses, `(B·Q, 3)`.
    fn query_positions(&self, rot: &Tensor, trans: &Tensor) -> candle_core::Result<Tensor> {
        let b = rot.dim(0)?;
        let q = self.queries.dim(0)?;
        let qb = self
            .queries
            .unsqueeze(0)?
            .broadcast_as((b, q, 3))?
            .contiguous()?;
        let x = qb
            .matmul(&rot.transpose(1, 2)?.contiguous()?)?
            .broadcast_add(&trans.unsqueeze(1)?)?;
        x.reshape((b * q, 3))
    }

    /// Rows of the time embedding and latent for `B` poses of `Q` points each.
    fn rows(&self, latent: &Tensor, t: &Tensor, b: usize) -> candle_core::Result<(Tensor, Tensor)> {
        let q = self.queries.dim(0)?;
        let e = self.cfg.feature.embed_dim;
        let et = self.feature.time_embedding(t)?; // (B, E)
        let et = et
            .unsqueeze(1)?
            .broadcast_as((b, q, e))?
            .reshape((b * q, e))?;
        let z = latent.broadcast_as((b * q, latent.dim(1)?))?.contiguous()?;
        Ok((et, z))
    }

    fn check_batch(
        &self,
        latent: &Tensor,
        rot: &Tensor,
        trans: &Tensor,
        t: &Tensor,
    ) -> Result<usize> {
        let b = rot.dim(0)?;
        if rot.dims() != [b, 3, 3] || trans.dims() != [b, 3] || t.dims() != [b] {
            return Err(Se3DifError::Input(format!(
                "pose batch shapes {:?} {:?} {:?}",
                rot.dims(),
                trans.dims(),
                t.dims()
            )));
        }
        if latent.dims() != [1, self.cfg.latent_dim()] {
            return Err(Se3DifError::Input(format!(
                "latent shape {:?}, expected [1, {}]",
                latent.dims(),
                self.cfg.latent_dim()
            )));
        }
        Ok(b)
    }

    /// Energies `(B)` of internal poses at diffusion times `t (B)`.
    pub fn energy_internal(
        &self,
        latent: &Tensor,
        rot: &Tensor,
        trans: &Tensor,
        t: &Tensor,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<Tensor> {
        let b = self.check_batch(latent, rot, trans, t)?;
        let x = self.query_positions(rot, trans)?;
        let (et, z) = self.rows(latent, t, b)?;
        let psi = self.feature.forward(&x, &et, &z, dropout)?;
        let u = psi.reshape((b, ()))?;
        Ok(self.head.forward_trace(&u)?.0)
    }

    /// Energies `(B)` and scores `∂E/∂δ (B, 6)` (rotation first, see the module docs), the
    /// score differentiable with respect to the parameters.
    pub fn energy_and_score_internal(
        &self,
        latent: &Tensor,
        rot: &Tensor,
        trans: &Tensor,
        t: &Tensor,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<(Tensor, Tensor)> {
        let b = self.check_batch(latent, rot, trans, t)?;
        let q = self.queries.dim(0)?;
        let x = self.query_positions(rot, trans)?;
        let (et, z) = self.rows(latent, t, b)?;
        let ftr = self.feature.forward_trace(&x, &et, &z, dropout)?;
        let u = ftr.out.reshape((b, ()))?;
        let (e, htr) = self.head.forward_trace(&u)?;
        let g_u = self.head.backward_input(&htr)?; // (B, Q·out)
        let g_psi = g_u.reshape((b * q, self.cfg.feature.out_dim))?;
        let g_x = self
            .feature
            .backward_points(&ftr, &g_psi)?
            .reshape((b, q, 3))?;
        let g_nu = g_x.sum(1)?;
        let local = g_x.matmul(rot)?; // rows g_jᵀ R = (Rᵀ g_j)ᵀ
        let g_omega = local.reshape((b, 3 * q))?.matmul(&self.cross)?;
        Ok((e, Tensor::cat(&[&g_omega, &g_nu], 1)?))
    }

    /// Energies `(B)` of the perturbed poses `(R (I + [δ_ω]×), t + δ_ν)` for `δ (B, 6)`: the
    /// first-order perturbation, whose gradient at `δ = 0` is the score. With `δ` a
    /// [`candle_core::Var`], candle's own backward gives the score by autodiff (the reference
    /// for [`Se3DifModel::energy_and_score_internal`]).
    pub fn energy_of_perturbation(
        &self,
        latent: &Tensor,
        rot: &Tensor,
        trans: &Tensor,
        delta: &Tensor,
        t: &Tensor,
    ) -> Result<Tensor> {
        let b = self.check_batch(latent, rot, trans, t)?;
        let q = self.queries.dim(0)?;
        let w = delta.narrow(1, 0, 3)?;
        let nu = delta.narrow(1, 3, 3)?;
        // δ_ω × q_j = −[q_j]× δ_ω: rows of −δ_ωᵀ [q_j]×ᵀ = δ_ωᵀ [q_j]×, i.e. vec = δ_ω Kᵀ.
        let wxq = w.matmul(&self.cross.t()?)?.reshape((b, q, 3))?;
        let local = (self.queries.unsqueeze(0)?.broadcast_as((b, q, 3))? + wxq)?;
        let x = local
            .matmul(&rot.transpose(1, 2)?.contiguous()?)?
            .broadcast_add(&(trans + nu)?.unsqueeze(1)?)?
            .reshape((b * q, 3))?;
        let (et, z) = self.rows(latent, t, b)?;
        let psi = self.feature.forward(&x, &et, &z, None)?;
        let u = psi.reshape((b, ()))?;
        Ok(self.head.forward_trace(&u)?.0)
    }

    /// SDF predictions `(M)` (internal units) at internal points `x (M, 3)` and times `t (M)`.
    pub fn sdf_internal(
        &self,
        latent: &Tensor,
        x: &Tensor,
        t: &Tensor,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<Tensor> {
        let m = x.dim(0)?;
        let et = self.feature.time_embedding(t)?;
        let z = latent.broadcast_as((m, latent.dim(1)?))?.contiguous()?;
        let psi = self.feature.forward(x, &et, &z, dropout)?;
        Ok(psi.narrow(1, 0, 1)?.squeeze(1)?)
    }

    /// Energies of world poses (metres) at diffusion time `t`.
    pub fn energy(&self, cond: &Conditioning, poses: &[Se3], t: f64) -> Result<Vec<f64>> {
        let (e, _) = self.eval_poses(cond, poses, t, false)?;
        Ok(e)
    }

    /// Energies and scores of world poses: per pose `(∂E/∂δ_ω, ∂E/∂δ_ν)`, `δ_ω` body-frame
    /// radians, `δ_ν` a world-frame translation in **metres** (the internal gradient times
    /// `s`).
    pub fn energy_and_score(
        &self,
        cond: &Conditioning,
        poses: &[Se3],
        t: f64,
    ) -> Result<(Vec<f64>, Vec<[f64; 6]>)> {
        let (e, g) = self.eval_poses(cond, poses, t, true)?;
        Ok((e, g.expect("scores requested")))
    }

    fn eval_poses(
        &self,
        cond: &Conditioning,
        poses: &[Se3],
        t: f64,
        score: bool,
    ) -> Result<EnergiesAndScores> {
        if poses.is_empty() {
            return Ok((Vec::new(), score.then(Vec::new)));
        }
        let internal: Vec<_> = poses.iter().map(|g| cond.frame.pose_in(g)).collect();
        let (rot, trans) = pose_tensors(&internal, self.dtype, &self.device)?;
        let tt = Tensor::full(t, poses.len(), &self.device)?.to_dtype(self.dtype)?;
        if !score {
            let e = self.energy_internal(&cond.latent, &rot, &trans, &tt, None)?;
            return Ok((to_f64_vec(&e)?, None));
        }
        let (e, g) = self.energy_and_score_internal(&cond.latent, &rot, &trans, &tt, None)?;
        let g = g.to_dtype(DType::F64)?.to_vec2::<f64>()?;
        let s = self.cfg.coord_scale;
        let ra = cond.frame.rotation;
        let out = g
            .iter()
            .map(|r| {
                // Undo the frame: ν_int = s R_a ν_world, so ∂E/∂ν_world = s R_aᵀ ∂E/∂ν_int.
                let gn = ra.transpose() * Vector3::new(r[3], r[4], r[5]) * s;
                [r[0], r[1], r[2], gn[0], gn[1], gn[2]]
            })
            .collect();
        Ok((to_f64_vec(&e)?, Some(out)))
    }

    /// SDF predictions (metres) at world points (metres), at diffusion time `t` (training
    /// draws `t ~ U(0, 1)` for the SDF as the reference does; any `t` in `[0, 1]` is in
    /// distribution).
    pub fn sdf(&self, cond: &Conditioning, points: &[[f32; 3]], t: f64) -> Result<Vec<f64>> {
        if points.is_empty() {
            return Ok(Vec::new());
        }
        let v: Vec<f64> = points.iter().flat_map(|p| cond.frame.point_in(p)).collect();
        let x = Tensor::from_vec(v, (points.len(), 3), &self.device)?.to_dtype(self.dtype)?;
        let tt = Tensor::full(t, points.len(), &self.device)?.to_dtype(self.dtype)?;
        let d = self.sdf_internal(&cond.latent, &x, &tt, None)?;
        let s = self.cfg.coord_scale;
        Ok(to_f64_vec(&d)?.into_iter().map(|d| d / s).collect())
    }
}

/// Energies and, when asked for, scores of a batch of poses.
type EnergiesAndScores = (Vec<f64>, Option<Vec<[f64; 6]>>);

/// A rank-1 tensor as `Vec<f64>`.
pub(crate) fn to_f64_vec(t: &Tensor) -> Result<Vec<f64>> {
    Ok(t.to_dtype(DType::F64)?.to_vec1::<f64>()?)
}
