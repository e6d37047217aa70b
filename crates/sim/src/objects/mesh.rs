//! Objects from Wavefront OBJ meshes, as convex compounds.
//!
//! A mesh object carries everything it needs in its [`MeshParams`], so that an episode spec
//! stays self-contained (a replay needs no asset file): the convex collision parts as point
//! sets (their hulls are the parts) and a triangle mesh to render.
//!
//! The collision parts come from an OBJ in one of two ways ([`Decomposition`]):
//! * [`Decomposition::PerGroup`]: one convex hull per `o`/`g` group, for a collision mesh that
//!   is already split into convex parts (pybullet's `mug_col.obj` is);
//! * [`Decomposition::Vhacd`]: parry's approximate convex decomposition (V-HACD) of the whole
//!   mesh, for a mesh that is not.
//!
//! Only `v`, `f`, `o` and `g` statements are read; faces with more than three corners are
//! fanned into triangles; `v/vt/vn` corners and negative (relative) indices are accepted;
//! every other statement (`vn`, `vt`, `usemtl`, `mtllib`, `s`, comments) is skipped.

use crate::geometry::{Part, RenderPart, Shape};
use crate::objects::{ObjectGeometry, Semantics};
use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// Errors of the OBJ reader and of the mesh conversion.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MeshError {
    /// The file could not be read.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        reason: String,
    },
    /// A statement could not be parsed.
    #[error("{source_name}, line {line}: {reason}")]
    Parse {
        /// The file (or the name given for the text).
        source_name: String,
        /// Line number, from 1.
        line: usize,
        /// What was expected.
        reason: String,
    },
    /// No face at all.
    #[error("{source_name}: no faces (expected at least one `f` statement)")]
    Empty {
        /// The file.
        source_name: String,
    },
    /// A group (or a decomposed part) spans no volume.
    #[error(
        "{source_name}: group {group:?} has a degenerate hull (expected at least 4 non-coplanar vertices)"
    )]
    Degenerate {
        /// The file.
        source_name: String,
        /// The group's name.
        group: String,
    },
    /// The mesh is not measurable as a mug (`objects::mesh_mug::measure_mug`).
    #[error("{source_name}: not measurable as a mug: {reason}")]
    NotAMug {
        /// The file.
        source_name: String,
        /// Which measurement step failed, and what it expected.
        reason: String,
    },
    /// A scale that is not a positive finite number.
    #[error("mesh scale {0} (expected a positive finite number)")]
    BadScale(f64),
}

/// One `o`/`g` group of an OBJ: the vertices its faces use and its triangles (indices into
/// its own `vertices`).
#[derive(Debug, Clone, PartialEq)]
pub struct ObjGroup {
    /// The group's name (`""` for faces before the first `o`/`g`).
    pub name: String,
    /// Vertices used by the group's faces.
    pub vertices: Vec<Point3<f64>>,
    /// Triangles.
    pub triangles: Vec<[u32; 3]>,
}

/// A parsed OBJ: its groups with faces, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjMesh {
    /// Where the mesh came from (for errors).
    pub source_name: String,
    /// Groups with at least one face.
    pub groups: Vec<ObjGroup>,
}

/// How the collision parts of a mesh are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decomposition {
    /// One convex hull per `o`/`g` group (a collision mesh split into convex parts).
    PerGroup,
    /// Parry's V-HACD decomposition of all groups together.
    Vhacd,
}

fn parse_index(tok: &str, n: usize, name: &str, line: usize) -> Result<usize, MeshError> {
    let err = |reason: String| MeshError::Parse {
        source_name: name.to_owned(),
        line,
        reason,
    };
    let first = tok.split('/').next().unwrap_or("");
    let i: i64 = first
        .parse()
        .map_err(|_| err(format!("face corner {tok:?} (expected a vertex index)")))?;
    let idx = if i > 0 {
        i - 1
    } else if i < 0 {
        n as i64 + i
    } else {
        -1
    };
    if idx < 0 || idx as usize >= n {
        return Err(err(format!(
            "face corner {tok:?} refers to vertex {i}, but {n} vertices are defined so far"
        )));
    }
    Ok(idx as usize)
}

