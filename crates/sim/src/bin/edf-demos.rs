//! `edf-demos`: writes a task's scripted demonstration dataset.
//!
//! ```text
//! cargo run --release -p edf-sim --bin edf-demos -- --task mug-on-hanger --out DIR \
//!     [--episodes 10] [--width 320] [--height 240] [--depth-noise SEED] [--no-physics]
//! ```
//!
//! Writes, into `DIR/<task>/`: `episode_XXXX.json` (the full [`EpisodeSpec`], enough to rebuild
//! the scene bit for bit) and `demos.mcap`, the demonstration dataset in `edf-data`'s MCAP
//! format (docs/DATA_FORMAT.md; bowls-on-dishes gives three records per episode). Demonstrations
//! come from the default scenario, demo split (seeds 0..episodes; instance = index / 2), as in
//! docs/BENCHMARK.md. Each step's scripted candidates are resampled until one passes the rapier
//! evaluator's pick and place tests (`--no-physics` keeps the static interference check only).

use anyhow::{Context, Result, bail};
use edf_sim::demo::{DemoConfig, episode_demos};
use edf_sim::gripper::Gripper;
use edf_sim::spec::{EpisodeId, EpisodeSpec, Scenario, Split, Task};
use std::path::{Path, PathBuf};

struct Args {
    task: Task,
    out: PathBuf,
    episodes: u64,
    width: usize,
    height: usize,
    depth_noise: Option<u64>,
    physics: bool,
}

fn parse() -> Result<Args> {
    let mut task = None;
    let mut out = None;
    let (mut episodes, mut width, mut height) = (10, 320, 240);
    let mut depth_noise = None;
    let mut physics = true;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut val = || it.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--task" => task = Some(val()?.parse::<Task>()?),
            "--out" => out = Some(PathBuf::from(val()?)),
            "--episodes" => episodes = val()?.parse()?,
            "--width" => width = val()?.parse()?,
            "--height" => height = val()?.parse()?,
            "--depth-noise" => depth_noise = Some(val()?.parse()?),
            "--no-physics" => physics = false,
            other => bail!(
                "unknown argument {other:?} (expected --task, --out, --episodes, --width, --height, --depth-noise, --no-physics)"
            ),
        }
    }
    Ok(Args {
        task: task
            .context("--task is required (mug-on-hanger, bowls-on-dishes, bottles-on-shelf)")?,
        out: out.context("--out DIR is required")?,
        episodes,
        width,
        height,
        depth_noise,
        physics,
    })
}

fn main() -> Result<()> {
    let args = parse()?;
    edf_data::protect::refuse_protected("--out", &args.out)?;
    let dir = args.out.join(args.task.name());
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let gripper = Gripper::franka();
    let mut cfg = DemoConfig::default();
    if !args.physics {
        cfg.filter = edf_sim::demo::DemoFilter::Geometric;
    }
    (cfg.scene.width, cfg.scene.height) = (args.width, args.height);
    (cfg.grasp.width, cfg.grasp.height) = (args.width, args.height);
    // Perfect depth by default (the paper's SAPIEN cameras); `--depth-noise SEED` turns on the
    // seeded noise model of the cameras (scene and grasp cameras draw different streams).
    cfg.scene.noise_seed = args.depth_noise;
    cfg.grasp.noise_seed = args.depth_noise.map(|s| s ^ 0x6772_6173_705f_6361);
    let mut demos = Vec::new();
    for i in 0..args.episodes {
        let id = EpisodeId::try_new(args.task, Scenario::Default, Split::Demo, i)?;
        let spec = EpisodeSpec::generate(id)?;
        let d = episode_demos(&spec, &gripper, &cfg)?;
        edf_data::atomic::write_file(
            &dir.join(format!("episode_{i:04}.json")),
            serde_json::to_string_pretty(&spec)?.as_bytes(),
        )?;
        eprintln!(
            "episode {i}: {} step(s), scene cloud {} points, modes {:?}",
            d.len(),
            d[0].pick.scene_cloud().len(),
            d.iter()
                .map(|x| (x.pick.modes()[0].clone(), x.place.modes()[0].clone()))
                .collect::<Vec<_>>()
        );
        demos.extend(d);
    }
    let dataset = edf_data::Dataset {
        meta: edf_data::DatasetMeta {
            name: format!("edf-sim {} demonstrations", args.task.name()),
            extra: Default::default(),
        },
        demos,
    };
    write_dataset(&dir, &dataset)?;
    Ok(())
}

/// Writes the dataset as `DIR/<task>/demos.mcap` with `edf-data` (atomic).
fn write_dataset(dir: &Path, dataset: &edf_data::Dataset) -> Result<()> {
    let path = dir.join("demos.mcap");
    edf_data::write_dataset(&path, dataset, &edf_data::WriteOptions::default())?;
    eprintln!(
        "wrote {} ({} demonstrations)",
        path.display(),
        dataset.demos.len()
    );
    Ok(())
}
