"""The draw-first weight (FilterConfig.order "draw_first"): a pose drawn from the FastSLAM 2.0
proposal, weighed by likelihood x prior / proposal at the draw (Bailey's Version 2.0
`sample_proposal`; the per-particle reference evaluates the same densities with inv and det,
tests/test_filter_vs_reference.py).

Checked here: the draw is the proposal's; the proposal itself does not change when it is also
sampled; importance sampling with these weights estimates the same marginal likelihood as plain
sampling from the prior (an independent Monte Carlo integral of the nonlinear model); as the
prediction's covariance shrinks, the weight tends to the linearised marginal (as the pose's
std); and a singular
prediction covariance (one motion step, rank 2) gives the limit of nearly singular ones.
"""

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.proposal import draw, proposal, sample_proposal
from fastslam.core.rng import Stream, normals

R = np.diag([0.1**2, np.deg2rad(2.0) ** 2])


def one_particle(rows: int, pose_cov: np.ndarray, seed: int = 0):
    """`rows` copies of one predicted particle that sees two landmarks."""
    rng = np.random.default_rng(seed)
    pose = np.array([1.0, -2.0, 0.3])
    lm_mean = np.array([[6.0, 1.0], [3.0, 4.0]])
    lm_cov = np.array([np.diag([0.04, 0.09]), [[0.05, 0.01], [0.01, 0.03]]])
    # Observations near, not at, what the prediction expects (as after a drift).
    truth = pose + np.array([0.15, -0.1, 0.04])
    d = lm_mean - truth[:2]
    z = np.column_stack(
        [np.hypot(d[:, 0], d[:, 1]), wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - truth[2])]
    )
    z = z + rng.normal(0, [0.05, 0.01], z.shape)
    tile = lambda a: np.broadcast_to(a, (rows, *a.shape)).copy()  # noqa: E731
    return (
        tile(pose),
        tile(pose_cov),
        z,
        np.ones((rows, 2), dtype=bool),
        tile(lm_mean),
        tile(lm_cov),
    )


PV = np.array([[0.09, 0.01, 0.004], [0.01, 0.04, -0.002], [0.004, -0.002, 0.0025]])


def log_likelihood(poses, z, lm_mean, lm_cov):
    """log p(z | pose, landmark) per row `(N,)`, h and Hf at each pose: the nonlinear model."""
    total = np.zeros(poses.shape[0])
    for j in range(z.shape[0]):
        d = lm_mean[:, j] - poses[:, :2]
        r = np.hypot(d[:, 0], d[:, 1])
        v = np.column_stack(
            [z[j, 0] - r, wrap_angle(z[j, 1] - (np.arctan2(d[:, 1], d[:, 0]) - poses[:, 2]))]
        )
        hf = np.stack([np.column_stack([d[:, 0] / r, d[:, 1] / r]),
                       np.column_stack([-d[:, 1] / r**2, d[:, 0] / r**2])], axis=1)  # fmt: skip
        s = hf @ lm_cov[:, j] @ np.swapaxes(hf, 1, 2) + R
        quad = np.einsum("ni,nij,nj->n", v, np.linalg.inv(s), v)
        total += -0.5 * quad - np.log(2 * np.pi) - 0.5 * np.log(np.linalg.det(s))
    return total


def from_normals(mean, chol, n):
    """Poses from N(mean, chol chol^T) with standard normals n, heading wrapped."""
    samples = mean + np.einsum("pij,pj->pi", chol, n)
    samples[:, 2] = wrap_angle(samples[:, 2])
    return samples


def test_the_tracker_draw_gathers_and_uses_each_rows_normals():
    """`draw` (resampling first, the tracker's): row i from its ancestor's proposal with the
    PROPOSAL normals of row i; compiled in one loop, and equal to the numpy formula to the
    bit (so the filter's runs did not change when it was compiled)."""
    rng = np.random.default_rng(5)
    p = 300
    mean = rng.normal(0.0, 40.0, (p, 3))
    mean[:, 2] = rng.uniform(-4.0, 4.0, p)  # headings beyond pi, to be wrapped
    chol = np.tril(rng.normal(0.0, 0.3, (p, 3, 3)))
    ancestors = rng.integers(0, p, p)
    for seed, step in ((0, 0), (7, 12345), (2**40 + 3, 2**32 - 1)):
        n = normals(seed, Stream.PROPOSAL, step, np.arange(p), 3)
        expected = from_normals(mean[ancestors], chol[ancestors], n)
        np.testing.assert_array_equal(draw(mean, chol, ancestors, seed, step), expected)
    assert np.all(np.abs(expected[:, 2]) <= np.pi)
    identity = draw(mean, chol, np.arange(p), 7, 3)
    np.testing.assert_array_equal(
        identity, from_normals(mean, chol, normals(7, Stream.PROPOSAL, 3, np.arange(p), 3))
    )


