//! The gripper URDF: dimensions, kinematics, and clear errors for bad files.

use edf_sim::gripper::{FRANKA_HAND_URDF, Gripper, GripperError, GripperLink};
use std::path::Path;

#[test]
fn bundled_hand_has_franka_dimensions() {
    let g = Gripper::franka();
    assert!((g.tcp.translation.vector - nalgebra::Vector3::new(0.0, 0.0, 0.105)).norm() < 1e-12);
    assert!((g.max_opening() - 0.08).abs() < 1e-12);
    assert_eq!(g.left.effort, 20.0);
    // Pads are `opening` apart, centred on the TCP axis.
    for opening in [0.0, 0.03, 0.08] {
        let [l, r] = g.pad_centers(opening);
        assert!((r.y - l.y - opening).abs() < 1e-12, "opening {opening}");
        assert!((l.y + r.y).abs() < 1e-12);
    }
    // Fingertips 7.2 mm beyond the TCP; palm 3.9 mm + ... behind it.
    let parts = g.collision_parts(0.08);
    let tip = parts
        .iter()
        .filter(|(l, _)| *l != GripperLink::Palm)
        .map(|(_, p)| p.bounds().unwrap().1.z)
        .fold(f64::MIN, f64::max);
    assert!(
        (tip - (0.0584 + 0.0538 - 0.105)).abs() < 1e-9,
        "tip at {tip}"
    );
    let palm_front = parts
        .iter()
        .filter(|(l, _)| *l == GripperLink::Palm)
        .map(|(_, p)| p.bounds().unwrap().1.z)
        .fold(f64::MIN, f64::max);
    assert!((palm_front - (0.066 - 0.105)).abs() < 1e-9);
    // Render and collision geometry come from the same boxes.
    assert_eq!(g.render_parts(0.05).len(), parts.len());
}

#[test]
fn malformed_urdf_is_a_clear_error() {
    let e = Gripper::from_urdf_str("<robot name=\"x\"><link name=", "bad.urdf").unwrap_err();
    assert!(matches!(e, GripperError::Parse { .. }), "{e}");
    assert!(e.to_string().starts_with("bad.urdf: malformed URDF"), "{e}");

    let no_tcp = FRANKA_HAND_URDF.replace("<link name=\"tcp\"/>", "");
    let e = Gripper::from_urdf_str(&no_tcp, "no_tcp.urdf").unwrap_err();
    assert_eq!(
        e,
        GripperError::MissingLink {
            source_name: "no_tcp.urdf".into(),
            link: "tcp"
        }
    );

    let revolute = FRANKA_HAND_URDF.replacen("type=\"prismatic\"", "type=\"revolute\"", 1);
    let e = Gripper::from_urdf_str(&revolute, "rev.urdf").unwrap_err();
    assert!(e.to_string().contains("left_finger_joint"), "{e}");

    let mesh = FRANKA_HAND_URDF.replacen(
        "<geometry><box size=\"0.0632 0.0632 0.0259\"/></geometry>",
        "<geometry><mesh filename=\"hand.obj\"/></geometry>",
        1,
    );
    let e = Gripper::from_urdf_str(&mesh, "mesh.urdf").unwrap_err();
    assert!(
        matches!(e, GripperError::UnsupportedGeometry { what: "mesh", .. }),
        "{e}"
    );

    let e = Gripper::from_urdf_file(Path::new("/nonexistent/hand.urdf")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/hand.urdf"), "{e}");
}

#[test]
fn the_fixture_file_is_the_bundled_description() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/gripper/franka_hand.urdf");
    assert_eq!(Gripper::from_urdf_file(&path).unwrap(), Gripper::franka());
}

#[test]
fn grasp_cloud_lies_on_the_gripper_boxes_in_the_tcp_frame() {
    use edf_sim::camera::{CropBox, RenderConfig};
    use edf_sim::geometry::Shape;
    let g = Gripper::franka();
    let cfg = RenderConfig {
        width: 48,
        height: 36,
        crop: Some(CropBox::cube(0.2)),
        ..RenderConfig::default()
    };
    for opening in [0.08, 0.02] {
        let cloud = edf_sim::observe::grasp_cloud(&g, opening, None, &cfg).unwrap();
        assert!(cloud.len() > 500, "{} points", cloud.len());
        let boxes: Vec<_> = g
            .render_parts(opening)
            .into_iter()
            .map(|r| match r.part.shape {
                Shape::Cuboid { half_extents } => (r.part.pose, half_extents),
                other => panic!("{other:?}"),
            })
            .collect();
        for p in cloud.points() {
            let p = nalgebra::Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
            // Distance to the nearest box surface (0 inside).
            let d = boxes
                .iter()
                .map(|(pose, h)| {
                    let q = pose.inverse() * p;
                    let out = nalgebra::Vector3::new(
                        (q.x.abs() - h.x).max(0.0),
                        (q.y.abs() - h.y).max(0.0),
                        (q.z.abs() - h.z).max(0.0),
                    );
                    out.norm()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(d < 1e-3, "point {p} is {d} m off the gripper");
        }
    }
}
