"""The simulator against Bailey's fastslam2_sim.m semantics, recomputed independently here."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from fastslam.core import rng
from fastslam.sources.scenario import (
    ScenarioError,
    ScenarioSensor,
    load_scenario,
    parse_scenario,
)
from fastslam.sources.simulator import simulate, true_path, visible_landmarks

EXAMPLE = Path(__file__).parent / "data" / "example_webmap.json"
SEEDS = (1, 2)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(EXAMPLE)


@pytest.fixture(scope="module")
def runs(scenario):
    return {seed: simulate(scenario, seed) for seed in SEEDS}


@pytest.fixture(scope="module")
def path(scenario):
    return true_path(scenario)


def _frame_bytes(frame):
    return (
        frame.seq,
        frame.t_s,
        frame.dt_s,
        frame.control.tobytes(),
        frame.z.tobytes(),
        frame.z_ids.tobytes(),
        frame.z.shape,
    )


def _wrap(angle):
    # Independent of fastslam.core.angles: the angle of the unit complex number.
    return np.angle(np.exp(1j * np.asarray(angle)))


def _sigma_tolerances(n: int) -> tuple[float, float]:
    """5-sigma bounds for a sample mean (in stds) and a sample std (relative), n samples."""
    return 5.0 / math.sqrt(n), 5.0 / math.sqrt(2 * n)


def test_deterministic_for_a_seed(scenario, runs):
    again = simulate(scenario, SEEDS[0])
    first = runs[SEEDS[0]]
    assert len(again.frames) == len(first.frames)
    assert all(
        _frame_bytes(a) == _frame_bytes(b) for a, b in zip(again.frames, first.frames, strict=True)
    )
    assert again.truth_poses.tobytes() == first.truth_poses.tobytes()


def test_different_seed_different_noise_same_truth(scenario, runs):
    a, b = runs[SEEDS[0]], runs[SEEDS[1]]
    assert len(a.frames) == len(b.frames)
    assert a.truth_poses.tobytes() == b.truth_poses.tobytes()
    c = simulate(scenario, 2**63 + 5, max_time_s=100.0)
    np.testing.assert_array_equal(c.truth_poses, a.truth_poses[: len(c.truth_poses)])
    ca = np.array([f.control for f in a.frames])
    cb = np.array([f.control for f in b.frames])
    assert np.all(ca != cb)
    # Visibility comes from the truth; the noise on each observation is new.
    assert [len(f.z) for f in a.frames] == [len(f.z) for f in b.frames]
    np.testing.assert_array_equal(
        np.concatenate([f.z_ids for f in a.frames]), np.concatenate([f.z_ids for f in b.frames])
    )
    assert np.all(np.vstack([f.z for f in a.frames]) != np.vstack([f.z for f in b.frames]))


def test_truncated_run_is_a_prefix(scenario, runs):
    full = runs[SEEDS[0]]
    short = simulate(scenario, SEEDS[0], max_time_s=60.0)
    assert len(short.frames) == 2400  # 60 s / 0.025 s
    assert short.frames[-1].t_s == pytest.approx(60.0)
    head = full.frames[: len(short.frames)]
    assert all(_frame_bytes(a) == _frame_bytes(b) for a, b in zip(short.frames, head, strict=True))
    np.testing.assert_array_equal(short.truth_poses, full.truth_poses[:2400])
    assert len(simulate(scenario, 0, max_steps=10).frames) == 10
    assert len(simulate(scenario, 0, max_steps=50, max_time_s=0.5).frames) == 20
    empty = simulate(scenario, 0, max_steps=0)
    assert empty.frames == [] and empty.truth_poses.shape == (0, 3)


def test_recording_metadata(scenario, runs, path):
    rec = runs[SEEDS[0]]
    dt = scenario.vehicle.dt_controls_s
    assert rec.name == "example_webmap"
    assert rec.robot == scenario.robot_model()
    assert rec.truth_poses.shape == (len(rec.frames), 3)
    np.testing.assert_array_equal(rec.truth_poses, path.poses)
    np.testing.assert_array_equal(rec.truth_landmark_ids, np.arange(35))
    np.testing.assert_array_equal(rec.truth_landmarks, scenario.landmarks)
    for i, frame in enumerate(rec.frames):
        assert frame.seq == i
        assert frame.t_s == (i + 1) * dt
        assert frame.dt_s == dt
        assert frame.control.shape == (2,)
        assert frame.z.shape == (len(frame.z_ids), 2)
    assert path.complete


def test_truth_follows_predict_true(scenario, path):
    """One step of Bailey's predict_true from each previous true pose gives the next one."""
    v = scenario.vehicle
    dist = v.speed_mps * v.dt_controls_s
    prev = np.vstack([scenario.start_pose, path.poses[:-1]])
    g = path.steer_rad
    want = np.column_stack(
        [
            prev[:, 0] + dist * np.cos(g + prev[:, 2]),
            prev[:, 1] + dist * np.sin(g + prev[:, 2]),
            _wrap(prev[:, 2] + dist * np.sin(g) / v.wheelbase_m),
        ]
    )
    np.testing.assert_allclose(path.poses, want, rtol=0, atol=1e-9)
    assert np.all(np.abs(path.poses[:, 2]) <= math.pi)


