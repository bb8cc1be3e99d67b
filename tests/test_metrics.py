"""Tests for fastslam.evaluation.metrics."""

from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest
from scipy.special import gammaincinv
from scipy.stats import chi2

from fastslam.evaluation import metrics


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-np.pi, np.pi, n)]
    )


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def test_ate_of_constant_offset_is_the_offset():
    truth = _random_poses(np.random.default_rng(0), 40)
    est = truth + np.array([3.0, -4.0, 0.2])
    assert metrics.ate_rmse_m(est, truth) == pytest.approx(5.0, rel=1e-12)
    assert metrics.final_error_m(est, truth) == pytest.approx(5.0, rel=1e-12)
    assert metrics.heading_rmse_rad(est, truth) == pytest.approx(0.2, rel=1e-9)


def test_ate_skips_nan_truth_rows():
    rng = np.random.default_rng(1)
    truth = _random_poses(rng, 30)
    est = truth + rng.normal(0, 0.5, truth.shape)
    # Gap rows before 0, before 10 and after the end; garbage estimates there must not matter.
    truth_gaps = np.insert(truth, [0, 10, 30], np.nan, axis=0)
    est_gaps = np.insert(est, [0, 10, 30], 1e6, axis=0)
    assert metrics.ate_rmse_m(est_gaps, truth_gaps) == pytest.approx(
        metrics.ate_rmse_m(est, truth), rel=1e-14
    )
    assert metrics.heading_rmse_rad(est_gaps, truth_gaps) == pytest.approx(
        metrics.heading_rmse_rad(est, truth), rel=1e-14
    )
    # The last row has NaN truth, so the final error is the one at the last finite truth.
    assert metrics.final_error_m(est_gaps, truth_gaps) == pytest.approx(
        np.hypot(*(est[-1, :2] - truth[-1, :2])), rel=1e-14
    )


def test_one_nan_component_drops_the_row():
    rng = np.random.default_rng(11)
    truth = _random_poses(rng, 10)
    est = truth + 1.0
    truth[4, 2] = np.nan
    est[4, :2] = 1e6
    keep = np.arange(10) != 4
    assert metrics.ate_rmse_m(est, truth) == pytest.approx(
        metrics.ate_rmse_m(est[keep], truth[keep]), rel=1e-15
    )


@pytest.mark.parametrize(
    "fn",
    [
        metrics.ate_rmse_m,
        metrics.heading_rmse_rad,
        metrics.final_error_m,
        metrics.ate_rmse_aligned_m,
    ],
)
def test_all_nan_truth_raises(fn):
    est = np.zeros((4, 3))
    with pytest.raises(ValueError):
        fn(est, np.full((4, 3), np.nan))


def test_shape_mismatch_raises():
    with pytest.raises(ValueError):
        metrics.ate_rmse_m(np.zeros((4, 3)), np.zeros((5, 3)))


def test_heading_rmse_wraps_across_pi():
    # Differences of 2 pi - 0.1 and -(2 pi - 0.1) are really -0.1 and +0.1.
    est = np.array([[0.0, 0.0, np.pi - 0.05], [0.0, 0.0, -np.pi + 0.05]])
    truth = np.array([[0.0, 0.0, -np.pi + 0.05], [0.0, 0.0, np.pi - 0.05]])
    assert metrics.heading_rmse_rad(est, truth) == pytest.approx(0.1, abs=1e-12)


def test_rigid_alignment_recovers_known_transform():
    rng = np.random.default_rng(2)
    for _ in range(20):
        est = _random_poses(rng, 50)
        theta = rng.uniform(-np.pi, np.pi)
        rot, t = _rot(theta), rng.uniform(-100, 100, 2)
        truth = est.copy()
        truth[:, :2] = est[:, :2] @ rot.T + t
        truth[:, 2] = est[:, 2] + theta
        r_hat, t_hat = metrics.align_rigid_2d(est[:, :2], truth[:, :2])
        np.testing.assert_allclose(r_hat, rot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t_hat, t, rtol=0, atol=1e-12)
        assert metrics.ate_rmse_aligned_m(est, truth) < 1e-12
        assert metrics.ate_rmse_m(est, truth) > 1.0


def test_rigid_alignment_never_reflects():
    rng = np.random.default_rng(3)
    est = rng.normal(size=(30, 2))
    mirrored = est * np.array([1.0, -1.0])  # the best orthogonal map is a reflection
    r_hat, _ = metrics.align_rigid_2d(est, mirrored)
    assert np.linalg.det(r_hat) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r_hat.T @ r_hat, np.eye(2), atol=1e-12)


def test_rigid_alignment_is_a_least_squares_minimum():
    rng = np.random.default_rng(4)
    est = rng.normal(size=(40, 2)) * 10
    truth = est @ _rot(0.7).T + [2.0, -1.0] + rng.normal(0, 0.5, est.shape)
    rot, t = metrics.align_rigid_2d(est, truth)
    theta = np.arctan2(rot[1, 0], rot[0, 0])

    def cost(th: float, tr: np.ndarray) -> float:
        return float(np.sum((est @ _rot(th).T + tr - truth) ** 2))

    best = cost(theta, t)
    for dth, dx, dy in itertools.product([-1e-3, 0.0, 1e-3], repeat=3):
        if (dth, dx, dy) != (0.0, 0.0, 0.0):
            assert cost(theta + dth, t + np.array([dx, dy])) > best


