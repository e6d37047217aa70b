"""Loading a trained run and sampling pick or place poses from point clouds."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

from . import _native

__all__ = ["Policy", "Sample", "load", "observe_scene"]

PathLike = Union[str, "os.PathLike[str]"]
ArrayLike = npt.ArrayLike


@dataclass(frozen=True)
class Sample:
    """The samples of one stage and the pose to execute.

    Attributes:
        poses: ``(K, 7)`` float64, every final sample of the Langevin cascade
            ``(qw, qx, qy, qz, x, y, z)``, world frame (the TCP pose), in sampling order.
        kept: ``(M,)`` int64, the indices into ``poses`` the critic ranking kept, by ascending
            critic energy (the lowest and highest energies are dropped).
        energies: ``(M,)`` float64, the critic energy of each kept sample (as ``kept``).
        chosen: index into ``poses`` of the executed sample (the lowest energy for the pick;
            for the place the first kept one free of observed collisions, else the one with
            the fewest).
        pose: ``(7,)`` float64, the pose to execute: ``poses[chosen]``, for the place after the
            push-out out of the observed scene.
        pushed_m: how far the push-out moved the place pose (metres), ``None`` without one.
        collisions: ``(K,)`` int64, per sample the grasp points within the collision radius of
            the scene cloud (place stage with the check on), else ``None``.
        timings: seconds spent encoding (``encode_s``), sampling (``sample_s``), ranking
            (``rank_s``) and in all (``total_s``).
    """

    poses: np.ndarray
    kept: np.ndarray
    energies: np.ndarray
    chosen: int
    pose: np.ndarray
    pushed_m: Optional[float]
    collisions: Optional[np.ndarray]
    timings: Dict[str, float]


class Policy:
    """The trained policy of a run: its six models in the engine of ``edf infer`` and
    ``edf serve``, with the sampling settings of ``edf eval``.

    Create one with :func:`load`.
    """

    def __init__(self, native: _native.Policy) -> None:
        self._native = native

    def sample(
        self,
        stage: str,
        scene: ArrayLike,
        scene_colors: Optional[ArrayLike] = None,
        grasp: Optional[ArrayLike] = None,
        grasp_colors: Optional[ArrayLike] = None,
        *,
        seed: int = 0,
    ) -> Sample:
        """Samples the poses of ``stage`` (``"pick"`` or ``"place"``).

        Args:
            stage: ``"pick"`` or ``"place"``.
            scene: ``(N, 3)`` float array, the scene cloud (world frame, metres).
            scene_colors: ``(N, 3)`` float array of RGB in ``[0, 1]``; mid grey when omitted.
            grasp: ``(M, 3)`` float array, the grasp cloud (TCP frame, metres). For the pick
                it defaults to the open gripper's cloud that ``edf eval`` observes
                (:meth:`pick_grasp_cloud`); the place needs it (the gripper with the held
                object).
            grasp_colors: ``(M, 3)`` float array of RGB in ``[0, 1]``; mid grey when omitted.
            seed: seed of the Langevin cascade. Sampling is ``edf infer``'s and
                ``edf serve``'s (the same engine): the same clouds, seed and settings give the
                same poses here, from ``edf infer --seed SEED`` and from the server (the
                encodings draw from streams seeded by each cloud's content).

        The clouds are checked and cropped as ``edf infer`` checks its files: points outside
        the region the models were trained on (the task's workspace for the scene, a 0.2 m
        cube around the TCP for the grasp) are dropped.

        Raises:
            InputError: a cloud that is not ``(N, 3)``, not floating-point, empty or not
                finite, colours outside ``[0, 1]``, a cloud about 100x or 1000x the workspace
                (centimetres or millimetres), no point left after the crop, an unknown stage,
                a place without a grasp cloud.
            SamplingError: the sampling itself failed (e.g. no point left after the crop).
        """
        d = self._native.sample(stage, scene, scene_colors, grasp, grasp_colors, seed)
        return Sample(
            poses=d["poses"],
            kept=d["kept"],
            energies=d["energies"],
            chosen=int(d["chosen"]),
            pose=d["pose"],
            pushed_m=d["pushed_m"],
            collisions=d["collisions"],
            timings=dict(d["timings"]),
        )

    def pick_grasp_cloud(self) -> Tuple[np.ndarray, np.ndarray]:
        """The default grasp cloud of the pick: the open gripper as the grasp cameras see it
        at the run's camera resolution, ``(points, colors)``, ``(N, 3)`` float32 each (TCP
        frame, metres)."""
        return self._native.pick_grasp_cloud()

    @property
    def run(self) -> str:
        """The run directory."""
        return str(self._native.run)

    @property
    def task(self) -> str:
        """The run's benchmark task (``mug-on-hanger``, ...)."""
        return self._native.task

    @property
    def preset(self) -> str:
        """The run's model preset (``cpu`` or ``reference``)."""
        return self._native.preset

    @property
    def info(self) -> Dict[str, Any]:
        """The run's description (``run.json``)."""
        return self._native.info

    @property
    def settings(self) -> Dict[str, Any]:
        """The ``edf eval`` options the policy samples with."""
        return self._native.settings

    def __repr__(self) -> str:
        return repr(self._native)


def load(
    run: PathLike,
    *,
    schedule: str = "simulation",
    langevin_steps: Optional[int] = None,
    refine_steps: int = 0,
    initial_height: float = 0.3,
    pick_samples: int = 20,
    place_samples: int = 10,
    drop_lowest: Optional[int] = None,
    drop_highest: Optional[int] = None,
    collision_radius_mm: float = 1.5,
    push_out_mm: float = 15.0,
) -> Policy:
    """Loads a run or an exported checkpoint directory, as ``edf eval --run`` does.

    The keyword arguments are the sampling options of ``edf eval`` (same names without the
    dashes, same defaults): the schedule (``simulation``, ``real-server``, ``real-mug``,
    ``real-bowl``, ``real-bottle``), Langevin steps per schedule piece instead of the preset's,
    noise-free refinement steps, the height of the initial pose above the table (metres),
    samples per stage, how many lowest / highest critic energies the ranking drops (default 2
    and 3, 2 for bottles), the radius (mm) of the place collision check (0: off) and the
    largest place push-out (mm, 0: off).

    Raises:
        InputError: a setting out of range (the message names the ``edf eval`` option).
        EdfIOError: a missing, corrupt or incompatible run or checkpoint.
    """
    return Policy(
        _native.load(
            os.fspath(run),
            schedule=schedule,
            langevin_steps=langevin_steps,
            refine_steps=refine_steps,
            initial_height=initial_height,
            pick_samples=pick_samples,
            place_samples=place_samples,
            drop_lowest=drop_lowest,
            drop_highest=drop_highest,
            collision_radius_mm=collision_radius_mm,
            push_out_mm=push_out_mm,
        )
    )


def observe_scene(
    task: str = "mug-on-hanger",
    scenario: str = "default",
    episode: int = 0,
    camera: Tuple[int, int] = (320, 240),
) -> Tuple[np.ndarray, np.ndarray]:
    """The scene cloud ``edf eval`` observes at the pick of evaluation episode ``episode`` of
    ``scenario`` (the simulated benchmark's nine ceiling cameras, cropped to the workspace):
    ``(points, colors)``, ``(N, 3)`` float32 each, world frame, metres. ``camera`` is the
    cameras' resolution (a run records its own in ``info["camera"]``).

    Raises:
        InputError: an unknown task or scenario, a camera resolution out of range.
    """
    return _native.observe_scene(task, scenario, episode, tuple(camera))
