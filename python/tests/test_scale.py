"""The Ray driver (`diffusion_edfs.scale`) on a local two-CPU Ray instance started here: an
evaluation in two shards merges into the unsharded report, a run's six models train as six
tasks into one folder, and a two-seed sweep trains, evaluates and summarises each seed."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

import diffusion_edfs as edf
from conftest import FAST, SHIPPED, make_dataset

if os.environ.get("EDF_REQUIRE_RAY") == "1":
    # `cargo xtask python` installed Ray: its tests must run.
    import ray
else:
    ray = pytest.importorskip("ray")

from diffusion_edfs import scale  # noqa: E402

# Three episodes of the default scenario with the shipped checkpoint, sampled cheaply.
EVAL = dict(episodes=3, first_episode=0, mcap=False, png=False, **FAST)
TINY = dict(steps=2, place_steps=1, critic_steps=1, origins=2)


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        object_store_memory=80 * 1024 * 1024,
        # Ray lowers its workers' priority by 15 by default; on a machine shared with other
        # work that starves them (the tests would take minutes), so they keep the driver's.
        _system_config={"worker_niceness": 0},
    )
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, scene: tuple, shipped: edf.Policy) -> Path:
    path = tmp_path_factory.mktemp("scale-data") / "demos.mcap"
    ds = make_dataset(scene, shipped.pick_grasp_cloud(), demos=1)
    # The cameras of the runs trained on it (their evaluations render at this resolution).
    ds.extra = {"camera": "96x72"}
    edf.write_dataset(path, ds)
    return path


def outcomes(r: edf.Report) -> list:
    return [
        (e["result"]["index"], e["result"]["pick_success"], e["result"]["success"], e["result"]["failure"])
        for e in r.episodes[0]
    ]


def test_sharded_evaluation_on_ray_merges_into_the_unsharded_report(tmp_path) -> None:
    whole = edf.evaluate(SHIPPED, tmp_path / "whole", **EVAL)
    merged = scale.evaluate(SHIPPED, tmp_path / "ray", shards=2, **EVAL)
    assert merged.dir == str(tmp_path / "ray") and merged.complete
    assert "shard" not in merged.settings and "shard" not in whole.settings
    # Every episode's outcome, poses and energies, and the rates: bit-identical.
    assert merged.results() == whole.results()
    assert outcomes(merged) == outcomes(whole)
    assert [o[0] for o in outcomes(merged)] == [0, 1, 2]
    assert merged.rates() == whole.rates()
    assert merged.scenarios[0]["total"] == whole.scenarios[0]["total"]
    # The trained policy sampled every pick (5 samples, 3 kept).
    for e in merged.episodes[0]:
        assert e["steps"] and len(e["steps"][0]["pick"]["kept"]) == 3, e["steps"][0].keys()
    # The shards: round-robin over the range, each its own report.
    s0, s1 = (edf.read_report(tmp_path / "ray" / "shards" / str(i)) for i in range(2))
    assert (s0.settings["shard"], s1.settings["shard"]) == ("0/2", "1/2")
    assert ([o[0] for o in outcomes(s0)], [o[0] for o in outcomes(s1)]) == ([0, 2], [1])
    # Called again, every shard resumes its complete report: nothing runs again (the
    # episodes keep their timings) and the merge is the same.
    again = scale.evaluate(SHIPPED, tmp_path / "ray", shards=2, **EVAL)
    assert again.data == merged.data
    assert edf.read_report(tmp_path / "ray" / "shards" / "0").data == s0.data


def test_scale_errors_are_the_packages(tmp_path) -> None:
    with pytest.raises(edf.InputError, match="shard: set by the driver"):
        scale.evaluate(SHIPPED, tmp_path / "x", shards=2, shard="0/2")
    with pytest.raises(edf.InputError, match="shards"):
        scale.evaluate(SHIPPED, tmp_path / "x", shards=0)
    with pytest.raises(edf.InputError, match="num_cpus"):
        scale.evaluate(SHIPPED, tmp_path / "x", shards=2, num_cpus=0)
    with pytest.raises(edf.InputError, match="unknown model 'pick-medium'"):
        scale.train(tmp_path / "d.mcap", tmp_path / "r", models=["pick-medium"])
    with pytest.raises(edf.InputError, match="seeds"):
        scale.sweep(tmp_path / "d.mcap", tmp_path / "s", seeds=[1, 1])
    # A task's own exception comes back as it is, not wrapped by Ray.
    with pytest.raises(edf.EdfIOError) as e:
        scale.evaluate(tmp_path / "nowhere", tmp_path / "x", shards=2, **EVAL)
    assert type(e.value) is edf.EdfIOError and "nowhere" in str(e.value)
    with pytest.raises(edf.InputError, match="--schedule"):
        scale.evaluate(SHIPPED, tmp_path / "y", shards=2, schedule="fast", episodes=1)


def losses(run: Path, model: str) -> list:
    lines = (run / "models" / model / "metrics.jsonl").read_text().splitlines()
    return [json.loads(line)["loss"] for line in lines]


def test_models_train_as_ray_tasks_into_one_run(tmp_path, dataset: Path) -> None:
    out = scale.train(dataset, tmp_path / "ray-run", **TINY)
    assert out == str(tmp_path / "ray-run")
    # Two of the models trained in this process: the same losses, step by step.
    both = ["pick-low", "place-critic"]
    seq = edf.train(dataset, tmp_path / "seq-run", jobs=1, only=both, **TINY)
    run, seq = Path(out), Path(seq)
    # The six tasks started the run at once: one run.json and one dataset copy, the ones a
    # single process writes.
    assert json.loads((run / "run.json").read_text()) == json.loads((seq / "run.json").read_text())
    assert (run / "dataset" / "demos.mcap").read_bytes() == dataset.read_bytes()
    for m in scale.MODELS:
        assert len(losses(run, m)) == (2 if m in ("pick-low", "pick-high") else 1), m
    for m in both:
        assert losses(run, m) == losses(seq, m), m
    # The run loads and samples.
    s = edf.load(run, **FAST).sample("pick", *edf.observe_scene(camera=(96, 72)), seed=4)
    assert s.poses.shape == (5, 7) and np.all(np.isfinite(s.poses))


def test_seed_sweep_trains_evaluates_and_summarises(tmp_path, dataset: Path) -> None:
    sw = scale.sweep(
        dataset,
        tmp_path / "sweep",
        seeds=[0, 1],
        train_options=TINY,
        eval_options=dict(episodes=1, mcap=False, png=False, **FAST),
    )
    assert sorted(sw.runs) == [0, 1] and sorted(sw.reports) == [0, 1]
    for s in (0, 1):
        run = Path(sw.runs[s])
        assert run == tmp_path / "sweep" / f"seed-{s}"
        assert json.loads((run / "run.json").read_text())["seed"] == s
        rep = sw.reports[s]
        assert rep.dir == str(run / "eval") and rep.complete
        assert rep.settings["seed"] == s and rep.settings["camera"] == [96, 72]
        assert [o[0] for o in outcomes(rep)] == [0]
    # Different training seeds, different models.
    assert losses(Path(sw.runs[0]), "pick-low") != losses(Path(sw.runs[1]), "pick-low")
    summary = sw.summary()
    for k in ("pick", "place_given_pick", "total"):
        got = summary["default"][k]
        per = {s: sw.reports[s].rates()["default"][k] for s in (0, 1)}
        assert got["per_seed"] == per
        vals = [v for v in per.values() if v is not None]
        if vals:
            assert got["mean"] == pytest.approx(sum(vals) / len(vals))
            assert (got["min"], got["max"]) == (min(vals), max(vals))
        if len(vals) == 2:
            assert got["std"] == pytest.approx(float(np.std(vals, ddof=1)))
    written = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert written["seeds"] == [0, 1]
    assert written["summary"]["default"]["total"]["per_seed"] == {
        str(s): v for s, v in summary["default"]["total"]["per_seed"].items()
    }
