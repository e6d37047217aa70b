//! Simulated depth cameras: pinhole ray casting against the scene's render parts (parry shapes
//! in a parry BVH), shaded RGB, optional depth noise, and fusion of several cameras into one
//! cropped point cloud (docs/BENCHMARK_DESIGN.md §3.4).
//!
//! **Camera frame:** OpenCV (x right, y down, z forward); a camera's pose maps camera
//! coordinates into the parent frame (world for scene cameras, the TCP frame for grasp
//! cameras). Pixel `(u, v)` looks along `((u + ½ − cx) / fx, (v + ½ − cy) / fy, 1)`; depth is
//! the z coordinate in the camera frame.
//!
//! **Shading:** `colour = base · (0.3 + 0.7 · max(0, n · l))`, with the hit normal `n` turned
//! toward the camera and a fixed light direction `l`.
//!
//! **Noise (optional, seeded):** `σ(z) = 1 mm + 1.9 mm · (z − 0.4 m)²` Gaussian on the depth,
//! then 1 mm quantisation; pixels with `|n · v| < 0.15` (grazing views) are dropped. Each image
//! row draws from its own ChaCha stream, so results do not depend on the thread schedule.

use crate::convert;
use crate::geometry::RenderPart;
use crate::scene::Scene;
use edf_data::{CloudError, Labels, PointCloud};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use parry3d::bounding_volume::Aabb;
use parry3d::math::{Pose, Real};
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::Ray;
use parry3d::shape::SharedShape;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use thiserror::Error;

/// Errors of the camera module.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CameraError {
    /// A render part could not be turned into a parry shape.
    #[error("render part {part} of object {object}: {source}")]
    Shape {
        /// Object index.
        object: usize,
        /// Part index within the scene's part list.
        part: usize,
        /// Why.
        source: convert::ConvertError,
    },
    /// The produced cloud was rejected by `edf-data`.
    #[error("fused cloud: {0}")]
    Cloud(#[from] CloudError),
    /// Bad camera parameters.
    #[error("camera {what} = {value} (expected {expected})")]
    BadParameter {
        /// Which parameter.
        what: &'static str,
        /// The value.
        value: f64,
        /// What was expected.
        expected: &'static str,
    },
}

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

impl Intrinsics {
    /// Square pixels, principal point at the centre, vertical field of view `fov_y` (radians).
    pub fn from_fov(width: usize, height: usize, fov_y: f64) -> Self {
        let f = 0.5 * height as f64 / (0.5 * fov_y).tan();
        Self {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * width as f64,
            cy: 0.5 * height as f64,
        }
    }
}

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Pose of the camera frame (OpenCV) in the parent frame.
    pub pose: Isometry3<f64>,
}

impl Camera {
    /// A camera at `eye` looking at `target`; image "up" follows `up` as closely as possible.
    pub fn look_at(
        eye: Point3<f64>,
        target: Point3<f64>,
        up: Vector3<f64>,
        intrinsics: Intrinsics,
    ) -> Self {
        let f = (target - eye).normalize();
        let mut x = f.cross(&up);
        if x.norm() < 1e-9 {
            x = f.cross(&Vector3::x());
        }
        let x = x.normalize();
        let y = f.cross(&x);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, f]));
        Self {
            intrinsics,
            pose: Isometry3::from_parts(
                eye.coords.into(),
                UnitQuaternion::from_rotation_matrix(&r),
            ),
        }
    }

    /// Camera-frame direction of pixel `(u, v)` with unit z.
    pub fn pixel_direction(&self, u: usize, v: usize) -> Vector3<f64> {
        let k = &self.intrinsics;
        Vector3::new(
            (u as f64 + 0.5 - k.cx) / k.fx,
            (v as f64 + 0.5 - k.cy) / k.fy,
            1.0,
        )
    }
}

/// A set of cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraRig {
    /// The cameras, in fusion order.
    pub cameras: Vec<Camera>,
}

/// Vertical field of view of every camera (60°).
pub const FOV_Y: f64 = std::f64::consts::FRAC_PI_3;

