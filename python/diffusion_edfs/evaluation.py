"""Evaluating a run in the physics benchmark (the pipeline of ``edf eval``) and merging the
reports of a sharded evaluation (``edf merge-reports``), in this process."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

from . import _native

__all__ = ["Report", "TIMING_KEYS", "evaluate", "merge_reports", "read_report"]

PathLike = Union[str, "os.PathLike[str]"]

#: The keys of ``report.json`` that hold wall-clock times (seconds), at any depth.
TIMING_KEYS = frozenset(
    {
        "sampling_s",
        "simulation_s",
        "total_s",
        "encode_s",
        "sample_s",
        "rank_s",
        "sampling_s_mean",
        "simulation_s_mean",
        "total_s_mean",
    }
)

#: The settings that describe the machine, not the evaluation (``threads``, ``hardware``).
MACHINE_KEYS = frozenset({"threads", "hardware"})


def _untimed(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _untimed(x) for k, x in v.items() if k not in TIMING_KEYS}
    if isinstance(v, list):
        return [_untimed(x) for x in v]
    return v


@dataclass(frozen=True)
class Report:
    """An evaluation report (``report.json``, documented in the README) and its folder.

    Attributes:
        dir: the folder holding ``report.{json,md,csv}`` and the per-episode files.
        data: the whole ``report.json`` as parsed JSON.
    """

    dir: str
    data: Dict[str, Any]

    @property
    def settings(self) -> Dict[str, Any]:
        """How the poses were sampled and ranked, the episode range, the shard, the machine."""
        return self.data["settings"]

    @property
    def scenarios(self) -> List[Dict[str, Any]]:
        """One summary per scenario: ``pick``, ``place_given_pick``, ``total`` (each
        ``{successes, trials, rate, ci95}``), the z-drop rates, the failures counted."""
        return self.data["scenarios"]

    @property
    def episodes(self) -> List[List[Dict[str, Any]]]:
        """Per scenario, every episode record (``result``, ``seed``, ``steps``) by index."""
        return self.data["episodes"]

    @property
    def complete(self) -> bool:
        """Whether every episode of the range (of the shard, for a shard) is in the report."""
        return bool(self.data["complete"])

    def rates(self) -> Dict[str, Dict[str, Optional[float]]]:
        """Per scenario name, the success rates ``pick``, ``place_given_pick`` and ``total``
        (``None`` without a trial)."""
        return {
            s["scenario"]: {k: s[k]["rate"] for k in ("pick", "place_given_pick", "total")}
            for s in self.scenarios
        }

    def results(self) -> Dict[str, Any]:
        """The report without its wall-clock times and the machine (``threads``,
        ``hardware``): what a sharded evaluation, merged, shares bit for bit with the
        unsharded one (every episode's outcome, poses and energies, and the rates)."""
        d = _untimed(self.data)
        d["settings"] = {k: v for k, v in d["settings"].items() if k not in MACHINE_KEYS}
        return d


def read_report(folder: PathLike) -> Report:
    """The report in ``folder`` (its ``report.json``).

    Raises:
        EdfIOError: no readable ``report.json`` there.
    """
    from .errors import EdfIOError

    path = os.path.join(os.fspath(folder), "report.json")
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError) as e:
        raise EdfIOError(f"{path}: cannot read the report ({e})") from e
    return Report(dir=os.fspath(folder), data=data)


def _shard_text(shard: Union[None, str, Tuple[int, int]]) -> Optional[str]:
    if shard is None or isinstance(shard, str):
        return shard
    i, n = shard
    return f"{int(i)}/{int(n)}"


def evaluate(
    run: PathLike,
    out: Optional[PathLike] = None,
    *,
    task: Optional[str] = None,
    scenario: str = "default",
    episodes: int = 10,
    first_episode: int = 0,
    shard: Union[None, str, Tuple[int, int]] = None,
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
    arm_base: Tuple[float, float, float] = (-0.6, 0.0, 0.0),
    arm_trust_mm: Optional[float] = None,
    arm_through: str = "pick",
    resume: bool = False,
    force: bool = False,
    mcap: bool = True,
    png: bool = True,
    quiet: bool = True,
) -> Report:
    """Evaluates the run ``run`` in the physics benchmark, as ``edf eval --run RUN`` does, and
    returns the report written into ``out`` (default ``RUN/eval``).

    The keyword arguments are ``edf eval``'s options (same names without the dashes, same
    defaults); ``shard`` is ``"I/N"`` or ``(I, N)`` (``--shard``: the episodes at positions
    ``I, I + N, ...`` of the range); ``arm`` is ``"decoupled"`` or ``"joint"`` (``--arm``),
    ``arm_base`` its ``(x, y, yaw_deg)`` and ``arm_trust_mm`` the joint planner's trust region
    (``--arm-trust-mm``), ``arm_through`` ``"pick"`` or ``"pregrasp"`` how far the simulated arm
    carries the hand (``--arm-through``); ``mcap=False`` / ``png=False`` write no per-episode MCAP
    logs / PNG renders; ``quiet`` prints one line per episode on stderr (``False``: a progress
    bar on a terminal). The work runs in this process without the GIL and without an ``edf``
    binary.

    Raises:
        InputError: a bad option (the message names it: unknown scenario or schedule, a bad
            shard, an out-of-range setting).
        EdfIOError: a missing, corrupt or incompatible run or checkpoint; a file that cannot
            be written.
        EvaluationError: a report already in ``out`` (pass ``resume`` or ``force``), a run of
            another task, a report to resume made with other settings, a model or evaluator
            failure.
    """
    text, folder = _native.evaluate(
        os.fspath(run),
        None if out is None else os.fspath(out),
        task=task,
        scenario=scenario,
        episodes=episodes,
        first_episode=first_episode,
        shard=_shard_text(shard),
        seed=seed,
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
        record_every=record_every,
        scripted_pick=scripted_pick,
        policy=policy,
        arm=arm,
        arm_base=list(arm_base),
        arm_trust_mm=arm_trust_mm,
        arm_through=arm_through,
        resume=resume,
        force=force,
        mcap=mcap,
        png=png,
        quiet=quiet,
    )
    return Report(dir=str(folder), data=json.loads(text))


def merge_reports(
    out: PathLike, shards: Sequence[PathLike], *, force: bool = False, copy: bool = True
) -> Report:
    """Joins the reports of a sharded evaluation (the ``out`` folder of each
    ``evaluate(shard=(I, N))``, in any order) into the report of the whole range in ``out``,
    as ``edf merge-reports`` does: the unsharded evaluation's report, apart from the timing
    fields and, for shards run on different machines, ``threads`` and ``hardware``. The
    per-episode files are copied into ``out`` unless ``copy=False``; ``force`` replaces a
    report already in ``out``.

    Raises:
        InputError: no shard folder given.
        EdfIOError: a shard folder without a readable ``report.json``; a file that cannot be
            written.
        EvaluationError: shards that do not belong together (other settings or scenarios,
            a shard given twice or missing, an unfinished one; the message names the file and
            the field), a report already in ``out`` without ``force``, ``out`` one of the
            shards.
    """
    text = _native.merge_reports(
        os.fspath(out), [os.fspath(s) for s in shards], force=force, copy=copy
    )
    return Report(dir=os.fspath(out), data=json.loads(text))
