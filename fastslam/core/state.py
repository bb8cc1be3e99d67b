"""The particle set: poses, log-weights and per-particle landmark maps as dense arrays.

Maps are stored slot-wise, `lm_mean (P, M, 2)` and `lm_cov (P, M, 2, 2)`; slots below
`lm_count[p]` hold particle p's landmarks. With known association every particle shares the
slot layout and `lm_ids (M,)` names each slot's landmark; with unknown association `lm_ids`
is -1 and slot s is the s-th landmark that particle created. Capacity grows by doubling.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fastslam.core.config import FilterConfig, RobotModel

_MIN_CAPACITY = 8


@dataclass(frozen=True, eq=False)
class ParticleState:
    """poses `(P, 3)`, pose_cov `(P, 3, 3)`, log_w `(P,)` (normalised), lm_mean `(P, M, 2)`,
    lm_cov `(P, M, 2, 2)`, lm_count `(P,)`, lm_ids `(M,)`.

    lm_box `(M, 2, 2)`, optional: per slot a box `[lo, hi]` holding that slot's mean in every
    particle (empty, lo > hi, for an unused slot). It is kept conservative, never tight: updates
    widen it and resampling leaves it, so a range search can skip every slot whose box is out
    of reach without looking at the particles (the mapper's candidate search, flat in M).
    """

    poses: np.ndarray
    pose_cov: np.ndarray
    log_w: np.ndarray
    lm_mean: np.ndarray
    lm_cov: np.ndarray
    lm_count: np.ndarray
    lm_ids: np.ndarray
    lm_box: np.ndarray | None = None

    @property
    def particles(self) -> int:
        return self.poses.shape[0]

    @property
    def capacity(self) -> int:
        return self.lm_mean.shape[1]

    def weights(self) -> np.ndarray:
        """Normalised weights `(P,)`."""
        return weights_from_log(self.log_w)

    def select(self, ancestors: np.ndarray) -> ParticleState:
        """The particle set made of copies of `ancestors (P,)`, with uniform weights."""
        p = ancestors.shape[0]
        return replace(
            self,
            poses=self.poses[ancestors],
            pose_cov=self.pose_cov[ancestors],
            log_w=np.full(p, -np.log(p)),
            lm_mean=self.lm_mean[ancestors],
            lm_cov=self.lm_cov[ancestors],
            lm_count=self.lm_count[ancestors],
        )


def weights_from_log(log_w: np.ndarray) -> np.ndarray:
    """Normalised weights `(P,)` from log-weights `(P,)`."""
    w = np.exp(log_w - log_w.max())
    return w / w.sum()


def initial_state(robot: RobotModel, cfg: FilterConfig) -> ParticleState:
    """Every particle at the known initial pose, zero covariance, equal weight, no map."""
    p = cfg.particles
    return ParticleState(
        poses=np.tile(np.asarray(robot.initial_pose, dtype=np.float64), (p, 1)),
        pose_cov=np.zeros((p, 3, 3)),
        log_w=np.full(p, -np.log(p)),
        lm_mean=np.zeros((p, _MIN_CAPACITY, 2)),
        lm_cov=np.zeros((p, _MIN_CAPACITY, 2, 2)),
        lm_count=np.zeros(p, dtype=np.int64),
        lm_ids=np.full(_MIN_CAPACITY, -1, dtype=np.int64),
        lm_box=empty_boxes(_MIN_CAPACITY),
    )


def empty_boxes(m: int) -> np.ndarray:
    """`(m, 2, 2)` empty boxes: lo = +inf, hi = -inf."""
    box = np.empty((m, 2, 2))
    box[:, 0], box[:, 1] = np.inf, -np.inf
    return box


def widen_boxes(box: np.ndarray | None, slots: np.ndarray, means: np.ndarray) -> None:
    """Grow `box (M, 2, 2)` in place to hold `means (N, 2)` at `slots (N,)`."""
    if box is None or slots.size == 0:
        return
    np.minimum.at(box[:, 0], slots, means)
    np.maximum.at(box[:, 1], slots, means)


def with_capacity(state: ParticleState, needed: int) -> ParticleState:
    """The same state with room for at least `needed` landmark slots."""
    m = state.capacity
    if needed <= m:
        return state
    new_m = max(needed, 2 * m)
    p = state.particles
    lm_mean = np.zeros((p, new_m, 2))
    lm_cov = np.zeros((p, new_m, 2, 2))
    lm_ids = np.full(new_m, -1, dtype=np.int64)
    lm_mean[:, :m] = state.lm_mean
    lm_cov[:, :m] = state.lm_cov
    lm_ids[:m] = state.lm_ids
    lm_box = None
    if state.lm_box is not None:
        lm_box = empty_boxes(new_m)
        lm_box[:m] = state.lm_box
    return replace(state, lm_mean=lm_mean, lm_cov=lm_cov, lm_ids=lm_ids, lm_box=lm_box)


def gather(
    lm_mean: np.ndarray, lm_cov: np.ndarray, slots: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Map slices `(P, Z, 2)`, `(P, Z, 2, 2)` of the landmarks in `slots (P, Z)` (-1: zeros)."""
    if lm_mean.shape[1] == 0:
        return np.zeros((*slots.shape, 2)), np.zeros((*slots.shape, 2, 2))
    idx = np.clip(slots, 0, None)
    rows = np.arange(lm_mean.shape[0])[:, None]
    mean = np.where((slots >= 0)[..., None], lm_mean[rows, idx], 0.0)
    cov = np.where((slots >= 0)[..., None, None], lm_cov[rows, idx], 0.0)
    return mean, cov
