//! Point-cloud ops against brute force on random clouds, plus edge cases.

use edf_equivariant::pointcloud::{
    Edges, PointCloudError, RadiusIndex, complete_bipartite, farthest_point_sampling,
    farthest_point_sampling_from, fps_count, radius_bipartite, radius_graph, voxel_downsample,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cloud(rng: &mut impl Rng, n: usize, scale: f64) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            [
                scale * rng.random::<f64>(),
                scale * rng.random::<f64>() - 0.3,
                scale * rng.random::<f64>() + 2.0,
            ]
        })
        .collect()
}

fn d2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// Brute force: for each target, sources within r sorted by (distance, index), capped.
fn brute(src: &[[f64; 3]], dst: &[[f64; 3]], r: f64, cap: Option<usize>, skip_self: bool) -> Edges {
    let mut e = Edges::default();
    for (i, t) in dst.iter().enumerate() {
        let mut c: Vec<(f64, u32)> = src
            .iter()
            .enumerate()
            .filter(|(j, s)| !(skip_self && *j == i) && d2(s, t) < r * r)
            .map(|(j, s)| (d2(s, t), j as u32))
            .collect();
        c.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        if let Some(cap) = cap {
            c.truncate(cap);
        }
        for (_, j) in c {
            e.src.push(j);
            e.dst.push(i as u32);
        }
    }
    e
}

#[test]
fn radius_graph_matches_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (n, r, cap) in [
        (500, 0.12, None),
        (800, 0.2, Some(5)),
        (300, 0.05, Some(1)),
        (50, 3.0, None),
    ] {
        let pts = cloud(&mut rng, n, 1.0);
        let got = radius_graph(&pts, r, cap).unwrap();
        let want = brute(&pts, &pts, r, cap, true);
        assert_eq!(got, want, "n={n} r={r} cap={cap:?}");
        if cap.is_none() {
            assert!(!got.is_empty());
        }
    }
}

#[test]
fn radius_graph_with_negative_coordinates_and_duplicates() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut pts: Vec<[f64; 3]> = cloud(&mut rng, 200, 2.0)
        .into_iter()
        .map(|p| [p[0] - 1.0, -p[1], p[2] - 3.0])
        .collect();
    pts.extend_from_slice(&pts.clone()[..20]); // exact duplicates: distance 0 < r
    let got = radius_graph(&pts, 0.3, Some(7)).unwrap();
    assert_eq!(got, brute(&pts, &pts, 0.3, Some(7), true));
}

#[test]
fn bipartite_matches_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let src = cloud(&mut rng, 600, 1.0);
    let mut dst = cloud(&mut rng, 150, 1.2);
    dst.push(src[3]); // a coincident point is connected in the bipartite case
    for cap in [None, Some(4)] {
        let got = radius_bipartite(&src, &dst, 0.15, cap).unwrap();
        assert_eq!(got, brute(&src, &dst, 0.15, cap, false), "cap={cap:?}");
    }
    let got = radius_bipartite(&src, &dst, 0.15, None).unwrap();
    assert!(
        got.src
            .iter()
            .zip(&got.dst)
            .any(|(&s, &d)| s == 3 && d as usize == dst.len() - 1)
    );
}

#[test]
fn a_radius_index_searches_as_radius_bipartite() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let src = cloud(&mut rng, 500, 1.0);
    let index = RadiusIndex::new(&src, 0.2).unwrap();
    assert_eq!((index.radius(), index.points()), (0.2, &src[..]));
    // Several query sets against one index, as the sampler's score calls are.
    for k in 0..4 {
        let dst = cloud(&mut rng, 40 + 30 * k, 1.3);
        for cap in [None, Some(3), Some(0)] {
            let got = index.bipartite(&dst, cap).unwrap();
            assert_eq!(
                got,
                radius_bipartite(&src, &dst, 0.2, cap).unwrap(),
                "k={k} cap={cap:?}"
            );
            assert_eq!(got, brute(&src, &dst, 0.2, cap, false), "k={k} cap={cap:?}");
        }
    }
    assert!(index.bipartite(&[], None).unwrap().is_empty());
    assert!(
        RadiusIndex::new(&[], 0.2)
            .unwrap()
            .bipartite(&src, None)
            .unwrap()
            .is_empty()
    );
    assert!(matches!(
        index.bipartite(&[[f64::NAN, 0.0, 0.0]], None),
        Err(PointCloudError::NonFinite { .. })
    ));
    assert!(RadiusIndex::new(&src, -1.0).is_err());
}

