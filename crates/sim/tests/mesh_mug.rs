//! Mesh mugs: the semantic geometry measured on a mug-shaped OBJ the test writes itself (known
//! dimensions, in a turned and shifted file frame), the measurement's errors, and the
//! `unseen-instances-mesh` scenario on that OBJ put where the asset cache is looked for
//! (`EDF_ASSETS`), so that no real asset is needed.

use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::objects::Semantics;
use edf_sim::objects::mesh::{MeshError, parse_obj};
use edf_sim::objects::mesh_mug::{MeshMugParams, PYBULLET_MUG_FILE, measure_mug};
use edf_sim::spec::{
    EpisodeId, EpisodeSpec, MESH_MUG_SCALE, ObjectKind, PEG_LOOP_MARGIN, Scenario, SpecError,
    Split, Task, check_available,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::f64::consts::PI;
use std::path::PathBuf;
use std::sync::OnceLock;

/// The test mug's dimensions (metres): outer radius, inner radius, height, inner bottom; its
/// D-shaped handle (as pybullet's): a square tube of half-section `T` whose opening runs from
/// the wall out to `R + C` and over `ZC ± S`, its centre line rounded at the two outer corners
/// with radius `RHO`.
const R: f64 = 0.040;
const RI: f64 = 0.034;
const H: f64 = 0.095;
const BOTTOM: f64 = 0.008;
const ZC: f64 = 0.050;
const C: f64 = 0.026;
const S: f64 = 0.022;
const T: f64 = 0.005;
const RHO: f64 = 0.009;
/// Facets around the body.
const N: usize = 64;

/// The handle's centre line (x–z plane): from inside the wall along the top bar, round the
/// corner, down the outer bar, round the other corner and back into the wall.
fn handle_path() -> Vec<Point3<f64>> {
    let (xo, zt) = (R + C + T, S + T);
    let mut p = Vec::new();
    let line = |p: &mut Vec<Point3<f64>>, a: (f64, f64), b: (f64, f64), n: usize| {
        for k in 0..n {
            let s = k as f64 / n as f64;
            p.push(Point3::new(
                a.0 + (b.0 - a.0) * s,
                0.0,
                ZC + a.1 + (b.1 - a.1) * s,
            ));
        }
    };
    let arc = |p: &mut Vec<Point3<f64>>, c: (f64, f64), from: f64, n: usize| {
        for k in 0..n {
            let a = (from - 90.0 * k as f64 / n as f64).to_radians();
            p.push(Point3::new(
                c.0 + RHO * a.cos(),
                0.0,
                ZC + c.1 + RHO * a.sin(),
            ));
        }
    };
    line(&mut p, (R - 0.003, zt), (xo - RHO, zt), 10);
    arc(&mut p, (xo - RHO, zt - RHO), 90.0, 6);
    line(&mut p, (xo, zt - RHO), (xo, -(zt - RHO)), 12);
    arc(&mut p, (xo - RHO, -(zt - RHO)), 0.0, 6);
    line(&mut p, (xo - RHO, -zt), (R - 0.003, -zt), 10);
    p.push(Point3::new(R - 0.003, 0.0, ZC - zt));
    p
}

/// Distance from `q` to the polyline `path`.
fn to_path(q: &Point3<f64>, path: &[Point3<f64>]) -> f64 {
    path.windows(2)
        .map(|w| {
            let d = w[1] - w[0];
            let s = ((q - w[0]).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
            (q - (w[0] + d * s)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

/// A mug in its own frame (base centre at the origin, axis z, handle toward +x), mapped by
/// `to_file` into the file's frame, as OBJ text: a revolved body (outer wall, rim, inner wall,
/// inner and outer bottom) and a square tube along [`handle_path`], whose ends sink into the
/// wall.
fn mug_obj(to_file: &Isometry3<f64>) -> String {
    let mut v: Vec<Point3<f64>> = Vec::new();
    let mut f: Vec<Vec<usize>> = Vec::new();
    let ring = |v: &mut Vec<Point3<f64>>, r: f64, z: f64| -> usize {
        let first = v.len();
        for k in 0..N {
            let a = 2.0 * PI * k as f64 / N as f64;
            v.push(Point3::new(r * a.cos(), r * a.sin(), z));
        }
        first
    };
    let bottom_centre = v.len();
    v.push(Point3::origin());
    let o0 = ring(&mut v, R, 0.0);
    let o1 = ring(&mut v, R, H);
    let i1 = ring(&mut v, RI, H);
    let i0 = ring(&mut v, RI, BOTTOM);
    let inner_centre = v.len();
    v.push(Point3::new(0.0, 0.0, BOTTOM));
    for k in 0..N {
        let n = (k + 1) % N;
        f.push(vec![bottom_centre, o0 + n, o0 + k]);
        for (lo, hi) in [(o0, o1), (o1, i1), (i1, i0)] {
            f.push(vec![lo + k, lo + n, hi + n, hi + k]);
        }
        f.push(vec![inner_centre, i0 + k, i0 + n]);
    }
    // Handle: rings of four corners (± T across the path in the x–z plane, ± T along y) along
    // the centre line, closed at both ends.
    let path = handle_path();
    let h0 = v.len();
    for (j, c) in path.iter().enumerate() {
        let t = (path[(j + 1).min(path.len() - 1)] - path[j.saturating_sub(1)]).normalize();
        let n = Vector3::y().cross(&t);
        for (dr, dy) in [(-T, -T), (T, -T), (T, T), (-T, T)] {
            v.push(c + n * dr + Vector3::y() * dy);
        }
    }
    let m = path.len() - 1;
    for j in 0..m {
        for s in 0..4 {
            let (a, b) = (h0 + 4 * j, h0 + 4 * (j + 1));
            f.push(vec![a + s, a + (s + 1) % 4, b + (s + 1) % 4, b + s]);
        }
    }
    f.push(vec![h0 + 3, h0 + 2, h0 + 1, h0]);
    let e = h0 + 4 * m;
    f.push(vec![e, e + 1, e + 2, e + 3]);
    let mut s = String::from("# a test mug\no mug\n");
    for p in &v {
        let q = to_file * p;
        s.push_str(&format!("v {} {} {}\n", q.x, q.y, q.z));
    }
    for face in &f {
        let c: Vec<String> = face.iter().map(|i| (i + 1).to_string()).collect();
        s.push_str(&format!("f {}\n", c.join(" ")));
    }
    s
}

/// The file frame of the test: the mug's axis along the file's −y, its handle along the file's
/// +z after a further turn, shifted by a few centimetres.
fn file_frame() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.03, -0.02, 0.05),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.7)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI / 2.0),
    )
}

#[test]
fn the_measurement_recovers_a_mug_of_known_dimensions() {
    let to_file = file_frame();
    let obj = parse_obj(&mug_obj(&to_file), "test-mug.obj").unwrap();
    let (v, t) = obj.merged();
    let measured = measure_mug(&v, &t, "test-mug.obj").unwrap();
    let (to_mug, s) = (measured.to_mug, measured.shape);
    // The frame: file → mug undoes the file frame (within 0.2 mm over the mug).
    for p in [
        Point3::origin(),
        Point3::new(0.0, 0.0, H),
        Point3::new(R + C + T, 0.0, ZC),
        Point3::new(0.0, R, 0.0),
    ] {
        let back = to_mug * (to_file * p);
        assert!((back - p).norm() < 2e-4, "{p} came back as {back}");
    }
    // The 64-gon's facets lie at R·cos(π/64) from the axis, 0.05 mm inside R.
    let facet = (PI / N as f64).cos();
    let near = |name: &str, got: f64, want: f64, tol: f64| {
        assert!(
            (got - want).abs() <= tol,
            "{name}: measured {got:.5}, expected {want:.5} ± {tol}"
        );
    };
    near("height", s.height, H, 1e-4);
    near("rim radius", s.rim_radius, R * facet, 1e-4);
    near("base radius", s.base_radius, R * facet, 1e-4);
    near("wall", s.wall, (R - RI) * facet, 1e-4);
    near("bottom", s.bottom, BOTTOM, 1e-4);
    near("handle radius", s.handle_radius, T, 1e-4);
    // The ray from the wall (the facets) meets the outer bar's inner side at R + C.
    near(
        "handle clearance",
        s.handle_clearance,
        R + C - R * facet,
        2e-4,
    );
    near(
        "loop centre x",
        s.loop_center.x,
        0.5 * (R * facet + R + C),
        2e-4,
    );
    near("loop centre z", s.loop_center.z, ZC, 1e-4);
    // The centre line: every point between the two wall points within 1 mm of the true one,
    // the outermost on the outer bar, from the top attachment over +x to the bottom one.
    let c = &s.handle_centerline;
    let path = handle_path();
    assert!(c.len() >= 20, "{} centre-line points", c.len());
    for p in &c[1..c.len() - 1] {
        let d = to_path(p, &path);
        assert!(
            d < 1e-3,
            "centre-line point {p} is {d:.4} from the true centre line"
        );
        assert!(p.y.abs() < 1e-12);
    }
    let x_max = c.iter().map(|p| p.x).fold(0.0, f64::max);
    near("outermost centre line", x_max, R + C + T, 3e-4);
    assert!(c[0].z > ZC + S && c[c.len() - 1].z < ZC - S);
    // The ends: in the middle of the wall.
    near("top end", c[0].x, (R - 0.5 * (R - RI)) * facet, 2e-4);
    // The mesh object: parts and render mesh in the mug frame, on the table, the centre of
    // mass pulled toward the handle.
    let m = MeshMugParams::from_obj(&obj, 0.3).unwrap();
    let g = m.geometry([1.0; 3]);
    let zmin = edf_sim::geometry::min_z(&g.collision, &Isometry3::identity());
    assert!(zmin.abs() < 1e-3, "lowest collision point at {zmin}");
    assert!(m.shape.center_of_mass.x > 0.0 && m.shape.center_of_mass.x < 0.5 * R);
    assert!(matches!(g.semantics, Semantics::Mug { .. }));
    // Scaling scales every length.
    let big = m.scaled(1.1, 0.4);
    near("scaled height", big.shape.height, 1.1 * s.height, 1e-12);
    assert_eq!(big.mesh.mass, 0.4);
}

#[test]
fn meshes_that_are_no_mugs_are_refused_naming_the_step() {
    // A box: no end of it is a ring.
    let cube = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
                f 1 2 3 4\nf 5 8 7 6\nf 1 5 6 2\nf 2 6 7 3\nf 3 7 8 4\nf 4 8 5 1\n";
    let obj = parse_obj(cube, "cube.obj").unwrap();
    let (v, t) = obj.merged();
    let e = measure_mug(&v, &t, "cube.obj").unwrap_err();
    assert!(
        matches!(&e, MeshError::NotAMug { reason, .. } if reason.contains("ring-shaped")),
        "{e}"
    );
    assert!(
        e.to_string()
            .starts_with("cube.obj: not measurable as a mug")
    );
    // The test mug without its handle.
    let text = mug_obj(&Isometry3::identity());
    let body: String = {
        let body_vertices = 1 + 4 * N + 1; // OBJ numbers from 1
        let mut out = String::new();
        for l in text.lines() {
            let keep = !l.starts_with("f ")
                || l.split_whitespace()
                    .skip(1)
                    .all(|i| i.parse::<usize>().unwrap() <= body_vertices);
            if keep {
                out.push_str(l);
                out.push('\n');
            }
        }
        out
    };
    let obj = parse_obj(&body, "cup.obj").unwrap();
    let (v, t) = obj.merged();
    let e = measure_mug(&v, &t, "cup.obj").unwrap_err();
    assert!(
        matches!(&e, MeshError::NotAMug { reason, .. } if reason.contains("handle")),
        "{e}"
    );
}

/// The asset cache of this test binary: a temporary directory holding the test mug as
/// pybullet's mug. Every test here that reads the cache calls this first.
fn assets() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("edf-sim-mesh-mug-{}", std::process::id()));
        let objects = d.join("pybullet").join("objects");
        std::fs::create_dir_all(&objects).unwrap();
        std::fs::write(objects.join(PYBULLET_MUG_FILE), mug_obj(&file_frame())).unwrap();
        // SAFETY: set once, before any test of this binary reads the environment (each calls
        // `assets()` first, and the OnceLock runs this before any of them returns); nothing
        // outside std reads the environment here.
        unsafe { std::env::set_var("EDF_ASSETS", &d) };
        d
    })
}