def test_steering_limits(scenario, path):
    v = scenario.vehicle
    steps = np.diff(np.concatenate([[0.0], path.steer_rad]))
    assert np.all(np.abs(steps) <= v.max_steer_rate_radps * v.dt_controls_s * (1 + 1e-12))
    assert np.all(np.abs(path.steer_rad) <= v.max_steer_rad)
    # Both limits are actually reached on this path (they are not vacuous).
    assert np.isclose(np.abs(path.steer_rad).max(), v.max_steer_rad)
    assert np.isclose(np.abs(steps).max(), v.max_steer_rate_radps * v.dt_controls_s)


def _visits(positions: np.ndarray, waypoint: np.ndarray, radius_m: float) -> int:
    """Number of separate entries of the path into the waypoint's disc."""
    inside = np.linalg.norm(positions - waypoint, axis=1) < radius_m
    return int(inside[0]) + int(np.count_nonzero(inside[1:] & ~inside[:-1]))


@pytest.mark.parametrize("loops", [1, 2, 3])
def test_path_visits_every_waypoint_loops_times(scenario, loops):
    s = dataclasses.replace(scenario, loops=loops)
    p = true_path(s)
    assert p.complete
    at = s.vehicle.at_waypoint_m
    # Bailey tests the pose before each step's motion: prepend the start pose.
    positions = np.vstack([s.start_pose[:2], p.poses[:, :2]])
    dist = np.linalg.norm(positions[:, None, :] - s.waypoints[None], axis=2)  # (T+1, W)
    for w in range(len(s.waypoints)):
        assert _visits(positions, s.waypoints[w], at) >= loops
    # ... and in order: waypoint 0, 1, ..., W-1, `loops` times over.
    t = 0
    for _ in range(loops):
        for w in range(len(s.waypoints)):
            hits = np.flatnonzero(dist[t:, w] < at)
            assert hits.size, f"waypoint {w} not reached after step {t}"
            t += int(hits[0]) + 1
    # The run ends one step after the last waypoint is reached (Bailey's `while iwp ~= 0`).
    assert t == len(positions) - 1
    assert dist[-2, -1] < at


def test_loop_count_scales_the_run(scenario):
    one = len(true_path(dataclasses.replace(scenario, loops=1)).poses)
    two = len(true_path(scenario).poses)
    assert 1.8 * one < two < 2.2 * one


def _line_scenario(waypoints, loops=1, **vehicle):
    return parse_scenario(
        {"landmarks": [[0.0, 50.0]], "waypoints": waypoints, "loops": loops, "vehicle": vehicle},
        "line",
    )


def test_straight_line_and_end_of_path_order():
    # Waypoint dead ahead; 0.075 m per step; reached when 10.03 - 0.075 k < 1, i.e. k = 121
    # (checked before the step's motion); that step still executes: 122 steps.
    p = true_path(_line_scenario([[10.03, 0.0]]))
    assert len(p.poses) == 122
    assert np.all(p.steer_rad == 0.0)
    np.testing.assert_allclose(p.poses[-1], [122 * 0.075, 0.0, 0.0], atol=1e-9)
    # Two loops of a single waypoint: step 121 wraps round to waypoint 0 with G unchanged,
    # step 122 finds it still within 1 m and finishes: Bailey's order of operations.
    assert len(true_path(_line_scenario([[10.03, 0.0]], loops=2)).poses) == 123


