"""The particle set: poses, log-weights and the particles' landmark maps.

The maps live in a copy-on-write store (`fastslam.core.store.Landmarks`): particles share every
landmark they have not changed, so resampling copies P root ids and a step copies only the
blocks it writes. Slots are given in creation order, a prior map's landmarks first in a
spatial order: with unknown association slot s is the s-th landmark the particle created;
with known association every particle shares one layout, the `IdTable` of identity -> slot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.coast import Coast
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.identities import IdTable
from fastslam.core.store import Landmarks, StoreLayout


@dataclass(frozen=True, eq=False)
class PriorMap:
    """A map to start from: ids `(M,)`, means `(M, 2)`, covs `(M, 2, 2)`."""

    ids: np.ndarray
    means: np.ndarray
    covs: np.ndarray


@dataclass(frozen=True, eq=False)
class ParticleState:
    """poses `(P, 3)`, pose_cov `(P, 3, 3)`, log_w `(P,)` (normalised), the maps, and with
    known association the slot of each identity (`ids`; None with unknown association).
    `coast`: the frames without observations since the poses were set
    (`fastslam.core.coast.Coast`), which the poses have not moved through yet
    (`fastslam.core.filter.caught_up`); None: the poses are current."""

    poses: np.ndarray
    pose_cov: np.ndarray
    log_w: np.ndarray
    landmarks: Landmarks
    ids: IdTable | None = None
    coast: Coast | None = None

    @property
    def particles(self) -> int:
        return self.poses.shape[0]

    @property
    def lm_count(self) -> np.ndarray:
        """`(P,)`: slots each particle has used (its next new landmark's slot, unknown)."""
        return self.landmarks.count

    def weights(self) -> np.ndarray:
        """Normalised weights `(P,)`."""
        return weights_from_log(self.log_w)

    def select(self, ancestors: np.ndarray) -> ParticleState:
        """The particle set made of copies of `ancestors (P,)`, with uniform weights."""
        if self.coast is not None:
            raise ValueError("select: the set has frames to catch up first")
        p = ancestors.shape[0]
        return ParticleState(
            self.poses[ancestors],
            self.pose_cov[ancestors],
            np.full(p, -np.log(p)),
            self.landmarks.select(ancestors),
            self.ids,
        )


def weights_from_log(log_w: np.ndarray) -> np.ndarray:
    """Normalised weights `(P,)` from log-weights `(P,)`."""
    w = np.exp(log_w - log_w.max())
    return w / w.sum()


def spatial_order(means: np.ndarray) -> np.ndarray:
    """An ordering of points `(M, 2)` along a Z-order (Morton) curve of their grid cells, so
    that landmarks stored in that order share blocks with their neighbours (tight block boxes
    for the range search)."""
    if means.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    lo = means.min(axis=0)
    span = max(float((means.max(axis=0) - lo).max()), 1e-9)
    cells = np.minimum(((means - lo) / span * 65535.0).astype(np.uint64), 65535)
    code = np.zeros(means.shape[0], dtype=np.uint64)
    for bit in range(16):
        for axis in (0, 1):
            code |= ((cells[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(2 * bit + axis)
    return np.argsort(code, kind="stable")


def prior_maps(
    prior: PriorMap | None, cfg: FilterConfig, layout: StoreLayout | None = None
) -> tuple[Landmarks, IdTable | None]:
    """Every particle's map at the start, empty or the prior map stored once and shared, in
    spatial order (`spatial_order`); with known association also the identities' slots."""
    known = cfg.association == "known"
    if prior is None or prior.ids.shape[0] == 0:
        empty = IdTable.of(np.zeros(0, dtype=np.int64)) if known else None
        return Landmarks.empty(cfg.particles, layout), empty
    order = spatial_order(prior.means)
    landmarks = Landmarks.shared(cfg.particles, prior.means[order], prior.covs[order], None, layout)
    return landmarks, IdTable.of(prior.ids[order]) if known else None


def initial_state(
    robot: RobotModel,
    cfg: FilterConfig,
    prior: PriorMap | None = None,
    layout: StoreLayout | None = None,
) -> ParticleState:
    """Every particle at the known initial pose, zero covariance, equal weight, and the same
    map: none, or `prior` (in a store of `layout`, default `StoreLayout()`)."""
    p = cfg.particles
    landmarks, ids = prior_maps(prior, cfg, layout)
    return ParticleState(
        poses=np.tile(np.asarray(robot.initial_pose, dtype=np.float64), (p, 1)),
        pose_cov=np.zeros((p, 3, 3)),
        log_w=np.full(p, -np.log(p)),
        landmarks=landmarks,
        ids=ids,
    )
