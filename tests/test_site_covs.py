"""A run's landmark covariances as it hands them to a site, with the map's inherited error
(fastslam.core.consider.site_covs): the three share rules against a hand computation, their
bounds on random matrices, landmarks without an inherited covariance left alone, and a run's
final consider state (RunResult.map_error, .sighted) against its frames."""

from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import FilterConfig
from fastslam.core.consider import MapError, placed_error, site_covs
from fastslam.core.state import PriorMap
from fastslam.evaluation.runner import run_filter
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SCENARIO = Path(__file__).parent / "data" / "example_webmap.json"


def error_of(ids, position_covs):
    """A MapError whose landmarks `ids` inherited `position_covs (K, 2, 2)` (heading row and
    column: something the merge must not read)."""
    a = np.zeros((len(ids), 3, 3))
    a[:, :2, :2] = position_covs
    a[:, 2, 2] = 7.0
    a[:, :2, 2] = a[:, 2, :2] = 0.3
    order = np.argsort(ids)
    return MapError(np.asarray(ids, np.int64)[order], a[order], np.zeros((3, 3)))


def test_the_shares_by_hand():
    c = np.array([np.diag([0.01, 0.04]), np.diag([0.01, 1.0]), np.diag([2.0, 2.0])])
    a = np.array([np.diag([1.0, 0.25]), np.diag([1.0, 0.25]), np.diag([1.0, 0.25])])
    error = error_of([4, 9, 2], a)
    ids = np.array([4, 9, 2])
    # lost: 1 - 0.05 / 1.25 = 0.96; 1 - 1.01 / 1.25 = 0.192; 4 > 1.25: nothing.
    np.testing.assert_allclose(
        site_covs(ids, c, error, "lost"),
        [np.diag([0.97, 0.28]), np.diag([0.202, 1.048]), np.diag([2.0, 2.0])],
        atol=1e-12,
    )
    np.testing.assert_allclose(site_covs(ids, c, error, "whole"), c + a, atol=1e-12)
    # max, per axis here (both diagonal): the larger of the two.
    np.testing.assert_allclose(
        site_covs(ids, c, error, "max"),
        [np.diag([1.0, 0.25]), np.diag([1.0, 1.0]), np.diag([2.0, 2.0])],
        atol=1e-12,
    )


def test_max_of_two_turned_ellipses_by_hand():
    """C long along x, A long along the diagonal: in C's whitened basis (C = I here) the
    upper bound is A's eigenvalues clipped from below at 1, in A's eigenvectors."""
    c = np.eye(2)[None]
    u = np.array([[1.0, 1.0], [-1.0, 1.0]]) / np.sqrt(2.0)
    a = (u @ np.diag([4.0, 0.5]) @ u.T)[None]
    got = site_covs(np.array([3]), c, error_of([3], a), "max")
    np.testing.assert_allclose(got[0], u @ np.diag([4.0, 1.0]) @ u.T, atol=1e-12)


def random_spd(rng, n, scale):
    m = rng.normal(size=(n, 2, 2)) * np.sqrt(scale)[:, None, None]
    return m @ np.swapaxes(m, 1, 2) + 1e-6 * np.eye(2)


