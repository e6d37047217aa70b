//! Point-cloud operations outside autodiff: voxel-grid downsampling, farthest point sampling,
//! radius graphs and bipartite radius search.
//!
//! Everything here is plain Rust on `[f64; 3]` positions (metres, or whatever unit the caller
//! uses consistently) and produces index lists that the candle layers consume. Nothing here is
//! differentiable: the network differentiates with respect to features and edge vectors computed
//! from these indices, never through the choice of the indices.
//!
//! Conventions:
//! * An edge `(src, dst)` carries a message from `src` to `dst`; its edge vector is
//!   `x_dst − x_src` (as in e3nn's `gate_points` and Diffusion-EDFs' graph blocks).
//! * Edge lists come out grouped by destination (ascending), and within one destination sorted by
//!   distance (ascending, ties by source index). With a neighbour cap, each destination keeps its
//!   `max_neighbors` *nearest* sources, so the result is deterministic and independent of the
//!   order in which the spatial hash visits cells.
//! * Neighbourhoods are closed balls minus nothing: `|x_dst − x_src| < radius` (strict, as in
//!   torch_cluster's `radius`).
//!
//! Design: neighbour search is a spatial hash with cubic cells of side `radius`, built by sorting
//! the points by integer cell key (no `HashMap`, so no dependence on hash iteration order). A
//! query visits the 27 cells around its own, found by binary search. Cost is
//! `O(N log N + Σ neighbours)`; there is no `O(N²)` path.
//!
//! ```
//! use edf_equivariant::pointcloud::{radius_graph, farthest_point_sampling};
//! use rand::SeedableRng;
//! let pts = [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [1.0, 0.0, 0.0]];
//! let g = radius_graph(&pts, 0.1, None).unwrap();
//! assert_eq!(g.len(), 2); // 0 <-> 1, the far point is alone
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
//! let idx = farthest_point_sampling(&pts, 2, &mut rng).unwrap();
//! assert_eq!(idx.len(), 2);
//! ```

use rand::Rng;
use rayon::prelude::*;

/// Errors of the point-cloud operations; each names the offending argument.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PointCloudError {
    /// A coordinate (or color channel) is NaN or infinite.
    #[error("{argument}[{index}] is not finite")]
    NonFinite {
        /// Name of the argument.
        argument: &'static str,
        /// Index of the point.
        index: usize,
    },
    /// A length parameter (radius, voxel size) is not a positive finite number.
    #[error("{argument} must be positive and finite, got {value}")]
    InvalidLength {
        /// Name of the argument.
        argument: &'static str,
        /// The value received.
        value: f64,
    },
    /// Two arguments that must have the same length do not.
    #[error("{argument} has {got} entries, expected {expected} (one per point)")]
    LengthMismatch {
        /// Name of the argument.
        argument: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
    /// More points than a `u32` edge index can address.
    #[error("{argument} has {got} points, more than the u32 index limit")]
    TooManyPoints {
        /// Name of the argument.
        argument: &'static str,
        /// Number of points.
        got: usize,
    },
    /// A point is so far from the origin, relative to the cell size, that its cell key overflows.
    #[error("{argument}[{index}] is too far from the origin for cell size {cell}")]
    CellOverflow {
        /// Name of the argument.
        argument: &'static str,
        /// Index of the point.
        index: usize,
        /// Cell size.
        cell: f64,
    },
}

/// A directed edge list: edge `e` goes from `src[e]` to `dst[e]`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Edges {
    /// Source point of each edge.
    pub src: Vec<u32>,
    /// Destination point of each edge.
    pub dst: Vec<u32>,
}

impl Edges {
    /// Number of edges.
    pub fn len(&self) -> usize {
        self.src.len()
    }

    /// Whether there are no edges.
    pub fn is_empty(&self) -> bool {
        self.src.is_empty()
    }
}

