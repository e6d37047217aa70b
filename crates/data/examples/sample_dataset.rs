//! Writes a small synthetic dataset (`sample.mcap`) and a PLY of its first scene (`scene.ply`),
//! to look at in Foxglove and other viewers.
//!
//! `cargo run -p edf-data --example sample_dataset -- OUT_DIR`
//!
//! The scene is a grey table top with a red box on it; the grasp cloud is two finger pads; the
//! pick targets are two top-down grasps of the box (a two-mode demonstration), the place target
//! puts it 20 cm to the side.

use std::f64::consts::PI;
use std::path::PathBuf;

use edf_data::{
    Dataset, DatasetMeta, DemoMeta, DemoStep, Demonstration, Labels, PlyFormat, PointCloud,
    WriteOptions, read_dataset, write_dataset, write_ply,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// Points on a regular grid over a box `[lo, hi]`, only on its surface, coloured `rgb`.
fn box_surface(
    lo: [f32; 3],
    hi: [f32; 3],
    step: f32,
    rgb: [f32; 3],
) -> (Vec<Point3<f32>>, Vec<[f32; 3]>) {
    let mut pts = Vec::new();
    let n = |a: f32, b: f32| ((b - a) / step).round() as usize + 1;
    let (nx, ny, nz) = (n(lo[0], hi[0]), n(lo[1], hi[1]), n(lo[2], hi[2]));
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                if i == 0 || j == 0 || k == 0 || i == nx - 1 || j == ny - 1 || k == nz - 1 {
                    let f = |lo: f32, hi: f32, m: usize, c: usize| {
                        if c == 1 {
                            lo
                        } else {
                            lo + (hi - lo) * m as f32 / (c - 1) as f32
                        }
                    };
                    pts.push(Point3::new(
                        f(lo[0], hi[0], i, nx),
                        f(lo[1], hi[1], j, ny),
                        f(lo[2], hi[2], k, nz),
                    ));
                }
            }
        }
    }
    let colors = vec![rgb; pts.len()];
    (pts, colors)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| ".".into()));
    std::fs::create_dir_all(&out)?;

    let (mut pts, mut cols) =
        box_surface([-0.4, -0.3, -0.02], [0.4, 0.3, 0.0], 0.01, [0.6, 0.6, 0.6]);
    let table = pts.len();
    let (p, c) = box_surface(
        [-0.03, -0.03, 0.0],
        [0.03, 0.03, 0.08],
        0.005,
        [0.9, 0.1, 0.1],
    );
    pts.extend(p);
    cols.extend(c);
    let labels: Vec<u16> = (0..pts.len()).map(|i| u16::from(i >= table)).collect();
    let scene = PointCloud::try_new(pts, cols, Some(Labels::U16(labels)))?;

    // Two finger pads 8 cm apart in the TCP frame (z = approach axis).
    let (mut g, mut gc) = box_surface(
        [-0.045, -0.01, -0.02],
        [-0.04, 0.01, 0.02],
        0.0025,
        [0.2, 0.2, 0.25],
    );
    let (g2, gc2) = box_surface(
        [0.04, -0.01, -0.02],
        [0.045, 0.01, 0.02],
        0.0025,
        [0.2, 0.2, 0.25],
    );
    g.extend(g2);
    gc.extend(gc2);
    let gripper = PointCloud::try_new(g, gc, None)?;

    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI);
    let grasp = |yaw: f64| {
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.06),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * down,
        )
    };
    let pick = DemoStep::try_new(
        scene.clone(),
        gripper.clone(),
        vec![grasp(0.0), grasp(PI / 2.0)],
    )?
    .with_modes(vec!["x-pinch".into(), "y-pinch".into()])?;
    // In the place step the grasp cloud holds the box too (TCP frame).
    let held = scene.try_transformed(&grasp(0.0).inverse())?;
    let (hp, hc, _) = held.into_parts();
    let (box_p, box_c): (Vec<_>, Vec<_>) = hp.into_iter().zip(hc).skip(table).unzip();
    let holding = gripper.concat(&PointCloud::try_new(box_p, box_c, None)?)?;
    let place_pose = Isometry3::translation(0.0, 0.2, 0.0) * grasp(0.0);
    let place = DemoStep::try_new(scene.clone(), holding, vec![place_pose])?;

    let dataset = Dataset {
        meta: DatasetMeta {
            name: "edf-data sample".into(),
            ..DatasetMeta::default()
        },
        demos: vec![Demonstration {
            meta: DemoMeta {
                task: "box_shift".into(),
                scenario: "default".into(),
                split: "train".into(),
                ..DemoMeta::default()
            },
            pick,
            place,
        }],
    };
    let mcap_path = out.join("sample.mcap");
    write_dataset(&mcap_path, &dataset, &WriteOptions::default())?;
    assert_eq!(read_dataset(&mcap_path)?, dataset);
    write_ply(
        &out.join("scene.ply"),
        &scene,
        PlyFormat::BinaryLittleEndian,
    )?;
    println!(
        "wrote {} ({} scene points) and {}",
        mcap_path.display(),
        scene.len(),
        out.join("scene.ply").display()
    );
    Ok(())
}
