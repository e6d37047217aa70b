//! PNG renders of sampled poses over the scene, with `edf-sim`'s ray-casting renderer: the
//! gripper drawn at every final sample (the chosen pose green with the held object, the other
//! kept samples orange, the samples the critic dropped grey) in an overview of the workspace on
//! the left, and a close-up of the chosen pose alone on the right.

use std::path::Path;

use anyhow::{Context, Result};
use edf_sim::camera::snapshot;
use edf_sim::geometry::RenderPart;
use edf_sim::gripper::Gripper;
use edf_sim::image::{BACKGROUND, write_png};
use edf_sim::scene::{Scene, SceneObject};
use nalgebra::{Isometry3, Point3, Vector3};

use super::policy::StageSample;

/// Colour of the chosen pose's gripper.
pub const CHOSEN: [f32; 3] = [0.15, 0.85, 0.3];
/// Colour of the other kept samples.
pub const KEPT: [f32; 3] = [0.95, 0.55, 0.15];
/// Colour of the samples the critic ranking dropped.
pub const DROPPED: [f32; 3] = [0.55, 0.55, 0.6];

/// The poses to draw.
pub struct Overlay<'a> {
    /// The executed pose.
    pub chosen: Isometry3<f64>,
    /// The other kept samples.
    pub kept: Vec<Isometry3<f64>>,
    /// The dropped samples.
    pub dropped: Vec<Isometry3<f64>>,
    /// Finger opening to draw the gripper with.
    pub opening: f64,
    /// The held object and its pose in the TCP frame (place renders).
    pub held: Option<(&'a SceneObject, Isometry3<f64>)>,
}

impl<'a> Overlay<'a> {
    /// The overlay of a stage's samples.
    pub fn new(
        s: &StageSample,
        opening: f64,
        held: Option<(&'a SceneObject, Isometry3<f64>)>,
    ) -> Self {
        let chosen_index = s.kept.first().map(|k| k.index);
        let kept: Vec<usize> = s.kept.iter().map(|k| k.index).collect();
        let mut o = Self {
            chosen: s.best,
            kept: Vec::new(),
            dropped: Vec::new(),
            opening,
            held,
        };
        for (i, g) in s.poses.iter().enumerate() {
            if Some(i) == chosen_index {
                continue;
            }
            if kept.contains(&i) {
                o.kept.push(g.to_isometry());
            } else {
                o.dropped.push(g.to_isometry());
            }
        }
        o
    }
}

fn gripper_parts(
    g: &Gripper,
    tcp: &Isometry3<f64>,
    opening: f64,
    color: [f32; 3],
    label: usize,
) -> Vec<(usize, RenderPart)> {
    g.render_parts(opening)
        .into_iter()
        .map(|mut r| {
            r.part.pose = tcp * r.part.pose;
            r.color = color;
            (label, r)
        })
        .collect()
}

/// Renders `overlay` over `scene` (without the `hidden` objects) into a PNG of two
/// `size = (width, height)` panels, written atomically.
///
/// # Errors
/// A shape that cannot be built, or the file write; the message names the file.
pub fn render_overlay(
    path: &Path,
    scene: &Scene,
    hidden: &[usize],
    gripper: &Gripper,
    overlay: &Overlay<'_>,
    size: (usize, usize),
) -> Result<()> {
    let (w, h) = size;
    // The close-up shows the chosen pose alone (other samples would hide it); the overview
    // shows every sample.
    let mut close_parts = scene.world_render_parts(hidden);
    let label = scene.objects.len() + 1;
    close_parts.extend(gripper_parts(
        gripper,
        &overlay.chosen,
        overlay.opening,
        CHOSEN,
        label + 1,
    ));
    if let Some((o, tcp_obj)) = &overlay.held {
        let at = overlay.chosen * tcp_obj;
        for r in &o.geometry.render {
            let mut r = r.clone();
            r.part.pose = at * r.part.pose;
            close_parts.push((label + 2, r));
        }
    }
    let mut parts = close_parts.clone();
    for g in &overlay.dropped {
        parts.extend(gripper_parts(gripper, g, overlay.opening, DROPPED, label));
    }
    for g in &overlay.kept {
        parts.extend(gripper_parts(gripper, g, overlay.opening, KEPT, label));
    }
    let focus = Point3::from(overlay.chosen.translation.vector);
    let view = |p: &[(usize, RenderPart)], eye: Point3<f64>, target: Point3<f64>| {
        snapshot(p, eye, target, w, h)
            .with_context(|| format!("{}: building the scene", path.display()))
    };
    let frames = [
        view(
            &parts,
            Point3::new(0.55, -1.0, 0.95),
            Point3::new(0.0, 0.0, 0.15),
        )?,
        view(&close_parts, focus + Vector3::new(0.4, -0.55, 0.4), focus)?,
    ];
    let mut rgb = vec![BACKGROUND; 2 * w * h];
    for (panel, f) in frames.iter().enumerate() {
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if f.depth[i] > 0.0 {
                    rgb[y * 2 * w + panel * w + x] = f.rgb[i];
                }
            }
        }
    }
    write_png(path, 2 * w, h, &rgb).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
