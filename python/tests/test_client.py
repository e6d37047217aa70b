"""The client of `edf serve` (`diffusion_edfs.client`) against a real server on loopback,
serving the shipped checkpoint: health, a pick, a place by the pick's `scene_id`, the same
poses as `Policy.sample`, and each error answer as its exception class."""

from __future__ import annotations

import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

import diffusion_edfs as edf
from conftest import SHIPPED, edf_binary
from diffusion_edfs.client import (
    Client,
    QueueFullError,
    ServedSample,
    ServerConnectionError,
    ServerError,
    ServerInputError,
    UnknownSceneError,
)

# The settings of `FAST`, as `edf serve` options (the sample count goes with each request).
SERVE_OPTS = ["--langevin-steps=2", "--drop-lowest=1", "--drop-highest=1"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """`edf serve` on a free loopback port with a one-request queue; yields its URL."""
    log = tmp_path_factory.mktemp("serve") / "stderr.log"
    with open(log, "wb") as err:
        proc = subprocess.Popen(
            [edf_binary(), "serve", f"--run={SHIPPED}", "--addr=127.0.0.1:0", "--queue=1", *SERVE_OPTS],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
        )
    try:
        line = proc.stdout.readline().strip()
        if not line.startswith("listening on http://"):
            proc.kill()
            raise RuntimeError(f"edf serve did not start: {line!r}\n{Path(log).read_text()}")
        yield line.removeprefix("listening on ")
    finally:
        proc.terminate()
        proc.wait(timeout=60)


def test_health(server: str) -> None:
    h = Client(server).health()
    assert h["status"] == "ok" and h["task"] == "mug-on-hanger"
    assert h["queue_capacity"] == 1 and h["queued"] == 0
    assert Path(h["run"]) == SHIPPED or h["run"] == str(SHIPPED)


def test_pick_and_place_match_policy_sample(server: str, scene: tuple, shipped: edf.Policy) -> None:
    c = Client(server)
    pick = c.pick(scene[0], scene[1], seed=5, samples=5)
    assert isinstance(pick, ServedSample) and isinstance(pick, edf.Sample)
    assert pick.poses.shape == (5, 7) and pick.kept.shape == (3,) and pick.energies.shape == (3,)
    assert pick.chosen == pick.kept[0] and pick.collisions is None and pick.pushed_m is None
    assert len(pick.scene_id) == 32 and pick.cached_encodings == 0
    assert {"queue_s", "encode_s", "sample_s", "rank_s", "total_s"} <= set(pick.timings)
    # The server's poses are Policy.sample's for the same clouds and seed.
    py = shipped.sample("pick", scene[0], scene[1], seed=5)
    np.testing.assert_array_equal(pick.poses, py.poses)
    np.testing.assert_array_equal(pick.kept, py.kept)
    np.testing.assert_array_equal(pick.energies, py.energies)
    np.testing.assert_array_equal(pick.pose, py.pose)
    # By scene_id: the cached encodings, the same answer.
    again = c.pick(scene_id=pick.scene_id, seed=5, samples=5)
    assert again.cached_encodings == 3
    np.testing.assert_array_equal(again.poses, pick.poses)
    # The place on the pick's scene, with a grasp cloud.
    g = shipped.pick_grasp_cloud()
    place = c.place(scene_id=pick.scene_id, grasp=g[0], grasp_colors=g[1], seed=2, samples=5)
    assert place.poses.shape == (5, 7) and place.collisions.shape == (5,)
    kept = set(place.kept.tolist())
    assert all((place.collisions[i] >= 0) == (i in kept) for i in range(5)), place.collisions
    assert place.pushed_m is not None and 0.0 <= place.pushed_m <= 0.015 + 1e-9
    py = shipped.sample("place", scene[0], scene[1], grasp=g[0], grasp_colors=g[1], seed=2)
    np.testing.assert_array_equal(place.poses, py.poses)
    np.testing.assert_array_equal(place.pose, py.pose)


def test_errors_map_to_exception_classes(server: str, scene: tuple) -> None:
    c = Client(server)
    # Checked here, before sending.
    with pytest.raises(edf.InputError, match=r"scene: expected an array of shape \(N, 3\)"):
        c.pick(np.zeros((4, 2)))
    with pytest.raises(edf.InputError, match="scene: row 1"):
        c.pick(np.array([[0, 0, 0.1], [np.nan, 0, 0]]))
    with pytest.raises(edf.InputError, match="stage"):
        c.sample("placing", scene[0])
    # Refused by the server (4xx): InputErrors naming the field, with the status and code.
    with pytest.raises(ServerInputError) as e:
        c.pick(scene[0] * 100.0)
    assert isinstance(e.value, edf.InputError) and (e.value.status, e.value.code) == (422, "units")
    with pytest.raises(ServerInputError) as e:
        c.place(scene[0])
    assert (e.value.status, e.value.code) == (422, "missing_field") and "grasp" in str(e.value)
    with pytest.raises(ServerInputError) as e:
        c.pick(scene[0], samples=2)
    assert e.value.code == "bad_field" and "samples 2" in str(e.value)
    with pytest.raises(UnknownSceneError) as e:
        c.pick(scene_id="0" * 32)
    assert (e.value.status, e.value.code) == (404, "unknown_scene")
    assert isinstance(e.value, ServerInputError)
    # No server there.
    with pytest.raises(ServerConnectionError) as e:
        Client("http://127.0.0.1:9", timeout=5).health()
    assert isinstance(e.value, ConnectionError) and e.value.status is None


def test_a_full_queue_raises_queue_full(server: str, scene: tuple) -> None:
    """Eight heavy picks at once on a one-request queue: one runs and one waits at a time, the
    others are answered 503 at once; every request gets exactly one answer."""
    c = Client(server)
    answers: list = []

    def pick() -> None:
        try:
            answers.append(c.pick(scene[0], scene[1], samples=50))
        except ServerError as e:
            answers.append(e)

    threads = [threading.Thread(target=pick) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ok = [a for a in answers if isinstance(a, ServedSample)]
    full = [a for a in answers if isinstance(a, QueueFullError)]
    assert len(ok) + len(full) == 8, answers
    assert ok and full, answers
    assert all((a.status, a.code) == (503, "queue_full") for a in full)
    assert c.health()["queued"] == 0
