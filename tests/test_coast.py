"""Frames without observations from the anchor's moments (fastslam.core.coast), against the
moved set's own estimate frame by frame (fastslam.core.estimate.pose_estimate), for the three
motion models, from drawn sets (no covariance) and from sets with covariances."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fastslam.core.angles import wrap_angle
from fastslam.core.coast import (
    COAST_FRAMES,
    anchor_moments,
    catch_up,
    coast_estimate,
    coast_step,
    shown_poses,
    start_coast,
)
from fastslam.core.config import FilterConfig, MotionConfig
from fastslam.core.estimate import pose_estimate
from fastslam.core.filter import caught_up, step
from fastslam.core.motion import predict
from fastslam.core.state import initial_state
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"

ACKERMANN = {"encoder_offset_m": 0.76, "sensor_ahead_m": 3.78, "sensor_left_m": 0.5}


def motion_of(kind: str) -> MotionConfig:
    extra = ACKERMANN if kind == "ackermann" else {}
    return MotionConfig(kind=kind, wheelbase_m=2.83, control_std=(0.4, 0.08), **extra)


def particle_set(rng, p: int, with_cov: bool, heading: float):
    poses = np.column_stack(
        [rng.normal(10, 0.5, p), rng.normal(-5, 0.5, p), wrap_angle(rng.normal(heading, 0.3, p))]
    )
    a = rng.normal(size=(p, 3, 3))
    cov = 0.01 * a @ a.transpose(0, 2, 1) if with_cov else np.zeros((p, 3, 3))
    w = rng.random(p) ** 4  # uneven weights, as after a few observations
    return poses, cov, w / w.sum()


@pytest.mark.parametrize("kind", ["bicycle", "unicycle", "ackermann"])
@pytest.mark.parametrize("with_cov", [False, True])
@pytest.mark.parametrize("heading", [0.4, np.pi - 0.05])  # the mean heading near the wrap
def test_the_coast_estimate_is_the_moved_sets_estimate(kind, with_cov, heading):
    rng = np.random.default_rng(7)
    motion = motion_of(kind)
    poses, cov, w = particle_set(rng, 2000, with_cov, heading)
    coast = start_coast(anchor_moments(poses, cov, w))
    moved, moved_cov = poses, cov
    scale = 0.0
    for _ in range(12):
        control = np.array([rng.uniform(1.0, 4.0), rng.normal(0.0, 0.3)])
        dt_s = rng.uniform(0.02, 0.2)
        moved, moved_cov = predict(moved, moved_cov, control, dt_s, motion)
        coast = coast_step(coast, control, dt_s, motion)
        expected, got = pose_estimate(moved, moved_cov, w), coast_estimate(coast)
        np.testing.assert_allclose(got.mean[:2], expected.mean[:2], rtol=0, atol=1e-11)
        assert abs(wrap_angle(got.mean[2] - expected.mean[2])) < 1e-12
        scale = np.abs(expected.cov).max()
        np.testing.assert_allclose(got.cov, expected.cov, rtol=0, atol=1e-12 * scale)
        assert got.best == expected.best
    # It moved, and the covariance grew: the comparison was not of the anchor with itself.
    assert np.abs(moved[:, :2] - poses[:, :2]).max() > 1.0
    assert scale > np.abs(pose_estimate(poses, cov, w).cov).max()


@pytest.mark.parametrize("kind", ["bicycle", "unicycle", "ackermann"])
def test_catching_up_is_predicting_frame_by_frame(kind):
    """To rounding (the kernel turns each heading's cosine and sine instead of taking them
    again), and the same pass gives the same bits."""
    rng = np.random.default_rng(3)
    motion = motion_of(kind)
    poses, cov, w = particle_set(rng, 500, True, 1.0)
    coast = start_coast(anchor_moments(poses, cov, w))
    moved, moved_cov = poses, cov
    for _ in range(40):
        control, dt_s = np.array([3.0, rng.normal(0.0, 0.3)]), 0.025
        moved, moved_cov = predict(moved, moved_cov, control, dt_s, motion)
        coast = coast_step(coast, control, dt_s, motion)
    controls, dts = coast.controls()
    assert controls.shape == (40, 2) and coast.count == 40
    got, got_cov = catch_up(poses, cov, controls, dts, motion)
    np.testing.assert_allclose(got, moved, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got_cov, moved_cov, rtol=0, atol=1e-12 * np.abs(moved_cov).max())
    assert np.abs(got - poses).max() > 1.0
    again = catch_up(poses.copy(), cov.copy(), controls.copy(), dts.copy(), motion)
    np.testing.assert_array_equal(again[0], got)
    np.testing.assert_array_equal(again[1], got_cov)


def test_a_coast_shares_its_earlier_frames():
    """Each step is a new coast; the one before it is unchanged (states are values)."""
    rng = np.random.default_rng(4)
    motion = motion_of("unicycle")
    poses, cov, w = particle_set(rng, 50, False, 0.0)
    first = coast_step(start_coast(anchor_moments(poses, cov, w)), [1.0, 0.1], 0.1, motion)
    second = coast_step(first, [2.0, -0.1], 0.1, motion)
    assert first.count == 1 and second.count == 2
    np.testing.assert_array_equal(first.controls()[0], [[1.0, 0.1]])
    np.testing.assert_array_equal(second.controls()[0], [[1.0, 0.1], [2.0, -0.1]])
    assert not np.array_equal(first.sums, second.sums)


def test_the_live_view_moves_its_copy_to_where_the_set_is():
    """`shown_poses`, frame after frame (a coast caught up at COAST_FRAMES on the way), are
    the set's poses caught up (to rounding: one frame at a time against one pass)."""
    recording = simulate(load_scenario(SCENARIO), seed=2, max_steps=8 * 60)
    cfg = FilterConfig(particles=7, seed=1)
    motion = recording.robot.motion
    frames = [replace(f, z=f.z[:0], z_ids=f.z_ids[:0]) if 20 < i < 300 else f
              for i, f in enumerate(recording.frames)]  # fmt: skip
    state, shown, coasted = initial_state(recording.robot, cfg), None, 0
    for frame in frames:
        state, _ = step(state, frame, recording.robot, cfg)
        shown = shown_poses(shown, state.poses, state.pose_cov, state.coast, frame.control,
                            frame.dt_s, motion)  # fmt: skip
        np.testing.assert_allclose(shown, caught_up(state, motion).poses, rtol=0, atol=1e-9)
        coasted = max(coasted, state.coast.count if state.coast else 0)
    assert coasted == COAST_FRAMES