def test_the_bounds_on_random_matrices():
    """lost: the trace is the larger of the two traces (what the particles hold counts
    once); max: at least C and at least A in every direction, and no more than C + A."""
    rng = np.random.default_rng(3)
    n = 400
    c = random_spd(rng, n, 10.0 ** rng.uniform(-4, 1, n))
    a = random_spd(rng, n, 10.0 ** rng.uniform(-4, 1, n))
    ids = np.arange(n)
    error = error_of(ids, a)
    lost = site_covs(ids, c, error, "lost")
    tr = np.trace
    np.testing.assert_allclose(
        tr(lost, axis1=1, axis2=2),
        np.maximum(tr(c, axis1=1, axis2=2), tr(a, axis1=1, axis2=2)),
        rtol=1e-12,
    )
    assert (tr(a, axis1=1, axis2=2) > tr(c, axis1=1, axis2=2)).sum() > 100  # both cases met
    assert (tr(a, axis1=1, axis2=2) < tr(c, axis1=1, axis2=2)).sum() > 100
    top = site_covs(ids, c, error, "max")
    scale = np.linalg.eigvalsh(c + a)[:, -1:]
    for low in (c, a):
        assert (np.linalg.eigvalsh(top - low) >= -1e-9 * scale).all()
    assert (np.linalg.eigvalsh(c + a - top) >= -1e-9 * scale).all()
    # Not trivially C + A: where one ellipse holds the other, the bound is the larger one.
    assert np.abs(top - (c + a)).max() > 1e-3


def test_landmarks_without_an_inherited_covariance_keep_the_mixture():
    c = np.stack([np.eye(2) * 0.01 * (k + 1) for k in range(4)])
    error = error_of([5, 1], np.stack([np.eye(2)] * 2))
    got = site_covs(np.array([0, 1, 6, 5]), c, error, "lost")
    np.testing.assert_array_equal(got[[0, 2]], c[[0, 2]])
    assert (np.trace(got[[1, 3]] - c[[1, 3]], axis1=1, axis2=2) > 1.5).all()
    np.testing.assert_array_equal(site_covs(np.array([0]), c[:1], MapError.empty()), c[:1])
    with pytest.raises(ValueError, match="share"):
        site_covs(np.array([1]), c[:1], error, "most")


def test_a_runs_final_consider_state():
    """map_error holds the landmarks the run placed, sighted every landmark it saw (a prior's
    too), the same inherited covariance where both have one; neither changes the estimates."""
    recording = simulate(load_scenario(SCENARIO), seed=5, max_time_s=60.0)
    cfg = FilterConfig(particles=20, seed=1)
    alone = run_filter(recording, cfg, progress=False)
    assert alone.map_error is not None and alone.sighted is not None
    np.testing.assert_array_equal(alone.map_error.ids, alone.landmarks.ids)
    np.testing.assert_array_equal(alone.sighted.ids, alone.landmarks.ids)
    np.testing.assert_array_equal(alone.sighted.inherited, alone.map_error.inherited)
    # A landmark's inherited covariance is the published covariance of its first sighting
    # plus the placement: at least that frame's.
    first = {}
    for k, f in enumerate(recording.frames):
        for i in f.z_ids.tolist():
            first.setdefault(i, k)
    for i, a in zip(alone.map_error.ids.tolist(), alone.map_error.inherited, strict=True):
        extra = a - alone.pose_covs[first[i]]
        np.testing.assert_allclose(extra[2], 0.0, atol=1e-15)
        assert np.linalg.eigvalsh(extra[:2, :2])[0] > 0
    # From a prior of the first half of its landmarks: those are sighted, not placed.
    half = alone.landmarks.ids[: len(alone.landmarks.ids) // 2]
    keep = np.isin(alone.landmarks.ids, half)
    prior = PriorMap(half, alone.landmarks.means[keep], alone.landmarks.covs[keep] + 0.01)
    again = run_filter(recording, cfg, progress=False, prior=prior)
    assert not np.isin(again.map_error.ids, half).any()
    assert np.isin(half, again.sighted.ids).all()
    # What a robot sends (its first sightings) less its prior is what the run placed.
    placed = placed_error(again.sighted.ids, again.sighted.inherited[:, :2, :2], half)
    np.testing.assert_array_equal(placed.ids, again.map_error.ids)
    np.testing.assert_array_equal(placed.inherited[:, :2, :2], again.map_error.inherited[:, :2, :2])
    unknown = run_filter(recording, FilterConfig(particles=20, seed=1, association="unknown"),
                         progress=False)  # fmt: skip
    assert unknown.map_error is None and unknown.sighted is None
