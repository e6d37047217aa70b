//! Coloured point clouds with optional per-point labels.

use nalgebra::{Isometry3, Point3};
use thiserror::Error;

/// An RGB colour, each channel in `[0, 1]`.
pub type Rgb = [f32; 3];

/// Optional per-point labels (segmentation ids, part ids, ...), one per point.
///
/// The width is part of the data: it is stored on disk as `UINT16` or `UINT32`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Labels {
    /// 16-bit labels.
    U16(Vec<u16>),
    /// 32-bit labels.
    U32(Vec<u32>),
}

impl Labels {
    /// Number of labels.
    pub fn len(&self) -> usize {
        match self {
            Labels::U16(v) => v.len(),
            Labels::U32(v) => v.len(),
        }
    }

    /// Whether there are no labels.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The label of point `i` widened to `u32`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<u32> {
        match self {
            Labels::U16(v) => v.get(i).map(|&l| u32::from(l)),
            Labels::U32(v) => v.get(i).copied(),
        }
    }

    /// Name of the width, as written in error messages and on disk (`"u16"` or `"u32"`).
    pub fn width_name(&self) -> &'static str {
        match self {
            Labels::U16(_) => "u16",
            Labels::U32(_) => "u32",
        }
    }
}

/// An invalid point cloud, or an operation that would make one.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CloudError {
    /// A per-point array does not have one entry per point.
    #[error("point cloud has {points} points but {found} {what} (expected one per point)")]
    LengthMismatch {
        /// Which array (`"colors"` or `"labels"`).
        what: &'static str,
        /// Number of points.
        points: usize,
        /// Number of entries found.
        found: usize,
    },
    /// A position is NaN or infinite.
    #[error("point {index} has a non-finite position {value:?} (expected finite metres)")]
    NonFinitePosition {
        /// Point index.
        index: usize,
        /// The offending position.
        value: [f32; 3],
    },
    /// A colour channel is NaN or outside `[0, 1]`.
    #[error("point {index} has colour {channel} = {value} (expected a finite value in [0, 1])")]
    ColorOutOfRange {
        /// Point index.
        index: usize,
        /// `"red"`, `"green"` or `"blue"`.
        channel: &'static str,
        /// The offending value.
        value: f32,
    },
    /// Two clouds being concatenated disagree on labels.
    #[error(
        "cannot concatenate clouds with labels {left} and {right} (expected the same label width on both sides, or no labels on both)"
    )]
    LabelMismatch {
        /// Labels of the left cloud (`"none"`, `"u16"`, `"u32"`).
        left: &'static str,
        /// Labels of the right cloud.
        right: &'static str,
    },
    /// A pose used to transform the cloud is not finite.
    #[error("transform pose is not finite (expected a finite rotation and translation)")]
    NonFinitePose,
}

/// Axis-aligned bounding box of a non-empty cloud, in the cloud's frame (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Componentwise minimum.
    pub min: Point3<f32>,
    /// Componentwise maximum.
    pub max: Point3<f32>,
}

impl Aabb {
    /// `max - min` per axis.
    pub fn extent(&self) -> [f32; 3] {
        [
            self.max.x - self.min.x,
            self.max.y - self.min.y,
            self.max.z - self.min.z,
        ]
    }

    /// Midpoint of the box.
    pub fn center(&self) -> Point3<f32> {
        nalgebra::center(&self.min, &self.max)
    }

    /// Whether `p` lies inside the closed box.
    pub fn contains(&self, p: &Point3<f32>) -> bool {
        (0..3).all(|i| self.min[i] <= p[i] && p[i] <= self.max[i])
    }
}

/// A point cloud: positions in metres (f32), an RGB colour per point in `[0, 1]`, and optional
/// per-point labels.
///
/// **Invariants** (checked by [`PointCloud::try_new`], kept by every method): one colour per
/// point, one label per point when labels are present, finite positions, every colour channel
/// finite and in `[0, 1]`. The cloud may be empty (the identity of [`PointCloud::concat`]);
/// demonstration steps reject empty clouds.
///
/// Positions are `f32`, like the sensor data and the networks that consume them; geometry that
/// moves clouds ([`PointCloud::try_transformed`]) is computed in `f64` and rounded once.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    points: Vec<Point3<f32>>,
    colors: Vec<Rgb>,
    labels: Option<Labels>,
}

