//! OBJ meshes as convex compounds, through the scene, the cameras and the evaluator, on a
//! small OBJ the test writes itself.

use edf_sim::camera::{CameraRig, RenderConfig};
use edf_sim::eval::{EvalParams, Evaluator};
use edf_sim::geometry::min_z;
use edf_sim::objects::mesh::{Decomposition, MeshError, MeshParams, parse_obj, read_obj};
use edf_sim::scene::Scene;
use edf_sim::spec::{
    BodyKind, EpisodeId, EpisodeSpec, ObjectKind, ObjectSpec, Role, Scenario, Split, Task,
};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};

/// The corners of the box `lo`–`hi` as OBJ `v` lines and its six quads as `f` lines (with
/// `v//vn` corners, as exporters write them), vertex numbers from `first`.
fn obj_box(lo: [f64; 3], hi: [f64; 3], first: usize) -> String {
    let mut s = String::new();
    for k in 0..8 {
        let x = if k & 1 == 0 { lo[0] } else { hi[0] };
        let y = if k & 2 == 0 { lo[1] } else { hi[1] };
        let z = if k & 4 == 0 { lo[2] } else { hi[2] };
        s.push_str(&format!("v {x} {y} {z}\n"));
    }
    for q in [
        [0, 2, 3, 1],
        [4, 5, 7, 6],
        [0, 1, 5, 4],
        [2, 6, 7, 3],
        [0, 4, 6, 2],
        [1, 3, 7, 5],
    ] {
        let c: Vec<String> = q.iter().map(|i| format!("{}//1", first + i)).collect();
        s.push_str(&format!("f {}\n", c.join(" ")));
    }
    s
}

/// A toy in two convex groups: a 6 × 6 × 3 cm block with a 3 × 3 × 3 cm block on one end
/// (an L in profile; together not convex), in centimetres like many exported meshes.
fn two_group_obj() -> String {
    format!(
        "# a test toy\nmtllib toy.mtl\nvn 0 0 1\no base\n{}usemtl red\ng top\ns off\n{}",
        obj_box([-3.0, -3.0, 0.0], [3.0, 3.0, 3.0], 1),
        obj_box([0.0, -3.0, 3.0], [3.0, 3.0, 6.0], 9)
    )
}