/// The result of [`voxel_downsample`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Downsampled {
    /// Mean position of the points in each occupied voxel.
    pub positions: Vec<[f64; 3]>,
    /// Mean color of the points in each occupied voxel (empty when no colors were given).
    pub colors: Vec<[f64; 3]>,
    /// Number of input points that fell into each voxel.
    pub counts: Vec<u32>,
}

fn check_finite(argument: &'static str, pts: &[[f64; 3]]) -> Result<(), PointCloudError> {
    match pts.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        Some(index) => Err(PointCloudError::NonFinite { argument, index }),
        None => Ok(()),
    }
}

fn check_length(argument: &'static str, value: f64) -> Result<(), PointCloudError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(PointCloudError::InvalidLength { argument, value })
    }
}

fn check_count(argument: &'static str, n: usize) -> Result<(), PointCloudError> {
    if n > u32::MAX as usize {
        Err(PointCloudError::TooManyPoints { argument, got: n })
    } else {
        Ok(())
    }
}

type CellKey = [i64; 3];

fn cell_key(
    argument: &'static str,
    index: usize,
    p: &[f64; 3],
    cell: f64,
) -> Result<CellKey, PointCloudError> {
    let mut k = [0i64; 3];
    for a in 0..3 {
        let c = (p[a] / cell).floor();
        // Leave room for the ±1 neighbour offsets.
        if !(c > (i64::MIN / 2) as f64 && c < (i64::MAX / 2) as f64) {
            return Err(PointCloudError::CellOverflow {
                argument,
                index,
                cell,
            });
        }
        k[a] = c as i64;
    }
    Ok(k)
}

/// Voxel-grid downsampling: points are binned into axis-aligned cubes of side `voxel_size`
/// anchored at the cloud's minimum corner `m` (voxel `floor((x − m) / voxel_size)`, as the
/// reference's `edf_interface` voxel filter, docs/METHOD.md §5), and each occupied voxel becomes one
/// point at the mean of its points' positions, with the mean of their colors.
///
/// Anchoring at the minimum corner makes the result translation-equivariant, and keeps a flat
/// surface in one layer: with a grid anchored at the origin, a table top rendered at
/// `z = 0 ± 1e-7` straddles a voxel boundary and every table voxel is doubled.
///
pub fn voxel_downsample(
    positions: &[[f64; 3]],
    colors: &[[f64; 3]],
    voxel_size: f64,
) -> Result<Downsampled, PointCloudError> {
    check_length("voxel_size", voxel_size)?;
    check_finite("positions", positions)?;
    check_finite("colors", colors)?;
    if !colors.is_empty() && colors.len() != positions.len() {
        return Err(PointCloudError::LengthMismatch {
            argument: "colors",
            expected: positions.len(),
            got: colors.len(),
        });
    }
    let mut lo = [f64::INFINITY; 3];
    for p in positions {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
        }
    }
    let mut keyed = positions
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let rel = [p[0] - lo[0], p[1] - lo[1], p[2] - lo[2]];
            Ok((cell_key("positions", i, &rel, voxel_size)?, i))
        })
        .collect::<Result<Vec<_>, PointCloudError>>()?;
    // Stable order inside a voxel: (key, index) is unique, so an unstable sort is deterministic.
    keyed.sort_unstable();
    let mut out = Downsampled::default();
    let mut start = 0;
    while start < keyed.len() {
        let key = keyed[start].0;
        let mut end = start;
        let mut sum_p = [0.0; 3];
        let mut sum_c = [0.0; 3];
        while end < keyed.len() && keyed[end].0 == key {
            let i = keyed[end].1;
            for a in 0..3 {
                sum_p[a] += positions[i][a];
                if !colors.is_empty() {
                    sum_c[a] += colors[i][a];
                }
            }
            end += 1;
        }
        let n = (end - start) as f64;
        out.positions.push(sum_p.map(|s| s / n));
        if !colors.is_empty() {
            out.colors.push(sum_c.map(|s| s / n));
        }
        out.counts.push((end - start) as u32);
        start = end;
    }
    Ok(out)
}

