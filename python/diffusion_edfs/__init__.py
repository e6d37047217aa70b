"""Diffusion-EDFs from Python: sample pick-and-place poses from point clouds with a trained
run of ``diffusion-edfs-rs``, train runs, and read and write its MCAP demonstration datasets.

Conventions (as in the Rust workspace): positions in metres, the scene cloud in the world
frame, the grasp cloud in the TCP frame; poses are ``(qw, qx, qy, qz, x, y, z)`` rows with
``qw >= 0``.

>>> import diffusion_edfs as edf
>>> policy = edf.load("fixtures/checkpoints/mug-on-hanger-cpu")      # doctest: +SKIP
>>> points, colors = edf.observe_scene("mug-on-hanger", "default", 0)  # doctest: +SKIP
>>> pick = policy.sample("pick", points, colors, seed=0)              # doctest: +SKIP
>>> pick.poses.shape, pick.pose                                       # doctest: +SKIP

Also: :func:`evaluate` and :func:`merge_reports` (``edf eval`` and ``edf merge-reports`` in
this process), :mod:`diffusion_edfs.scale` (evaluation shards, a run's models and seed sweeps
as Ray tasks) and :mod:`diffusion_edfs.client` (a client of ``edf serve``).
"""

from __future__ import annotations

from ._native import __version__
from .dataset import (
    Dataset,
    DemoMeta,
    DemoStep,
    Demonstration,
    PointCloud,
    read_dataset,
    write_dataset,
)
from .errors import (
    EdfError,
    EdfIOError,
    EvaluationError,
    InputError,
    SamplingError,
    TrainingError,
)
from .evaluation import Report, evaluate, merge_reports, read_report
from .policy import Policy, Sample, load, observe_scene
from .training import train

__all__ = [
    "__version__",
    "Dataset",
    "DemoMeta",
    "DemoStep",
    "Demonstration",
    "EdfError",
    "EdfIOError",
    "EvaluationError",
    "InputError",
    "PointCloud",
    "Policy",
    "Report",
    "Sample",
    "SamplingError",
    "TrainingError",
    "evaluate",
    "load",
    "merge_reports",
    "observe_scene",
    "read_dataset",
    "read_report",
    "train",
    "write_dataset",
]
