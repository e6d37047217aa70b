"""Scale-out on Ray: the shards of an evaluation, the models of a training run and a seed
sweep as Ray tasks, merged into one result.

Every task runs the package's own functions (:func:`diffusion_edfs.evaluate`,
:func:`diffusion_edfs.train`) in a Ray worker process, so the workers need the package and no
``edf`` binary. The tasks write into the folders they are given, and the driver reads them
back (the merge of the shards' reports, the sweep's summary): on a cluster of several
machines, ``out``, the run and the dataset must be on a file system every node sees, as for
the Slurm script ``deploy/slurm/eval-array.sh``.

Ray is imported when a function of this module is first called (install it with
``pip install 'diffusion-edfs[ray]'``). The functions use the Ray instance already started by
``ray.init``, or start a local one as any first Ray call does. Each task asks Ray for
``num_cpus`` CPUs and runs its work on that many threads (``RAYON_NUM_THREADS`` in its
``runtime_env``), so tasks sharing a node do not oversubscribe its cores.

>>> from diffusion_edfs import scale                                     # doctest: +SKIP
>>> report = scale.evaluate("runs/mug-on-hanger-cpu-s0", "runs/ev", shards=8,
...                         scenario="all", episodes=50)                 # doctest: +SKIP
>>> report.rates()                                                      # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Union

from .errors import EdfError, InputError
from .evaluation import Report, evaluate as _evaluate, merge_reports
from .training import train as _train

__all__ = ["MODELS", "Sweep", "evaluate", "sweep", "train"]

PathLike = Union[str, "os.PathLike[str]"]

#: The six models of a run, in training order; ``train(models=...)`` takes a subset.
MODELS = ("pick-low", "pick-high", "pick-critic", "place-low", "place-high", "place-critic")

_EVAL_RESERVED = ("out", "shard", "resume", "force")
_TRAIN_RESERVED = ("out", "only", "jobs", "progress")


def _ray() -> Any:
    try:
        import ray
    except ImportError as e:
        raise ImportError(
            "diffusion_edfs.scale needs Ray: pip install 'diffusion-edfs[ray]' (or pip install ray)"
        ) from e
    return ray


def _check_cpus(num_cpus: int) -> int:
    if isinstance(num_cpus, bool) or not isinstance(num_cpus, int) or num_cpus < 1:
        raise InputError(f"num_cpus: expected a whole number of CPUs per task, at least 1, got {num_cpus!r}")
    return num_cpus


def _refuse(options: Dict[str, Any], reserved: Sequence[str], what: str) -> None:
    for k in reserved:
        if k in options:
            raise InputError(f"{k}: set by the driver for each {what}; leave it out")


def _remote(fn: Any, num_cpus: int) -> Any:
    """``fn`` as a Ray task of ``num_cpus`` CPUs whose work uses that many threads."""
    ray = _ray()
    env = {"RAYON_NUM_THREADS": str(num_cpus)}
    # What the `edf` binary sets for itself (crates/cli/src/main.rs): candle's pool threads
    # spin less after each op, which keeps them off the cores of the tasks beside them.
    env.setdefault("CANDLE_BARRIER_POOL_SPIN_LIMIT", os.environ.get("CANDLE_BARRIER_POOL_SPIN_LIMIT", "50"))
    return ray.remote(num_cpus=num_cpus, runtime_env={"env_vars": env})(fn)


def _get(refs: List[Any]) -> List[Any]:
    """``ray.get(refs)``, re-raising a task's own exception (an ``EdfError`` carrying the Rust
    message) instead of Ray's wrapper."""
    ray = _ray()
    try:
        return ray.get(refs)
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, EdfError):
            raise cause from None
        raise


def _shard_task(run: str, out: str, index: int, count: int, options: Dict[str, Any], *_after: Any) -> str:
    # `_after`: the results of tasks this one waits for (the training of the run).
    _evaluate(run, out, shard=(index, count), resume=True, **options)
    return out


def _train_task(dataset: str, out: str, model: str, options: Dict[str, Any]) -> str:
    return _train(dataset, out, only=[model], jobs=1, **options)


def _shard_dirs(out: str, count: int) -> List[str]:
    return [os.path.join(out, "shards", str(i)) for i in range(count)]