def test_steering_ramps_at_the_rate_limit():
    s = _line_scenario([[0.0, 60.0]])
    p = true_path(s)
    rate = s.vehicle.max_steer_rate_radps * s.vehicle.dt_controls_s
    ramp = np.minimum(rate * np.arange(1, 101), s.vehicle.max_steer_rad)
    np.testing.assert_allclose(p.steer_rad[:40], ramp[:40], rtol=0, atol=1e-12)
    assert p.steer_rad[59:100].max() == pytest.approx(s.vehicle.max_steer_rad)


def test_unreachable_waypoint_is_an_error():
    # Inside the 6.9 m turning circle, 3 m from it: the vehicle circles it for ever.
    s = _line_scenario([[0.0, 3.0]], at_waypoint_m=0.5)
    with pytest.raises(ScenarioError, match=r"waypoints\[0\]: not reached") as info:
        true_path(s)
    assert info.value.field == "waypoints[0]"
    assert len(true_path(s, max_steps=1000).poses) == 1000  # a step limit is not an error


def test_controls_are_truth_plus_configured_noise(scenario, runs, path):
    std = np.array([scenario.control_noise.speed_std_mps, scenario.control_noise.steer_std_rad])
    truth = np.column_stack([np.full(len(path.steer_rad), path.speed_mps), path.steer_rad])
    errors = np.vstack([np.array([f.control for f in runs[s].frames]) - truth for s in SEEDS])
    n = len(errors)
    mean_tol, std_tol = _sigma_tolerances(n)
    assert np.all(np.abs(errors.mean(axis=0)) < mean_tol * std)
    np.testing.assert_allclose(errors.std(axis=0), std, rtol=std_tol)
    assert abs(np.corrcoef(errors.T)[0, 1]) < 5.0 / math.sqrt(n)
    # Exactly the specified draws: normals(seed, SIM_CONTROL, step=seq, index=[0], 2).
    rec = runs[SEEDS[0]]
    for seq in (0, 1, 1234, len(rec.frames) - 1):
        noise = rng.normals(SEEDS[0], rng.Stream.SIM_CONTROL, seq, [0], 2)[0]
        np.testing.assert_allclose(rec.frames[seq].control, truth[seq] + std * noise, atol=1e-15)


def _true_range_bearing(pose, landmarks):
    dx = landmarks[:, 0] - pose[0]
    dy = landmarks[:, 1] - pose[1]
    return np.sqrt(dx**2 + dy**2), _wrap(np.arctan2(dy, dx) - pose[2])


def test_observation_schedule_and_visibility(scenario, runs):
    every = scenario.observe_every
    max_range, half_fov = scenario.sensor.max_range_m, scenario.sensor.fov_rad / 2
    rec = runs[SEEDS[0]]
    observed = 0
    for frame in rec.frames:
        if (frame.seq + 1) % every:
            assert len(frame.z) == 0, "observation off the schedule"
            continue
        r, b = _true_range_bearing(rec.truth_poses[frame.seq], scenario.landmarks)
        inside = (r <= max_range) & (np.abs(b) <= half_fov)
        # Tolerate landmarks within rounding of a boundary either way.
        borderline = (np.abs(r - max_range) < 1e-9) | (np.abs(np.abs(b) - half_fov) < 1e-9)
        ids = frame.z_ids
        assert np.all(np.diff(ids) > 0), "landmarks not in index order"
        seen = np.zeros(len(scenario.landmarks), dtype=bool)
        seen[ids] = True
        assert np.all(seen[inside & ~borderline]), "a visible landmark was not observed"
        assert not np.any(seen[~inside & ~borderline]), "an invisible landmark was observed"
        observed += len(ids)
    assert observed > 1000


