//! Planning time, path length and clearance of the decoupled and joint planners on three
//! synthetic scenes (the scenes of `tests/plan.rs`): a bare table, the table with a ball on the
//! way, and a ring of equally good grasps at the edge of the Panda's reach whose sampled
//! candidates all lie on the unreachable far side.
//!
//! `cargo run --release -p edf-motion --example plan_timing -- [REPEATS]` prints one line per
//! scene and planner with the median planning time over REPEATS runs (default 5).

use edf_lie::Se3;
use edf_motion::synthetic::{plane, rim_energy, rim_grasp, single_grasp_energy, sphere, top_down};
use edf_motion::{
    Arm, GraspEnergy, PANDA_READY, Plan, PlanConfig, PointGrid, plan_decoupled, plan_joint,
};
use nalgebra::Vector3;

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
    let near = single_grasp_energy(grasp);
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
    pts.extend(sphere(c, 0.05, 400));
    let scene = PointGrid::new(&pts, 0.05)?;
    let near = single_grasp_energy(grasp);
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
    let energy = rim_energy(centre, 0.15, 36);
    let scene = PointGrid::new(&table, 0.05)?;
    let candidates: Vec<Se3> = [0.15f64, -0.25, 0.35]
        .iter()
        .map(|th| rim_grasp(centre, 0.15, *th))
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