fn write_temp(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("edf-sim-mesh-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn obj_groups_become_convex_parts() {
    let path = write_temp("toy.obj", &two_group_obj());
    let m = read_obj(&path).unwrap();
    assert_eq!(m.groups.len(), 2);
    assert_eq!(m.groups[0].name, "base");
    assert_eq!(m.groups[1].name, "top");
    for g in &m.groups {
        assert_eq!(g.vertices.len(), 8);
        assert_eq!(g.triangles.len(), 12, "quads fan into two triangles each");
    }
    let parts = m.convex_parts(Decomposition::PerGroup).unwrap();
    assert_eq!(parts.len(), 2);
    // Negative (relative) indices address the same vertices.
    let rel = parse_obj(
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf -4 -3 -2\nf -4 -2 -1\nf -4 -1 -3\nf -3 -1 -2\n",
        "tet",
    )
    .unwrap();
    assert_eq!(rel.groups[0].triangles[0], [0, 1, 2]);
    // One group holding both boxes is not convex: V-HACD splits it.
    let one = parse_obj(&two_group_obj().replace("g top\n", ""), "one").unwrap();
    assert_eq!(one.groups.len(), 1);
    let vh = one.convex_parts(Decomposition::Vhacd).unwrap();
    assert!(vh.len() >= 2, "V-HACD gave {} part(s)", vh.len());
    for p in vh.iter().flatten() {
        assert!(
            p.x > -3.01 && p.x < 3.01 && p.z > -0.01 && p.z < 6.01,
            "{p:?}"
        );
    }
}

#[test]
fn malformed_obj_files_are_errors_naming_the_line() {
    let e = parse_obj("v 0 0 0\nv 1 nope 0\n", "bad.obj").unwrap_err();
    assert!(
        matches!(e, MeshError::Parse { line: 2, .. }) && e.to_string().contains("bad.obj, line 2"),
        "{e}"
    );
    let e = parse_obj("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "short.obj").unwrap_err();
    assert!(e.to_string().contains("refers to vertex 3"), "{e}");
    let e = parse_obj("v 0 0 0\n", "empty.obj").unwrap_err();
    assert_eq!(
        e,
        MeshError::Empty {
            source_name: "empty.obj".into()
        }
    );
    let flat = parse_obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "flat.obj").unwrap();
    assert!(matches!(
        flat.convex_parts(Decomposition::PerGroup),
        Err(MeshError::Degenerate { .. })
    ));
    let missing = std::env::temp_dir().join("edf-sim-no-such-file.obj");
    let e = read_obj(&missing).unwrap_err();
    assert!(e.to_string().contains("edf-sim-no-such-file.obj"), "{e}");
    let m = parse_obj(&two_group_obj(), "toy").unwrap();
    assert_eq!(
        MeshParams::from_obj(
            &m,
            &m,
            Decomposition::PerGroup,
            0.0,
            &UnitQuaternion::identity(),
            0.1
        )
        .unwrap_err(),
        MeshError::BadScale(0.0)
    );
}

/// The toy, scaled from centimetres to metres, added to a default mug episode as a dynamic
/// object on the table: the scene converts it, the ceiling cameras see it, and the evaluator
/// simulates it as a convex compound that stays at rest on the table through the settle.
#[test]
fn a_mesh_object_goes_through_scene_cameras_and_evaluator() {
    let path = write_temp("toy2.obj", &two_group_obj());
    let m = read_obj(&path).unwrap();
    let params = MeshParams::from_obj(
        &m,
        &m,
        Decomposition::PerGroup,
        0.01,
        &UnitQuaternion::identity(),
        0.2,
    )
    .unwrap();
    let mut spec = EpisodeSpec::generate(
        EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Eval, 0).unwrap(),
    )
    .unwrap();
    let at = Isometry3::from_parts(
        Vector3::new(0.3, -0.3, 0.0).into(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
    );
    spec.objects.push(ObjectSpec {
        name: "toy".into(),
        kind: ObjectKind::Mesh(params),
        role: Role::Distractor,
        body: BodyKind::Dynamic { mass: 0.2 },
        visual_only: false,
        color: [0.9, 0.6, 0.1],
        pose: at,
        pose_mode: "upright".into(),
    });
    let toy = spec.objects.len() - 1;
    // The spec round-trips through JSON with the mesh in it.
    let json = serde_json::to_string(&spec).unwrap();
    assert_eq!(serde_json::from_str::<EpisodeSpec>(&json).unwrap(), spec);
    let scene = Scene::build(&spec);
    assert_eq!(scene.objects[toy].geometry.collision.len(), 2);
    let low = min_z(&scene.objects[toy].geometry.collision, &at);
    assert!(low.abs() < 1e-9, "lowest point {low}");
    scene.static_world(&[]).unwrap();

    let cfg = RenderConfig {
        width: 160,
        height: 120,
        ..RenderConfig::default()
    };
    let rig = CameraRig::ceiling(cfg.width, cfg.height);
    let on_toy = |hidden: &[usize]| {
        rig.scene_cloud(&scene, &cfg, hidden)
            .unwrap()
            .points()
            .iter()
            .filter(|p| {
                let l = at.inverse() * nalgebra::Point3::new(p.x as f64, p.y as f64, p.z as f64);
                l.x.abs() < 0.03 && l.y.abs() < 0.03 && l.z > 0.01
            })
            .count()
    };
    let seen = on_toy(&[]);
    assert!(seen > 20, "{seen} points on the toy");
    assert_eq!(on_toy(&[toy]), 0, "hidden, the toy leaves no points");

    // Evaluated as the step's object, placed where it already rests: it stays there (the
    // first failing check is `fell`, as it touches the table).
    spec.steps[0].object = toy;
    let scene = Scene::build(&spec);
    let ev = Evaluator::new(Task::MugOnHanger, EvalParams::default());
    let out = ev.evaluate_object_place(&spec, &scene, 0, &at).unwrap();
    assert_eq!(out.failure.map(|f| f.label()), Some("fell"));
    let end = edf_data::pose::try_from_vec7(out.final_pose).unwrap();
    let moved = (end.translation.vector - at.translation.vector).norm();
    assert!(moved < 0.002, "moved {moved} m");
}
