"""Training a run from a demonstration dataset (the pipeline of ``edf train``)."""

from __future__ import annotations

import os
from typing import Callable, Optional, Sequence, Tuple, Union

from . import _native

__all__ = ["train"]

PathLike = Union[str, "os.PathLike[str]"]
Progress = Callable[[str, int, int, float], None]


def train(
    dataset: PathLike,
    out: PathLike,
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
    only: Optional[Sequence[str]] = None,
    jobs: Optional[int] = None,
    progress: Optional[Progress] = None,
    verbose: bool = False,
) -> str:
    """Trains the six models of a run in ``out`` on the demonstrations of the MCAP file
    ``dataset`` (what ``edf train`` does once its dataset exists) and returns the run
    directory, loadable with :func:`diffusion_edfs.load`.

    The dataset is copied into the run (``out/dataset/demos.mcap``); an interrupted run resumes
    from its checkpoints when called again with the same dataset and settings. The keyword
    arguments are ``edf train``'s options: ``task`` (default: the dataset's), ``preset``
    (``cpu`` or ``reference``), ``seed``, the optimizer steps of the pick score models, the
    place score models and the critics (defaults: the preset's, critics half the pick steps),
    ``place_width`` (the place score models' width multiplier over the preset's),
    ``place_scale_augment`` (``(lo, hi)``: the place score models' scale augmentation),
    ``ema`` (the decay of a moving average of every model's parameters, which the trained
    models then run on; default none), the
    Adam learning rate, the diffusion origins per time interval (``origins``; the place score
    models' ``place_origins``, default ``origins`` when given, else the preset's), the
    checkpoint interval,
    ``only`` (model names such as ``"pick-low"``), ``jobs`` (models trained at once, default
    one per core).

    ``progress(model, step, total, loss)`` is called after every optimizer step of every model
    (``model`` such as ``"pick-low"``, ``step`` counted from 1 to ``total``). The work runs
    without the GIL; the callback takes it back, so other Python threads run meanwhile. An
    exception raised by the callback (or Ctrl-C) stops the training and is re-raised; the
    models keep their last checkpoints. ``verbose`` prints one line per checkpoint.

    Raises:
        InputError: a bad argument (the message names it).
        EdfIOError: the dataset or the run cannot be read or written.
        TrainingError: a run made with other settings or another dataset, a failing step.
    """
    return str(
        _native.train(
            os.fspath(dataset),
            os.fspath(out),
            task=task,
            preset=preset,
            seed=seed,
            steps=steps,
            place_steps=place_steps,
            place_width=place_width,
            place_scale_augment=place_scale_augment,
            ema=ema,
            critic_steps=critic_steps,
            lr=lr,
            origins=origins,
            place_origins=place_origins,
            checkpoint_every=checkpoint_every,
            only=list(only) if only is not None else None,
            jobs=jobs,
            progress=progress,
            verbose=verbose,
        )
    )
