//! numpy arrays in and out: the checks every array argument passes (shape, dtype, finite,
//! non-empty, range), each error naming the argument, and the conversions to and from
//! `edf_data` point clouds and pose vectors.

use edf_data::{Labels, PointCloud};
use nalgebra::{Isometry3, Point3};
use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::errors::input;

/// The colour given to every point of a cloud passed without colours (mid grey).
pub const DEFAULT_GRAY: f32 = 0.5;

/// `obj` as a numpy array (`numpy.asarray` for anything else), or an `InputError` naming `name`.
fn as_array<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyUntypedArray>> {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return Ok(a.clone());
    }
    let np = obj.py().import("numpy")?;
    let a = np.call_method1("asarray", (obj,)).map_err(|e| {
        input(format!(
            "{name}: expected a numpy array, got {} that numpy cannot convert ({e})",
            type_name(obj)
        ))
    })?;
    a.cast_into::<PyUntypedArray>()
        .map_err(|_| input(format!("{name}: expected a numpy array")))
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map_or_else(|_| "an object".to_owned(), |n| format!("a {n}"))
}

/// The rows of an `(N, 3)` floating-point array `obj` (argument `name`) as `f64`, checked:
/// a numpy array (or convertible), two dimensions, three columns, at least one row when
/// `non_empty`, a float dtype, finite entries.
///
/// # Errors
/// `InputError` naming `name`, the shape or dtype found, and the first bad row.
pub fn rows3(name: &str, obj: &Bound<'_, PyAny>, non_empty: bool) -> PyResult<Vec<[f64; 3]>> {
    let a = as_array(name, obj)?;
    let shape = a.shape().to_vec();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(input(format!(
            "{name}: expected an array of shape (N, 3), got shape {}",
            shape_str(&shape)
        )));
    }
    if non_empty && shape[0] == 0 {
        return Err(input(format!(
            "{name}: expected at least one point, got shape (0, 3)"
        )));
    }
    let dtype = a.dtype();
    if dtype.kind() != b'f' {
        return Err(input(format!(
            "{name}: expected a floating-point array (float32 or float64), got dtype {}",
            dtype.str()?
        )));
    }
    let np = a.py().import("numpy")?;
    let f = np.call_method1("ascontiguousarray", (&a, "float64"))?;
    let f = f
        .cast_into::<PyArray2<f64>>()
        .map_err(|_| input(format!("{name}: expected a two-dimensional float array")))?;
    let ro = f.readonly();
    let data = ro.as_slice().map_err(|e| input(format!("{name}: {e}")))?;
    let rows: Vec<[f64; 3]> = data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    if let Some((i, r)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| !r.iter().all(|v| v.is_finite()))
    {
        return Err(input(format!(
            "{name}: row {i} is {r:?}: every entry must be finite (no NaN or infinity)"
        )));
    }
    Ok(rows)
}

fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// A point cloud from positions `points` (argument `name`, `(N, 3)`, metres) and optional
/// colours (argument `colors_name`, `(N, 3)` in `[0, 1]`; [`DEFAULT_GRAY`] when `None`).
///
/// # Errors
/// `InputError` for a bad array (see [`rows3`]), coordinates beyond `f32`, a colour count
/// other than the point count, or a colour outside `[0, 1]`.
pub fn cloud(
    name: &str,
    points: &Bound<'_, PyAny>,
    colors_name: &str,
    colors: Option<&Bound<'_, PyAny>>,
) -> PyResult<PointCloud> {
    cloud_with_labels(name, points, colors_name, colors, None)
}