/// Parses OBJ text; `source_name` names it in errors.
///
/// # Errors
/// [`MeshError::Parse`] for a malformed `v` or `f` statement (with the line),
/// [`MeshError::Empty`] when there is no face.
pub fn parse_obj(text: &str, source_name: &str) -> Result<ObjMesh, MeshError> {
    let mut vertices: Vec<Point3<f64>> = Vec::new();
    // Per group: name and triangles in global vertex indices.
    let mut groups: Vec<(String, Vec<[usize; 3]>)> = vec![(String::new(), Vec::new())];
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let l = raw.split('#').next().unwrap_or("").trim();
        let mut it = l.split_whitespace();
        match it.next() {
            Some("v") => {
                let c: Vec<f64> = it
                    .take(3)
                    .map(str::parse)
                    .collect::<Result<_, _>>()
                    .map_err(|_| MeshError::Parse {
                        source_name: source_name.to_owned(),
                        line,
                        reason: format!("vertex {l:?} (expected `v x y z` with numbers)"),
                    })?;
                if c.len() < 3 || c.iter().any(|x| !x.is_finite()) {
                    return Err(MeshError::Parse {
                        source_name: source_name.to_owned(),
                        line,
                        reason: format!("vertex {l:?} (expected `v x y z` with finite numbers)"),
                    });
                }
                vertices.push(Point3::new(c[0], c[1], c[2]));
            }
            Some("f") => {
                let idx = it
                    .map(|t| parse_index(t, vertices.len(), source_name, line))
                    .collect::<Result<Vec<_>, _>>()?;
                if idx.len() < 3 {
                    return Err(MeshError::Parse {
                        source_name: source_name.to_owned(),
                        line,
                        reason: format!("face {l:?} (expected at least 3 corners)"),
                    });
                }
                let g = &mut groups.last_mut().expect("a current group").1;
                for w in 1..idx.len() - 1 {
                    g.push([idx[0], idx[w], idx[w + 1]]);
                }
            }
            Some("o" | "g") => {
                let name: Vec<&str> = it.collect();
                groups.push((name.join(" "), Vec::new()));
            }
            _ => {}
        }
    }
    let groups: Vec<ObjGroup> = groups
        .into_iter()
        .filter(|(_, t)| !t.is_empty())
        .map(|(name, tris)| {
            // Renumber the group's vertices in order of first use.
            let mut map = std::collections::BTreeMap::new();
            let mut verts = Vec::new();
            let triangles = tris
                .iter()
                .map(|t| {
                    t.map(|g| {
                        *map.entry(g).or_insert_with(|| {
                            verts.push(vertices[g]);
                            (verts.len() - 1) as u32
                        })
                    })
                })
                .collect();
            ObjGroup {
                name,
                vertices: verts,
                triangles,
            }
        })
        .collect();
    if groups.is_empty() {
        return Err(MeshError::Empty {
            source_name: source_name.to_owned(),
        });
    }
    Ok(ObjMesh {
        source_name: source_name.to_owned(),
        groups,
    })
}