const CHANNELS: [&str; 3] = ["red", "green", "blue"];

impl PointCloud {
    /// The empty cloud (no labels).
    pub fn empty() -> Self {
        Self::default()
    }

    /// Validates and builds a cloud.
    ///
    /// # Errors
    /// [`CloudError::LengthMismatch`] when `colors` or `labels` do not have one entry per point,
    /// [`CloudError::NonFinitePosition`] for a NaN or infinite coordinate,
    /// [`CloudError::ColorOutOfRange`] for a colour channel that is NaN or outside `[0, 1]`.
    /// The first offending point is reported.
    pub fn try_new(
        points: Vec<Point3<f32>>,
        colors: Vec<Rgb>,
        labels: Option<Labels>,
    ) -> Result<Self, CloudError> {
        if colors.len() != points.len() {
            return Err(CloudError::LengthMismatch {
                what: "colors",
                points: points.len(),
                found: colors.len(),
            });
        }
        if let Some(l) = &labels
            && l.len() != points.len()
        {
            return Err(CloudError::LengthMismatch {
                what: "labels",
                points: points.len(),
                found: l.len(),
            });
        }
        for (index, p) in points.iter().enumerate() {
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                return Err(CloudError::NonFinitePosition {
                    index,
                    value: [p.x, p.y, p.z],
                });
            }
        }
        for (index, c) in colors.iter().enumerate() {
            for (k, &value) in c.iter().enumerate() {
                // `contains` is false for NaN.
                if !(0.0..=1.0).contains(&value) {
                    return Err(CloudError::ColorOutOfRange {
                        index,
                        channel: CHANNELS[k],
                        value,
                    });
                }
            }
        }
        Ok(Self {
            points,
            colors,
            labels,
        })
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Positions in metres.
    pub fn points(&self) -> &[Point3<f32>] {
        &self.points
    }

    /// Colours, one per point, each channel in `[0, 1]`.
    pub fn colors(&self) -> &[Rgb] {
        &self.colors
    }

    /// Per-point labels, if any.
    pub fn labels(&self) -> Option<&Labels> {
        self.labels.as_ref()
    }

    /// Takes the cloud apart into `(points, colors, labels)`.
    pub fn into_parts(self) -> (Vec<Point3<f32>>, Vec<Rgb>, Option<Labels>) {
        (self.points, self.colors, self.labels)
    }

    /// The cloud with every position mapped by `pose` (`p' = R p + t`); colours and labels are
    /// kept. Computed in `f64` and rounded to `f32` once per coordinate.
    ///
    /// To move a cloud from frame `b` to frame `a`, pass the pose of `b` in `a` (`T_ab`).
    ///
    /// # Errors
    /// [`CloudError::NonFinitePose`] if the pose has a non-finite entry, and
    /// [`CloudError::NonFinitePosition`] if a transformed coordinate overflows `f32`.
    pub fn try_transformed(&self, pose: &Isometry3<f64>) -> Result<PointCloud, CloudError> {
        let q = pose.rotation.quaternion();
        let t = pose.translation.vector;
        if !(q.coords.iter().all(|v| v.is_finite()) && t.iter().all(|v| v.is_finite())) {
            return Err(CloudError::NonFinitePose);
        }
        let r = pose.rotation.to_rotation_matrix();
        let m = r.matrix();
        let mut points = Vec::with_capacity(self.points.len());
        for (index, p) in self.points.iter().enumerate() {
            let v = nalgebra::Vector3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
            let w = m * v + t;
            let out = Point3::new(w.x as f32, w.y as f32, w.z as f32);
            if !(out.x.is_finite() && out.y.is_finite() && out.z.is_finite()) {
                return Err(CloudError::NonFinitePosition {
                    index,
                    value: [out.x, out.y, out.z],
                });
            }
            points.push(out);
        }
        Ok(PointCloud {
            points,
            colors: self.colors.clone(),
            labels: self.labels.clone(),
        })
    }

