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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.angles import wrap_angle
from fastslam.linalg import chol3_psd, gauss_logpdf2, inv2, sym
from fastslam.observation import innovation, observe


@dataclass(frozen=True, eq=False)
class ProposalResult:
    """poses `(P, 3)`: the samples; log_weight `(P,)`: log(like * prior / proposal)."""

    poses: np.ndarray
    log_weight: np.ndarray


def sample_proposal(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    associated: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
    normals: np.ndarray,
) -> ProposalResult:
    """Refine each particle's pose through its associated observations, then draw once.

    poses `(P, 3)`, pose_cov `(P, 3, 3)`: the prediction. z `(Z, 2)`: the frame's
    observations. associated `(P, Z)` bool: which observations each particle folds in (rows of
    `lm_mean (P, Z, 2)` and `lm_cov (P, Z, 2, 2)` elsewhere are ignored). normals `(P, 3)`:
    standard normal draws for the sample.
    """
    p = poses.shape[0]
    lm_mean, lm_cov = _safe_slices(poses, associated, lm_mean, lm_cov)
    l0 = chol3_psd(pose_cov)
    u = np.zeros((p, 3))
    su = np.broadcast_to(np.eye(3), (p, 3, 3)).copy()
    log_det_ratio = np.zeros(p)
    for j in range(z.shape[0]):
        mask = associated[:, j]
        if not mask.any():
            continue
        x_m = poses + np.einsum("pij,pj->pi", l0, u)
        z_hat, hv, hf = observe(x_m, lm_mean[:, j])
        v = innovation(z[j], z_hat)
        sf = sym(hf @ lm_cov[:, j] @ np.swapaxes(hf, 1, 2) + obs_cov)
        ht = hv @ l0
        ht_t = np.swapaxes(ht, 1, 2)
        s = sym(ht @ su @ ht_t + sf)
        s_inv, s_det = inv2(s)
        _, sf_det = inv2(sf)
        gain = su @ ht_t @ s_inv
        u = u + np.where(mask[:, None], np.einsum("pij,pj->pi", gain, v), 0.0)
        su = np.where(mask[:, None, None], sym(su - gain @ ht @ su), su)
        # det(Pm)/det(Pv) = prod_j det(Sf_j)/det(S_j) (matrix determinant lemma).
        log_det_ratio += np.where(mask, np.log(sf_det) - np.log(s_det), 0.0)
    lu = chol3_psd(su)
    u_s = u + np.einsum("pij,pj->pi", lu, normals)
    samples = poses + np.einsum("pij,pj->pi", l0, u_s)
    samples[:, 2] = wrap_angle(samples[:, 2])
    # log prior - log proposal = -|u_s|^2/2 + |n|^2/2 + (log det Pm - log det Pv)/2.
    log_weight = -0.5 * np.sum(u_s * u_s, axis=1) + 0.5 * np.sum(normals * normals, axis=1)
    log_weight += 0.5 * log_det_ratio
    log_weight += log_likelihood(samples, z, associated, lm_mean, lm_cov, obs_cov)
    return ProposalResult(samples, log_weight)


def log_likelihood(
    poses: np.ndarray,
    z: np.ndarray,
    associated: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> np.ndarray:
    """sum_j log N(z_j - h(x, mu_j); 0, Hf Sigma_j Hf^T + R) over associated j, `(P,)`.

    Bailey's `likelihood_given_xv`, with the Jacobians at the given poses `(P, 3)`.
    """
    if not associated.any():
        return np.zeros(poses.shape[0])
    z_hat, _, hf = observe(poses[:, None, :], lm_mean)
    v = innovation(z[None, :, :], z_hat)
    sf = sym(hf @ lm_cov @ np.swapaxes(hf, -1, -2) + obs_cov)
    return np.sum(np.where(associated, gauss_logpdf2(v, sf), 0.0), axis=1)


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
