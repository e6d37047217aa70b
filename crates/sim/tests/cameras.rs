//! Camera geometry against analytic surfaces, and a snapshot of one scene's cloud statistics.

use edf_sim::camera::{Camera, CameraRig, FOV_Y, Intrinsics, RayScene, RenderConfig};
use edf_sim::geometry::{Part, RenderPart, Shape};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use nalgebra::{Point3, Vector3};

fn rp(shape: Shape, t: Vector3<f64>) -> RenderPart {
    RenderPart {
        part: Part::at(shape, t),
        color: [0.8, 0.8, 0.8],
    }
}

fn frames_of(parts: Vec<(usize, RenderPart)>, cfg: &RenderConfig) -> Vec<edf_sim::camera::Frame> {
    let rs = RayScene::new(&parts).unwrap();
    CameraRig::ceiling(cfg.width, cfg.height).render(&rs, cfg)
}

#[test]
fn hits_lie_on_an_analytic_plane_and_sphere() {
    let c = Vector3::new(0.05, -0.03, 0.12);
    let r = 0.08;
    let parts = vec![
        // Plane z = 0 (top face of a large slab).
        (
            0,
            rp(
                Shape::Cuboid {
                    half_extents: Vector3::new(1.0, 1.0, 0.05),
                },
                Vector3::new(0.0, 0.0, -0.05),
            ),
        ),
        (1, rp(Shape::Ball { radius: r }, c)),
    ];
    let cfg = RenderConfig {
        width: 80,
        height: 60,
        crop: None,
        ..RenderConfig::default()
    };
    let frames = frames_of(parts, &cfg);
    let (mut on_plane, mut on_ball) = (0, 0);
    for f in &frames {
        for i in 0..f.depth.len() {
            let Some(p) = f.point(i) else { continue };
            match f.label[i] {
                0 => {
                    assert!(p.z.abs() < 1e-3, "plane hit at z = {}", p.z);
                    on_plane += 1;
                }
                1 => {
                    let d = (p.coords - c).norm();
                    assert!((d - r).abs() < 1e-3, "sphere hit at distance {d}");
                    on_ball += 1;
                }
                l => panic!("label {l}"),
            }
        }
    }
    assert!(on_plane > 9 * 80 * 60 / 2, "{on_plane} plane hits");
    assert!(on_ball > 9 * 20, "{on_ball} sphere hits");
}

#[test]
fn pinhole_projection_round_trips() {
    let k = Intrinsics::from_fov(320, 240, FOV_Y);
    // 60° vertical field of view: the top row looks 30° off the axis.
    assert!((k.fy - 120.0 / (30f64.to_radians()).tan()).abs() < 1e-9);
    let cam = Camera::look_at(
        Point3::new(0.4, -0.4, 1.2),
        Point3::new(0.0, 0.0, 0.1),
        Vector3::y(),
        k,
    );
    // The principal ray hits the aim point.
    let d = cam.pose.rotation * Vector3::z();
    let to_target = (Point3::new(0.0, 0.0, 0.1) - Point3::new(0.4, -0.4, 1.2)).normalize();
    assert!((d - to_target).norm() < 1e-12);
    // A camera-frame rotation is proper.
    assert!(
        (cam.pose
            .rotation
            .to_rotation_matrix()
            .matrix()
            .determinant()
            - 1.0)
            .abs()
            < 1e-12
    );
}

#[test]
fn noise_is_seeded_and_bounded() {
    let parts = vec![(
        0,
        rp(
            Shape::Cuboid {
                half_extents: Vector3::new(1.0, 1.0, 0.05),
            },
            Vector3::new(0.0, 0.0, -0.05),
        ),
    )];
    let base = RenderConfig {
        width: 40,
        height: 30,
        crop: None,
        ..RenderConfig::default()
    };
    let noisy = |seed| {
        frames_of(
            parts.clone(),
            &RenderConfig {
                noise_seed: Some(seed),
                ..base.clone()
            },
        )
    };
    let a = noisy(1);
    let b = noisy(1);
    let c = noisy(2);
    assert_eq!(a, b);
    assert_ne!(a, c);
    let clean = frames_of(parts.clone(), &base);
    for (n, f) in a.iter().zip(&clean) {
        for i in 0..f.depth.len() {
            if n.depth[i] > 0.0 {
                // 1 mm quantisation, and σ ≤ 3 mm at these ranges: 6 σ bound.
                assert!((n.depth[i] * 1000.0 - (n.depth[i] * 1000.0).round()).abs() < 1e-3);
                assert!((n.depth[i] - f.depth[i]).abs() < 0.02);
            }
        }
    }
}

/// Snapshot: change these numbers only when the scene or camera model changes on purpose.
#[test]
fn snapshot_of_one_scene() {
    let id = EpisodeId::try_new(Task::MugOnHanger, Scenario::Default, Split::Demo, 0).unwrap();
    let scene = Scene::build(&EpisodeSpec::generate(id).unwrap());
    let cfg = RenderConfig {
        width: 80,
        height: 60,
        ..RenderConfig::default()
    };
    let cloud = CameraRig::ceiling(cfg.width, cfg.height)
        .scene_cloud(&scene, &cfg, &[])
        .unwrap();
    let bb = cloud.bounding_box().unwrap();
    let labels = cloud.labels().unwrap();
    let per_object: Vec<usize> = (0..scene.objects.len() as u32)
        .map(|o| {
            (0..labels.len())
                .filter(|&i| labels.get(i) == Some(o))
                .count()
        })
        .collect();
    let stats = format!(
        "n={} per_object={per_object:?} min=({:.3},{:.3},{:.3}) max=({:.3},{:.3},{:.3})",
        cloud.len(),
        bb.min.x,
        bb.min.y,
        bb.min.z,
        bb.max.x,
        bb.max.y,
        bb.max.z
    );
    assert_eq!(
        stats,
        "n=9128 per_object=[8743, 0, 113, 272] min=(-0.400,-0.400,-0.000) max=(0.400,0.400,0.298)"
    );
}