def test_aligned_ate_uses_finite_rows_only():
    rng = np.random.default_rng(5)
    est = _random_poses(rng, 20)
    truth = est.copy()
    truth[:, :2] = est[:, :2] @ _rot(1.0).T + [5.0, 5.0]
    truth[[3, 7]] = np.nan
    est[[3, 7]] = 1e9
    assert metrics.ate_rmse_aligned_m(est, truth) < 1e-9


def test_landmark_rmse_known_matches_by_id_and_ignores_unknown():
    truth_ids = np.array([10, 3, 7, 42])
    truth_xy = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    est_ids = np.array([7, 99, 10, 3])  # 99 is a spurious landmark
    est_xy = np.array([[2.0, 2.0 + 3.0], [500.0, 500.0], [4.0, 0.0], [1.0, 1.0]])
    expected = np.sqrt((9.0 + 16.0 + 0.0) / 3.0)
    got = metrics.landmark_rmse_known_m(est_ids, est_xy, truth_ids, truth_xy)
    assert got == pytest.approx(expected, rel=1e-15)


def test_landmark_rmse_known_without_match_raises():
    with pytest.raises(ValueError):
        metrics.landmark_rmse_known_m([5, 6], np.zeros((2, 2)), [1, 2], np.zeros((2, 2)))
    with pytest.raises(ValueError):
        metrics.landmark_rmse_known_m([5], np.zeros((1, 2)), [], np.zeros((0, 2)))


def _brute_force_rmse(est: np.ndarray, truth: np.ndarray) -> float:
    """Minimum RMSE over all injective maps from the smaller set into the larger one."""
    small, large = (est, truth) if len(est) <= len(truth) else (truth, est)
    best = np.inf
    for perm in itertools.permutations(range(len(large)), len(small)):
        best = min(best, float(np.sum((small - large[list(perm)]) ** 2)))
    return float(np.sqrt(best / len(small)))


@pytest.mark.parametrize(("m", "n"), [(6, 6), (4, 6), (6, 4), (1, 5)])
def test_assignment_rmse_equals_brute_force(m, n):
    rng = np.random.default_rng(100 + 10 * m + n)
    for _ in range(5):
        est = rng.uniform(0, 10, (m, 2))
        truth = rng.uniform(0, 10, (n, 2))
        rmse, pairs = metrics.landmark_rmse_assigned_m(est, truth)
        assert pairs == min(m, n)
        assert rmse == pytest.approx(_brute_force_rmse(est, truth), rel=1e-12)


def test_assignment_max_distance_excludes_far_pairs():
    truth = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    est = np.array([[0.3, 0.0], [10.0, 0.4], [20.0, 50.0]])
    rmse, pairs = metrics.landmark_rmse_assigned_m(est, truth, max_distance_m=1.0)
    assert pairs == 2
    assert rmse == pytest.approx(np.sqrt((0.09 + 0.16) / 2), rel=1e-12)
    rmse_all, pairs_all = metrics.landmark_rmse_assigned_m(est, truth)
    assert pairs_all == 3
    assert rmse_all == pytest.approx(np.sqrt((0.09 + 0.16 + 2500.0) / 3), rel=1e-12)
    rmse_none, pairs_none = metrics.landmark_rmse_assigned_m(est, truth, max_distance_m=0.1)
    assert pairs_none == 0 and np.isnan(rmse_none)
    assert metrics.landmark_rmse_assigned_m(np.zeros((0, 2)), truth)[1] == 0


def _brute_force_gated(est, truth, gate):
    """The most pairs within the gate, and of those the least squared distance: every partial
    matching enumerated."""
    best = (0, 0.0)
    n = len(truth)

    def extend(i, used, count, total):
        nonlocal best
        if i == len(est):
            if count > best[0] or (count == best[0] and total < best[1]):
                best = (count, total)
            return
        extend(i + 1, used, count, total)
        for j in range(n):
            d2 = float(np.sum((est[i] - truth[j]) ** 2))
            if j not in used and d2 <= gate * gate:
                extend(i + 1, used | {j}, count + 1, total + d2)

    extend(0, frozenset(), 0, 0.0)
    return best


@pytest.mark.parametrize("seed", range(8))
def test_gated_assignment_is_the_largest_cheapest_matching(seed):
    rng = np.random.default_rng(seed)
    # Clusters, so that the gate makes groups with real choices, and stragglers.
    truth = np.concatenate([rng.normal(c, 0.8, (3, 2)) for c in ((0, 0), (20, 0))])
    truth = np.concatenate([truth, rng.uniform(40, 60, (2, 2))])
    est = np.concatenate([truth[:6] + rng.normal(0, 0.7, (6, 2)), rng.uniform(-5, 65, (2, 2))])
    rng.shuffle(est)
    count, total = _brute_force_gated(est, truth, 1.5)
    rmse, pairs = metrics.landmark_rmse_assigned_m(est, truth, max_distance_m=1.5)
    assert pairs == count
    if count:
        assert rmse == pytest.approx(np.sqrt(total / count), rel=1e-12)