#[test]
fn empty_and_single_point_clouds() {
    let empty: Vec<[f64; 3]> = vec![];
    let one = vec![[0.1, 0.2, 0.3]];
    assert!(radius_graph(&empty, 0.1, None).unwrap().is_empty());
    assert!(radius_graph(&one, 0.1, None).unwrap().is_empty());
    assert!(
        radius_bipartite(&empty, &one, 0.1, None)
            .unwrap()
            .is_empty()
    );
    assert!(
        radius_bipartite(&one, &empty, 0.1, None)
            .unwrap()
            .is_empty()
    );
    assert_eq!(radius_bipartite(&one, &one, 0.1, None).unwrap().len(), 1);
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    assert!(
        farthest_point_sampling(&empty, 5, &mut rng)
            .unwrap()
            .is_empty()
    );
    assert_eq!(farthest_point_sampling(&one, 5, &mut rng).unwrap(), vec![0]);
    let v = voxel_downsample(&empty, &[], 0.01).unwrap();
    assert!(v.positions.is_empty());
    let v = voxel_downsample(&one, &[[1.0, 0.5, 0.0]], 0.01).unwrap();
    assert_eq!(v.positions, one);
    assert_eq!(v.colors, vec![[1.0, 0.5, 0.0]]);
    assert_eq!(fps_count(0, 0.2), 0);
    assert_eq!(fps_count(1, 0.2), 1);
    assert_eq!(fps_count(11, 0.2), 3);
    assert!(complete_bipartite(0, 3).unwrap().is_empty());
}

#[test]
fn invalid_inputs_are_typed_errors() {
    let pts = vec![[0.0, 0.0, 0.0], [f64::NAN, 0.0, 0.0]];
    assert_eq!(
        radius_graph(&pts, 0.1, None),
        Err(PointCloudError::NonFinite {
            argument: "sources",
            index: 1
        })
    );
    assert!(matches!(
        radius_graph(&pts[..1], -1.0, None),
        Err(PointCloudError::InvalidLength {
            argument: "radius",
            ..
        })
    ));
    assert!(matches!(
        voxel_downsample(&pts[..1], &[[0.0; 3], [0.0; 3]], 0.1),
        Err(PointCloudError::LengthMismatch {
            argument: "colors",
            ..
        })
    ));
    assert!(matches!(
        radius_graph(&[[1e300, 0.0, 0.0]], 1e-300, None),
        Err(PointCloudError::CellOverflow { .. })
    ));
}

#[test]
fn voxel_downsample_matches_brute_force_means() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let pts = cloud(&mut rng, 2000, 0.5);
    let cols: Vec<[f64; 3]> = (0..pts.len())
        .map(|_| [rng.random(), rng.random(), rng.random()])
        .collect();
    let vs = 0.07;
    let got = voxel_downsample(&pts, &cols, vs).unwrap();
    // Brute force: group by voxel key (grid anchored at the minimum corner) with a sorted map.
    let lo: [f64; 3] =
        std::array::from_fn(|a| pts.iter().map(|p| p[a]).fold(f64::INFINITY, f64::min));
    let mut groups: std::collections::BTreeMap<[i64; 3], Vec<usize>> = Default::default();
    for (i, p) in pts.iter().enumerate() {
        groups
            .entry(std::array::from_fn(|a| {
                ((p[a] - lo[a]) / vs).floor() as i64
            }))
            .or_default()
            .push(i);
    }
    assert_eq!(got.positions.len(), groups.len());
    assert_eq!(got.counts.iter().map(|&c| c as usize).sum::<usize>(), 2000);
    for (v, (_, idx)) in groups.iter().enumerate() {
        assert_eq!(got.counts[v] as usize, idx.len());
        for a in 0..3 {
            let mp = idx.iter().map(|&i| pts[i][a]).sum::<f64>() / idx.len() as f64;
            let mc = idx.iter().map(|&i| cols[i][a]).sum::<f64>() / idx.len() as f64;
            assert!((got.positions[v][a] - mp).abs() < 1e-12);
            assert!((got.colors[v][a] - mc).abs() < 1e-12);
        }
    }
}

