"""The Victoria Park reader (fastslam.sources.victoria) on the 60 s excerpt in tests/data:
frames against the raw files read here with plain loops, the car's model against GPS, the
scoring against GPS, and a clear error for every kind of bad file."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from fastslam.core.config import FilterConfig
from fastslam.core.frames import FIX_MATCH_S, truncate
from fastslam.core.motion import predict
from fastslam.evaluation.metrics import fix_errors_m, scan_fix_errors_m
from fastslam.evaluation.runner import run_filter, write_outputs
from fastslam.sources.victoria import (
    GPS_FILE,
    ODOMETRY_FILE,
    SCANS_FILE,
    START_HEADING_RAD,
    VICTORIA_FILTER,
    VictoriaError,
    load_victoria,
)
from tests.cloud_harness import assert_same_run, free_port

EXCERPT = Path(__file__).parent / "data" / "victoria_park_excerpt"


@pytest.fixture(scope="module")
def excerpt():
    return load_victoria(EXCERPT)


def raw(name: str) -> dict:
    return sio.loadmat(EXCERPT / name)


def test_one_frame_per_distinct_odometry_or_scan_time(excerpt):
    odo_t = [int(t) / 1e3 for t in raw(ODOMETRY_FILE)["time"].ravel()]
    scan_t = [float(t) for t in raw(SCANS_FILE)["TLsr"].ravel() if float(t) >= odo_t[0]]
    times = sorted(set(odo_t) | set(scan_t))
    assert [f.t_s for f in excerpt.frames] == times
    assert [f.seq for f in excerpt.frames] == list(range(len(times)))
    assert excerpt.frames[0].dt_s == 0.0
    for prev, f in zip(excerpt.frames, excerpt.frames[1:], strict=False):
        assert f.dt_s == pytest.approx(f.t_s - prev.t_s, abs=1e-12)


def test_each_scan_is_the_observations_of_the_frame_at_its_time(excerpt):
    scans = raw(SCANS_FILE)
    by_time = {f.t_s: f for f in excerpt.frames}
    max_range = excerpt.robot.sensor.max_range_m
    seen = 0
    for t, cell in zip(scans["TLsr"].ravel(), scans["zt"].ravel(), strict=True):
        if t < excerpt.frames[0].t_s:
            assert all(f.t_s != t for f in excerpt.frames)
            continue
        frame = by_time[float(t)]
        expected = [
            [r, b - math.pi / 2] for r, b, _ in np.asarray(cell).T.tolist() if r <= max_range
        ]
        np.testing.assert_allclose(frame.z.reshape(-1, 2), np.reshape(expected, (-1, 2)))
        assert np.all(frame.z_ids == -1)  # no identities: unknown association
        seen += 1
    assert seen == sum(1 for f in excerpt.frames if f.t_s in set(scans["TLsr"].ravel()))
    assert sum(len(f.z) for f in excerpt.frames) > 1000


def test_control_is_the_latest_odometry_at_or_before_the_previous_frame(excerpt):
    odo = raw(ODOMETRY_FILE)
    samples = list(
        zip(
            (int(t) / 1e3 for t in odo["time"].ravel()),
            odo["speed"].ravel(),
            odo["steering"].ravel(),
            strict=True,
        )
    )
    for prev, f in zip(excerpt.frames, excerpt.frames[1:], strict=False):
        latest = [s for s in samples if s[0] <= prev.t_s][-1]
        assert f.control.tolist() == [latest[1], latest[2]]


def test_starts_at_the_first_gps_fix_with_the_published_heading(excerpt):
    gps = raw(GPS_FILE)
    first = (float(gps["Lo_m"][0, 0]), float(gps["La_m"][0, 0]))
    assert excerpt.robot.initial_pose == (*first, START_HEADING_RAD)
    assert first == pytest.approx((-67.6493, -41.7142), abs=1e-4)  # the dataset's README
    fixes = excerpt.truth_fixes  # those of the run's span: the first is before the odometry
    t_gps = gps["timeGps"].ravel() / 1e3
    t0, t1 = excerpt.frames[0].t_s - FIX_MATCH_S, excerpt.frames[-1].t_s + FIX_MATCH_S
    np.testing.assert_array_equal(fixes[:, 0], t_gps[(t_gps >= t0) & (t_gps <= t1)])
    assert np.all(np.diff(fixes[:, 0]) >= 0)
    assert np.all(np.isnan(excerpt.truth_poses))  # no pose ground truth, only fixes


def dead_reckoning(recording) -> np.ndarray:
    motion = recording.robot.motion
    pose = np.array([recording.robot.initial_pose])
    cov = np.zeros((1, 3, 3))
    out = []
    for f in recording.frames:
        pose, cov = predict(pose, cov, f.control, f.dt_s, motion)
        out.append(pose[0])
    return np.array(out)


def test_dead_reckoning_with_the_car_model_follows_gps(excerpt):
    """The dataset's README: dead reckoning with ACFR's model from the first GPS fix stays
    within 2.3-2.7 m RMS of GPS over the first 90 s. Without the correction of the speed from
    the rear-left wheel to the axle's centre (H), or with it the wrong way round, dead
    reckoning is more than twice as far off (over a minute the laser's offsets a and b move
    the track by less than GPS's own error, so they are tested against the arc instead:
    tests/test_models.py)."""
    t_s = np.array([f.t_s for f in excerpt.frames])
    errors = fix_errors_m(t_s, dead_reckoning(excerpt), excerpt.truth_fixes, FIX_MATCH_S)
    assert errors.size >= 0.9 * excerpt.truth_fixes.shape[0]
    rms = float(np.sqrt(np.mean(errors**2)))
    assert rms < 2.7

    for wrong in (0.0, -excerpt.robot.motion.encoder_offset_m):
        motion = replace(excerpt.robot.motion, encoder_offset_m=wrong)
        bad = replace(excerpt, robot=replace(excerpt.robot, motion=motion))
        bad_errors = fix_errors_m(t_s, dead_reckoning(bad), excerpt.truth_fixes, FIX_MATCH_S)
        assert np.sqrt(np.mean(bad_errors**2)) > 2 * rms


def test_fix_errors_match_a_nearest_frame_search_by_hand():
    rng = np.random.default_rng(3)
    t_s = np.cumsum(rng.uniform(0.005, 0.05, 400))
    poses = rng.normal(size=(400, 3))
    fixes = np.stack([rng.uniform(t_s[0] - 0.2, t_s[-1] + 0.2, 60), *rng.normal(size=(2, 60))], 1)
    fixes = fixes[np.argsort(fixes[:, 0])]
    expected = []
    for t, x, y in fixes:
        i = int(np.argmin(np.abs(t_s - t)))
        if abs(t_s[i] - t) <= 0.025:
            expected.append(math.hypot(poses[i, 0] - x, poses[i, 1] - y))
    got = fix_errors_m(t_s, poses, fixes, 0.025)
    assert 0 < len(expected) < 60
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_scan_fix_errors_match_a_nearest_fix_search_by_hand():
    """PHD-SLAM 3.0's rule: at each scan, the fix nearest in time if within 25 ms."""
    rng = np.random.default_rng(4)
    t_s = np.cumsum(rng.uniform(0.005, 0.05, 400))
    poses = rng.normal(size=(400, 3))
    fixes = np.stack(
        [np.sort(rng.uniform(t_s[0] - 0.2, t_s[-1] + 0.2, 90)), *rng.normal(size=(2, 90))], 1
    )
    scans = np.sort(rng.choice(400, 120, replace=False))
    expected = []
    for i in scans:
        g = int(np.argmin(np.abs(fixes[:, 0] - t_s[i])))
        if abs(fixes[g, 0] - t_s[i]) <= 0.025:
            expected.append(math.hypot(poses[i, 0] - fixes[g, 1], poses[i, 1] - fixes[g, 2]))
    got = scan_fix_errors_m(t_s, poses, fixes, 0.025, scans)
    assert 0 < len(expected) < 120
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    assert scan_fix_errors_m(t_s, poses, fixes, 0.025, np.zeros(0, int)).shape == (0,)
    with pytest.raises(ValueError, match="rows"):
        scan_fix_errors_m(t_s, poses, fixes, 0.025, np.array([400]))


