"""The MRCLAM Dataset 6 reader: checked against the raw files, synthetic runs and the README."""

from __future__ import annotations

import bisect
import logging
import re
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import MotionConfig, RobotModel
from fastslam.sources.mrclam import (
    MRCLAM_ROBOT_MODEL,
    estimate_control_noise,
    estimate_noise,
    interpolate_poses,
    load_mrclam,
    robust_std,
)

EXCERPT = Path(__file__).parent / "data" / "mrclam6_excerpt"
FULL = Path(__file__).parents[1] / ".." / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6"
# Unaligned dead-reckoning ATE from the dataset README, robots 1-5.
README_ATE_M = {1: 2.62, 2: 2.96, 3: 4.16, 4: 1.83, 5: 1.77}

needs_full = pytest.mark.skipif(
    not FULL.is_dir(), reason=f"full MRCLAM Dataset 6 not found at {FULL.resolve()}"
)


def raw_rows(path: Path) -> list[list[str]]:
    """The data rows of an MRCLAM file as strings, read without numpy."""
    with open(path) as f:
        return [line.split() for line in f if line.strip() and not line.startswith("#")]


def dead_reckon(recording) -> np.ndarray:
    """Unicycle integration `(T, 3)` of the frames' controls from the initial pose.

    Each step moves along the heading before the step, as the filter's prediction does.
    """
    dt = np.array([f.dt_s for f in recording.frames])
    v, w = np.array([f.control for f in recording.frames]).T
    x0, y0, phi0 = recording.robot.initial_pose
    phi_after = phi0 + np.cumsum(w * dt)
    phi_before = np.concatenate([[phi0], phi_after[:-1]])
    x = x0 + np.cumsum(v * dt * np.cos(phi_before))
    y = y0 + np.cumsum(v * dt * np.sin(phi_before))
    return np.column_stack([x, y, phi_after])


