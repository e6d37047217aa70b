"""MCAP datasets to and from numpy."""

from __future__ import annotations

import numpy as np
import pytest

import diffusion_edfs as edf
from conftest import make_dataset


def random_cloud(rng: np.random.Generator, n: int, labels=None) -> edf.PointCloud:
    return edf.PointCloud(
        points=rng.uniform(-0.5, 0.5, size=(n, 3)).astype(np.float32),
        colors=rng.uniform(0, 1, size=(n, 3)).astype(np.float32),
        labels=labels,
    )


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip(tmp_path, compression: str) -> None:
    rng = np.random.default_rng(5)
    ds = make_dataset(
        (rng.uniform(-0.3, 0.3, (50, 3)).astype(np.float32), rng.uniform(0, 1, (50, 3)).astype(np.float32)),
        (rng.uniform(-0.05, 0.05, (20, 3)).astype(np.float32), None),
        demos=2,
    )
    ds.extra = {"camera": "64x48", "note": "synthetic"}
    ds.demos[0].pick.scene = random_cloud(rng, 30, labels=rng.integers(0, 5, 30).astype(np.uint16))
    ds.demos[0].pick.grasp = random_cloud(rng, 10, labels=rng.integers(0, 70000, 10).astype(np.uint32))
    ds.demos[1].place.modes = ["handle", "rim"]
    ds.demos[1].meta.extra = {"step": "0"}
    path = tmp_path / "ds.mcap"
    edf.write_dataset(path, ds, compression=compression)
    back = edf.read_dataset(path)
    assert back.name == "synthetic" and back.extra == ds.extra
    assert len(back.demos) == 2
    for a, b in zip(ds.demos, back.demos):
        assert a.meta == b.meta
        for kind in ("pick", "place"):
            sa, sb = getattr(a, kind), getattr(b, kind)
            np.testing.assert_array_equal(sa.target_poses, sb.target_poses)
            assert sb.target_poses.dtype == np.float64
            assert sa.modes == sb.modes
            for which in ("scene", "grasp"):
                ca, cb = getattr(sa, which), getattr(sb, which)
                assert cb.points.dtype == np.float32 and cb.colors.dtype == np.float32
                np.testing.assert_array_equal(ca.points, cb.points)
                if ca.colors is None:
                    np.testing.assert_array_equal(cb.colors, np.full_like(cb.points, 0.5))
                else:
                    np.testing.assert_array_equal(ca.colors, cb.colors)
                if ca.labels is None:
                    assert cb.labels is None
                else:
                    assert cb.labels.dtype == ca.labels.dtype
                    np.testing.assert_array_equal(ca.labels, cb.labels)
    # Writing what was read gives the same file.
    again = tmp_path / "again.mcap"
    edf.write_dataset(again, back, compression=compression)
    assert again.read_bytes() == path.read_bytes()


def test_invalid_datasets_name_the_field(tmp_path) -> None:
    rng = np.random.default_rng(0)
    cloud = (rng.uniform(-0.1, 0.1, (8, 3)).astype(np.float32), None)
    ds = make_dataset(cloud, cloud)
    ds.demos[0].place.scene.points = np.zeros((8, 2), np.float32)
    with pytest.raises(edf.InputError, match=r"dataset\.demos\[0\]\.place\.scene_points.*\(N, 3\)"):
        edf.write_dataset(tmp_path / "x.mcap", ds)
    ds = make_dataset(cloud, cloud)
    ds.demos[0].pick.target_poses = np.array([[2.0, 0, 0, 0, 0, 0, 0]])
    with pytest.raises(edf.InputError, match=r"dataset\.demos\[0\]\.pick\.target_poses: pose 0"):
        edf.write_dataset(tmp_path / "x.mcap", ds)
    ds = make_dataset(cloud, cloud)
    ds.demos[0].pick.modes = ["only-one-of-two"]
    with pytest.raises(edf.InputError, match=r"dataset\.demos\[0\]\.pick"):
        edf.write_dataset(tmp_path / "x.mcap", ds)
    with pytest.raises(edf.InputError, match="compression"):
        edf.write_dataset(tmp_path / "x.mcap", make_dataset(cloud, cloud), compression="gzip")
    assert not (tmp_path / "x.mcap").exists()


def test_unreadable_files_raise_io_errors(tmp_path) -> None:
    with pytest.raises(edf.EdfIOError) as e:
        edf.read_dataset(tmp_path / "missing.mcap")
    assert "missing.mcap" in str(e.value) and isinstance(e.value, OSError)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(edf.EdfIOError, match="bad.mcap"):
        edf.read_dataset(bad)
    with pytest.raises(edf.EdfIOError):
        rng = np.random.default_rng(0)
        cloud = (rng.uniform(-0.1, 0.1, (8, 3)).astype(np.float32), None)
        edf.write_dataset(tmp_path / "no" / "such" / "dir" / "x.mcap", make_dataset(cloud, cloud))