/// [`cloud`] with optional per-point labels (`labels`: a 1-D `uint16` or `uint32` array, or
/// any integer array with values below 2³², stored as `u32`).
///
/// # Errors
/// As [`cloud`]; labels of another length or outside `u32`.
pub fn cloud_with_labels(
    name: &str,
    points: &Bound<'_, PyAny>,
    colors_name: &str,
    colors: Option<&Bound<'_, PyAny>>,
    labels: Option<(&str, &Bound<'_, PyAny>)>,
) -> PyResult<PointCloud> {
    let p = rows3(name, points, true)?;
    let mut pts = Vec::with_capacity(p.len());
    for (i, r) in p.iter().enumerate() {
        let q = Point3::new(r[0] as f32, r[1] as f32, r[2] as f32);
        if !(q.x.is_finite() && q.y.is_finite() && q.z.is_finite()) {
            return Err(input(format!(
                "{name}: row {i} is {r:?}: beyond the float32 range of point positions"
            )));
        }
        pts.push(q);
    }
    let cols: Vec<[f32; 3]> = match colors {
        None => vec![[DEFAULT_GRAY; 3]; pts.len()],
        Some(c) if c.is_none() => vec![[DEFAULT_GRAY; 3]; pts.len()],
        Some(c) => {
            let c = rows3(colors_name, c, false)?;
            if c.len() != pts.len() {
                return Err(input(format!(
                    "{colors_name}: {} colours for the {} points of {name} (expected one per point)",
                    c.len(),
                    pts.len()
                )));
            }
            if let Some((i, r)) = c
                .iter()
                .enumerate()
                .find(|(_, r)| !r.iter().all(|v| (0.0..=1.0).contains(v)))
            {
                return Err(input(format!(
                    "{colors_name}: row {i} is {r:?}: colours are RGB in [0, 1]"
                )));
            }
            c.iter()
                .map(|r| [r[0] as f32, r[1] as f32, r[2] as f32])
                .collect()
        }
    };
    let labels = match labels {
        Some((lname, l)) if !l.is_none() => Some(label_vec(lname, l, pts.len())?),
        _ => None,
    };
    PointCloud::try_new(pts, cols, labels).map_err(|e| input(format!("{name}: {e}")))
}

fn label_vec(name: &str, obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Labels> {
    let a = as_array(name, obj)?;
    if a.shape() != [n] {
        return Err(input(format!(
            "{name}: expected a 1-D array of {n} labels (one per point), got shape {}",
            shape_str(a.shape())
        )));
    }
    let dtype = a.dtype();
    let kind = dtype.kind();
    if kind != b'u' && kind != b'i' {
        return Err(input(format!(
            "{name}: expected an integer array (uint16 or uint32), got dtype {}",
            dtype.str()?
        )));
    }
    let is_u16 = kind == b'u' && dtype.itemsize() == 2;
    let np = a.py().import("numpy")?;
    let wide = np.call_method1("ascontiguousarray", (&a, "int64"))?;
    let wide = wide
        .cast_into::<PyArray1<i64>>()
        .map_err(|_| input(format!("{name}: expected a 1-D integer array")))?;
    let ro = wide.readonly();
    let v = ro.as_slice().map_err(|e| input(format!("{name}: {e}")))?;
    if let Some((i, x)) = v
        .iter()
        .enumerate()
        .find(|(_, x)| !(0..=i64::from(u32::MAX)).contains(*x))
    {
        return Err(input(format!(
            "{name}: label {i} is {x}: labels are unsigned 32-bit integers"
        )));
    }
    Ok(if is_u16 {
        Labels::U16(v.iter().map(|&x| x as u16).collect())
    } else {
        Labels::U32(v.iter().map(|&x| x as u32).collect())
    })
}

/// A cloud as numpy arrays: positions, colours, labels (if any).
pub type CloudArrays<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Option<Bound<'py, PyAny>>,
);

/// `(N, 3)` `float32` arrays of a cloud's positions and colours, and its labels (1-D, `uint16`
/// or `uint32`) if it has any.
pub fn cloud_arrays<'py>(py: Python<'py>, c: &PointCloud) -> PyResult<CloudArrays<'py>> {
    let pts: Vec<f32> = c.points().iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let cols: Vec<f32> = c.colors().iter().flatten().copied().collect();
    let n = c.len();
    let p = PyArray1::from_vec(py, pts).reshape([n, 3])?;
    let k = PyArray1::from_vec(py, cols).reshape([n, 3])?;
    let labels = c.labels().map(|l| match l {
        Labels::U16(v) => PyArray1::from_slice(py, v).into_any(),
        Labels::U32(v) => PyArray1::from_slice(py, v).into_any(),
    });
    Ok((p, k, labels))
}

/// A `(K, 7)` `float64` array of poses `(qw, qx, qy, qz, x, y, z)`, `qw ≥ 0`.
pub fn poses_array<'py>(
    py: Python<'py>,
    poses: &[Isometry3<f64>],
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let v: Vec<f64> = poses.iter().flat_map(edf_data::pose::to_vec7).collect();
    PyArray1::from_vec(py, v).reshape([poses.len(), 7])
}

/// The rows of a `(K, 7)` pose array (argument `name`), each checked by
/// `edf_data::pose::try_from_vec7` after canonicalizing the sign of the quaternion.
///
/// # Errors
/// `InputError` naming `name`, the shape or the first bad pose.
pub fn poses(name: &str, obj: &Bound<'_, PyAny>) -> PyResult<Vec<Isometry3<f64>>> {
    let a = as_array(name, obj)?;
    let shape = a.shape().to_vec();
    if shape.len() != 2 || shape[1] != 7 {
        return Err(input(format!(
            "{name}: expected an array of shape (K, 7) of poses (qw, qx, qy, qz, x, y, z), got \
             shape {}",
            shape_str(&shape)
        )));
    }
    if a.dtype().kind() != b'f' {
        return Err(input(format!(
            "{name}: expected a floating-point array, got dtype {}",
            a.dtype().str()?
        )));
    }
    let np = a.py().import("numpy")?;
    let f = np.call_method1("ascontiguousarray", (&a, "float64"))?;
    let f = f
        .cast_into::<PyArray2<f64>>()
        .map_err(|_| input(format!("{name}: expected a two-dimensional float array")))?;
    let ro = f.readonly();
    let data = ro.as_slice().map_err(|e| input(format!("{name}: {e}")))?;
    data.chunks_exact(7)
        .enumerate()
        .map(|(i, c)| {
            let mut v: [f64; 7] = c.try_into().expect("chunks of 7");
            if v[0] < 0.0 {
                for q in &mut v[..4] {
                    *q = -*q;
                }
            }
            edf_data::pose::try_from_vec7(v)
                .map_err(|e| input(format!("{name}: pose {i} {c:?}: {e}")))
        })
        .collect()
}