impl CameraRig {
    /// The nine ceiling cameras: a 3 × 3 grid with 0.4 m spacing, 1.2 m above the table, all
    /// aimed at (0, 0, 0.1).
    pub fn ceiling(width: usize, height: usize) -> Self {
        let k = Intrinsics::from_fov(width, height, FOV_Y);
        let mut cameras = Vec::with_capacity(9);
        for iy in [-1.0, 0.0, 1.0] {
            for ix in [-1.0, 0.0, 1.0] {
                cameras.push(Camera::look_at(
                    Point3::new(0.4 * ix, 0.4 * iy, 1.2),
                    Point3::new(0.0, 0.0, 0.1),
                    Vector3::y(),
                    k,
                ));
            }
        }
        Self { cameras }
    }

    /// The six grasp cameras in the TCP frame: 0.3 m from the TCP, elevation ±40°, azimuths
    /// 90°, 225°, 315°, aimed at the TCP (EDF).
    pub fn grasp(width: usize, height: usize) -> Self {
        let k = Intrinsics::from_fov(width, height, FOV_Y);
        let mut cameras = Vec::with_capacity(6);
        for pitch in [40.0f64, -40.0] {
            for yaw in [90.0f64, 225.0, 315.0] {
                let (p, y) = (pitch.to_radians(), yaw.to_radians());
                let eye = Point3::new(
                    0.3 * p.cos() * y.cos(),
                    0.3 * p.cos() * y.sin(),
                    0.3 * p.sin(),
                );
                cameras.push(Camera::look_at(eye, Point3::origin(), Vector3::z(), k));
            }
        }
        Self { cameras }
    }

    /// Renders every camera (rays in parallel).
    pub fn render(&self, scene: &RayScene, cfg: &RenderConfig) -> Vec<Frame> {
        self.cameras
            .iter()
            .enumerate()
            .map(|(i, c)| render(scene, c, i as u64, cfg))
            .collect()
    }

    /// Fused scene cloud (world frame) of `scene` without the `hidden` objects, cropped to
    /// `cfg.crop`; labels are object indices.
    ///
    /// # Errors
    /// [`CameraError`] if a shape cannot be built.
    pub fn scene_cloud(
        &self,
        scene: &Scene,
        cfg: &RenderConfig,
        hidden: &[usize],
    ) -> Result<PointCloud, CameraError> {
        let rs = RayScene::new(&scene.world_render_parts(hidden))?;
        fuse(&self.render(&rs, cfg), cfg.crop.as_ref())
    }
}

/// One RGB-D frame of `parts` seen from `eye` looking at `target` (world z up), with the
/// rig's field of view ([`FOV_Y`]), perfect depth and no crop: a snapshot for figures.
///
/// # Errors
/// [`CameraError`] if a shape cannot be built.
pub fn snapshot(
    parts: &[(usize, RenderPart)],
    eye: Point3<f64>,
    target: Point3<f64>,
    width: usize,
    height: usize,
) -> Result<Frame, CameraError> {
    let rs = RayScene::new(parts)?;
    let cam = Camera::look_at(
        eye,
        target,
        Vector3::z(),
        Intrinsics::from_fov(width, height, FOV_Y),
    );
    let cfg = RenderConfig {
        width,
        height,
        noise_seed: None,
        crop: None,
        ..RenderConfig::default()
    };
    Ok(CameraRig { cameras: vec![cam] }
        .render(&rs, &cfg)
        .pop()
        .expect("one camera, one frame"))
}

/// An axis-aligned crop box (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropBox {
    /// Minimum corner.
    pub min: Point3<f64>,
    /// Maximum corner.
    pub max: Point3<f64>,
}

impl CropBox {
    /// The scene workspace of docs/BENCHMARK_DESIGN.md §3.4: x, y ± 0.4 m, z from −0.02 to `z_max` above
    /// the table.
    pub fn workspace(z_max: f64) -> Self {
        Self {
            min: Point3::new(-0.4, -0.4, -0.02),
            max: Point3::new(0.4, 0.4, z_max),
        }
    }