    /// Like [`PointCloud::try_transformed`].
    ///
    /// # Panics
    /// If the pose is not finite or a transformed coordinate overflows `f32`.
    pub fn transformed(&self, pose: &Isometry3<f64>) -> PointCloud {
        match self.try_transformed(pose) {
            Ok(c) => c,
            Err(e) => panic!("PointCloud::transformed: {e}"),
        }
    }

    /// Appends `other` after `self` (points, colours and labels, in order).
    ///
    /// An empty cloud without labels is the identity on either side.
    ///
    /// # Errors
    /// [`CloudError::LabelMismatch`] if one side has labels and the other does not, or the
    /// label widths differ (and neither side is an empty unlabelled cloud).
    pub fn concat(&self, other: &PointCloud) -> Result<PointCloud, CloudError> {
        if self.is_empty() && self.labels.is_none() {
            return Ok(other.clone());
        }
        if other.is_empty() && other.labels.is_none() {
            return Ok(self.clone());
        }
        let labels = match (&self.labels, &other.labels) {
            (None, None) => None,
            (Some(Labels::U16(a)), Some(Labels::U16(b))) => {
                Some(Labels::U16(a.iter().chain(b).copied().collect()))
            }
            (Some(Labels::U32(a)), Some(Labels::U32(b))) => {
                Some(Labels::U32(a.iter().chain(b).copied().collect()))
            }
            (l, r) => {
                return Err(CloudError::LabelMismatch {
                    left: l.as_ref().map_or("none", Labels::width_name),
                    right: r.as_ref().map_or("none", Labels::width_name),
                });
            }
        };
        let mut points = Vec::with_capacity(self.len() + other.len());
        points.extend_from_slice(&self.points);
        points.extend_from_slice(&other.points);
        let mut colors = Vec::with_capacity(self.len() + other.len());
        colors.extend_from_slice(&self.colors);
        colors.extend_from_slice(&other.colors);
        Ok(PointCloud {
            points,
            colors,
            labels,
        })
    }