/// Number of points farthest point sampling keeps for a pooling `ratio` of `n` points:
/// `ceil(ratio · n)`, clamped to `[min(1, n), n]` (torch_cluster's rule).
pub fn fps_count(n: usize, ratio: f64) -> usize {
    if n == 0 {
        return 0;
    }
    let k = (ratio.clamp(0.0, 1.0) * n as f64).ceil() as usize;
    k.clamp(1, n)
}

/// Farthest point sampling with a random start point drawn from `rng`: returns `n_samples`
/// indices (fewer if the cloud has fewer points), the first chosen uniformly at random, each next
/// one the point farthest from all chosen so far (ties go to the smallest index).
///
/// Cost `O(N · n_samples)`, parallel over points for large clouds. An empty cloud gives an empty
/// list.
pub fn farthest_point_sampling(
    positions: &[[f64; 3]],
    n_samples: usize,
    rng: &mut impl Rng,
) -> Result<Vec<u32>, PointCloudError> {
    if positions.is_empty() || n_samples == 0 {
        check_finite("positions", positions)?;
        return Ok(Vec::new());
    }
    let start = rng.random_range(0..positions.len());
    farthest_point_sampling_from(positions, n_samples, start)
}

/// Farthest point sampling from a given start index (see [`farthest_point_sampling`]).
///
/// # Panics
/// If `start` is out of range for a non-empty cloud.
pub fn farthest_point_sampling_from(
    positions: &[[f64; 3]],
    n_samples: usize,
    start: usize,
) -> Result<Vec<u32>, PointCloudError> {
    check_finite("positions", positions)?;
    check_count("positions", positions.len())?;
    let n = positions.len();
    if n == 0 || n_samples == 0 {
        return Ok(Vec::new());
    }
    assert!(
        start < n,
        "farthest_point_sampling_from: start {start} >= {n}"
    );
    let k = n_samples.min(n);
    let mut chosen = Vec::with_capacity(k);
    let mut dist = vec![f64::INFINITY; n];
    let mut cur = start;
    const PAR_MIN: usize = 16_384;
    for _ in 0..k {
        chosen.push(cur as u32);
        let c = positions[cur];
        let update = |(d, p): (&mut f64, &[f64; 3])| {
            let dd = sq_dist(&c, p);
            if dd < *d {
                *d = dd;
            }
        };
        let best = if n >= PAR_MIN {
            dist.par_iter_mut()
                .zip(positions.par_iter())
                .for_each(update);
            dist.par_iter()
                .enumerate()
                .map(|(i, &d)| (d, i))
                .reduce(|| (f64::NEG_INFINITY, usize::MAX), argmax_pair)
        } else {
            dist.iter_mut().zip(positions.iter()).for_each(update);
            dist.iter()
                .enumerate()
                .map(|(i, &d)| (d, i))
                .fold((f64::NEG_INFINITY, usize::MAX), argmax_pair)
        };
        cur = best.1;
    }
    Ok(chosen)
}

/// Larger distance wins; on a tie the smaller index wins (associative and commutative, so the
/// parallel reduction is deterministic).
fn argmax_pair(a: (f64, usize), b: (f64, usize)) -> (f64, usize) {
    if a.0 > b.0 || (a.0 == b.0 && a.1 < b.1) {
        a
    } else {
        b
    }
}

#[inline]
fn sq_dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// A spatial hash over a fixed point set: points sorted by cell, cells sorted by key. The
/// points themselves are passed to each query.
#[derive(Debug, Clone)]
struct CellTable {
    cell: f64,
    /// Occupied cells (sorted) with the range of `order` they own.
    cells: Vec<(CellKey, u32, u32)>,
    /// Point indices sorted by cell key, then index.
    order: Vec<u32>,
}