def test_gated_assignment_scales_to_large_maps():
    rng = np.random.default_rng(9)
    truth = rng.uniform(0, 3000, (100_000, 2))
    est = truth + rng.normal(0, 0.05, truth.shape)  # far below the spacing: no swaps pay
    rmse, pairs = metrics.landmark_rmse_assigned_m(est, truth, max_distance_m=1.0)
    assert pairs == len(truth)
    # Optimal: no worse than the identity pairing, and only a few close pairs swap.
    identity = np.sqrt(np.mean(np.sum((est - truth) ** 2, axis=1)))
    assert 0.999 * identity <= rmse <= identity


def _random_spd3(rng: np.random.Generator) -> np.ndarray:
    a = np.array([[0.5], [0.3], [0.05]]) * rng.normal(size=(3, 3))  # heading std << pi
    return a @ a.T + np.diag([1e-3, 1e-3, 1e-5])


def test_nees_of_consistent_errors_averages_to_dof():
    rng = np.random.default_rng(6)
    n = 20000
    cov = np.stack([_random_spd3(rng) for _ in range(n)])
    err = np.einsum("tij,tj->ti", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
    truth = _random_poses(rng, n)
    truth[: n // 2, 2] = np.pi - 1e-3  # headings near +-pi exercise the wrap
    est = truth + err
    est[:, 2] = (est[:, 2] + np.pi) % (2 * np.pi) - np.pi
    nees = metrics.pose_nees(est, cov, truth)
    assert np.all(np.isfinite(nees))
    # n * mean ~ chi2(3 n) exactly for a consistent filter; accept at the 99.9 % level.
    lo, hi = chi2.ppf([0.0005, 0.9995], 3 * n) / n
    assert lo < nees.mean() < hi


def test_nees_exact_value_and_nan_rows():
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 3.1], [np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]])
    est = np.array([[1.0, 2.0, 0.1], [1.0, 1.0, -3.1], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    cov = np.stack([np.diag([1.0, 4.0, 0.01])] * 4)
    cov[3] = np.diag([1.0, 1.0, 0.0])  # singular: rank 2
    nees = metrics.pose_nees(est, cov, truth)
    assert nees[0] == pytest.approx(1.0 + 1.0 + 1.0, rel=1e-12)
    wrapped = 2 * np.pi - 6.2
    assert nees[1] == pytest.approx(wrapped**2 / 0.01, rel=1e-9)
    assert np.isnan(nees[2]) and np.isnan(nees[3])


@pytest.mark.parametrize("dof", [1, 2, 3, 9, 150, 600])
def test_chi2_quantile_is_scipy_stats_to_the_bit(dof):
    for p in (0.0005, 0.025, 0.5, 0.95, 0.975, 0.9995):
        assert metrics.chi2_quantile(p, dof) == chi2.ppf(p, dof)


def test_chi2_quantiles_kept_for_runs_are_gammaincinvs():
    for (p, dof), value in metrics._CHI2_QUANTILES.items():
        assert value == 2.0 * gammaincinv(dof / 2.0, p) == chi2.ppf(p, dof)


def test_metrics_do_not_import_scipy_stats():
    """A run's metrics.json needs chi-square quantiles, not scipy.stats (half a second): a
    run's own quantiles import no SciPy at all, the others scipy.special."""
    code = (
        "import sys; from fastslam.evaluation import metrics; "
        "metrics.nees_summary([1.0, 2.0, 9.0], 3); metrics.nees_bounds(3, 5); "
        "print('scipy.stats' in sys.modules, 'scipy.special' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["False", "True"]


def test_nees_bounds_bracket_dof_and_tighten_with_runs():
    lo1, hi1 = metrics.nees_bounds(3, 1)
    lo50, hi50 = metrics.nees_bounds(3, 50)
    assert lo1 < lo50 < 3.0 < hi50 < hi1
    lo99, hi99 = metrics.nees_bounds(3, 50, confidence=0.99)
    assert lo99 < lo50 and hi99 > hi50


@pytest.mark.parametrize(("dof", "runs"), [(3, 30), (2, 1), (3, 200)])
def test_nees_bounds_coverage(dof, runs):
    rng = np.random.default_rng(7 + runs)
    trials = 20000
    averages = rng.chisquare(dof, size=(trials, runs)).mean(axis=1)
    lo, hi = metrics.nees_bounds(dof, runs, confidence=0.95)
    inside = np.mean((averages >= lo) & (averages <= hi))
    # Binomial standard error at 20000 trials is 0.0015; allow four of them.
    assert abs(inside - 0.95) < 0.006
    below = np.mean(averages < lo)
    assert abs(below - 0.025) < 0.005  # two-sided: equal tails


def test_nees_bounds_rejects_bad_arguments():
    with pytest.raises(ValueError):
        metrics.nees_bounds(0, 10)
    with pytest.raises(ValueError):
        metrics.nees_bounds(3, 10, confidence=1.0)
