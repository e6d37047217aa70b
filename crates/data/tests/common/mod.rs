//! Deterministic sample datasets for the integration tests and benches.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use edf_data::{
    Dataset, DatasetMeta, DemoMeta, DemoStep, Demonstration, Labels, PointCloud, StepKind,
};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};

/// SplitMix64: a tiny deterministic generator, enough for test data.
pub struct Mix(pub u64);

impl Mix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    /// A random unit quaternion (normalized Gaussian-ish, then canonical sign left to the step).
    pub fn rotation(&mut self) -> UnitQuaternion<f64> {
        loop {
            let q = Quaternion::new(
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
            );
            let n = q.norm();
            if n > 0.1 && n < 1.0 {
                return UnitQuaternion::from_quaternion(q);
            }
        }
    }
}

/// Floats whose decimal printing is delicate: negative zero, a subnormal, the largest finite
/// f32 below 1, values with many significant digits.
pub const TRICKY_F32: [f32; 6] = [-0.0, 1.0e-40, 0.999_999_94, 0.1, 1.0 / 3.0, -123.456_79];

/// A cloud of `n` points in a 1 m cube, colours in [0, 1] (including exact 0 and 1), the first
/// points set to [`TRICKY_F32`] values.
pub fn cloud(rng: &mut Mix, n: usize, labels: Option<&str>) -> PointCloud {
    let mut points = Vec::with_capacity(n);
    let mut colors = Vec::with_capacity(n);
    for i in 0..n {
        let mut p = Point3::new(
            rng.range(-0.5, 0.5) as f32,
            rng.range(-0.5, 0.5) as f32,
            rng.range(0.0, 0.6) as f32,
        );
        let mut c = [rng.unit() as f32, rng.unit() as f32, rng.unit() as f32];
        if i < TRICKY_F32.len() {
            p.x = TRICKY_F32[i];
            p.z = TRICKY_F32[(i + 3) % TRICKY_F32.len()];
            c = [0.0, 1.0, TRICKY_F32[i].abs().min(1.0)];
        }
        points.push(p);
        colors.push(c);
    }
    let labels = match labels {
        None => None,
        Some("u16") => Some(Labels::U16((0..n).map(|_| rng.next_u64() as u16).collect())),
        Some(_) => Some(Labels::U32((0..n).map(|_| rng.next_u64() as u32).collect())),
    };
    PointCloud::try_new(points, colors, labels).expect("valid sample cloud")
}

pub fn pose(rng: &mut Mix) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(
            rng.range(-0.4, 0.4),
            rng.range(-0.4, 0.4),
            rng.range(0.0, 0.5),
        ),
        rng.rotation(),
    )
}

/// A dataset of `demos` demonstrations with `scene_points` points per scene cloud.
///
/// Demo 0 has labels (u16 scene, u32 grasp), several target poses with modes and a pose with
/// `qw < 0` before canonicalization; the others vary.
pub fn dataset(seed: u64, demos: usize, scene_points: usize) -> Dataset {
    let mut rng = Mix(seed);
    let mut out = Vec::new();
    for k in 0..demos {
        let mut steps = Vec::new();
        for kind in StepKind::ALL {
            let (scene_labels, grasp_labels) = if k == 0 {
                (Some("u16"), Some("u32"))
            } else {
                (None, None)
            };
            let scene = cloud(&mut rng, scene_points, scene_labels);
            let grasp = cloud(&mut rng, scene_points / 10 + 1, grasp_labels);
            let n_poses = 1 + (k + usize::from(kind == StepKind::Place)) % 3;
            let mut poses: Vec<_> = (0..n_poses).map(|_| pose(&mut rng)).collect();
            // A negative-w input, which the step stores with the canonical sign.
            let q = *poses[0].rotation.quaternion();
            let neg = if q.w > 0.0 { -q } else { q };
            poses[0].rotation = UnitQuaternion::new_unchecked(neg);
            let mut step = DemoStep::try_new(scene, grasp, poses).expect("valid sample step");
            if k % 2 == 0 {
                let modes = (0..n_poses).map(|i| format!("mode-{i}")).collect();
                step = step.with_modes(modes).expect("one mode per pose");
            }
            steps.push(step);
        }
        let place = steps.pop().unwrap();
        let pick = steps.pop().unwrap();
        let mut extra = BTreeMap::new();
        extra.insert("spec".to_string(), format!("{{\"episode\": {k}}}"));
        extra.insert(
            "note".to_string(),
            "ünïcode, \"quotes\" and\nnewlines".to_string(),
        );
        out.push(Demonstration {
            meta: DemoMeta {
                task: "mug_on_hanger".to_string(),
                scenario: "default".to_string(),
                split: "train".to_string(),
                episode: k as u64,
                instance: (k / 2) as u64,
                seed: u64::MAX - k as u64,
                extra,
            },
            pick,
            place,
        });
    }
    let mut extra = BTreeMap::new();
    extra.insert("generator".to_string(), "tests/common".to_string());
    Dataset {
        meta: DatasetMeta {
            name: "sample".to_string(),
            extra,
        },
        demos: out,
    }
}

/// A fresh scratch directory under cargo's per-target temporary directory.
pub fn scratch_dir(test: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("edf-data-tests")
        .join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// Bit patterns of every float in a dataset (PartialEq treats -0.0 == 0.0; this does not).
pub fn bits(d: &Dataset) -> Vec<u64> {
    let mut out = Vec::new();
    for demo in &d.demos {
        for kind in StepKind::ALL {
            let s = demo.step(kind);
            for c in [s.scene_cloud(), s.grasp_cloud()] {
                for p in c.points() {
                    out.extend([p.x, p.y, p.z].map(|v| u64::from(v.to_bits())));
                }
                for col in c.colors() {
                    out.extend(col.map(|v| u64::from(v.to_bits())));
                }
            }
            for p in s.target_poses() {
                out.extend(edf_data::pose::to_vec7(p).map(f64::to_bits));
            }
        }
    }
    out
}