impl CellTable {
    fn new(
        argument: &'static str,
        points: &[[f64; 3]],
        cell: f64,
    ) -> Result<Self, PointCloudError> {
        let mut keyed = points
            .iter()
            .enumerate()
            .map(|(i, p)| Ok((cell_key(argument, i, p, cell)?, i as u32)))
            .collect::<Result<Vec<_>, PointCloudError>>()?;
        keyed.par_sort_unstable();
        let mut cells: Vec<(CellKey, u32, u32)> = Vec::new();
        for (pos, (key, _)) in keyed.iter().enumerate() {
            match cells.last_mut() {
                Some(last) if last.0 == *key => last.2 = pos as u32 + 1,
                _ => cells.push((*key, pos as u32, pos as u32 + 1)),
            }
        }
        let order = keyed.into_iter().map(|(_, i)| i).collect();
        Ok(Self { cell, cells, order })
    }

    /// Pushes `(squared distance, index)` of every one of `points` (the table's) strictly
    /// within `radius` of `q` into `out` (unsorted).
    fn query(&self, points: &[[f64; 3]], q: &[f64; 3], radius: f64, out: &mut Vec<(f64, u32)>) {
        let r2 = radius * radius;
        // The query point is finite and was checked for overflow by the caller.
        let k = [0, 1, 2].map(|a| (q[a] / self.cell).floor() as i64);
        for dx in -1..=1 {
            for dy in -1..=1 {
                // The three z cells are contiguous in key order: one search finds the first.
                let lo = [k[0] + dx, k[1] + dy, k[2] - 1];
                let hi = [k[0] + dx, k[1] + dy, k[2] + 1];
                let mut c = self.cells.partition_point(|(key, _, _)| *key < lo);
                while c < self.cells.len() && self.cells[c].0 <= hi {
                    let (_, s, e) = self.cells[c];
                    for &j in &self.order[s as usize..e as usize] {
                        let d2 = sq_dist(q, &points[j as usize]);
                        if d2 < r2 {
                            out.push((d2, j));
                        }
                    }
                    c += 1;
                }
            }
        }
    }
}

/// Sorts candidates by (distance, index) and keeps the nearest `cap`.
fn keep_nearest(cands: &mut Vec<(f64, u32)>, cap: Option<usize>) {
    let by = |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
    if let Some(cap) = cap
        && cands.len() > cap
    {
        if cap == 0 {
            cands.clear();
            return;
        }
        cands.select_nth_unstable_by(cap - 1, by);
        cands.truncate(cap);
    }
    cands.sort_unstable_by(by);
}

/// The spatial hash of `sources` for a search of `targets` within `radius`, after checking
/// the inputs; `None` when either set is empty (no edges).
fn checked_table(
    sources: &[[f64; 3]],
    targets: &[[f64; 3]],
    radius: f64,
) -> Result<Option<CellTable>, PointCloudError> {
    check_length("radius", radius)?;
    check_finite("sources", sources)?;
    check_finite("targets", targets)?;
    check_count("sources", sources.len())?;
    check_count("targets", targets.len())?;
    if sources.is_empty() || targets.is_empty() {
        return Ok(None);
    }
    CellTable::new("sources", sources, radius).map(Some)
}

/// Every target's sources within `radius` over the grid of the sources (cell size `radius`),
/// at most `max_neighbors` nearest by (distance, index), grouped by target.
fn grid_search(
    table: &CellTable,
    sources: &[[f64; 3]],
    targets: &[[f64; 3]],
    radius: f64,
    max_neighbors: Option<usize>,
    skip_self: bool,
) -> Result<Edges, PointCloudError> {
    for (i, t) in targets.iter().enumerate() {
        cell_key("targets", i, t, radius)?;
    }
    let per_target: Vec<Vec<(f64, u32)>> = targets
        .par_iter()
        .enumerate()
        .map(|(i, t)| {
            let mut c = Vec::new();
            table.query(sources, t, radius, &mut c);
            if skip_self {
                c.retain(|&(_, j)| j as usize != i);
            }
            keep_nearest(&mut c, max_neighbors);
            c
        })
        .collect();
    let total = per_target.iter().map(Vec::len).sum();
    let mut edges = Edges {
        src: Vec::with_capacity(total),
        dst: Vec::with_capacity(total),
    };
    for (i, c) in per_target.into_iter().enumerate() {
        for (_, j) in c {
            edges.src.push(j);
            edges.dst.push(i as u32);
        }
    }
    Ok(edges)
}

