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


def state_map(state, association: AssociationMode) -> MapEstimate:
    """The map of a particle set (`fastslam.core.state.ParticleState`) with its own weights:
    known association, per identity (in order) the weighted mixture over the particles that
    hold it; unknown, the best particle's map (ids are its slots)."""
    landmarks, weights = state.landmarks, state.weights()
    if association == "known":
        slots, mean, cov = landmarks.mixture(weights)
        ids = state.ids.ids_of_slots()[slots]
        order = np.argsort(ids, kind="stable")
        return MapEstimate(ids[order], mean[order], cov[order])
    return MapEstimate(*landmarks.particle(int(np.argmax(weights))))