#[test]
fn mesh_scenario_episodes_draw_the_mesh_mug_scaled_with_fitting_hangers() {
    assets();
    check_available(Task::MugOnHanger, Scenario::UnseenInstancesMesh).unwrap();
    let base = edf_sim::objects::mesh_mug::pybullet_mug().unwrap();
    for i in 0..6 {
        let id = EpisodeId::try_new(
            Task::MugOnHanger,
            Scenario::UnseenInstancesMesh,
            Split::Eval,
            i,
        )
        .unwrap();
        let spec = EpisodeSpec::generate(id).unwrap();
        assert_eq!(spec, EpisodeSpec::generate(id).unwrap(), "deterministic");
        let mug = &spec.objects[spec.steps[0].object];
        let hanger = &spec.objects[spec.steps[0].target];
        let ObjectKind::MeshMug(m) = &mug.kind else {
            panic!("episode {i}: {:?} is no mesh mug", mug.name);
        };
        let scale = m.shape.height / base.shape.height;
        assert!(
            (MESH_MUG_SCALE[0] - 1e-12..=MESH_MUG_SCALE[1] + 1e-12).contains(&scale),
            "episode {i}: scale {scale}"
        );
        assert_eq!(mug.pose_mode, "upright");
        let ObjectKind::Hanger(h) = &hanger.kind else {
            panic!("no hanger");
        };
        assert!(2.0 * h.peg_radius + PEG_LOOP_MARGIN <= m.shape.handle_clearance);
        assert!(edf_sim::spec::mug_hangs(
            &m.shape,
            &mug.geometry().collision,
            h
        ));
    }
    // Only the mug task has mesh instances.
    for task in [Task::BowlsOnDishes, Task::BottlesOnShelf] {
        let id = EpisodeId::try_new(task, Scenario::UnseenInstancesMesh, Split::Eval, 0).unwrap();
        let e = EpisodeSpec::generate(id).unwrap_err();
        assert!(matches!(e, SpecError::NoMeshAsset { .. }) && e.is_unavailable());
        assert!(
            e.to_string()
                .contains(&format!("no mesh asset ships for {task}")),
            "{e}"
        );
    }
}

#[test]
fn the_oracle_picks_a_mesh_mug_and_hangs_it_by_its_handle() {
    assets();
    let ev = Evaluator::new(Task::MugOnHanger, EvalParams::default());
    let id = EpisodeId::try_new(
        Task::MugOnHanger,
        Scenario::UnseenInstancesMesh,
        Split::Eval,
        0,
    )
    .unwrap();
    let spec = EpisodeSpec::generate(id).unwrap();
    let out = ev
        .oracle_episode(&spec, &edf_sim::demo::DemoNoise::default())
        .unwrap();
    // Picked without a failure, and at the end of the settle hanging by its handle on a peg
    // (the task relation; whether it has stopped rocking is the physics' verdict, not the
    // measurement's).
    let step = &out.steps[0];
    assert_eq!(step.pick.failure, None, "{out:?}");
    let place = step.place.as_ref().expect("a place after the pick");
    assert_eq!(place.relation_failure, None, "{out:?}");
    assert!(place.penetration < 0.005, "{out:?}");
}