/// Reads and parses an OBJ file.
///
/// # Errors
/// [`MeshError::Io`] when the file cannot be read, else those of [`parse_obj`].
pub fn read_obj(path: &Path) -> Result<ObjMesh, MeshError> {
    let text = std::fs::read_to_string(path).map_err(|e| MeshError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    parse_obj(&text, &path.display().to_string())
}

impl ObjMesh {
    /// All groups as one triangle mesh.
    pub fn merged(&self) -> (Vec<Point3<f64>>, Vec<[u32; 3]>) {
        let mut v = Vec::new();
        let mut t = Vec::new();
        for g in &self.groups {
            let base = v.len() as u32;
            v.extend_from_slice(&g.vertices);
            t.extend(g.triangles.iter().map(|tri| tri.map(|i| i + base)));
        }
        (v, t)
    }

    /// The convex collision parts, as point sets whose hulls are the parts.
    ///
    /// # Errors
    /// [`MeshError::Degenerate`] when a part spans no volume.
    pub fn convex_parts(&self, how: Decomposition) -> Result<Vec<Vec<Point3<f64>>>, MeshError> {
        let parts: Vec<(String, Vec<Point3<f64>>)> = match how {
            Decomposition::PerGroup => self
                .groups
                .iter()
                .map(|g| (g.name.clone(), g.vertices.clone()))
                .collect(),
            Decomposition::Vhacd => {
                let (v, t) = self.merged();
                crate::convert::convex_decomposition(&v, &t)
                    .into_iter()
                    .enumerate()
                    .map(|(k, p)| (format!("vhacd part {k}"), p))
                    .collect()
            }
        };
        parts
            .into_iter()
            .map(|(name, pts)| {
                spans_volume(&pts)
                    .then_some(pts)
                    .ok_or(())
                    .map_err(|_| MeshError::Degenerate {
                        source_name: self.source_name.clone(),
                        group: name,
                    })
            })
            .collect()
    }
}

/// Whether the points span a volume: some four of them are not coplanar (relative to the
/// points' extent).
fn spans_volume(pts: &[Point3<f64>]) -> bool {
    let Some(a) = pts.first() else {
        return false;
    };
    let extent = pts.iter().map(|p| (p - a).norm()).fold(0.0, f64::max);
    let eps = 1e-9 * extent.max(f64::MIN_POSITIVE);
    let Some(b) = pts.iter().find(|p| (*p - a).norm() > eps) else {
        return false;
    };
    let ab = b - a;
    let Some(n) = pts
        .iter()
        .map(|p| ab.cross(&(p - a)))
        .find(|n| n.norm() > eps * ab.norm())
    else {
        return false;
    };
    let n = n.normalize();
    pts.iter().any(|p| n.dot(&(p - a)).abs() > eps)
}

/// A mesh object's data: convex collision parts and a render mesh in the object frame
/// (metres, z up), with the mass of the dynamic body it makes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeshParams {
    /// Where the meshes came from (file names; informative).
    pub source: String,
    /// Convex collision parts (each the hull of its points).
    pub hulls: Vec<Vec<[f64; 3]>>,
    /// Render mesh vertices.
    pub render_vertices: Vec<[f64; 3]>,
    /// Render mesh triangles.
    pub render_triangles: Vec<[u32; 3]>,
    /// Mass (kg).
    pub mass: f64,
}

impl MeshParams {
    /// From a visual mesh and a collision mesh (they may be the same), both scaled by `scale`
    /// about their origin and turned by `rotation` (for meshes whose up axis is not z).
    ///
    /// # Errors
    /// [`MeshError::BadScale`] for a scale that is not positive and finite, and those of
    /// [`ObjMesh::convex_parts`].
    pub fn from_obj(
        visual: &ObjMesh,
        collision: &ObjMesh,
        how: Decomposition,
        scale: f64,
        rotation: &nalgebra::UnitQuaternion<f64>,
        mass: f64,
    ) -> Result<Self, MeshError> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(MeshError::BadScale(scale));
        }
        let tf = |p: &Point3<f64>| {
            let q = rotation * (p.coords * scale);
            [q.x, q.y, q.z]
        };
        let hulls = collision
            .convex_parts(how)?
            .iter()
            .map(|pts| pts.iter().map(tf).collect())
            .collect();
        let (v, t) = visual.merged();
        Ok(Self {
            source: format!("{} / {}", visual.source_name, collision.source_name),
            hulls,
            render_vertices: v.iter().map(tf).collect(),
            render_triangles: t,
            mass,
        })
    }

    /// Geometry: one convex hull part per collision part, the render mesh in `color`.
    pub fn geometry(&self, color: [f32; 3]) -> ObjectGeometry {
        let p = |a: &[f64; 3]| Point3::new(a[0], a[1], a[2]);
        ObjectGeometry {
            collision: self
                .hulls
                .iter()
                .map(|h| {
                    Part::at_origin(Shape::ConvexHull {
                        points: h.iter().map(p).collect(),
                    })
                })
                .collect(),
            render: vec![RenderPart {
                part: Part::at_origin(Shape::TriMesh {
                    vertices: self.render_vertices.iter().map(p).collect(),
                    triangles: self.render_triangles.clone(),
                }),
                color,
            }],
            semantics: Semantics::None,
        }
    }
}
