"""Loading the shipped checkpoint and sampling poses."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import diffusion_edfs as edf
from conftest import FAST, SHIPPED, edf_binary


def check_sample(s: edf.Sample, n: int) -> None:
    assert s.poses.shape == (n, 7) and s.poses.dtype == np.float64
    assert np.all(np.isfinite(s.poses))
    np.testing.assert_allclose(np.linalg.norm(s.poses[:, :4], axis=1), 1.0, atol=1e-9)
    assert np.all(s.poses[:, 0] >= 0)
    # 5 samples, the ranking drops the lowest and the highest energy.
    assert s.kept.shape == (n - 2,) and s.energies.shape == (n - 2,)
    assert len(set(s.kept.tolist())) == n - 2 and all(0 <= k < n for k in s.kept)
    assert np.all(np.diff(s.energies) >= 0), "kept samples are by ascending energy"
    assert s.chosen in s.kept.tolist()
    assert s.pose.shape == (7,)
    assert set(s.timings) == {"encode_s", "sample_s", "rank_s", "total_s"}


def test_load_reports_the_run(shipped: edf.Policy) -> None:
    assert shipped.task == "mug-on-hanger" and shipped.preset == "cpu"
    assert shipped.info["score_steps"] == 500
    assert shipped.settings["pick_samples"] == 5 and shipped.settings["drop_highest"] == 1
    assert "mug-on-hanger-cpu" in repr(shipped)


def test_pick_with_the_default_grasp_cloud(shipped: edf.Policy, scene: tuple) -> None:
    s = shipped.sample("pick", scene[0], scene[1], seed=3)
    check_sample(s, 5)
    # The pick executes the lowest-energy sample as it is.
    assert s.chosen == s.kept[0]
    np.testing.assert_array_equal(s.pose, s.poses[s.chosen])
    assert s.pushed_m is None and s.collisions is None
    points, colors = shipped.pick_grasp_cloud()
    assert points.shape[1] == 3 and colors.shape == points.shape and len(points) > 100
    # The default is the gripper's cloud: passing it explicitly gives the same samples.
    t = shipped.sample("pick", scene[0], scene[1], grasp=points, grasp_colors=colors, seed=3)
    np.testing.assert_array_equal(s.poses, t.poses)


def test_place_runs_the_collision_check(shipped: edf.Policy, scene: tuple) -> None:
    g = shipped.pick_grasp_cloud()
    s = shipped.sample("place", scene[0], scene[1], grasp=g[0], grasp_colors=g[1], seed=1)
    check_sample(s, 5)
    assert s.collisions is not None and s.collisions.shape == (5,)
    assert s.pushed_m is not None and 0.0 <= s.pushed_m <= 0.015 + 1e-9


def test_same_seed_same_poses(shipped: edf.Policy, scene: tuple) -> None:
    a = shipped.sample("pick", scene[0], scene[1], seed=7)
    b = shipped.sample("pick", scene[0], scene[1], seed=7)
    c = shipped.sample("pick", scene[0], scene[1], seed=8)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.energies, b.energies)
    assert not np.array_equal(a.poses, c.poses)
    # float32 and float64 clouds of the same values sample the same poses.
    d = shipped.sample("pick", scene[0].astype(np.float64), scene[1], seed=7)
    np.testing.assert_array_equal(a.poses, d.poses)


def write_ply(path, points: np.ndarray, colors: np.ndarray) -> None:
    """A binary PLY of float32 positions and float colours (what `edf infer --scene` reads)."""
    n = len(points)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {n}\n"
        + "".join(f"property float {p}\n" for p in ("x", "y", "z", "red", "green", "blue"))
        + "end_header\n"
    )
    rows = np.concatenate([points, colors], axis=1).astype("<f4")
    path.write_bytes(header.encode() + rows.tobytes())


def test_python_and_rust_sample_the_same_poses(tmp_path, scene: tuple, shipped: edf.Policy) -> None:
    """`Policy.sample` and `edf infer` (the engine `edf serve` runs too) with the same seed,
    settings and clouds give bit-identical poses, energies and choices."""
    grasp = shipped.pick_grasp_cloud()
    write_ply(tmp_path / "scene.ply", *scene)
    write_ply(tmp_path / "grasp.ply", *grasp)
    cli = [
        f"--run={SHIPPED}",
        "--langevin-steps=2",
        "--samples=5",
        "--drop-lowest=1",
        "--drop-highest=1",
        f"--scene={tmp_path / 'scene.ply'}",
    ]
    for stage, extra, kwargs in [
        ("pick", [], {}),
        ("place", [f"--grasp={tmp_path / 'grasp.ply'}"], dict(grasp=grasp[0], grasp_colors=grasp[1])),
    ]:
        seed = 11
        out = tmp_path / f"infer-{stage}"
        subprocess.run(
            [edf_binary(), "infer", *cli, f"--stage={stage}", f"--seed={seed}", f"--out={out}", *extra],
            check=True,
            capture_output=True,
        )
        rust = json.loads((out / "infer.json").read_text())
        py = shipped.sample(stage, scene[0], scene[1], seed=seed, **kwargs)
        np.testing.assert_array_equal(py.poses, np.array(rust["samples_all"]))
        np.testing.assert_array_equal(py.kept, np.array([r["sample"] for r in rust["ranked"]]))
        np.testing.assert_array_equal(py.energies, np.array([r["energy"] for r in rust["ranked"]]))
        assert py.chosen == rust["chosen"]["sample"]
        np.testing.assert_array_equal(py.pose, np.array(rust["chosen"]["pose"]))
        assert py.pushed_m == rust["chosen"].get("pushed_m")


GOOD = np.zeros((4, 3), np.float32) + [0.0, 0.0, 0.05]


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(scene=np.zeros((4, 2))), ["scene", "(N, 3)", "(4, 2)"]),
        (dict(scene=np.zeros(12)), ["scene", "(N, 3)", "(12,)"]),
        (dict(scene=np.zeros((0, 3))), ["scene", "at least one point"]),
        (dict(scene=np.zeros((4, 3), np.int64)), ["scene", "floating-point", "int64"]),
        (dict(scene=np.array([[0, 0, 0], [0, np.nan, 0]], float)), ["scene", "row 1", "finite"]),
        (dict(scene=np.array([[0, 0, 0], [np.inf, 0, 0]], float)), ["scene", "row 1", "finite"]),
        (dict(scene=np.full((2, 3), 1e39)), ["scene", "float32"]),
        (dict(scene=[[0, 0], [1]]), ["scene", "numpy"]),
        (dict(scene=GOOD, scene_colors=np.zeros((3, 3))), ["scene_colors", "3 colours", "4 points"]),
        (dict(scene=GOOD, scene_colors=np.full((4, 3), 2.0)), ["scene_colors", "row 0", "[0, 1]"]),
        (dict(scene=GOOD, grasp=np.zeros((5, 4))), ["grasp", "(N, 3)"]),
        (dict(scene=GOOD, grasp_colors=np.zeros((4, 3))), ["grasp_colors", "without grasp"]),
        (dict(stage="placing", scene=GOOD), ["stage", "placing", "pick", "place"]),
        (dict(stage="place", scene=GOOD), ["grasp", "place stage needs"]),
    ],
)
def test_bad_input_raises_input_error(shipped: edf.Policy, kwargs: dict, words: list) -> None:
    stage = kwargs.pop("stage", "pick")
    with pytest.raises(edf.InputError) as e:
        shipped.sample(stage, **kwargs)
    assert isinstance(e.value, edf.EdfError) and isinstance(e.value, ValueError)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_bad_settings_and_missing_runs(tmp_path) -> None:
    with pytest.raises(edf.InputError, match="--schedule: unknown schedule \"fast\""):
        edf.load(SHIPPED, schedule="fast")
    with pytest.raises(edf.InputError, match="--collision-radius-mm 60"):
        edf.load(SHIPPED, collision_radius_mm=60.0)
    with pytest.raises(edf.InputError, match="--pick-samples 3: the critic ranking drops"):
        edf.load(SHIPPED, pick_samples=3)
    with pytest.raises(edf.EdfIOError) as e:
        edf.load(tmp_path / "nowhere")
    assert isinstance(e.value, OSError) and str(tmp_path / "nowhere") in str(e.value)
    # A run whose model is corrupt: the message names the model and the file.
    run = tmp_path / "run"
    (run / "models" / "pick-low").mkdir(parents=True)
    (run / "run.json").write_text((SHIPPED / "run.json").read_text())
    (run / "models" / "pick-low" / "checkpoint.json").write_text("{ not json")
    with pytest.raises(edf.EdfIOError) as e:
        edf.load(run)
    assert "pick-low" in str(e.value) and "checkpoint.json" in str(e.value)


def test_observe_scene_checks_its_arguments() -> None:
    with pytest.raises(edf.InputError, match="task"):
        edf.observe_scene("kitchen")
    with pytest.raises(edf.InputError, match="scenario"):
        edf.observe_scene("mug-on-hanger", "nope")
    with pytest.raises(edf.InputError, match="camera"):
        edf.observe_scene(camera=(4, 4))


def test_evaluate_in_arm_mode_labels_what_the_arm_cannot_reach(tmp_path) -> None:
    # Ten metres away no candidate has an IK solution: the decoupled planner ends the episode.
    report = edf.evaluate(
        SHIPPED, tmp_path / "far", episodes=1, mcap=False, png=False, arm="decoupled",
        arm_base=(10.0, 0.0, 0.0), **FAST,
    )
    assert report.data["settings"]["arm"] == "decoupled base 10,0,0 through the pick"
    episode = report.data["episodes"][0][0]
    assert episode["result"]["failure"] == "ik_infeasible"
    with pytest.raises(edf.InputError, match="arm"):
        edf.evaluate(SHIPPED, tmp_path / "bad", episodes=1, arm="teleport", **FAST)
    with pytest.raises(edf.InputError, match="arm_base"):
        edf.evaluate(SHIPPED, tmp_path / "bad2", episodes=1, arm="joint", arm_base=(0.0, float("nan"), 0.0), **FAST)
    with pytest.raises(edf.InputError, match="arm_trust_mm"):
        edf.evaluate(SHIPPED, tmp_path / "bad3", episodes=1, arm="joint", arm_trust_mm=-1.0, **FAST)
    with pytest.raises(edf.InputError, match="--arm joint"):
        edf.evaluate(SHIPPED, tmp_path / "bad4", episodes=1, arm="decoupled", arm_trust_mm=3.0, **FAST)
    with pytest.raises(edf.InputError, match="arm_through"):
        edf.evaluate(SHIPPED, tmp_path / "bad5", episodes=1, arm="decoupled", arm_through="lift", **FAST)
