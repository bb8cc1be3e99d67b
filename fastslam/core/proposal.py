"""The FastSLAM 2.0 proposal, the pose sample and its importance weight (ALGORITHM.md, 3-4).

This is the tracking half of a step. It needs only the map slices of the observed landmarks,
`lm_mean (P, Z, 2)` and `lm_cov (P, Z, 2, 2)` (row j: the landmark that observation j is
associated with, in each particle), so a tracker or worker never holds the whole map.

The recursion runs in the whitened coordinates u of the prediction, `x = x_pred + L0 u` with
`Pv = L0 L0^T` (L0 lower Cholesky, pivots clamped): the prior on u is N(0, I), the proposal's
covariance Su has eigenvalues in (0, 1], and the weight `like * prior / proposal` needs no
inverse of Pv. Pv is singular right after a sample (a single motion step has rank 2), which
breaks Bailey's `inv(Pv)` form; in exact arithmetic both give the same sample,
`x_m + chol(Pm) n` with `chol(Pm) = L0 chol(Su)`, and the same weight.

The arithmetic is written on per-particle component arrays (fastslam.core.smallmat): the 2x3 and
3x3 blocks are too small for numpy's stacked matmul to be efficient.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core import smallmat as sm
from fastslam.core.angles import wrap_angle
from fastslam.core.observation import observe_components


@dataclass(frozen=True, eq=False)
class Proposal:
    """Per particle: the proposal's mean `(P, 3)`, the lower Cholesky factor of its covariance
    `(P, 3, 3)`, and the log marginal likelihood of the frame's associated observations `(P,)`,
    log N(z; h(x), L) of the linearised model, which is the FastSLAM 2.0 importance weight
    (Montemerlo et al. 2003; the paper's eq. 7)."""

    mean: np.ndarray
    chol: np.ndarray
    log_weight: np.ndarray


def _innovation(z: np.ndarray, z_hat: list) -> list:
    return [z[..., 0] - z_hat[0], wrap_angle(z[..., 1] - z_hat[1])]


def _masked(mask: np.ndarray | None, new, old):
    return new if mask is None else np.where(mask, new, old)


def proposal(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    associated: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> Proposal:
    """Refine each particle's pose through its associated observations, in frame order.

    poses `(P, 3)`, pose_cov `(P, 3, 3)`: the prediction. z `(Z, 2)`: the frame's
    observations. associated `(P, Z)` bool: which observations each particle folds in (rows of
    `lm_mean (P, Z, 2)` and `lm_cov (P, Z, 2, 2)` elsewhere are ignored).

    The weight is the chain rule p(z_1..z_n) = prod_j p(z_j | z_<j) of the linearised model:
    each factor N(v_j; 0, S_j) uses the innovation and covariance of refinement step j, so
    the product equals likelihood x prior / proposal exactly for the linearised model and
    does not depend on the draw.
    """
    p = poses.shape[0]
    lm_mean, lm_cov = _safe_slices(poses, associated, lm_mean, lm_cov)
    r = [[float(obs_cov[0, 0]), float(obs_cov[0, 1])], [float(obs_cov[1, 0]), float(obs_cov[1, 1])]]
    x0 = [np.ascontiguousarray(poses[:, k]) for k in range(3)]
    l0 = sm.chol3(sm.split(pose_cov))
    zeros, ones = np.zeros(p), np.ones(p)
    u = [zeros, zeros, zeros]
    su = [[ones, zeros, zeros], [zeros, ones, zeros], [zeros, zeros, ones]]
    log_weight = zeros
    for j in range(z.shape[0]):
        mask = associated[:, j]
        if not mask.any():
            continue
        mask = None if mask.all() else mask
        x_m = [x0[k] + d for k, d in enumerate(sm.mv(l0, u))]
        z_hat, hv, hf = observe_components(x_m, [lm_mean[:, j, 0], lm_mean[:, j, 1]])
        v = _innovation(z[j], z_hat)
        sf = sm.add(sm.sym_sandwich(hf, sm.split(lm_cov[:, j])), r)
        ht = sm.mm(hv, l0)
        t = sm.mm(ht, su)  # Ht Su, (2x3)
        s = sm.add(sm.mm_t(t, ht), sf)  # Hv Pm Hv^T + Sf
        s_inv, s_det = sm.inv_sym2(s)
        gain = sm.t_mm(t, s_inv)  # Su Ht^T S^-1, (3x2)
        du = sm.mv(gain, v)
        u = [_masked(mask, u[k] + du[k], u[k]) for k in range(3)]
        dsu = sm.mm(gain, t)
        su = [
            [_masked(mask, su[i][k] - 0.5 * (dsu[i][k] + dsu[k][i]), su[i][k]) for k in range(3)]
            for i in range(3)
        ]
        logpdf = -0.5 * sm.quad_sym2(v, s_inv) - np.log(2.0 * np.pi) - 0.5 * np.log(s_det)
        log_weight = log_weight + _masked(mask, logpdf, 0.0)
    mean = np.empty((p, 3))
    for k, d in enumerate(sm.mv(l0, u)):
        mean[:, k] = x0[k] + d
    # chol(Pm) = L0 chol(Su): a product of lower-triangular factors.
    chol = sm.join(sm.mm(l0, sm.chol3(su)), (p,))
    return Proposal(mean, chol, log_weight)


def draw(mean: np.ndarray, chol: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Poses `(P, 3)` drawn from N(mean, chol chol^T) with standard normals `(P, 3)`."""
    samples = mean + np.einsum("pij,pj->pi", chol, normals)
    samples[:, 2] = wrap_angle(samples[:, 2])
    return samples


def _safe_slices(
    poses: np.ndarray, associated: np.ndarray, lm_mean: np.ndarray, lm_cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Replace unassociated rows with a harmless landmark 1 m ahead, so masked arithmetic
    stays finite (a zero-filled slot at the robot's position would divide by zero)."""
    if associated.all():
        return lm_mean, lm_cov
    ahead = poses[:, None, :2] + np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], -1)[:, None]
    mean = np.where(associated[..., None], lm_mean, ahead)
    cov = np.where(associated[..., None, None], lm_cov, np.eye(2))
    return mean, cov
