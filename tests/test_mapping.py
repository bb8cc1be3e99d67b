"""The mapper's pieces: the candidate search (a range search in the landmark store) finds
exactly what a brute-force range test over every landmark finds, and the ancestry composition
used with staleness."""

import dataclasses

import numpy as np
import pytest

from cloud_mapper.slices import rows_through
from fastslam.core import association
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.mapping import CANDIDATE_SLACK_M, candidates, known_slices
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


def test_known_slices_hold_each_particles_landmark_and_zeros_elsewhere():
    """Where an observation is not associated (the particle lacks the landmark, it was
    pruned, the identity is new, repeated or below 0) its slice is zeros; elsewhere it is the
    particle's landmark, as the store holds it."""
    rec = simulate(load_scenario(SCENARIO), 2, max_time_s=60)
    cfg = FilterConfig(particles=30, seed=2)
    state = initial_state(rec.robot, cfg)
    for frame in rec.frames:
        state, _ = step(state, frame, rec.robot, cfg)
    # Remove landmarks 0 and 2 from every third particle (as pruning does): particles differ.
    rows = np.repeat(np.arange(0, state.particles, 3), 2)
    lost = np.tile([0, 2], rows.shape[0] // 2)
    gone = state.landmarks.write(
        rows, lost, np.zeros((rows.shape[0], 2)), np.zeros((rows.shape[0], 2, 2)),
        used=np.zeros(rows.shape[0], bool),
    )  # fmt: skip
    state = dataclasses.replace(state, landmarks=gone)
    mean, cov, used = state.landmarks.dense()
    ids = state.ids.ids_of_slots()
    z_ids = np.array([ids[0], 10**6, ids[0], -1, *ids[1:4]])
    got = known_slices(state, z_ids)
    slots = got.association.slots
    assert got.association.new.any() and got.association.associated.any()
    assert (~used[:, : len(ids)]).any(), "no particle lost a landmark: nothing is tested"
    for p in range(state.particles):
        for j in range(z_ids.shape[0]):
            if got.association.associated[p, j]:
                np.testing.assert_array_equal(got.mean[p, j], mean[p, slots[p, j]])
                np.testing.assert_array_equal(got.cov[p, j], cov[p, slots[p, j]])
            else:
                assert not got.mean[p, j].any() and not got.cov[p, j].any()


def test_rows_through_composes_ancestries_newest_last():
    a1 = np.array([0, 0, 2, 3])
    a2 = np.array([1, 3, 3, 0])
    # Particle i now descends from a2[i] after record 2, which descends from a1[a2[i]].
    np.testing.assert_array_equal(rows_through([a1, a2], 4), a1[a2])
    np.testing.assert_array_equal(rows_through([], 4), np.arange(4))


@pytest.mark.parametrize("z", [0, 1, 2, 5, association._FEW, association._FEW + 1, 200])
def test_first_uses_takes_each_identity_once_and_none_below_zero(z):
    """Both ways of computing it (a set for a frame's few identities, a sort for many) give
    each identity >= 0 its first observation in the frame and nothing else."""
    rng = np.random.default_rng(z)
    for _ in range(20):
        z_ids = rng.integers(-2, max(z // 2, 1) + 1, size=z)
        want = np.array([i >= 0 and i not in z_ids[:k] for k, i in enumerate(z_ids)], dtype=bool)
        np.testing.assert_array_equal(association.first_uses(z_ids), want)
