//! Preprocessing (docs/METHOD.md §1, §4): crop the scene to the workspace, voxel-downsample both
//! clouds, and convert metres to the model's internal length unit.

use edf_data::PointCloud;
use edf_equivariant::pointcloud::voxel_downsample;

use crate::config::PreprocessConfig;
use crate::error::ModelError;

/// A point cloud in the model's internal length unit: `f64` positions and RGB colours in
/// `[0, 1]`, one per point. Never empty.
#[derive(Debug, Clone, PartialEq)]
pub struct Cloud {
    positions: Vec<[f64; 3]>,
    colors: Vec<[f64; 3]>,
}

impl Cloud {
    /// Validates a cloud: at least one point, one colour per point, finite values.
    pub fn try_new(
        what: &'static str,
        positions: Vec<[f64; 3]>,
        colors: Vec<[f64; 3]>,
    ) -> Result<Self, ModelError> {
        let input = |problem: String| ModelError::Input { what, problem };
        if positions.is_empty() {
            return Err(input("no points".into()));
        }
        if colors.len() != positions.len() {
            return Err(input(format!(
                "{} colours for {} points",
                colors.len(),
                positions.len()
            )));
        }
        for (name, rows) in [("position", &positions), ("colour", &colors)] {
            if let Some(i) = rows.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
                return Err(input(format!(
                    "{name} of point {i} is not finite ({:?})",
                    rows[i]
                )));
            }
        }
        Ok(Self { positions, colors })
    }

    /// Positions (internal units).
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }

    /// Colours.
    pub fn colors(&self) -> &[[f64; 3]] {
        &self.colors
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Always false (a `Cloud` is never empty); present for API symmetry.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The cloud moved by the rigid motion `g` (internal units), colours unchanged.
    pub fn transformed(&self, g: &edf_lie::Se3) -> Self {
        let positions = self
            .positions
            .iter()
            .map(|p| {
                let v = g.transform_point(&nalgebra::Vector3::from(*p));
                [v.x, v.y, v.z]
            })
            .collect();
        Self {
            positions,
            colors: self.colors.clone(),
        }
    }

    /// The points whose positions satisfy `keep`.
    pub fn filtered(
        &self,
        what: &'static str,
        keep: impl Fn(&[f64; 3]) -> bool,
    ) -> Result<Self, ModelError> {
        let (p, c): (Vec<_>, Vec<_>) = self
            .positions
            .iter()
            .zip(&self.colors)
            .filter(|(p, _)| keep(p))
            .map(|(p, c)| (*p, *c))
            .unzip();
        Self::try_new(what, p, c)
    }
}

fn to_f64(cloud: &PointCloud) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let p = cloud
        .points()
        .iter()
        .map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])
        .collect();
    let c = cloud
        .colors()
        .iter()
        .map(|c| [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])])
        .collect();
    (p, c)
}

fn finish(
    what: &'static str,
    input_len: usize,
    mut p: Vec<[f64; 3]>,
    mut c: Vec<[f64; 3]>,
    cfg: &PreprocessConfig,
) -> Result<Cloud, ModelError> {
    if p.is_empty() {
        let problem = if input_len == 0 {
            "the cloud has no points (an empty observation)".into()
        } else {
            format!("none of its {input_len} points lies inside the crop box")
        };
        return Err(ModelError::Input { what, problem });
    }
    if let Some(v) = cfg.voxel_size_m {
        let d = voxel_downsample(&p, &c, v)?;
        p = d.positions;
        c = d.colors;
    }
    let s = cfg.unit_per_metre;
    for x in &mut p {
        for a in x.iter_mut() {
            *a *= s;
        }
    }
    Cloud::try_new(what, p, c)
}

/// The scene cloud (world frame, metres) cropped to `cfg.scene_crop_m`, voxel-downsampled and
/// scaled to internal units.
pub fn preprocess_scene(cloud: &PointCloud, cfg: &PreprocessConfig) -> Result<Cloud, ModelError> {
    RawCloud::scene(cloud, cfg).into_cloud(cfg)
}

/// The grasp cloud (end-effector frame, metres) voxel-downsampled and scaled to internal units.
pub fn preprocess_grasp(cloud: &PointCloud, cfg: &PreprocessConfig) -> Result<Cloud, ModelError> {
    RawCloud::grasp(cloud).into_cloud(cfg)
}

/// A cloud in metres before the voxel filter (a scene cloud after its crop), kept so that
/// training can preprocess it again at another physical scale
/// ([`crate::TrainConfig::scale_augment`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RawCloud {
    what: &'static str,
    input_len: usize,
    positions: Vec<[f64; 3]>,
    colors: Vec<[f64; 3]>,
}

impl RawCloud {
    /// A scene cloud (world frame, metres), cropped to `cfg.scene_crop_m`.
    pub fn scene(cloud: &PointCloud, cfg: &PreprocessConfig) -> Self {
        let (mut p, mut c) = to_f64(cloud);
        let n = p.len();
        if let Some(b) = &cfg.scene_crop_m {
            let keep: Vec<bool> = p.iter().map(|x| b.contains(x)).collect();
            let mut k = keep.iter();
            p.retain(|_| *k.next().expect("one flag per point"));
            let mut k = keep.iter();
            c.retain(|_| *k.next().expect("one flag per point"));
        }
        Self {
            what: "scene cloud",
            input_len: n,
            positions: p,
            colors: c,
        }
    }

    /// A grasp cloud (end-effector frame, metres).
    pub fn grasp(cloud: &PointCloud) -> Self {
        let (p, c) = to_f64(cloud);
        Self {
            what: "grasp cloud",
            input_len: p.len(),
            positions: p,
            colors: c,
        }
    }

    /// The cloud with every position multiplied by `scale` (about the frame's origin), then
    /// voxel-downsampled and converted to internal units as `cfg` says: the preprocessed
    /// observation of the same scene `scale` times the size. `scale = 1` is
    /// [`preprocess_scene`] / [`preprocess_grasp`] exactly.
    ///
    /// # Errors
    /// An empty cloud (none left after the crop), or a voxel size the filter refuses.
    pub fn preprocess(&self, scale: f64, cfg: &PreprocessConfig) -> Result<Cloud, ModelError> {
        let mut p = self.positions.clone();
        if scale != 1.0 {
            for x in &mut p {
                for a in x.iter_mut() {
                    *a *= scale;
                }
            }
        }
        finish(self.what, self.input_len, p, self.colors.clone(), cfg)
    }

    /// [`RawCloud::preprocess`] at scale 1, consuming the cloud (no copy).
    ///
    /// # Errors
    /// As [`RawCloud::preprocess`].
    pub fn into_cloud(self, cfg: &PreprocessConfig) -> Result<Cloud, ModelError> {
        finish(self.what, self.input_len, self.positions, self.colors, cfg)
    }
}