def test_max_time_and_truncate_keep_the_fixes_of_the_span(excerpt):
    short = load_victoria(EXCERPT, max_time_s=10.0)
    assert short.frames[-1].t_s <= short.frames[0].t_s + 10.0
    assert short.truth_fixes[-1, 0] <= short.frames[-1].t_s + FIX_MATCH_S
    cut = truncate(excerpt, 10.0)
    assert [f.t_s for f in cut.frames] == [f.t_s for f in short.frames]
    np.testing.assert_array_equal(cut.truth_fixes, short.truth_fixes)


def test_a_short_run_is_scored_against_gps(tmp_path, excerpt):
    cfg = FilterConfig(particles=10, association="unknown")
    result = run_filter(truncate(excerpt, 20.0), cfg)
    metrics = write_outputs(tmp_path, result)
    assert metrics["fixes_matched"] > 50
    assert 0 < metrics["fix_rmse_m"] < 10.0
    # At the scans: fewer pairs (scans and fixes are both at about 5 Hz), the same scale.
    assert 10 < metrics["scans_matched"] < metrics["fixes_matched"]
    assert 0 < metrics["scan_fix_rmse_m"] < 10.0
    assert metrics["landmarks_mapped"] > 5
    assert math.isnan(metrics["ate_rmse_m"])
    lines = [
        line.split()
        for line in (tmp_path / "groundtruth.tum").read_text().splitlines()
        if not line.startswith("#")
    ]
    assert len(lines) == len(result.recording.truth_fixes)
    assert all(line[7] == "nan" for line in lines)  # GPS has no heading


