"""The fused map update kernel (step 7) gives, row for row, the landmark EKF update
(fastslam.core.landmarks.ekf_update, checked against filterpy elsewhere) and the new landmark
of Bailey's add_feature (fastslam.core.observation.landmark_from_observation); the estimate's
kernel gives the moments written in numpy."""

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.estimate import pose_estimate
from fastslam.core.kernels import map_update_kernel
from fastslam.core.landmarks import ekf_update
from fastslam.core.observation import landmark_from_observation


def test_map_update_rows_are_the_update_or_the_new_landmark():
    rng = np.random.default_rng(0)
    p, z = 40, 6
    sampled = np.column_stack([rng.normal(0, 5, (p, 2)), rng.uniform(-3, 3, p)])
    obs = np.column_stack([rng.uniform(2, 30, z), rng.uniform(-1.5, 1.5, z)])
    associated = rng.random((p, z)) < 0.5
    new = ~associated & (rng.random((p, z)) < 0.5)
    slots = rng.integers(0, 1000, (p, z))
    prior_mean = sampled[:, None, :2] + rng.normal(0, 10, (p, z, 2))
    a = rng.normal(size=(p, z, 2, 2))
    prior_cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)
    # each observation its own noise (range std growing with range)
    r = np.zeros((z, 2, 2))
    r[:, 0, 0] = (0.05 + 0.02 * obs[:, 0]) ** 2
    r[:, 1, 1] = 0.0003
    n = int(associated.sum() + new.sum())
    out = (
        np.empty(n, dtype=np.int64),
        np.empty(n, dtype=np.int64),
        np.empty((n, 2)),
        np.empty((n, 2, 2)),
    )
    assert (
        map_update_kernel(sampled, obs, associated, new, slots, prior_mean, prior_cov, r, *out) == n
    )
    out_p, out_slot, out_mean, out_cov = out
    rows_p, rows_j = np.nonzero(associated | new)  # (p, j) order
    np.testing.assert_array_equal(out_p, rows_p)
    np.testing.assert_array_equal(out_slot, slots[rows_p, rows_j])
    up = associated[rows_p, rows_j]
    pu, ju = rows_p[up], rows_j[up]
    want_mean, want_cov = ekf_update(
        sampled[pu], obs[ju], prior_mean[pu, ju], prior_cov[pu, ju], r[ju]
    )
    np.testing.assert_array_equal(out_mean[up], want_mean)
    np.testing.assert_array_equal(out_cov[up], want_cov)
    pn, jn = rows_p[~up], rows_j[~up]
    want_mean, want_cov = landmark_from_observation(sampled[pn], obs[jn], r[jn])
    np.testing.assert_allclose(out_mean[~up], want_mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out_cov[~up], want_cov, rtol=1e-12, atol=1e-15)


def test_pose_estimate_is_the_mixtures_moments():
    """Against the moments written in numpy (ALGORITHM.md, Estimates): the weighted mean with
    a circular heading, sum_p w_p (d_p d_p^T + Pv_p); headings straddle +-pi."""
    rng = np.random.default_rng(5)
    p = 300
    poses = np.column_stack([rng.normal(3, 2, (p, 2)), wrap_angle(np.pi + rng.normal(0, 0.3, p))])
    a = rng.normal(size=(p, 3, 3))
    pose_cov = 0.01 * a @ np.swapaxes(a, 1, 2)
    pose_cov[:, 0, 1] += 0.001  # not symmetric: the estimate's halves are averaged
    weights = rng.random(p)
    weights /= weights.sum()
    heading = np.arctan2(weights @ np.sin(poses[:, 2]), weights @ np.cos(poses[:, 2]))
    mean = np.array([weights @ poses[:, 0], weights @ poses[:, 1], heading])
    d = poses - mean
    d[:, 2] = wrap_angle(d[:, 2])
    cov = np.einsum("p,pi,pj->ij", weights, d, d) + np.einsum("p,pij->ij", weights, pose_cov)
    est = pose_estimate(poses, pose_cov, weights)
    np.testing.assert_allclose(est.mean, mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.cov, 0.5 * (cov + cov.T), rtol=0, atol=1e-12)
    assert abs(est.mean[2]) > 3.0 and est.cov[2, 2] < 0.2  # the mean heading is near +-pi
    assert est.best == int(np.argmax(weights))
    tied = np.full(p, 1.0 / p)
    assert pose_estimate(poses, pose_cov, tied).best == 0
    # Given Cholesky factors instead (the proposals'), the same moments.
    spd = 0.5 * (pose_cov + np.swapaxes(pose_cov, 1, 2)) + 0.01 * np.eye(3)
    by_factor = pose_estimate(poses, np.linalg.cholesky(spd), weights, factor=True)
    np.testing.assert_allclose(
        by_factor.cov, pose_estimate(poses, spd, weights).cov, rtol=0, atol=1e-14
    )
    # Without covariances of their own (drawn poses), the spread alone.
    np.testing.assert_array_equal(
        pose_estimate(poses, None, weights).cov,
        pose_estimate(poses, np.zeros((p, 3, 3)), weights).cov,
    )
