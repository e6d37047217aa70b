//! Planning time, path length and clearance of the decoupled and joint planners on three
//! synthetic scenes (the scenes of `tests/plan.rs`): a bare table, the table with a ball on the
//! way, and a ring of equally good grasps at the edge of the Panda's reach whose sampled
//! candidates all lie on the unreachable far side.
//!
//! `cargo run --release -p edf-motion --example plan_timing -- [REPEATS]` prints one line per
//! scene and planner with the median planning time over REPEATS runs (default 5).

use std::f64::consts::TAU;

use edf_lie::{Se3, So3};
use edf_motion::{
    Arm, GraspEnergy, PANDA_READY, Plan, PlanConfig, PointGrid, PoseSetEnergy, plan_decoupled,
    plan_joint,
};
use nalgebra::{Matrix3, Vector3};

fn top_down(p: Vector3<f64>, yaw: f64) -> Se3 {
    let y = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let z = Vector3::new(0.0, 0.0, -1.0);
    let r = So3::try_from_matrix(&Matrix3::from_columns(&[y.cross(&z), y, z])).expect("rotation");
    Se3::new(r, p)
}

fn plane(x: (f64, f64), y: (f64, f64), z: f64, step: f64) -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    let nx = ((x.1 - x.0) / step).round() as usize;
    let ny = ((y.1 - y.0) / step).round() as usize;
    for i in 0..=nx {
        for j in 0..=ny {
            out.push([x.0 + i as f64 * step, y.0 + j as f64 * step, z]);
        }
    }
    out
}

fn ring(centre: Vector3<f64>, radius: f64, n: usize) -> PoseSetEnergy {
    let poses = (0..n)
        .map(|k| {
            let th = TAU * k as f64 / n as f64;
            top_down(
                centre + Vector3::new(radius * th.cos(), radius * th.sin(), 0.0),
                th,
            )
        })
        .collect();
    PoseSetEnergy {
        poses,
        translation_scale: 0.02,
        rotation_scale: 0.3,
        temperature: 0.5,
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn report(scene: &str, planner: &str, plans: &[Plan], energy: Option<&dyn GraspEnergy>) {
    let p = &plans[0];
    let secs = median(plans.iter().map(|p| p.seconds).collect());
    match &p.outcome {
        Ok((traj, a)) => {
            let e = energy.map(|e| e.energies(&[traj.grasp]).expect("energy")[0]);
            println!(
                "{scene:<10} {planner:<9} ok   {secs:>7.3} s  optimizations {:>2}  TCP path {:.3} m  \
                 min clearance {:>6.1} mm  candidate {:?}  grasp energy {}",
                p.optimizations,
                a.tcp_path_length,
                1e3 * a.min_clearance,
                p.candidate,
                e.map_or("-".into(), |e| format!("{e:.3}")),
            );
        }
        Err(f) => println!(
            "{scene:<10} {planner:<9} FAIL {secs:>7.3} s  optimizations {:>2}  {}",
            p.optimizations,
            f.label()
        ),
    }
}

fn main() -> edf_motion::Result<()> {
    let repeats: usize = std::env::args()
        .nth(1)
        .map_or(5, |s| s.parse().expect("REPEATS: a count"));
    let arm = Arm::panda();
    let cfg = PlanConfig::default();
    let table = plane((0.1, 1.0), (-0.5, 0.5), 0.0, 0.02);

    // Bare table.
    let scene = PointGrid::new(&table, 0.05)?;
    let grasp = top_down(Vector3::new(0.5, 0.15, 0.08), 0.5);
    let near = PoseSetEnergy {
        poses: vec![grasp],
        translation_scale: 0.02,
        rotation_scale: 0.3,
        temperature: 0.5,
    };
    let runs = |f: &dyn Fn() -> edf_motion::Result<Plan>| -> edf_motion::Result<Vec<Plan>> {
        (0..repeats.max(1)).map(|_| f()).collect()
    };
    report(
        "table",
        "decoupled",
        &runs(&|| plan_decoupled(&arm, &scene, &PANDA_READY, &[grasp], &cfg))?,
        Some(&near),
    );
    report(
        "table",
        "joint",
        &runs(&|| plan_joint(&arm, &scene, &PANDA_READY, &[grasp], &near, &cfg))?,
        Some(&near),
    );

    // A 10 cm ball on the way to a grasp at y = −0.3.
    let grasp = top_down(Vector3::new(0.45, -0.3, 0.08), 0.0);
    let mut pts = table.clone();
    let c = Vector3::new(0.40, -0.12, 0.42);
    for i in 0..400 {
        let y = 1.0 - 2.0 * (i as f64 + 0.5) / 400.0;
        let r = (1.0 - y * y).sqrt();
        let phi = i as f64 * 2.399963229728653;
        pts.push([
            c.x + 0.05 * r * phi.cos(),
            c.y + 0.05 * y,
            c.z + 0.05 * r * phi.sin(),
        ]);
    }
    let scene = PointGrid::new(&pts, 0.05)?;
    let near = PoseSetEnergy {
        poses: vec![grasp],
        translation_scale: 0.02,
        rotation_scale: 0.3,
        temperature: 0.5,
    };
    report(
        "ball",
        "decoupled",
        &runs(&|| plan_decoupled(&arm, &scene, &PANDA_READY, &[grasp], &cfg))?,
        Some(&near),
    );
    report(
        "ball",
        "joint",
        &runs(&|| plan_joint(&arm, &scene, &PANDA_READY, &[grasp], &near, &cfg))?,
        Some(&near),
    );

    // The ring at the edge of reach.
    let centre = Vector3::new(0.72, 0.0, 0.1);
    let energy = ring(centre, 0.15, 36);
    let scene = PointGrid::new(&table, 0.05)?;
    let candidates: Vec<Se3> = [0.15f64, -0.25, 0.35]
        .iter()
        .map(|th| {
            top_down(
                centre + Vector3::new(0.15 * th.cos(), 0.15 * th.sin(), 0.0),
                *th,
            )
        })
        .collect();
    report(
        "ring",
        "decoupled",
        &runs(&|| plan_decoupled(&arm, &scene, &PANDA_READY, &candidates, &cfg))?,
        Some(&energy),
    );
    report(
        "ring",
        "joint",
        &runs(&|| plan_joint(&arm, &scene, &PANDA_READY, &candidates, &energy, &cfg))?,
        Some(&energy),
    );
    Ok(())
}
