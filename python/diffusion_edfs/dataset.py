"""MCAP demonstration datasets (the format of ``docs/DATA_FORMAT.md``) as numpy arrays."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Union

import numpy as np

from . import _native

__all__ = [
    "Dataset",
    "DemoMeta",
    "DemoStep",
    "Demonstration",
    "PointCloud",
    "read_dataset",
    "write_dataset",
]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass
class PointCloud:
    """A point cloud.

    Attributes:
        points: ``(N, 3)`` float32 positions in metres.
        colors: ``(N, 3)`` float32 RGB in ``[0, 1]`` (``None`` when writing: mid grey).
        labels: optional ``(N,)`` ``uint16`` or ``uint32`` per-point labels.
    """

    points: np.ndarray
    colors: Optional[np.ndarray] = None
    labels: Optional[np.ndarray] = None


@dataclass
class DemoStep:
    """One step (pick or place) of a demonstration.

    Attributes:
        scene: the scene cloud (world frame).
        grasp: the grasp cloud (TCP frame).
        target_poses: ``(K, 7)`` float64 demonstrated TCP poses ``(qw, qx, qy, qz, x, y, z)``.
        modes: empty, or one latent-mode label per target pose.
    """

    scene: PointCloud
    grasp: PointCloud
    target_poses: np.ndarray
    modes: List[str] = field(default_factory=list)


@dataclass
class DemoMeta:
    """Provenance of a demonstration."""

    task: str
    scenario: str = ""
    split: str = ""
    episode: int = 0
    instance: int = 0
    seed: int = 0
    extra: Dict[str, str] = field(default_factory=dict)


@dataclass
class Demonstration:
    """A demonstration: its provenance, a pick step and a place step."""

    meta: DemoMeta
    pick: DemoStep
    place: DemoStep


@dataclass
class Dataset:
    """A list of demonstrations with dataset-level metadata (one MCAP file)."""

    demos: List[Demonstration]
    name: str = ""
    extra: Dict[str, str] = field(default_factory=dict)


def _step_from(d: Dict[str, Any]) -> DemoStep:
    return DemoStep(
        scene=PointCloud(d["scene_points"], d["scene_colors"], d["scene_labels"]),
        grasp=PointCloud(d["grasp_points"], d["grasp_colors"], d["grasp_labels"]),
        target_poses=d["target_poses"],
        modes=list(d["modes"]),
    )


def _step_dict(s: DemoStep) -> Dict[str, Any]:
    return {
        "scene_points": s.scene.points,
        "scene_colors": s.scene.colors,
        "scene_labels": s.scene.labels,
        "grasp_points": s.grasp.points,
        "grasp_colors": s.grasp.colors,
        "grasp_labels": s.grasp.labels,
        "target_poses": s.target_poses,
        "modes": list(s.modes),
    }


def read_dataset(path: PathLike) -> Dataset:
    """Reads the MCAP dataset at ``path``.

    Raises:
        EdfIOError: the file is missing, unreadable or not a valid dataset (the message names
            the file, the record and what was expected).
    """
    d = _native.read_dataset(os.fspath(path))
    return Dataset(
        name=d["name"],
        extra=dict(d["extra"]),
        demos=[
            Demonstration(
                meta=DemoMeta(**e["meta"]),
                pick=_step_from(e["pick"]),
                place=_step_from(e["place"]),
            )
            for e in d["demos"]
        ],
    )


def write_dataset(path: PathLike, dataset: Dataset, compression: str = "zstd") -> None:
    """Writes ``dataset`` to ``path`` atomically (``compression``: ``"zstd"``, ``"lz4"`` or
    ``"none"``). Positions and colours are stored as float32.

    Raises:
        InputError: an invalid cloud, pose or field (the message names it, e.g.
            ``dataset.demos[0].pick.scene_points``).
        EdfIOError: the file cannot be written.
    """
    d = {
        "name": dataset.name,
        "extra": dict(dataset.extra),
        "demos": [
            {
                "meta": {
                    "task": e.meta.task,
                    "scenario": e.meta.scenario,
                    "split": e.meta.split,
                    "episode": e.meta.episode,
                    "instance": e.meta.instance,
                    "seed": e.meta.seed,
                    "extra": dict(e.meta.extra),
                },
                "pick": _step_dict(e.pick),
                "place": _step_dict(e.place),
            }
            for e in dataset.demos
        ],
    }
    _native.write_dataset(os.fspath(path), d, compression)
