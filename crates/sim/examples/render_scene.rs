//! Renders one episode from one ceiling camera to a PNG.
//!
//! `cargo run --release -p edf-sim --example render_scene -- TASK SCENARIO SPLIT INDEX CAMERA OUT.png [WIDTH HEIGHT]`
//! (camera 0–8 row-major over the 3 × 3 grid, 4 is the centre one).

use anyhow::{Context, Result};
use edf_sim::camera::{CameraRig, RayScene, RenderConfig};
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Split};
use std::path::PathBuf;

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        a.len() >= 6,
        "usage: TASK SCENARIO SPLIT INDEX CAMERA OUT.png [WIDTH HEIGHT]"
    );
    let split: Split = a[2].parse()?;
    let id = EpisodeId::try_new(a[0].parse()?, a[1].parse()?, split, a[3].parse()?)?;
    let cam: usize = a[4].parse()?;
    let out = PathBuf::from(&a[5]);
    let (w, h) = if a.len() >= 8 {
        (a[6].parse()?, a[7].parse()?)
    } else {
        (640, 480)
    };
    let spec = EpisodeSpec::generate(id)?;
    let scene = Scene::build(&spec);
    let rs = RayScene::new(&scene.world_render_parts(&[]))?;
    let rig = CameraRig::ceiling(w, h);
    let cfg = RenderConfig {
        width: w,
        height: h,
        ..RenderConfig::default()
    };
    let frame = rig
        .render(&rs, &cfg)
        .into_iter()
        .nth(cam)
        .context("camera index 0..9")?;
    edf_sim::image::write_frame_png(&out, &frame)?;
    println!("wrote {}", out.display());
    Ok(())
}