#[test]
fn voxel_grid_is_anchored_at_the_minimum_corner() {
    // A 10 × 10 cm table top rendered at z = 0 ± 2e-7: one layer of 100 voxels, not two.
    // The corner point fixes the grid's anchor at (0, 0, -2e-7); the others lie in five rows per
    // voxel and axis, 1.9 mm apart, clear of the voxel boundaries.
    let mut pts = vec![[0.0, 0.0, -2e-7]];
    for i in 0..50 {
        for j in 0..50 {
            let z = if (i + j) % 2 == 0 { -2e-7 } else { 1e-7 };
            let at = |k: usize| (k / 5) as f64 * 0.01 + (k % 5) as f64 * 0.0019 + 0.0003;
            pts.push([at(i), at(j), z]);
        }
    }
    let v = voxel_downsample(&pts, &[], 0.01).unwrap();
    assert_eq!(v.positions.len(), 100);
    // Translation-equivariant: shifting the cloud shifts the voxel means.
    let shift = [0.0037, -0.0051, 0.0123];
    let moved: Vec<[f64; 3]> = pts
        .iter()
        .map(|p| std::array::from_fn(|a| p[a] + shift[a]))
        .collect();
    let w = voxel_downsample(&moved, &[], 0.01).unwrap();
    assert_eq!(w.positions.len(), v.positions.len());
    for (a, b) in v.positions.iter().zip(&w.positions) {
        for k in 0..3 {
            assert!((a[k] + shift[k] - b[k]).abs() < 1e-12, "{a:?} {b:?}");
        }
    }
}

#[test]
fn fps_matches_brute_force_and_is_seeded() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let pts = cloud(&mut rng, 400, 1.0);
    let got = farthest_point_sampling_from(&pts, 40, 17).unwrap();
    // Brute force: recompute min distance to the chosen set from scratch at each step.
    let mut want = vec![17u32];
    while want.len() < 40 {
        let mut best = (f64::NEG_INFINITY, 0usize);
        for (i, p) in pts.iter().enumerate() {
            let d = want
                .iter()
                .map(|&c| d2(p, &pts[c as usize]))
                .fold(f64::INFINITY, f64::min);
            if d > best.0 {
                best = (d, i);
            }
        }
        want.push(best.1 as u32);
    }
    assert_eq!(got, want);
    let a = farthest_point_sampling(&pts, 10, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    let b = farthest_point_sampling(&pts, 10, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    assert_eq!(a, b);
    // Asking for more samples than points returns every point once.
    let mut all = farthest_point_sampling_from(&pts[..30], 100, 0).unwrap();
    all.sort_unstable();
    assert_eq!(all, (0..30).collect::<Vec<u32>>());
}

#[test]
fn fps_parallel_path_matches_sequential_rule() {
    // Above the parallel threshold the result must equal the brute-force greedy rule as well.
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let pts = cloud(&mut rng, 20_000, 1.0);
    let got = farthest_point_sampling_from(&pts, 6, 0).unwrap();
    let mut want = vec![0u32];
    let mut dist = vec![f64::INFINITY; pts.len()];
    while want.len() < 6 {
        let c = pts[*want.last().unwrap() as usize];
        for (d, p) in dist.iter_mut().zip(&pts) {
            *d = d.min(d2(p, &c));
        }
        let mut best = (f64::NEG_INFINITY, 0usize);
        for (i, &d) in dist.iter().enumerate() {
            if d > best.0 {
                best = (d, i);
            }
        }
        want.push(best.1 as u32);
    }
    assert_eq!(got, want);
}