def _check_shards(shards: int) -> int:
    if isinstance(shards, bool) or not isinstance(shards, int) or shards < 1:
        raise InputError(f"shards: expected the number of shards, at least 1, got {shards!r}")
    return shards


def evaluate(
    run: PathLike,
    out: PathLike,
    shards: int,
    *,
    num_cpus: int = 1,
    copy: bool = True,
    **options: Any,
) -> Report:
    """Evaluates ``run`` as ``shards`` Ray tasks and merges them: task ``I`` runs
    ``evaluate(run, OUT/shards/I, shard=(I, shards), resume=True, **options)``, and the driver
    joins the shards with :func:`diffusion_edfs.merge_reports` into ``out`` (replacing a merged
    report there). Returns the merged report: the one an unsharded
    ``evaluate(run, out, **options)`` writes, apart from the timing fields (and ``threads`` /
    ``hardware`` when the shards ran on different machines).

    ``options`` are :func:`diffusion_edfs.evaluate`'s (``scenario``, ``episodes``,
    ``langevin_steps``, ...) except ``out``, ``shard``, ``resume`` and ``force``. Every shard
    resumes the report its folder holds, so a failed or interrupted evaluation continues where
    it stopped when called again with the same arguments. ``copy=False`` leaves the
    per-episode files in the shard folders.

    Raises:
        InputError: a bad ``shards``, ``num_cpus`` or option.
        EdfIOError, EvaluationError: as :func:`diffusion_edfs.evaluate` in a shard, or as
            :func:`diffusion_edfs.merge_reports` for the merge.
    """
    _check_shards(shards)
    _check_cpus(num_cpus)
    _refuse(options, _EVAL_RESERVED, "shard")
    run, out = os.fspath(run), os.fspath(out)
    dirs = _shard_dirs(out, shards)
    task = _remote(_shard_task, num_cpus)
    _get([task.remote(run, d, i, shards, options) for i, d in enumerate(dirs)])
    return merge_reports(out, dirs, force=True, copy=copy)


def train(
    dataset: PathLike,
    out: PathLike,
    *,
    models: Optional[Sequence[str]] = None,
    num_cpus: int = 1,
    **options: Any,
) -> str:
    """Trains the models of a run as Ray tasks, one per model: task ``m`` runs
    ``train(dataset, out, only=[m], jobs=1, **options)``, all into the one run folder ``out``
    (each model has its own folder and lock there; of the tasks that start the run at once,
    one writes ``run.json`` and copies the dataset, and the others check theirs against them).
    Returns the run directory.

    ``models`` defaults to all six (:data:`MODELS`). ``options`` are
    :func:`diffusion_edfs.train`'s (``task``, ``preset``, ``seed``, ``steps``, ...) except
    ``out``, ``only``, ``jobs`` and ``progress``. An interrupted training resumes from each
    model's checkpoint when called again.

    Raises:
        InputError: an unknown model, a bad ``num_cpus`` or option.
        EdfIOError, TrainingError: as :func:`diffusion_edfs.train` in a task.
    """
    _check_cpus(num_cpus)
    _refuse(options, _TRAIN_RESERVED, "model")
    names = list(MODELS if models is None else models)
    for m in names:
        if m not in MODELS:
            raise InputError(f"models: unknown model {m!r} (expected some of {', '.join(MODELS)})")
    if not names or len(set(names)) != len(names):
        raise InputError(f"models: expected distinct model names, at least one, got {names!r}")
    dataset, out = os.fspath(dataset), os.fspath(out)
    task = _remote(_train_task, num_cpus)
    _get([task.remote(dataset, out, m, options) for m in names])
    return out