def test_the_draw_is_the_proposals_and_the_proposal_does_not_change():
    args = one_particle(50, PV)
    normals = np.random.default_rng(1).standard_normal((50, 3))
    alone = proposal(*args, R)
    prop, sample = sample_proposal(*args, R, normals)
    for name in ("mean", "chol", "log_weight"):
        np.testing.assert_array_equal(getattr(prop, name), getattr(alone, name))
    np.testing.assert_allclose(
        sample.poses, from_normals(prop.mean, prop.chol, normals), atol=1e-12
    )
    # Unlike the marginal, the weight depends on the draw.
    assert np.all(np.isfinite(sample.log_weight)) and np.ptp(sample.log_weight) > 0.01


def test_importance_sampling_estimates_the_nonlinear_marginal():
    """E_q[likelihood x prior / q] = E_prior[likelihood] = p(z): the two Monte Carlo
    estimates, one through the proposal and the weight, one from the prior and the nonlinear
    likelihood alone, agree within their standard errors."""
    n = 200_000
    poses, pose_cov, z, associated, lm_mean, lm_cov = one_particle(n, PV)
    rng = np.random.default_rng(2)
    _, sample = sample_proposal(
        poses, pose_cov, z, associated, lm_mean, lm_cov, R, rng.standard_normal((n, 3))
    )
    prior_draws = poses + rng.standard_normal((n, 3)) @ np.linalg.cholesky(PV).T
    plain = np.exp(log_likelihood(prior_draws, z, lm_mean, lm_cov))
    weighted = np.exp(sample.log_weight)
    se = np.hypot(plain.std() / np.sqrt(n), weighted.std() / np.sqrt(n))
    assert abs(weighted.mean() - plain.mean()) < 4 * se, (weighted.mean(), plain.mean(), se)
    # The proposal is the better sampler: its weights vary far less than the prior's.
    assert weighted.std() / weighted.mean() < 0.5 * plain.std() / plain.mean()


def test_a_small_prediction_covariance_gives_the_linearised_marginal():
    gaps = []
    for scale in (1.0, 1e-4, 1e-8):
        args = one_particle(20, PV * scale)
        normals = np.random.default_rng(3).standard_normal((20, 3))
        prop, sample = sample_proposal(*args, R, normals)
        gaps.append(np.abs(sample.log_weight - prop.log_weight).max())
    # The gap is first order in the pose's spread (the landmark's Sf = Hf Sigma Hf^T + R is
    # evaluated at the draw): it falls 100-fold for each 10^-4 on the covariance.
    assert gaps[0] > 1e-2  # the nonlinearity is visible at full size
    assert gaps[1] < gaps[0] * 0.02 and gaps[2] < gaps[1] * 0.02, gaps


def test_a_singular_prediction_is_the_limit_of_regular_ones():
    """One motion step gives Pv of rank 2 (no lateral variance); the weight needs no inverse."""
    heading = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    singular = 0.04 * np.outer(heading, heading) + np.diag([0.0, 0.0, 0.003])
    normals = np.random.default_rng(4).standard_normal((20, 3))
    _, at_zero = sample_proposal(*one_particle(20, singular), R, normals)
    assert np.all(np.isfinite(at_zero.log_weight))
    for eps in (1e-8, 1e-10):
        _, near = sample_proposal(*one_particle(20, singular + eps * np.eye(3)), R, normals)
        np.testing.assert_allclose(near.poses, at_zero.poses, atol=1e-3)
        np.testing.assert_allclose(near.log_weight, at_zero.log_weight, atol=1e-3)