def test_fastslam_run_victoria_defaults_to_unknown_association(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "fastslam", "run", "--victoria", str(EXCERPT),
         "--max-time-s", "5", "--particles", "5", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["association"] == "unknown"
    assert metrics["source"] == "victoria_park"


# Bad data: each kind of damage names the file and what is wrong, and nothing is loaded.


def copy_excerpt(tmp_path: Path) -> Path:
    d = tmp_path / "vp"
    shutil.copytree(EXCERPT, d)
    return d


def cells(arrays: list[np.ndarray]) -> np.ndarray:
    """A 1 x n MATLAB cell array."""
    out = np.empty((1, len(arrays)), dtype=object)
    for i, a in enumerate(arrays):
        out[0, i] = a
    return out


def rewrite(path: Path, **changes) -> None:
    data = {k: v for k, v in sio.loadmat(path).items() if not k.startswith("__")}
    data.update(changes)
    for k in [k for k, v in changes.items() if v is None]:
        del data[k]
    sio.savemat(path, data)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda d: (d / GPS_FILE).unlink(), r"not found: .*aa3_gpsx\.mat"),
        (
            lambda d: (d / ODOMETRY_FILE).write_bytes((d / ODOMETRY_FILE).read_bytes()[:500]),
            r"aa3_dr\.mat: not a readable MAT file",
        ),
        (lambda d: rewrite(d / ODOMETRY_FILE, steering=None), r"aa3_dr\.mat: no variable steering"),
        (
            lambda d: rewrite(d / ODOMETRY_FILE, speed=np.zeros((5, 2))),
            r"aa3_dr\.mat: speed must be a vector",
        ),
        (
            lambda d: rewrite(d / ODOMETRY_FILE, speed=np.zeros((7, 1))),
            r"aa3_dr\.mat: speed has 7 values where 2401 were expected",
        ),
        (
            lambda d: rewrite(
                d / ODOMETRY_FILE, time=sio.loadmat(d / ODOMETRY_FILE)["time"][::-1].copy()
            ),
            r"aa3_dr\.mat: time is not increasing at index 1",
        ),
        (
            lambda d: rewrite(d / GPS_FILE, La_m=np.full((200, 1), np.nan)),
            r"aa3_gpsx\.mat: La_m has values that are not finite",
        ),
        (
            lambda d: rewrite(d / SCANS_FILE, TLsr=sio.loadmat(d / SCANS_FILE)["TLsr"][:, :-1]),
            r"VictoriaParkSinSincronizar\.mat: zt must hold one cell per scan time",
        ),
        (
            lambda d: rewrite(
                d / SCANS_FILE,
                zt=cells([np.zeros((2, 4))] + [np.zeros((3, 0))] * 281),
            ),
            r"VictoriaParkSinSincronizar\.mat: zt\[0\] must be 3 x n",
        ),
    ],
    ids=[
        "missing-file", "truncated", "missing-variable", "wrong-shape", "wrong-length",
        "time-backwards", "nan", "cells-vs-times", "bad-scan",
    ],
)  # fmt: skip
def test_bad_files_are_rejected_naming_the_file_and_field(tmp_path, damage, message):
    d = copy_excerpt(tmp_path)
    damage(d)
    with pytest.raises(VictoriaError, match=message):
        load_victoria(d)


def test_the_cloud_equals_onboard_on_victoria_park(tmp_path, excerpt):
    """`fastslam demo --victoria`: the car's model and the source's gates and pruning reach
    the tracker, workers and mapper, and the cloud reproduces the onboard run."""
    out = tmp_path / "demo"
    done = subprocess.run(
        [sys.executable, "-m", "fastslam", "demo", "--victoria", str(EXCERPT),
         "--max-time-s", "15", "--particles", "20", "--seed", "3", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    cfg = FilterConfig(particles=20, seed=3, association="unknown", **VICTORIA_FILTER)
    assert cfg.existence_miss > 0
    assert_same_run(out, run_filter(truncate(excerpt, 15.0), cfg, progress=False))
    assert json.loads((out / "metrics.json").read_text())["fixes_matched"] > 50


def test_the_robots_onboard_filter_uses_the_sources_gates(tmp_path, excerpt):
    """`python -m robot_agent --victoria --policy onboard` (and the deadline policy's fallback)
    filters with VICTORIA_FILTER, as `fastslam run --victoria` does."""
    out = tmp_path / "robot"
    done = subprocess.run(
        [sys.executable, "-m", "robot_agent", "--policy", "onboard",
         "--connect", f"tcp/127.0.0.1:{free_port()}", "--victoria", str(EXCERPT),
         "--max-time-s", "15", "--onboard-particles", "20", "--seed", "3",
         "--realtime-factor", "0", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    cfg = FilterConfig(particles=20, seed=3, association="unknown", **VICTORIA_FILTER)
    assert_same_run(out, run_filter(truncate(excerpt, 15.0), cfg, progress=False))
