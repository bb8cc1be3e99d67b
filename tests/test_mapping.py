"""The mapper's pieces: the candidate search's boxes only skip slots the exact range test
would drop, and the ancestry composition used with staleness."""

from dataclasses import replace

import numpy as np

from cloud_mapper.service import _rows_through
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.mapping import candidates
from fastslam.core.state import initial_state
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO


def test_boxes_skip_only_what_the_range_test_drops():
    rec = simulate(load_scenario(SCENARIO), 4, max_time_s=120)
    cfg = FilterConfig(particles=30, seed=4, association="unknown")
    state = initial_state(rec.robot, cfg)
    checked = 0
    for frame in rec.frames:
        state, _ = step(state, frame, rec.robot, cfg)
        if frame.seq % 200 == 0 and state.lm_count.max() > 3:
            # Ask from other places too, where only some landmarks are in reach.
            for shift in (0.0, 20.0, 60.0):
                poses = state.poses + np.array([shift, -shift, 0.0])
                fast = candidates(state, poses, rec.robot.sensor, cfg.candidate_margin_m)
                full = candidates(
                    replace(state, lm_box=None), poses, rec.robot.sensor, cfg.candidate_margin_m
                )
                np.testing.assert_array_equal(fast.slots, full.slots)
                np.testing.assert_array_equal(fast.mean, full.mean)
                np.testing.assert_array_equal(fast.cov, full.cov)
                checked += 1
    assert checked >= 10
    # The boxes hold every particle's landmark.
    m = state.lm_count.max()
    for p in range(state.particles):
        mu = state.lm_mean[p, : state.lm_count[p]]
        assert np.all(state.lm_box[: len(mu), 0] <= mu) and np.all(mu <= state.lm_box[: len(mu), 1])
    assert m > 5


def test_rows_through_composes_ancestries_newest_last():
    a1 = np.array([0, 0, 2, 3])
    a2 = np.array([1, 3, 3, 0])
    # Particle i now descends from a2[i] after record 2, which descends from a1[a2[i]].
    np.testing.assert_array_equal(_rows_through([a1, a2], 4), a1[a2])
    np.testing.assert_array_equal(_rows_through([], 4), np.arange(4))
