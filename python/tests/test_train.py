"""Training a tiny run through the API, with a progress callback."""

from __future__ import annotations

import json
import signal

import numpy as np
import pytest

import diffusion_edfs as edf
from conftest import make_dataset

MODELS = ["pick-low", "pick-high", "pick-critic", "place-low", "place-high", "place-critic"]
TINY = dict(steps=2, place_steps=1, critic_steps=1, origins=2, jobs=1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, scene: tuple, shipped: edf.Policy):
    path = tmp_path_factory.mktemp("data") / "demos.mcap"
    edf.write_dataset(path, make_dataset(scene, shipped.pick_grasp_cloud(), demos=1))
    return path


def test_train_reports_every_step_and_the_run_loads(tmp_path, dataset, scene: tuple) -> None:
    calls = []
    out = edf.train(
        dataset,
        tmp_path / "run",
        progress=lambda model, step, total, loss: calls.append((model, step, total, loss)),
        **TINY,
    )
    assert out == str(tmp_path / "run")
    want = [(m, s, t) for m, t in zip(MODELS, [2, 2, 1, 1, 1, 1]) for s in range(1, t + 1)]
    assert [c[:3] for c in calls] == want
    assert all(np.isfinite(c[3]) and c[3] > 0 for c in calls)
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["task"] == "mug-on-hanger" and info["demos"] == 1 and info["score_steps"] == 2
    assert (tmp_path / "run" / "dataset" / "demos.mcap").read_bytes() == dataset.read_bytes()
    # The trained run loads and samples.
    p = edf.load(out, langevin_steps=1, pick_samples=3, drop_lowest=1, drop_highest=1)
    s = p.sample("pick", scene[0], scene[1], seed=0)
    assert s.poses.shape == (3, 7)
    # Training again resumes: every model is already trained, so no step runs.
    again = []
    edf.train(dataset, out, progress=lambda *a: again.append(a), **TINY)
    assert again == []


def test_callback_exception_stops_training(tmp_path, dataset) -> None:
    class Stop(Exception):
        pass

    seen = []

    def progress(model, step, total, loss):
        seen.append(model)
        raise Stop(f"stop at {model} {step}")

    with pytest.raises(Stop, match="stop at pick-low 1"):
        edf.train(dataset, tmp_path / "run", progress=progress, **TINY)
    assert seen == ["pick-low"]


def test_ctrl_c_stops_training_and_raises(tmp_path, dataset) -> None:
    # SIGINT after the first step, as Ctrl-C would send it. Two jobs, so that every step and
    # this callback run on threads other than the main one, and only the main thread can take
    # a signal: the training must stop soon after, not at its 400th step.
    seen = []

    def progress(model, step, total, loss):
        if not seen:
            signal.raise_signal(signal.SIGINT)
        seen.append((model, step))

    # Python's own Ctrl-C handler: a process started in the background from a non-interactive
    # shell ignores SIGINT, and Python then leaves it ignored.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            edf.train(
                dataset,
                tmp_path / "run",
                progress=progress,
                steps=400,
                origins=2,
                only=["pick-low", "pick-high"],
                jobs=2,
            )
    finally:
        signal.signal(signal.SIGINT, previous)
    steps = [s for _, s in seen]
    assert steps and max(steps) < 50, f"training went on after the interrupt: {max(steps)} steps"


def test_train_checks_its_arguments(tmp_path, dataset) -> None:
    with pytest.raises(edf.InputError, match="steps: expected at least 1"):
        edf.train(dataset, tmp_path / "r", steps=0)
    with pytest.raises(edf.InputError, match="lr"):
        edf.train(dataset, tmp_path / "r", lr=2.0)
    with pytest.raises(edf.InputError, match="ema: expected a decay in"):
        edf.train(dataset, tmp_path / "r", ema=1.0)
    with pytest.raises(edf.InputError, match="preset"):
        edf.train(dataset, tmp_path / "r", preset="huge")
    with pytest.raises(edf.InputError, match="progress"):
        edf.train(dataset, tmp_path / "r", progress=3)
    with pytest.raises(edf.InputError, match="task"):
        edf.train(dataset, tmp_path / "r", task="kitchen")
    with pytest.raises(edf.TrainingError, match="bowls-on-dishes"):
        edf.train(dataset, tmp_path / "r", task="bowls-on-dishes", **TINY)
    with pytest.raises(edf.EdfIOError, match="missing.mcap"):
        edf.train(tmp_path / "missing.mcap", tmp_path / "r", task="mug-on-hanger")
    with pytest.raises(edf.TrainingError, match="only: unknown model"):
        edf.train(dataset, tmp_path / "r2", only=["pick-medium"], **TINY)
