//! Renders the place-step grasp view of a demonstration (gripper closed on the held object,
//! TCP frame) from one of the six grasp cameras to a PNG.
//!
//! `cargo run --release -p edf-sim --example render_grasp -- TASK INDEX CAMERA OUT.png [WIDTH HEIGHT]`
//! (demo split, default scenario, first step; cameras 0–2 look from above the TCP plane, 3–5
//! from below).

use anyhow::{Context, Result};
use edf_sim::camera::{CameraRig, RayScene, RenderConfig};
use edf_sim::demo::{DemoNoise, script_step};
use edf_sim::gripper::Gripper;
use edf_sim::observe::GRIPPER_LABEL;
use edf_sim::scene::Scene;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split};
use std::path::PathBuf;

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(
        a.len() >= 4,
        "usage: TASK INDEX CAMERA OUT.png [WIDTH HEIGHT]"
    );
    let id = EpisodeId::try_new(a[0].parse()?, Scenario::Default, Split::Demo, a[1].parse()?)?;
    let cam: usize = a[2].parse()?;
    let out = PathBuf::from(&a[3]);
    let (w, h) = if a.len() >= 6 {
        (a[4].parse()?, a[5].parse()?)
    } else {
        (480, 360)
    };
    let spec = EpisodeSpec::generate(id)?;
    let scene = Scene::build(&spec);
    let gripper = Gripper::franka();
    let mut rng = spec.id.oracle_rng();
    let step = script_step(&spec, &scene, 0, &gripper, &DemoNoise::default(), &mut rng)?;
    let mut parts: Vec<_> = gripper
        .render_parts(step.closed_opening)
        .into_iter()
        .map(|r| (GRIPPER_LABEL, r))
        .collect();
    for r in &scene.objects[step.step.object].geometry.render {
        let mut r = r.clone();
        r.part.pose = step.tcp_obj * r.part.pose;
        parts.push((1, r));
    }
    let rs = RayScene::new(&parts)?;
    let cfg = RenderConfig {
        width: w,
        height: h,
        crop: None,
        ..RenderConfig::default()
    };
    let frame = CameraRig::grasp(w, h)
        .render(&rs, &cfg)
        .into_iter()
        .nth(cam)
        .context("camera index 0..6")?;
    edf_sim::image::write_frame_png(&out, &frame)?;
    println!(
        "wrote {} (pick {}, place {})",
        out.display(),
        step.pick_mode,
        step.place_mode
    );
    Ok(())
}
