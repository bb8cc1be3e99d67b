"""Estimates from the weighted particle set: mean pose, best particle, map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.angles import circular_mean, wrap_angle
from fastslam.core.config import AssociationMode


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """mean `(3,)` (circular mean heading), cov `(3, 3)`, best: index of the heaviest particle."""

    mean: np.ndarray
    cov: np.ndarray
    best: int


@dataclass(frozen=True, eq=False)
class MapEstimate:
    """ids `(M,)`, means `(M, 2)`, covs `(M, 2, 2)`."""

    ids: np.ndarray
    means: np.ndarray
    covs: np.ndarray


def pose_estimate(poses: np.ndarray, pose_cov: np.ndarray, weights: np.ndarray) -> PoseEstimate:
    """Weighted mean of poses `(P, 3)`; covariance sum_p w_p (d_p d_p^T + Pv_p)."""
    mean = np.array([weights @ poses[:, 0], weights @ poses[:, 1], 0.0])
    mean[2] = circular_mean(poses[:, 2], weights)
    d = poses - mean
    d[:, 2] = wrap_angle(d[:, 2])
    cov = np.einsum("p,pi,pj->ij", weights, d, d) + np.einsum("p,pij->ij", weights, pose_cov)
    return PoseEstimate(mean, 0.5 * (cov + cov.T), int(np.argmax(weights)))


def map_estimate(
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    lm_count: np.ndarray,
    lm_ids: np.ndarray,
    weights: np.ndarray,
    association: AssociationMode,
) -> MapEstimate:
    """The map: known association, the weighted mixture of every landmark over the particles
    (they share the slot layout); unknown, the best particle's map, ids = its slot numbers."""
    if association == "known":
        m = int(lm_count[0]) if lm_count.size else 0
        mu = lm_mean[:, :m]
        mean = np.einsum("p,pmi->mi", weights, mu)
        d = mu - mean[None]
        cov = np.einsum("p,pmij->mij", weights, lm_cov[:, :m])
        cov += np.einsum("p,pmi,pmj->mij", weights, d, d)
        return MapEstimate(lm_ids[:m].copy(), mean, 0.5 * (cov + np.swapaxes(cov, 1, 2)))
    best = int(np.argmax(weights))
    m = int(lm_count[best])
    ids = np.arange(m, dtype=np.int64)
    return MapEstimate(ids, lm_mean[best, :m].copy(), lm_cov[best, :m].copy())


def state_map(state, association: AssociationMode) -> MapEstimate:
    """The map of a particle set (`fastslam.core.state.ParticleState`) with its own weights."""
    return map_estimate(
        state.lm_mean, state.lm_cov, state.lm_count, state.lm_ids, state.weights(), association
    )
