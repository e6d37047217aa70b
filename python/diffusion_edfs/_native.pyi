"""Type stubs of the native module ``diffusion_edfs._native`` (the ``edf-py`` crate).

Use the package's public API (``diffusion_edfs``), which wraps these functions in typed
dataclasses; the native functions return plain dicts of numpy arrays.
"""

import os
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

_Path = Union[str, "os.PathLike[str]"]

class Policy:
    """A loaded run: its six models and the ``edf eval`` sampling settings."""

    def sample(
        self,
        stage: str,
        scene: npt.ArrayLike,
        scene_colors: Optional[npt.ArrayLike] = None,
        grasp: Optional[npt.ArrayLike] = None,
        grasp_colors: Optional[npt.ArrayLike] = None,
        seed: int = 0,
    ) -> Dict[str, Any]:
        """Samples one stage: a dict with ``poses`` (K, 7), ``kept`` (M,), ``energies`` (M,),
        ``chosen`` (int), ``pose`` (7,), ``pushed_m``, ``collisions`` and ``timings``."""
    def pick_grasp_cloud(self) -> Tuple[np.ndarray, np.ndarray]:
        """The pick stage's default grasp cloud ``(points, colors)``."""
    @property
    def run(self) -> str: ...
    @property
    def task(self) -> str: ...
    @property
    def preset(self) -> str: ...
    @property
    def info(self) -> Dict[str, Any]: ...
    @property
    def settings(self) -> Dict[str, Any]: ...

def load(
    run: _Path,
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
    """Loads a run or an exported checkpoint directory."""

def observe_scene(
    task: str = "mug-on-hanger",
    scenario: str = "default",
    episode: int = 0,
    camera: Tuple[int, int] = (320, 240),
) -> Tuple[np.ndarray, np.ndarray]:
    """The pick scene cloud ``edf eval`` observes in an evaluation episode."""

def read_dataset(path: _Path) -> Dict[str, Any]:
    """Reads an MCAP dataset into a dict of numpy arrays."""

def write_dataset(path: _Path, dataset: Dict[str, Any], compression: str = "zstd") -> None:
    """Writes a dataset dict (the layout of ``read_dataset``) atomically."""

def train(
    dataset: _Path,
    out: _Path,
    *,
    task: Optional[str] = None,
    preset: str = "cpu",
    seed: int = 0,
    steps: Optional[int] = None,
    place_steps: Optional[int] = None,
    place_width: Optional[int] = None,
    place_scale_augment: Optional[Tuple[float, float]] = None,
    ema: Optional[float] = None,
    critic_steps: Optional[int] = None,
    lr: Optional[float] = None,
    origins: Optional[int] = None,
    place_origins: Optional[int] = None,
    checkpoint_every: int = 25,
    only: Optional[List[str]] = None,
    jobs: Optional[int] = None,
    progress: Optional[Callable[[str, int, int, float], None]] = None,
    verbose: bool = False,
) -> str:
    """Trains a run on an MCAP dataset; returns the run directory."""

def evaluate(
    run: _Path,
    out: Optional[_Path] = None,
    *,
    task: Optional[str] = None,
    scenario: str = "default",
    episodes: int = 10,
    first_episode: int = 0,
    shard: Optional[str] = None,
    seed: int = 0,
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
    record_every: int = 10,
    scripted_pick: bool = False,
    policy: str = "trained",
    arm: Optional[str] = None,
    arm_base: Sequence[float] = ...,
    arm_trust_mm: Optional[float] = None,
    arm_through: str = "pick",
    resume: bool = False,
    force: bool = False,
    mcap: bool = True,
    png: bool = True,
    quiet: bool = True,
) -> Tuple[str, str]:
    """Runs ``edf eval``; returns ``(report_json_text, report_dir)``."""

def merge_reports(
    out: _Path, shards: List[_Path], *, force: bool = False, copy: bool = True
) -> str:
    """Runs ``edf merge-reports``; returns the merged ``report.json`` text."""
