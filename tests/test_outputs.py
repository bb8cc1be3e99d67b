"""Tests for fastslam.evaluation.outputs."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from fastslam.core.angles import wrap_angle
from fastslam.evaluation import outputs


def _headings_near_pi() -> np.ndarray:
    eps = np.array([0.0, 1e-15, 1e-12, 1e-9, 1e-6])
    return np.concatenate([np.pi - eps, -np.pi + eps, [0.0, 1.0, -2.5, 3 * np.pi]])


def test_tum_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    heading = _headings_near_pi()
    n = len(heading)
    t = 1248444189.599123 + np.cumsum(rng.uniform(0.01, 0.2, n))
    t[0] = 1248444189.599123
    poses = np.column_stack([rng.normal(0, 100, n), rng.normal(0, 100, n), heading])
    path = tmp_path / "est.tum"
    outputs.write_tum(path, t, poses)
    t_back, poses_back = outputs.read_tum(path)
    np.testing.assert_array_equal(t_back, t)
    np.testing.assert_array_equal(poses_back[:, :2], poses[:, :2])
    assert np.max(np.abs(wrap_angle(poses_back[:, 2] - poses[:, 2]))) < 1e-12
    # Closed at +pi: wrap_angle maps inputs a rounding step below -pi to +pi.
    assert np.all(np.abs(poses_back[:, 2]) <= np.pi)


def test_tum_text_layout(tmp_path):
    path = tmp_path / "traj.tum"
    outputs.write_tum(path, [1248444189.599123, 1248444189.7], [[1.0, 2.0, np.pi / 2], [0, 0, 0]])
    lines = path.read_text().splitlines()
    assert lines[0] == "# timestamp x y z qx qy qz qw"
    fields = lines[1].split()
    assert len(fields) == 8
    assert fields[0] == "1248444189.599123"  # timestamp exactly as given
    x, y, z, qx, qy, qz, qw = map(float, fields[1:])
    assert (x, y, z, qx, qy) == (1.0, 2.0, 0.0, 0.0, 0.0)
    assert qz == pytest.approx(np.sqrt(0.5), abs=1e-15)
    assert qw == pytest.approx(np.sqrt(0.5), abs=1e-15)
    assert qz**2 + qw**2 == pytest.approx(1.0, abs=1e-15)


def test_tum_keeps_nan_rows_so_timestamps_match(tmp_path):
    t = np.array([10.0, 10.1, 10.2])
    truth = np.array([[0.0, 0.0, 0.0], [np.nan, np.nan, np.nan], [1.0, 1.0, 0.5]])
    est = np.array([[0.1, 0.0, 0.0], [0.5, 0.5, 0.2], [1.1, 1.0, 0.5]])
    outputs.write_tum(tmp_path / "gt.tum", t, truth)
    outputs.write_tum(tmp_path / "est.tum", t, est)
    t_gt, gt_back = outputs.read_tum(tmp_path / "gt.tum")
    t_est, _ = outputs.read_tum(tmp_path / "est.tum")
    np.testing.assert_array_equal(t_gt, t_est)
    assert np.all(np.isnan(gt_back[1])) and np.all(np.isfinite(gt_back[[0, 2]]))
    assert "nan" in (tmp_path / "gt.tum").read_text().splitlines()[2]


def test_tum_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError):
        outputs.write_tum(tmp_path / "a.tum", [0.0, 1.0], np.zeros((3, 3)))
    with pytest.raises(ValueError):
        outputs.write_tum(tmp_path / "a.tum", [np.nan], np.zeros((1, 3)))
    (tmp_path / "bad.tum").write_text("1 2 3\n")
    with pytest.raises(ValueError):
        outputs.read_tum(tmp_path / "bad.tum")


def test_tum_empty_trajectory(tmp_path):
    outputs.write_tum(tmp_path / "e.tum", np.zeros(0), np.zeros((0, 3)))
    t, poses = outputs.read_tum(tmp_path / "e.tum")
    assert t.shape == (0,) and poses.shape == (0, 3)


def test_map_json_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    m = 7
    ids = rng.permutation(100)[:m].astype(np.int64)
    means = rng.normal(0, 50, (m, 2))
    a = rng.normal(size=(m, 2, 2))
    covs = a @ np.swapaxes(a, 1, 2) + 1e-3 * np.eye(2)
    path = tmp_path / "map" / "map.json"
    outputs.write_map_json(path, ids, means, covs)
    ids_b, means_b, covs_b = outputs.read_map_json(path)
    assert ids_b.dtype == np.int64
    np.testing.assert_array_equal(ids_b, ids)
    np.testing.assert_array_equal(means_b, means)
    np.testing.assert_array_equal(covs_b, covs)
    doc = json.loads(path.read_text())
    first = doc["landmarks"][0]
    assert set(first) == {"id", "mean", "cov"}
    assert first["id"] == int(ids[0]) and isinstance(first["id"], int)
    assert first["cov"][0][1] == first["cov"][1][0] == covs[0, 0, 1]


def test_map_json_empty_and_nan(tmp_path):
    outputs.write_map_json(tmp_path / "m.json", [], np.zeros((0, 2)), np.zeros((0, 2, 2)))
    ids, means, covs = outputs.read_map_json(tmp_path / "m.json")
    assert ids.shape == (0,) and means.shape == (0, 2) and covs.shape == (0, 2, 2)
    with pytest.raises(ValueError):
        outputs.write_map_json(tmp_path / "n.json", [1], [[np.nan, 0.0]], [np.eye(2)])


def test_write_json_handles_numpy_types(tmp_path):
    obj = {
        "zeta": np.float32(0.5),
        "alpha": np.int64(3),
        "flag": np.bool_(True),
        "vec": np.array([1.0, np.nan, 2.5]),
        "mat": np.arange(4, dtype=np.int32).reshape(2, 2),
        "pair": (np.float64(np.inf), -np.inf),
        "nested": {"nan": float("nan"), 7: "seven", "none": None},
        "plain": 1.25,
    }
    path = tmp_path / "deep" / "er" / "metrics.json"
    outputs.write_json(path, obj)
    text = path.read_text()
    back = json.loads(text)
    assert back == {
        "alpha": 3,
        "flag": True,
        "mat": [[0, 1], [2, 3]],
        "nested": {"7": "seven", "nan": None, "none": None},
        "pair": [None, None],
        "plain": 1.25,
        "vec": [1.0, None, 2.5],
        "zeta": 0.5,
    }
    assert isinstance(back["flag"], bool)
    assert "NaN" not in text and "Infinity" not in text
    assert list(back) == sorted(back)  # sorted keys
    assert text.startswith("{\n  ")  # pretty-printed


def test_write_json_rejects_unknown_types_and_keeps_old_file(tmp_path):
    path = tmp_path / "metrics.json"
    outputs.write_json(path, {"ok": 1})
    with pytest.raises(TypeError):
        outputs.write_json(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"ok": 1}
    assert os.listdir(tmp_path) == ["metrics.json"]


def test_writes_are_atomic_and_leave_no_temp_files(tmp_path, monkeypatch):
    path = tmp_path / "out.json"
    outputs.write_json(path, {"v": 1})
    outputs.write_json(path, {"v": 2})  # overwrite in place
    assert json.loads(path.read_text()) == {"v": 2}

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(outputs.os, "replace", failing_replace)
    with pytest.raises(OSError):
        outputs.write_json(path, {"v": 3})
    assert json.loads(path.read_text()) == {"v": 2}
    assert os.listdir(tmp_path) == ["out.json"]


def test_written_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        outputs.write_json(tmp_path / "m.json", {})
    finally:
        os.umask(old)
    assert (tmp_path / "m.json").stat().st_mode & 0o777 == 0o644