    /// A cube of half side `h` around the origin (grasp clouds: 0.2 m).
    pub fn cube(h: f64) -> Self {
        Self {
            min: Point3::new(-h, -h, -h),
            max: Point3::new(h, h, h),
        }
    }

    /// Whether the box contains `p`.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| self.min[i] <= p[i] && p[i] <= self.max[i])
    }
}

/// Rendering options.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderConfig {
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
    /// Depth-noise seed; `None` renders perfect depth.
    pub noise_seed: Option<u64>,
    /// Unit direction toward the light.
    pub light: Vector3<f64>,
    /// Crop applied when fusing (`None`: keep everything).
    pub crop: Option<CropBox>,
    /// Rays longer than this (metres) count as misses.
    pub max_range: f64,
}

impl Default for RenderConfig {
    /// 320 × 240, no noise, workspace crop up to 0.6 m.
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            noise_seed: None,
            light: Vector3::new(0.3, -0.4, 1.0).normalize(),
            crop: Some(CropBox::workspace(0.6)),
            max_range: 4.0,
        }
    }
}

/// One rendered image.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The camera.
    pub camera: Camera,
    /// Depth per pixel, row-major (metres along the optical axis; 0 for no return).
    pub depth: Vec<f32>,
    /// Shaded colour per pixel, row-major (black for no return).
    pub rgb: Vec<[f32; 3]>,
    /// Object label per pixel (`u32::MAX` for no return).
    pub label: Vec<u32>,
}

impl Frame {
    /// Image width.
    pub fn width(&self) -> usize {
        self.camera.intrinsics.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.camera.intrinsics.height
    }

    /// Number of pixels with a return.
    pub fn valid(&self) -> usize {
        self.depth.iter().filter(|&&d| d > 0.0).count()
    }

    /// The back-projected point of pixel `i` in the camera's parent frame, if it has a return.
    pub fn point(&self, i: usize) -> Option<Point3<f64>> {
        let d = f64::from(self.depth[i]);
        if d <= 0.0 {
            return None;
        }
        let (u, v) = (i % self.width(), i / self.width());
        Some(self.camera.pose * Point3::from(self.camera.pixel_direction(u, v) * d))
    }
}

/// A ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit (distance in units of the ray direction's length).
    pub t: f64,
    /// Surface normal at the hit, facing the ray origin.
    pub normal: Vector3<f64>,
    /// Object label.
    pub label: u32,
    /// Base colour of the part hit.
    pub color: [f32; 3],
}

/// Render parts as parry shapes in a bounding-volume hierarchy.
pub struct RayScene {
    shapes: Vec<(Pose, SharedShape)>,
    meta: Vec<(u32, [f32; 3])>,
    bvh: Bvh,
}

impl RayScene {
    /// Builds the hierarchy over world-frame render parts labelled by object index.
    ///
    /// # Errors
    /// [`CameraError::Shape`] for a part parry cannot represent.
    pub fn new(parts: &[(usize, RenderPart)]) -> Result<Self, CameraError> {
        let mut shapes = Vec::with_capacity(parts.len());
        let mut meta = Vec::with_capacity(parts.len());
        let mut aabbs: Vec<Aabb> = Vec::with_capacity(parts.len());
        for (k, (obj, rp)) in parts.iter().enumerate() {
            if matches!(rp.part.shape, crate::geometry::Shape::HalfSpace { .. }) {
                continue;
            }
            let (pose, shape) =
                convert::render_part(&rp.part).map_err(|source| CameraError::Shape {
                    object: *obj,
                    part: k,
                    source,
                })?;
            aabbs.push(shape.compute_aabb(&pose));
            shapes.push((pose, shape));
            meta.push((*obj as u32, rp.color));
        }
        let bvh = Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs);
        Ok(Self { shapes, meta, bvh })
    }

    /// Number of shapes.
    pub fn len(&self) -> usize {
        self.shapes.len()
    }

    /// Whether the scene has no shapes.
    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }

    /// The closest hit along `origin + t · dir`, `0 ≤ t ≤ max_t`.
    pub fn cast(&self, origin: &Point3<f64>, dir: &Vector3<f64>, max_t: f64) -> Option<Hit> {
        if self.shapes.is_empty() {
            return None;
        }
        let ray = Ray::new(convert::point(origin), convert::vector(dir));
        let (leaf, hit) = self.bvh.find_best(
            max_t as Real,
            |node, best| node.cast_ray(&ray, best),
            |leaf, best| {
                let (pose, shape) = &self.shapes[leaf as usize];
                shape.cast_ray_and_get_normal(pose, &ray, best, true)
            },
        )?;
        let mut n = convert::from_vector(hit.normal);
        if n.dot(dir) > 0.0 {
            n = -n;
        }
        let norm = n.norm();
        if norm > 0.0 {
            n /= norm;
        }
        let (label, color) = self.meta[leaf as usize];
        Some(Hit {
            t: f64::from(hit.time_of_impact),
            normal: n,
            label,
            color,
        })
    }
}

