"""Data association (ALGORITHM.md, step 2): which landmark each observation belongs to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.config import FilterConfig, SensorConfig
from fastslam.core.linalg import inv2, quad2, sym
from fastslam.core.observation import innovation, observe


@dataclass(frozen=True, eq=False)
class Association:
    """Per particle and observation, `(P, Z)`:

    slots: the landmark slot the observation updates (associated) or creates (new), else -1.
    associated / new: the two masks; neither set means ignored.
    new_ids `(Z,)`: known association only, the identity to store in each new slot (-1 else).
    """

    slots: np.ndarray
    associated: np.ndarray
    new: np.ndarray
    new_ids: np.ndarray

    @property
    def any_new(self) -> bool:
        return bool(self.new.any())

    def select(self, ancestors: np.ndarray) -> Association:
        """The rows of `ancestors (P,)`: a resampled particle keeps its ancestor's association."""
        return Association(
            self.slots[ancestors], self.associated[ancestors], self.new[ancestors], self.new_ids
        )


def associate_known(
    z_ids: np.ndarray, lm_ids: np.ndarray, lm_used: int, particles: int
) -> Association:
    """Known association: identities name the landmarks; the slot layout is shared.

    z_ids `(Z,)`, lm_ids `(M,)` identity per slot; lm_used: slots in use (same for every
    particle). An identity seen twice in one frame, or below 0, is ignored after its first use.
    """
    used = lm_ids[:lm_used]
    # One vectorised lookup per observation: no Python loop over the map, whose size the
    # tracker's latency must not depend on.
    match = used[None, :] == z_ids[:, None]
    slot_of = {
        int(i): int(np.argmax(row)) for i, row in zip(z_ids, match, strict=True) if row.any()
    }
    z = z_ids.shape[0]
    slots = np.full(z, -1, dtype=np.int64)
    associated = np.zeros(z, dtype=bool)
    new = np.zeros(z, dtype=bool)
    new_ids = np.full(z, -1, dtype=np.int64)
    seen: set[int] = set()
    next_slot = lm_used
    for j, ident in enumerate(int(i) for i in z_ids):
        if ident < 0 or ident in seen:
            continue
        seen.add(ident)
        if ident in slot_of:
            slots[j], associated[j] = slot_of[ident], True
        else:
            slots[j], new[j], new_ids[j] = next_slot, True, ident
            next_slot += 1
    tile = lambda a: np.tile(a, (particles, 1))  # noqa: E731
    return Association(tile(slots), tile(associated), tile(new), new_ids)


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
    observation (-1 elsewhere), to gather its landmark's slices.
    """
    p, c = cand_slots.shape
    nz = z.shape[0]
    cols = np.full((p, nz), -1, dtype=np.int64)
    slots = np.full((p, nz), -1, dtype=np.int64)
    associated = np.zeros((p, nz), dtype=bool)
    new = np.zeros((p, nz), dtype=bool)
    exists = cand_slots >= 0
    if c and exists.any():
        # Empty columns get a dummy landmark 1 m away so the masked arithmetic stays finite.
        safe_mean = np.where(exists[..., None], cand_mean, poses[:, None, :2] + 1.0)
        z_hat, hv, hf = observe(poses[:, None, :], safe_mean)
        s = hv @ pose_cov[:, None] @ np.swapaxes(hv, -1, -2)
        s = sym(s + hf @ cand_cov @ np.swapaxes(hf, -1, -2) + sensor.obs_cov)
        s = np.where(exists[..., None, None], s, np.eye(2))
        s_inv, s_det = inv2(s)
        log_det = np.log(s_det)
        candidate = exists & (z_hat[..., 0] <= sensor.max_range_m + cfg.candidate_margin_m)
    else:
        candidate = np.zeros((p, c), dtype=bool)
    taken = np.zeros((p, c), dtype=bool)
    n_new = np.zeros(p, dtype=np.int64)
    rows = np.arange(p)
    for j in range(nz):
        if candidate.any():
            nis = np.where(candidate, quad2(innovation(z[j], z_hat), s_inv), np.inf)
            best = np.argmin(np.where(candidate, nis + log_det, np.inf), axis=1)
            best_nis = nis[rows, best]
            accept = best_nis < cfg.gate_accept
            far = np.all(nis > cfg.gate_new, axis=1)
        else:
            best = np.zeros(p, dtype=np.int64)
            accept = np.zeros(p, dtype=bool)
            far = np.ones(p, dtype=bool)
        take = accept & ~taken[rows, best] if c else accept
        cols[take, j] = best[take]
        slots[take, j] = cand_slots[rows[take], best[take]]
        associated[take, j] = True
        taken[rows[take], best[take]] = True
        create = ~accept & far
        slots[create, j] = lm_count[create] + n_new[create]
        new[create, j] = True
        n_new += create
    return Association(slots, associated, new, np.full(nz, -1, dtype=np.int64)), cols