/// Radius graph on one point set without self loops: an edge `j → i` for every pair with
/// `|x_i − x_j| < radius`, `i ≠ j`, keeping for each destination `i` at most `max_neighbors`
/// nearest sources (all of them when `None`). Empty and single-point clouds give no edges.
///
/// Note that with a cap the graph need not be symmetric: `j` may be among `i`'s nearest without
/// `i` being among `j`'s.
pub fn radius_graph(
    positions: &[[f64; 3]],
    radius: f64,
    max_neighbors: Option<usize>,
) -> Result<Edges, PointCloudError> {
    match checked_table(positions, positions, radius)? {
        Some(t) => grid_search(&t, positions, positions, radius, max_neighbors, true),
        None => Ok(Edges::default()),
    }
}

/// Bipartite radius search: an edge `j → i` from source point `sources[j]` to target (query)
/// point `targets[i]` whenever `|targets[i] − sources[j]| < radius`, keeping at most
/// `max_neighbors` nearest sources per target. Coincident points are connected (the two sets are
/// different, so there is no self loop to remove).
pub fn radius_bipartite(
    sources: &[[f64; 3]],
    targets: &[[f64; 3]],
    radius: f64,
    max_neighbors: Option<usize>,
) -> Result<Edges, PointCloudError> {
    match checked_table(sources, targets, radius)? {
        Some(t) => grid_search(&t, sources, targets, radius, max_neighbors, false),
        None => Ok(Edges::default()),
    }
}

/// A fixed source point set indexed for repeated [`radius_bipartite`] searches at one radius:
/// the spatial hash is built once, and every search gives exactly the edges
/// `radius_bipartite(sources, targets, radius, max_neighbors)` gives. The tensor field's
/// scene keypoints are searched once per score call (a thousand times per sampling stage).
#[derive(Debug, Clone)]
pub struct RadiusIndex {
    points: Vec<[f64; 3]>,
    radius: f64,
    table: CellTable,
}

impl RadiusIndex {
    /// Indexes `sources` for searches within `radius`.
    ///
    /// # Errors
    /// As [`radius_bipartite`] for the sources and the radius.
    pub fn new(sources: &[[f64; 3]], radius: f64) -> Result<Self, PointCloudError> {
        check_length("radius", radius)?;
        check_finite("sources", sources)?;
        check_count("sources", sources.len())?;
        Ok(Self {
            points: sources.to_vec(),
            radius,
            table: CellTable::new("sources", sources, radius)?,
        })
    }

    /// The radius the index searches within.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// The indexed source points.
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// [`radius_bipartite`] of the indexed sources and `targets`.
    ///
    /// # Errors
    /// As [`radius_bipartite`] for the targets.
    pub fn bipartite(
        &self,
        targets: &[[f64; 3]],
        max_neighbors: Option<usize>,
    ) -> Result<Edges, PointCloudError> {
        check_finite("targets", targets)?;
        check_count("targets", targets.len())?;
        if self.points.is_empty() || targets.is_empty() {
            return Ok(Edges::default());
        }
        grid_search(
            &self.table,
            &self.points,
            targets,
            self.radius,
            max_neighbors,
            false,
        )
    }
}

/// Dense bipartite graph: every source connects to every target (Diffusion-EDFs'
/// `InfiniteBipartite`), grouped by target. Use only for small sets: it has `|S|·|T|` edges.
pub fn complete_bipartite(n_sources: usize, n_targets: usize) -> Result<Edges, PointCloudError> {
    check_count("sources", n_sources)?;
    check_count("targets", n_targets)?;
    let mut e = Edges {
        src: Vec::with_capacity(n_sources * n_targets),
        dst: Vec::with_capacity(n_sources * n_targets),
    };
    for i in 0..n_targets as u32 {
        for j in 0..n_sources as u32 {
            e.src.push(j);
            e.dst.push(i);
        }
    }
    Ok(e)
}
