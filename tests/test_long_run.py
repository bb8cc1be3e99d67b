"""Long runs stay finite and sound: no NaN or inf, covariances positive semi-definite."""

from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.state import initial_state
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"


@pytest.mark.parametrize("association", ["known", "unknown"])
def test_two_loops_stay_finite(association):
    recording = simulate(load_scenario(SCENARIO), seed=8)
    robot = recording.robot
    cfg = FilterConfig(particles=40, seed=8, association=association)
    state = initial_state(robot, cfg)
    resamples = 0
    for frame in recording.frames:
        state, info = step(state, frame, robot, cfg)
        assert np.all(np.isfinite(info.estimate.mean)) and np.all(np.isfinite(info.weights))
        resamples += info.ancestors is not None
    assert resamples > 100
    for arr in (state.poses, state.pose_cov, state.log_w):
        assert np.all(np.isfinite(arr))
    for p in range(state.particles):
        slots, mean, cov = state.landmarks.particle(p)
        assert np.all(np.isfinite(mean))
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        if association == "known":
            assert len(slots) == len(recording.truth_landmarks) - 5  # 30 of 35 are seen
    assert np.all(np.linalg.eigvalsh(state.pose_cov) >= -1e-12)
