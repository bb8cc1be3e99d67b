"""Data association (ALGORITHM.md, step 2): which landmark each observation belongs to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.config import FilterConfig, SensorConfig
from fastslam.core.kernels import associate_unknown_kernel


@dataclass(frozen=True, eq=False)
class Association:
    """Per particle and observation, `(P, Z)`:

    slots: the landmark slot the observation updates (associated) or creates (new), else -1.
    associated / new: the two masks; neither set means ignored.
    """

    slots: np.ndarray
    associated: np.ndarray
    new: np.ndarray

    @property
    def any_new(self) -> bool:
        return bool(self.new.any())

    def select(self, ancestors: np.ndarray) -> Association:
        """The rows of `ancestors (P,)`: a resampled particle keeps its ancestor's association."""
        return Association(self.slots[ancestors], self.associated[ancestors], self.new[ancestors])

    def rows(self, lo: int, hi: int) -> Association:
        return Association(self.slots[lo:hi], self.associated[lo:hi], self.new[lo:hi])


_FEW = 32  # identities up to which first_uses works in Python (numpy's calls cost more)


def first_uses(z_ids: np.ndarray) -> np.ndarray:
    """`(Z,)`: observations whose identity is >= 0 and not used earlier in the frame (ALGORITHM.md
    2: an identity seen twice in one frame, or below 0, is ignored after its first use)."""
    if z_ids.shape[0] <= _FEW:  # a frame's few identities: a set, not a sort
        seen: set[int] = set()
        flags = []
        for i in z_ids.tolist():
            flags.append(i >= 0 and i not in seen)
            seen.add(i)
        return np.array(flags, dtype=bool).reshape(z_ids.shape[0])
    first = np.zeros(z_ids.shape[0], dtype=bool)
    _, index = np.unique(z_ids, return_index=True)
    first[index] = True
    return first & (z_ids >= 0)


def associate_known(slots: np.ndarray, has: np.ndarray) -> Association:
    """Known association: the identity names the landmark.

    slots `(Z,)`: the slot of each observation's identity in the shared layout (-1: ignored,
    see `first_uses`); has `(P, Z)`: whether each particle holds that landmark. An observation
    is associated where the particle has the landmark, new where it has not."""
    take = (slots >= 0)[None, :]
    associated = take & has
    new = take & ~has
    return Association(np.where(associated | new, slots[None, :], -1), associated, new)


def associate_unknown(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    z: np.ndarray,
    cand_mean: np.ndarray,
    cand_cov: np.ndarray,
    cand_slots: np.ndarray,
    lm_count: np.ndarray,
    sensor: SensorConfig,
    cfg: FilterConfig,
) -> tuple[Association, np.ndarray]:
    """Per-particle maximum-likelihood association with an accept gate and a new-landmark gate.

    poses `(P, 3)`, pose_cov `(P, 3, 3)` (the prediction), z `(Z, 2)`. The particle's
    candidate landmarks are columns: cand_mean `(P, C, 2)`, cand_cov `(P, C, 2, 2)` and
    cand_slots `(P, C)` (the landmark's slot, -1 for an empty column; columns in slot order,
    so that ties go to the lowest slot whatever the columns), lm_count `(P,)` the landmarks
    each particle has. The innovation covariance includes the pose uncertainty,
    `S = Hv Pv Hv^T + Hf Sigma Hf^T + R` (Montemerlo's FastSLAM 2.0 association).

    Returns the association and `cols (P, Z)`: the candidate column of each associated
    observation (-1 elsewhere), to gather its landmark's slices. Compiled:
    `fastslam.core.kernels.associate_unknown_kernel`.
    """
    p, nz = cand_slots.shape[0], z.shape[0]
    cols = np.full((p, nz), -1, dtype=np.int64)
    slots = np.full((p, nz), -1, dtype=np.int64)
    associated = np.zeros((p, nz), dtype=bool)
    new = np.zeros((p, nz), dtype=bool)
    associate_unknown_kernel(
        np.ascontiguousarray(poses, dtype=np.float64),
        np.ascontiguousarray(pose_cov, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        np.ascontiguousarray(cand_mean, dtype=np.float64),
        np.ascontiguousarray(cand_cov, dtype=np.float64),
        np.ascontiguousarray(cand_slots, dtype=np.int64),
        np.ascontiguousarray(lm_count, dtype=np.int64),
        np.ascontiguousarray(sensor.obs_covs(z), dtype=np.float64),
        sensor.range_std_per_m == 0,  # one R for every observation
        float(sensor.max_range_m + cfg.candidate_margin_m),
        float(cfg.gate_accept),
        float(cfg.gate_new),
        cols,
        slots,
        associated,
        new,
    )
    return Association(slots, associated, new), cols