def unaligned_ate_m(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Position RMSE over the rows where ground truth exists, without alignment."""
    ok = ~np.isnan(truth[:, 0])
    return float(np.sqrt(np.mean(np.sum((estimate[ok, :2] - truth[ok, :2]) ** 2, axis=1))))


@pytest.fixture(scope="module")
def excerpt():
    return load_mrclam(EXCERPT, 1)


@pytest.fixture(scope="module")
def first_gt_time_s() -> float:
    return float(raw_rows(EXCERPT / "Robot1_Groundtruth.dat")[0][0])


# --- the excerpt (always available) -------------------------------------------------------


def test_frames_are_time_ordered_and_dts_sum_to_the_span(excerpt, first_gt_time_s):
    t = np.array([f.t_s for f in excerpt.frames])
    dt = np.array([f.dt_s for f in excerpt.frames])
    assert [f.seq for f in excerpt.frames] == list(range(len(excerpt.frames)))
    assert np.all(np.diff(t) > 0)
    assert np.all(dt >= 0)
    assert t[0] >= first_gt_time_s
    assert dt[0] == pytest.approx(t[0] - first_gt_time_s, abs=1e-6)
    assert dt.sum() == pytest.approx(t[-1] - first_gt_time_s, abs=1e-6)
    np.testing.assert_allclose(dt[1:], np.diff(t), atol=1e-9)


def test_one_frame_per_distinct_odometry_or_measurement_time(excerpt, first_gt_time_s):
    times = {float(r[0]) for r in raw_rows(EXCERPT / "Robot1_Odometry.dat")}
    times |= {float(r[0]) for r in raw_rows(EXCERPT / "Robot1_Measurement.dat")}
    expected = sorted(t for t in times if t >= first_gt_time_s)
    assert [f.t_s for f in excerpt.frames] == expected


def test_observations_are_landmarks_only(excerpt):
    ids = np.concatenate([f.z_ids for f in excerpt.frames])
    assert ids.size > 0
    assert np.all((ids >= 6) & (ids <= 20))
    for f in excerpt.frames:
        assert f.z.shape == (len(f.z_ids), 2)


def test_observations_match_the_raw_file_looked_up_with_a_dict(excerpt, first_gt_time_s):
    subject_of = {int(b): int(s) for s, b in raw_rows(EXCERPT / "Barcodes.dat")}
    expected = defaultdict(list)
    for t, barcode, r, b in raw_rows(EXCERPT / "Robot1_Measurement.dat"):
        subject = subject_of.get(int(barcode), -1)
        if 6 <= subject <= 20 and float(t) >= first_gt_time_s:
            expected[float(t)].append((subject, float(r), float(b)))
    got = {
        f.t_s: [(int(i), float(r), float(b)) for i, (r, b) in zip(f.z_ids, f.z, strict=True)]
        for f in excerpt.frames
        if len(f.z_ids)
    }
    assert sum(len(v) for v in got.values()) == sum(len(v) for v in expected.values()) > 0
    assert got == dict(expected)


def test_control_is_the_command_in_effect_during_the_interval(excerpt, first_gt_time_s):
    odometry = [
        (float(t), float(v), float(w)) for t, v, w in raw_rows(EXCERPT / "Robot1_Odometry.dat")
    ]
    odometry_t = [t for t, _, _ in odometry]
    previous_s = first_gt_time_s
    for frame in excerpt.frames:
        # The last command at or before the start of the interval, in file order.
        i = bisect.bisect_right(odometry_t, previous_s) - 1
        expected = (0.0, 0.0) if i < 0 else odometry[i][1:]
        assert tuple(frame.control) == expected
        previous_s = frame.t_s
    assert excerpt.frames[0].control.tolist() == [0.0, 0.0]


def test_initial_pose_is_the_first_ground_truth_row(excerpt):
    first = tuple(float(v) for v in raw_rows(EXCERPT / "Robot1_Groundtruth.dat")[0][1:4])
    assert excerpt.robot.initial_pose == first


def test_truth_interpolation_is_exact_at_ground_truth_samples(excerpt):
    gt = np.array(raw_rows(EXCERPT / "Robot1_Groundtruth.dat"), dtype=float)
    assert np.all((gt[:, 3] >= -np.pi) & (gt[:, 3] < np.pi))  # else wrapping would change them
    np.testing.assert_array_equal(interpolate_poses(gt[:, 0], gt[:, 1:], gt[:, 0]), gt[:, 1:])
    # Frames that fall on a ground-truth sample get that sample.
    row_of = {t: k for k, t in enumerate(gt[:, 0])}
    shared = [(k, row_of[f.t_s]) for k, f in enumerate(excerpt.frames) if f.t_s in row_of]
    assert shared
    for k, row in shared:
        np.testing.assert_array_equal(excerpt.truth_poses[k], gt[row, 1:])
    assert excerpt.truth_poses.shape == (len(excerpt.frames), 3)


def test_truth_interpolation_between_samples_and_outside_the_span():
    t = np.array([0.0, 1.0, 3.0])
    poses = np.array([[0.0, 0.0, 3.1], [1.0, 2.0, -3.1], [3.0, 2.0, -3.0]])
    got = interpolate_poses(t, poses, [-0.1, 0.25, 0.5, 2.0, 3.0, 3.1])
    assert np.all(np.isnan(got[[0, 5]]))
    np.testing.assert_allclose(got[1, :2], [0.25, 0.5])
    # Heading goes the short way across +-pi (0.083 rad), not the long way (6.2 rad).
    assert got[1, 2] == pytest.approx(3.1 + 0.25 * (2 * np.pi - 6.2))
    assert got[2, 2] == pytest.approx(-np.pi)  # pi wraps to -pi: the range is [-pi, pi)
    np.testing.assert_allclose(got[3], [2.0, 2.0, -3.05])
    np.testing.assert_array_equal(got[4], poses[2])
    assert np.all((got[1:5, 2] >= -np.pi) & (got[1:5, 2] < np.pi))


def test_truth_landmarks_are_subjects_6_to_20(excerpt):
    rows = {
        int(r[0]): (float(r[1]), float(r[2]))
        for r in raw_rows(EXCERPT / "Landmark_Groundtruth.dat")
    }
    assert excerpt.truth_landmark_ids.tolist() == list(range(6, 21))
    assert excerpt.truth_landmarks.shape == (15, 2)
    for subject, xy in zip(excerpt.truth_landmark_ids, excerpt.truth_landmarks, strict=True):
        assert tuple(xy) == rows[int(subject)]


def test_robot_model_and_name(excerpt):
    assert excerpt.name == "mrclam6-robot1"
    assert excerpt.robot.motion == MRCLAM_ROBOT_MODEL.motion
    assert excerpt.robot.motion.kind == "unicycle"
    assert excerpt.robot.sensor == MRCLAM_ROBOT_MODEL.sensor
    given = RobotModel(motion=MotionConfig(kind="unicycle", control_std=(0.1, 0.2)))
    rec = load_mrclam(EXCERPT, 1, robot_model=given)
    assert rec.robot.motion == given.motion
    assert rec.robot.initial_pose == excerpt.robot.initial_pose


def test_sensor_model_covers_the_observations(excerpt):
    z = np.concatenate([f.z for f in excerpt.frames])
    sensor = MRCLAM_ROBOT_MODEL.sensor
    assert np.all(z[:, 0] <= sensor.max_range_m)
    assert np.all(np.abs(z[:, 1]) <= 0.5 * sensor.fov_rad)


def test_dropped_robot_measurements_are_logged(caplog):
    with caplog.at_level(logging.INFO, logger="fastslam.sources.mrclam"):
        load_mrclam(EXCERPT, 1)
    # 17 measurements of barcode 14 and 14 of barcode 41 (robots 2 and 3) in the excerpt.
    assert "dropped 31 of other robots" in caplog.text


def test_bad_robot_and_missing_file(tmp_path):
    for robot in (0, 6, -1):
        with pytest.raises(ValueError, match="robot"):
            load_mrclam(EXCERPT, robot)
    for name in ("Robot1_Measurement.dat", "Barcodes.dat"):
        directory = tmp_path / name
        shutil.copytree(EXCERPT, directory)
        (directory / name).unlink()
        with pytest.raises(FileNotFoundError, match=re.escape(name)):
            load_mrclam(directory, 1)
    with pytest.raises(FileNotFoundError, match=r"Robot2_Odometry\.dat"):
        load_mrclam(EXCERPT, 2)


def _damaged(tmp_path: Path, name: str, edit) -> Path:
    """A copy of the excerpt with the records of `name` changed by `edit(lines) -> lines`."""
    directory = tmp_path / "damaged"
    shutil.copytree(EXCERPT, directory)
    path = directory / name
    lines = path.read_text().splitlines()
    header = [x for x in lines if x.startswith("#")]
    path.write_text("\n".join(header + edit([x for x in lines if not x.startswith("#")])) + "\n")
    return directory


@pytest.mark.parametrize(
    ("name", "edit", "message"),
    [
        (
            "Robot1_Odometry.dat",
            lambda rows: [*rows[:100], rows[100].split()[0], *rows[101:]],
            r"Robot1_Odometry\.dat: not a table of numbers",
        ),
        (
            "Robot1_Measurement.dat",
            lambda rows: [rows[2], rows[0], *rows[3:]],
            r"Robot1_Measurement\.dat: time goes back at record 2",
        ),
        (
            "Robot1_Groundtruth.dat",
            lambda rows: [*rows[:5], rows[5].replace(rows[5].split()[1], "nan", 1), *rows[6:]],
            r"Robot1_Groundtruth\.dat: record 6 has a value that is not finite",
        ),
    ],
    ids=["truncated-row", "time-backwards", "nan"],
)
def test_damaged_files_are_rejected_naming_the_file_and_record(tmp_path, name, edit, message):
    with pytest.raises(ValueError, match=message):
        load_mrclam(_damaged(tmp_path, name, edit), 1)


# --- synthetic runs in the MRCLAM file format ---------------------------------------------


def write_synthetic(directory: Path, rng: np.random.Generator, range_noise_m: float = 0.0):
    """A robot on a circle (v 0.2 m/s, w 0.1 rad/s) with exact odometry and measurements.

    Returns the landmarks `(15, 2)`. Ground truth at 100 Hz over 20 s; the robot stands still
    for the first second, then odometry runs at 50 Hz for 24 s (past the end of ground truth);
    range-bearing of every landmark at 5 Hz, plus a measurement of robot 2.
    """
    v_mps, w_radps, t0 = 0.2, 0.1, 1000.0
    header = "# synthetic\n# in the MRCLAM format\n"

    def pose(t):
        s = np.maximum(np.asarray(t) - t0 - 1.0, 0.0)
        phi = 0.3 + w_radps * s
        radius = v_mps / w_radps
        x = 1.0 + radius * (np.sin(phi) - np.sin(0.3))
        y = -1.0 - radius * (np.cos(phi) - np.cos(0.3))
        return np.column_stack([x, y, (phi + np.pi) % (2 * np.pi) - np.pi])

    def save(name, rows, fmt):
        np.savetxt(directory / name, rows, fmt=fmt, delimiter=" \t ", header=header, comments="")

    gt_t = t0 + np.arange(2001) * 0.01
    save("Robot1_Groundtruth.dat", np.column_stack([gt_t, pose(gt_t)]), ["%.3f"] + 3 * ["%.9f"])
    od_t = t0 + 1.0 + np.arange(1200) * 0.02
    commands = np.full((1200, 2), [v_mps, w_radps])
    save("Robot1_Odometry.dat", np.column_stack([od_t, commands]), "%.3f")
    subjects = np.arange(6, 21)
    landmarks = np.column_stack([subjects, rng.uniform(-5, 5, (15, 2)), np.zeros((15, 2))])
    save("Landmark_Groundtruth.dat", landmarks, ["%d", "%.8f", "%.8f", "%.8f", "%.8f"])
    barcodes = np.column_stack([np.arange(1, 21), 100 + np.arange(1, 21)])
    save("Barcodes.dat", barcodes, "%d")
    rows = []
    for t in t0 + 1.5 + np.arange(90) * 0.2:
        x, y, phi = pose(t)[0]
        dx, dy = landmarks[:, 1] - x, landmarks[:, 2] - y
        ranges = np.hypot(dx, dy) + range_noise_m * rng.standard_normal(15)
        bearings = (np.arctan2(dy, dx) - phi + np.pi) % (2 * np.pi) - np.pi
        rows += [[t, 100 + s, r, b] for s, r, b in zip(subjects, ranges, bearings, strict=True)]
        rows.append([t, 102, 1.0, 0.0])  # robot 2: dropped
    save("Robot1_Measurement.dat", np.array(rows), ["%.3f", "%d", "%.9f", "%.9f"])
    return landmarks[:, 1:3]


def test_synthetic_run_dead_reckons_onto_the_truth(tmp_path):
    landmarks = write_synthetic(tmp_path, np.random.default_rng(1))
    rec = load_mrclam(tmp_path, 1)
    assert sum(len(f.z) for f in rec.frames) == 90 * 15
    np.testing.assert_allclose(rec.truth_landmarks, landmarks, atol=1e-8)
    # Zero control until the first command while the robot stands still, then exact commands.
    # (Euler steps of 20 ms along a 2 m radius drift by ~4 mm; the command at the frame's own
    # time instead would move the robot 0.2 m during its first, standing second.)
    assert unaligned_ate_m(dead_reckon(rec), rec.truth_poses) < 0.01
    assert np.all(np.isnan(rec.truth_poses[[f.t_s > 1020.0 for f in rec.frames]]))


def test_estimate_noise_is_zero_on_exact_data_and_finds_added_noise(tmp_path):
    exact, noisy = tmp_path / "exact", tmp_path / "noisy"
    exact.mkdir()
    noisy.mkdir()
    write_synthetic(exact, np.random.default_rng(2))
    est = estimate_noise(exact, robots=(1,))
    # Left: chord versus arc over the window and the 1 ms time format.
    assert est.speed_std_mps < 1e-3 and abs(est.speed_bias_mps) < 1e-3
    assert est.yaw_rate_std_radps < 1e-3 and abs(est.yaw_rate_bias_radps) < 1e-3
    assert est.range_std_m < 1e-3 and est.bearing_std_rad < 1e-3
    assert est.n_measurements == 90 * 15
    write_synthetic(noisy, np.random.default_rng(3), range_noise_m=0.1)
    assert estimate_noise(noisy, robots=(1,)).range_std_m == pytest.approx(0.1, rel=0.15)


def test_robust_std_ignores_outliers():
    e = np.random.default_rng(4).normal(0.0, 0.5, 20000)
    e[:500] = 100.0
    assert robust_std(e) == pytest.approx(0.5, rel=0.05)


# --- the full dataset ---------------------------------------------------------------------


@needs_full
@pytest.mark.parametrize("robot", sorted(README_ATE_M))
def test_dead_reckoning_ate_matches_the_readme(robot):
    rec = load_mrclam(FULL, robot)
    assert unaligned_ate_m(dead_reckon(rec), rec.truth_poses) == pytest.approx(
        README_ATE_M[robot], abs=0.05
    )


@needs_full
def test_robot_model_constants_are_the_estimate():
    est = estimate_noise(FULL)
    model = MRCLAM_ROBOT_MODEL
    np.testing.assert_allclose(
        [model.sensor.range_std_m, model.sensor.bearing_std_rad],
        [est.range_std_m, est.bearing_std_rad],
        rtol=0.02,
    )
    controls = estimate_control_noise(FULL, window_s=model.motion.noise_window_s)
    np.testing.assert_allclose(
        model.motion.control_std,
        [controls["speed_std_mps"], controls["yaw_rate_std_radps"]],
        rtol=0.04,
    )
    assert est.max_range_m <= model.sensor.max_range_m
    assert est.max_abs_bearing_rad <= 0.5 * model.sensor.fov_rad
