"""The mapper's pieces: the candidate search (a range search in the landmark store) finds
exactly what a brute-force range test over every landmark finds, and the ancestry composition
used with staleness."""

import numpy as np

from cloud_mapper.service import _rows_through
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.mapping import CANDIDATE_SLACK_M, candidates
from fastslam.core.state import initial_state
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO


def brute_force_candidates(state, poses, reach):
    """Every particle's landmarks within `reach` of its position, in slot order."""
    mean, cov, used = state.landmarks.dense()
    d = mean - poses[:, None, :2]
    near = used & (np.einsum("psi,psi->ps", d, d) <= reach * reach)
    return [np.flatnonzero(row) for row in near], mean, cov


def test_candidates_are_exactly_the_landmarks_in_range():
    rec = simulate(load_scenario(SCENARIO), 4, max_time_s=120)
    cfg = FilterConfig(particles=30, seed=4, association="unknown")
    state = initial_state(rec.robot, cfg)
    reach = rec.robot.sensor.max_range_m + cfg.candidate_margin_m + CANDIDATE_SLACK_M
    checked = partial = 0
    for frame in rec.frames:
        state, _ = step(state, frame, rec.robot, cfg)
        if frame.seq % 200 == 0 and state.lm_count.max() > 3:
            # Ask from other places too, where only some landmarks are in reach.
            for shift in (0.0, 20.0, 60.0):
                poses = state.poses + np.array([shift, -shift, 0.0])
                got = candidates(state, poses, rec.robot.sensor, cfg.candidate_margin_m)
                want, mean, cov = brute_force_candidates(state, poses, reach)
                for p in range(state.particles):
                    k = len(want[p])
                    np.testing.assert_array_equal(got.slots[p, :k], want[p])
                    assert (got.slots[p, k:] == -1).all()
                    np.testing.assert_array_equal(got.mean[p, :k], mean[p, want[p]])
                    np.testing.assert_array_equal(got.cov[p, :k], cov[p, want[p]])
                    partial += 0 < k < state.lm_count[p]
                np.testing.assert_array_equal(got.count, state.lm_count)
                checked += 1
    assert checked >= 10
    assert partial > 0  # some searches found some landmarks and left others out


def test_rows_through_composes_ancestries_newest_last():
    a1 = np.array([0, 0, 2, 3])
    a2 = np.array([1, 3, 3, 0])
    # Particle i now descends from a2[i] after record 2, which descends from a1[a2[i]].
    np.testing.assert_array_equal(_rows_through([a1, a2], 4), a1[a2])
    np.testing.assert_array_equal(_rows_through([], 4), np.arange(4))
