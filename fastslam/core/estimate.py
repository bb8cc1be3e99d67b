"""Estimates from the weighted particle set: mean pose, best particle, map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.config import AssociationMode
from fastslam.core.kernels import pose_estimate_kernel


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

    @staticmethod
    def empty() -> MapEstimate:
        return MapEstimate(np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros((0, 2, 2)))


def pose_estimate(
    poses: np.ndarray, pose_cov: np.ndarray | None, weights: np.ndarray, factor: bool = False
) -> PoseEstimate:
    """Weighted mean of poses `(P, 3)` (circular in heading); covariance sum_p w_p (d_p d_p^T
    + Pv_p), `pose_cov (P, 3, 3)`, with `d_p` the offset from the mean (heading wrapped).
    `factor`: `pose_cov` holds lower Cholesky factors L of the covariances, L L^T. None: the
    particles have no covariance of their own (drawn poses).
    Compiled (`fastslam.core.kernels.pose_estimate_kernel`): as five numpy reductions it was
    as dear as the prediction itself at P = 10,000, on every frame."""
    mean = np.empty(3)
    cov = np.empty((3, 3))
    within = 0 if pose_cov is None else 2 if factor else 1
    best = pose_estimate_kernel(
        np.ascontiguousarray(poses, dtype=np.float64),
        np.zeros((0, 3, 3)) if pose_cov is None else np.ascontiguousarray(pose_cov, np.float64),
        np.ascontiguousarray(weights, dtype=np.float64),
        within,
        mean,
        cov,
    )
    return PoseEstimate(mean, cov, int(best))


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