def test_observation_noise(scenario, runs):
    sensor = scenario.sensor
    std = np.array([sensor.range_std_m, sensor.bearing_std_rad])
    errors = []
    for seed in SEEDS:
        rec = runs[seed]
        for frame in rec.frames:
            if len(frame.z) == 0:
                continue
            r, b = _true_range_bearing(rec.truth_poses[frame.seq], scenario.landmarks[frame.z_ids])
            errors.append(np.column_stack([frame.z[:, 0] - r, _wrap(frame.z[:, 1] - b)]))
    errors = np.vstack(errors)
    n = len(errors)
    mean_tol, std_tol = _sigma_tolerances(n)
    assert np.all(np.abs(errors.mean(axis=0)) < mean_tol * std)
    np.testing.assert_allclose(errors.std(axis=0), std, rtol=std_tol)
    # Exactly the specified draws: normals(seed, SIM_OBSERVATION, step=seq, index=ids, 2).
    rec = runs[SEEDS[0]]
    frames = [f for f in rec.frames if len(f.z) >= 2][:5]
    assert frames
    for frame in frames:
        noise = rng.normals(SEEDS[0], rng.Stream.SIM_OBSERVATION, frame.seq, frame.z_ids, 2)
        r, b = _true_range_bearing(rec.truth_poses[frame.seq], scenario.landmarks[frame.z_ids])
        np.testing.assert_allclose(frame.z - np.column_stack([r, b]), std * noise, atol=1e-9)


def test_outputs_are_read_only(runs):
    rec = runs[SEEDS[0]]
    frame = next(f for f in rec.frames if len(f.z))
    for array in (rec.truth_poses, rec.truth_landmarks, frame.control, frame.z, frame.z_ids):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0


def test_example_run_size(scenario, runs):
    rec = runs[SEEDS[0]]
    scheduled = [f for f in rec.frames if (f.seq + 1) % scenario.observe_every == 0]
    with_obs = [f for f in scheduled if len(f.z)]
    print(
        f"\nexample_webmap, {scenario.loops} loops: {len(rec.frames)} control steps, "
        f"{len(scheduled)} observation frames ({len(with_obs)} with a landmark in view), "
        f"{np.mean([len(f.z) for f in scheduled]):.3f} landmarks per observation frame"
    )
    assert len(scheduled) == len(rec.frames) // scenario.observe_every
    # 2 loops of ~635 m plus the 43 m approach, at 0.075 m a step, plus the turns.
    assert 17_000 < len(rec.frames) < 18_000


@pytest.mark.parametrize("fov", [math.pi, 2 * math.pi, 1.0])
def test_visibility_through_the_grid_equals_testing_every_landmark(fov):
    """The grid only chooses which landmarks to test: the visible set is the brute-force one,
    landmarks on the range boundary included."""
    gen = np.random.default_rng(3)
    landmarks = gen.uniform(-200, 200, (4000, 2))
    poses = np.column_stack([gen.uniform(-220, 220, (300, 2)), gen.uniform(-4, 4, 300)])
    sensor = ScenarioSensor(max_range_m=30.0, fov_rad=fov)
    # Some landmarks exactly 30 m ahead of a pose.
    ahead = poses[:20, :2] + 30.0 * np.column_stack([np.cos(poses[:20, 2]), np.sin(poses[:20, 2])])
    landmarks = np.concatenate([landmarks, ahead])
    rows, ids, range_m, bearing = visible_landmarks(poses, landmarks, sensor)
    dx = landmarks[None, :, 0] - poses[:, None, 0]
    dy = landmarks[None, :, 1] - poses[:, None, 1]
    full_range = np.hypot(dx, dy)
    full_bearing = (np.arctan2(dy, dx) - poses[:, None, 2] + np.pi) % (2 * np.pi) - np.pi
    visible = (full_range <= 30.0) & (np.abs(full_bearing) <= fov / 2)
    want_rows, want_ids = np.nonzero(visible)
    assert want_rows.size > 500
    np.testing.assert_array_equal(rows, want_rows)
    np.testing.assert_array_equal(ids, want_ids)
    np.testing.assert_array_equal(range_m, full_range[want_rows, want_ids])
    np.testing.assert_array_equal(bearing, full_bearing[want_rows, want_ids])
