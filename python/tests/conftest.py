"""Shared fixtures: the shipped checkpoint, a rendered scene, a small synthetic dataset."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

import diffusion_edfs as edf

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "fixtures" / "checkpoints" / "mug-on-hanger-cpu"

# Few Langevin steps and samples: the tests check the pipeline, not the poses' quality.
FAST = dict(langevin_steps=2, pick_samples=5, place_samples=5, drop_lowest=1, drop_highest=1)


@pytest.fixture(scope="session")
def shipped() -> edf.Policy:
    return edf.load(SHIPPED, **FAST)


@pytest.fixture(scope="session")
def scene() -> tuple:
    """The pick scene of evaluation episode 0 at a low camera resolution."""
    return edf.observe_scene("mug-on-hanger", "default", 0, camera=(96, 72))


def quaternion(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def make_dataset(scene: tuple, grasp: tuple, demos: int = 1, seed: int = 0) -> edf.Dataset:
    """Demonstrations on the given clouds, each target pose putting a random grasp point on a
    random scene point (so that the grasp touches the scene, as training requires)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(demos):
        steps = []
        for _ in range(2):
            poses = []
            for _ in range(2):
                q = quaternion(rng)
                s = scene[0][rng.integers(len(scene[0]))].astype(np.float64)
                g = grasp[0][rng.integers(len(grasp[0]))].astype(np.float64)
                poses.append(np.concatenate([q, s - rotation(q) @ g]))
            steps.append(
                edf.DemoStep(
                    scene=edf.PointCloud(scene[0], scene[1]),
                    grasp=edf.PointCloud(grasp[0], grasp[1]),
                    target_poses=np.array(poses),
                )
            )
        out.append(
            edf.Demonstration(
                meta=edf.DemoMeta(task="mug-on-hanger", scenario="default", split="demo", episode=i),
                pick=steps[0],
                place=steps[1],
            )
        )
    return edf.Dataset(demos=out, name="synthetic")


def edf_binary() -> str:
    """The `edf` binary: `EDF_BIN` when set (CI points it at the build of `cargo test`), else
    built here with cargo into the workspace's target dir."""
    exe = os.environ.get("EDF_BIN")
    if exe:
        if not os.access(exe, os.X_OK):
            raise FileNotFoundError(f"EDF_BIN={exe} is not an executable (build it with `cargo build -p edf-cli`)")
        return exe
    subprocess.run(
        ["cargo", "build", "--quiet", "--locked", "-p", "edf-cli", "-p", "edf-lie", "--bin", "edf"],
        cwd=REPO,
        check=True,
    )
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    if not target.is_absolute():
        target = REPO / target
    return str(target / "debug" / "edf")