    /// Axis-aligned bounding box, or `None` for an empty cloud.
    pub fn bounding_box(&self) -> Option<Aabb> {
        let first = self.points.first()?;
        let mut min = *first;
        let mut max = *first;
        for p in &self.points[1..] {
            for i in 0..3 {
                min[i] = min[i].min(p[i]);
                max[i] = max[i].max(p[i]);
            }
        }
        Some(Aabb { min, max })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn cloud3() -> PointCloud {
        PointCloud::try_new(
            vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, -2.0, 0.5),
                Point3::new(-0.25, 3.0, 2.0),
            ],
            vec![[0.0, 0.5, 1.0], [1.0, 1.0, 1.0], [0.2, 0.3, 0.4]],
            None,
        )
        .unwrap()
    }

    #[test]
    fn validation_reports_first_offender() {
        let p = vec![Point3::new(0.0f32, 0.0, 0.0); 2];
        assert_eq!(
            PointCloud::try_new(p.clone(), vec![[0.0; 3]], None),
            Err(CloudError::LengthMismatch {
                what: "colors",
                points: 2,
                found: 1
            })
        );
        assert_eq!(
            PointCloud::try_new(p.clone(), vec![[0.0; 3]; 2], Some(Labels::U16(vec![1]))),
            Err(CloudError::LengthMismatch {
                what: "labels",
                points: 2,
                found: 1
            })
        );
        let mut bad = p.clone();
        bad[1].y = f32::NAN;
        assert!(matches!(
            PointCloud::try_new(bad, vec![[0.0; 3]; 2], None),
            Err(CloudError::NonFinitePosition { index: 1, .. })
        ));
        let mut inf = p.clone();
        inf[0].z = f32::INFINITY;
        assert!(matches!(
            PointCloud::try_new(inf, vec![[0.0; 3]; 2], None),
            Err(CloudError::NonFinitePosition { index: 0, .. })
        ));
        assert_eq!(
            PointCloud::try_new(p.clone(), vec![[0.0; 3], [0.0, 1.5, 0.0]], None),
            Err(CloudError::ColorOutOfRange {
                index: 1,
                channel: "green",
                value: 1.5
            })
        );
        assert!(matches!(
            PointCloud::try_new(p.clone(), vec![[0.0, 0.0, -0.01], [0.0; 3]], None),
            Err(CloudError::ColorOutOfRange {
                index: 0,
                channel: "blue",
                ..
            })
        ));
        assert!(matches!(
            PointCloud::try_new(p, vec![[f32::NAN, 0.0, 0.0], [0.0; 3]], None),
            Err(CloudError::ColorOutOfRange {
                index: 0,
                channel: "red",
                ..
            })
        ));
    }

    #[test]
    fn error_messages_say_what_was_expected() {
        let e = PointCloud::try_new(vec![Point3::origin()], vec![[2.0, 0.0, 0.0]], None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("point 0") && e.contains("[0, 1]"), "{e}");
    }

    #[test]
    fn transform_matches_isometry_and_inverse_round_trips() {
        let c = cloud3();
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7),
        );
        let moved = c.try_transformed(&pose).unwrap();
        for (a, b) in c.points().iter().zip(moved.points()) {
            let expect = pose * a.cast::<f64>();
            assert!((expect - b.cast::<f64>()).norm() < 1e-6);
        }
        assert_eq!(moved.colors(), c.colors());
        let back = moved.try_transformed(&pose.inverse()).unwrap();
        for (a, b) in c.points().iter().zip(back.points()) {
            assert!((a - b).norm() < 1e-6);
        }
        let nan_pose = Isometry3::from_parts(
            Translation3::new(f64::NAN, 0.0, 0.0),
            UnitQuaternion::identity(),
        );
        assert_eq!(c.try_transformed(&nan_pose), Err(CloudError::NonFinitePose));
        let huge = Isometry3::from_parts(
            Translation3::new(1e300, 0.0, 0.0),
            UnitQuaternion::identity(),
        );
        assert!(matches!(
            c.try_transformed(&huge),
            Err(CloudError::NonFinitePosition { index: 0, .. })
        ));
    }

    #[test]
    fn concat_appends_in_order_and_checks_labels() {
        let c = cloud3();
        let cc = c.concat(&c).unwrap();
        assert_eq!(cc.len(), 6);
        assert_eq!(&cc.points()[3..], c.points());
        assert_eq!(PointCloud::empty().concat(&c).unwrap(), c);
        assert_eq!(c.concat(&PointCloud::empty()).unwrap(), c);

        let (p, col, _) = c.clone().into_parts();
        let l16 =
            PointCloud::try_new(p.clone(), col.clone(), Some(Labels::U16(vec![1, 2, 3]))).unwrap();
        let l32 = PointCloud::try_new(p, col, Some(Labels::U32(vec![7, 8, 9]))).unwrap();
        assert_eq!(
            l16.concat(&l16).unwrap().labels(),
            Some(&Labels::U16(vec![1, 2, 3, 1, 2, 3]))
        );
        assert_eq!(
            l16.concat(&l32),
            Err(CloudError::LabelMismatch {
                left: "u16",
                right: "u32"
            })
        );
        assert_eq!(
            c.concat(&l32),
            Err(CloudError::LabelMismatch {
                left: "none",
                right: "u32"
            })
        );
    }

    #[test]
    fn bounding_box() {
        assert_eq!(PointCloud::empty().bounding_box(), None);
        let b = cloud3().bounding_box().unwrap();
        assert_eq!(b.min, Point3::new(-0.25, -2.0, 0.0));
        assert_eq!(b.max, Point3::new(1.0, 3.0, 2.0));
        assert_eq!(b.extent(), [1.25, 5.0, 2.0]);
        assert!(cloud3().points().iter().all(|p| b.contains(p)));
        assert!(!b.contains(&Point3::new(0.0, 0.0, 2.5)));
    }
}
