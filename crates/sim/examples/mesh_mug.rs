//! Measures the mug of `$EDF_ASSETS/pybullet/objects/` (default `~/.cache/diffusion-edfs`;
//! `cargo xtask assets` fetches it) and prints the mesh's bounding box, the measured semantic
//! geometry and the collision parts (mug frame).
//!
//! `cargo run --release -p edf-sim --example mesh_mug`

use edf_sim::objects::mesh::read_obj;
use edf_sim::objects::mesh_mug::MeshMugParams;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let visual = read_obj(&edf_sim::assets::pybullet_object("mug.obj")?)?;
    let (v, _) = visual.merged();
    let lo = v.iter().fold([f64::INFINITY; 3], |b, p| {
        [b[0].min(p.x), b[1].min(p.y), b[2].min(p.z)]
    });
    let hi = v.iter().fold([f64::NEG_INFINITY; 3], |b, p| {
        [b[0].max(p.x), b[1].max(p.y), b[2].max(p.z)]
    });
    println!("mug.obj bounding box (file frame): {lo:.4?} .. {hi:.4?}");
    let t0 = std::time::Instant::now();
    let m = MeshMugParams::from_obj(&visual, 0.3)?;
    println!("measured and decomposed in {:.2?}", t0.elapsed());
    let s = &m.shape;
    println!(
        "height {:.4}  rim_radius {:.4}  base_radius {:.4}  wall {:.4}  bottom {:.4}",
        s.height, s.rim_radius, s.base_radius, s.wall, s.bottom
    );
    println!(
        "handle_radius {:.4}  handle_clearance {:.4}  loop_center ({:.4}, {:.4}, {:.4})",
        s.handle_radius, s.handle_clearance, s.loop_center.x, s.loop_center.y, s.loop_center.z
    );
    println!(
        "center_of_mass ({:.4}, {:.4}, {:.4})",
        s.center_of_mass.x, s.center_of_mass.y, s.center_of_mass.z
    );
    let x_max = s.handle_centerline.iter().map(|p| p.x).fold(0.0, f64::max);
    let (z0, z1) = s
        .handle_centerline
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.z), b.max(p.z))
        });
    println!(
        "handle centre line: {} points, outermost x {x_max:.4}, z {z0:.4}..{z1:.4}",
        s.handle_centerline.len()
    );
    for (k, h) in m.mesh.hulls.iter().enumerate() {
        let r = |p: &[f64; 3]| p[0].hypot(p[1]);
        let rmin = h.iter().map(r).fold(f64::INFINITY, f64::min);
        let rmax = h.iter().map(r).fold(0.0, f64::max);
        let zmin = h.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
        let zmax = h.iter().map(|p| p[2]).fold(f64::NEG_INFINITY, f64::max);
        println!(
            "  part {k:2}: {:3} points, r {rmin:.4}..{rmax:.4}, z {zmin:.4}..{zmax:.4}",
            h.len()
        );
    }
    Ok(())
}