@dataclass(frozen=True)
class Sweep:
    """The result of :func:`sweep`: each seed's run and merged evaluation report.

    Attributes:
        dir: the sweep folder (``seed-S`` per seed, ``sweep.json``).
        runs: per seed, its run directory.
        reports: per seed, its evaluation report.
    """

    dir: str
    runs: Dict[int, str]
    reports: Dict[int, Report]

    def summary(self) -> Dict[str, Dict[str, Dict[str, Any]]]:
        """Per scenario and rate (``pick``, ``place_given_pick``, ``total``): the rate of each
        seed (``per_seed``, ``None`` without a trial), and over the seeds with a rate their
        ``mean``, sample standard deviation ``std`` (``None`` for fewer than two), ``min``
        and ``max``."""
        out: Dict[str, Dict[str, Dict[str, Any]]] = {}
        for seed, rep in sorted(self.reports.items()):
            for scenario, rates in rep.rates().items():
                for k, v in rates.items():
                    out.setdefault(scenario, {}).setdefault(k, {"per_seed": {}})["per_seed"][seed] = v
        for rates in out.values():
            for r in rates.values():
                vals = [v for v in r["per_seed"].values() if v is not None]
                n = len(vals)
                mean = sum(vals) / n if n else None
                r["mean"] = mean
                r["std"] = (
                    math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n >= 2 else None
                )
                r["min"] = min(vals) if n else None
                r["max"] = max(vals) if n else None
        return out


def _write_json(path: str, value: Any) -> None:
    """Writes ``value`` as JSON to ``path`` atomically (a synced temporary file renamed)."""
    folder = os.path.dirname(path) or "."
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(value, f, indent=2, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise


def sweep(
    dataset: PathLike,
    out: PathLike,
    seeds: Sequence[int],
    *,
    shards: int = 1,
    num_cpus: int = 1,
    train_options: Optional[Dict[str, Any]] = None,
    eval_options: Optional[Dict[str, Any]] = None,
) -> Sweep:
    """Trains and evaluates one run per seed, all as Ray tasks: for each seed ``S``, the six
    models of ``OUT/seed-S`` (:func:`train`'s tasks, ``seed=S``), then, once they are trained,
    ``shards`` evaluation shards of that run (``OUT/seed-S/eval/shards/I``, sampler seed
    ``S``), merged into ``OUT/seed-S/eval``. The seeds' tasks run side by side as Ray
    schedules them. Writes ``OUT/sweep.json`` (the seeds, their runs and :meth:`Sweep.summary`)
    and returns the :class:`Sweep`.

    ``train_options`` are :func:`train`'s options (``steps``, ``preset``, ...; not ``seed``),
    ``eval_options`` :func:`evaluate`'s (``scenario``, ``episodes``, ...; not ``seed``). Called
    again with the same arguments, trained models and finished shards are kept.

    Raises:
        InputError: no seed, a seed given twice, a bad option.
        EdfIOError, TrainingError, EvaluationError: as the tasks' functions.
    """
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds) or any(s < 0 for s in seeds):
        raise InputError(f"seeds: expected distinct non-negative seeds, at least one, got {seeds!r}")
    _check_shards(shards)
    _check_cpus(num_cpus)
    topts = dict(train_options or {})
    eopts = dict(eval_options or {})
    _refuse(topts, _TRAIN_RESERVED + ("seed",), "seed's training")
    _refuse(eopts, _EVAL_RESERVED + ("seed",), "seed's evaluation")
    dataset, out = os.fspath(dataset), os.fspath(out)
    os.makedirs(out, exist_ok=True)
    train_task = _remote(_train_task, num_cpus)
    shard_task = _remote(_shard_task, num_cpus)
    runs: Dict[int, str] = {}
    evals: List[Any] = []
    for s in seeds:
        run = os.path.join(out, f"seed-{s}")
        runs[s] = run
        trained = [train_task.remote(dataset, run, m, dict(topts, seed=s)) for m in MODELS]
        dirs = _shard_dirs(os.path.join(run, "eval"), shards)
        # Each shard waits for the six trainings of its run (their results are its arguments).
        evals += [
            shard_task.remote(run, d, i, shards, dict(eopts, seed=s), *trained)
            for i, d in enumerate(dirs)
        ]
    _get(evals)
    reports = {
        s: merge_reports(os.path.join(run, "eval"), _shard_dirs(os.path.join(run, "eval"), shards), force=True)
        for s, run in runs.items()
    }
    result = Sweep(dir=out, runs=runs, reports=reports)
    _write_json(
        os.path.join(out, "sweep.json"),
        {
            "seeds": seeds,
            "runs": {str(s): r for s, r in runs.items()},
            "reports": {str(s): rep.dir for s, rep in reports.items()},
            "summary": {
                sc: {k: dict(v, per_seed={str(s): x for s, x in v["per_seed"].items()}) for k, v in rates.items()}
                for sc, rates in result.summary().items()
            },
        },
    )
    return result