/// One rendered image row: depth, colour, label.
type Row = (Vec<f32>, Vec<[f32; 3]>, Vec<u32>);

fn render(scene: &RayScene, cam: &Camera, cam_index: u64, cfg: &RenderConfig) -> Frame {
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let rot = cam.pose.rotation;
    let eye = Point3::from(cam.pose.translation.vector);
    let rows: Vec<Row> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut rng = cfg.noise_seed.map(|s| {
                let mut r =
                    ChaCha8Rng::seed_from_u64(s ^ cam_index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
                r.set_stream(v as u64);
                r
            });
            let mut depth = vec![0.0f32; w];
            let mut rgb = vec![[0.0f32; 3]; w];
            let mut label = vec![u32::MAX; w];
            for u in 0..w {
                let d_cam = cam.pixel_direction(u, v);
                let d = rot * d_cam;
                let Some(hit) = scene.cast(&eye, &d, cfg.max_range) else {
                    continue;
                };
                let mut z = hit.t;
                if let Some(rng) = rng.as_mut() {
                    let view = -d / d.norm();
                    let g: f64 = StandardNormal.sample(rng);
                    if hit.normal.dot(&view).abs() < 0.15 {
                        continue;
                    }
                    let sigma = 0.001 + 0.0019 * (z - 0.4) * (z - 0.4);
                    z = ((z + sigma * g) * 1000.0).round() / 1000.0;
                    if z <= 0.0 {
                        continue;
                    }
                }
                let shade = 0.3 + 0.7 * hit.normal.dot(&cfg.light).max(0.0);
                depth[u] = z as f32;
                rgb[u] = hit
                    .color
                    .map(|c| (f64::from(c) * shade).clamp(0.0, 1.0) as f32);
                label[u] = hit.label;
            }
            (depth, rgb, label)
        })
        .collect();
    let mut frame = Frame {
        camera: *cam,
        depth: Vec::with_capacity(w * h),
        rgb: Vec::with_capacity(w * h),
        label: Vec::with_capacity(w * h),
    };
    for (d, c, l) in rows {
        frame.depth.extend(d);
        frame.rgb.extend(c);
        frame.label.extend(l);
    }
    frame
}

/// Fuses frames into one cloud (frames in order, pixels row-major), keeping points inside
/// `crop`; labels are the object indices.
///
/// # Errors
/// [`CameraError::Cloud`] if the cloud is invalid (never for rendered frames).
pub fn fuse(frames: &[Frame], crop: Option<&CropBox>) -> Result<PointCloud, CameraError> {
    let mut points = Vec::new();
    let mut colors = Vec::new();
    let mut labels = Vec::new();
    for f in frames {
        for i in 0..f.depth.len() {
            if let Some(p) = f.point(i) {
                if crop.is_some_and(|c| !c.contains(&p)) {
                    continue;
                }
                points.push(Point3::new(p.x as f32, p.y as f32, p.z as f32));
                colors.push(f.rgb[i]);
                labels.push(f.label[i]);
            }
        }
    }
    Ok(PointCloud::try_new(
        points,
        colors,
        Some(Labels::U32(labels)),
    )?)
}
