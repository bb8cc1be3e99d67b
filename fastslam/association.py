"""Data association (ALGORITHM.md, step 2): which landmark each observation belongs to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.config import FilterConfig, SensorConfig
from fastslam.linalg import inv2, quad2, sym
from fastslam.observation import innovation, observe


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
    slot_of = {int(i): s for s, i in enumerate(lm_ids[:lm_used]) if i >= 0}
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
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    lm_count: np.ndarray,
    sensor: SensorConfig,
    cfg: FilterConfig,
) -> Association:
    """Per-particle maximum-likelihood association with an accept gate and a new-landmark gate.

    poses `(P, 3)`, pose_cov `(P, 3, 3)` (the prediction), z `(Z, 2)`, lm_mean `(P, M, 2)`,
    lm_cov `(P, M, 2, 2)`, lm_count `(P,)`. The innovation covariance includes the pose
    uncertainty, `S = Hv Pv Hv^T + Hf Sigma Hf^T + R` (Montemerlo's FastSLAM 2.0 association).
    """
    p, m = lm_mean.shape[:2]
    nz = z.shape[0]
    slots = np.full((p, nz), -1, dtype=np.int64)
    associated = np.zeros((p, nz), dtype=bool)
    new = np.zeros((p, nz), dtype=bool)
    exists = np.arange(m)[None, :] < lm_count[:, None]
    if m and exists.any():
        # Free slots get a dummy landmark 1 m away so the masked arithmetic stays finite.
        safe_mean = np.where(exists[..., None], lm_mean, poses[:, None, :2] + 1.0)
        z_hat, hv, hf = observe(poses[:, None, :], safe_mean)
        s = hv @ pose_cov[:, None] @ np.swapaxes(hv, -1, -2)
        s = sym(s + hf @ lm_cov @ np.swapaxes(hf, -1, -2) + sensor.obs_cov)
        s = np.where(exists[..., None, None], s, np.eye(2))
        s_inv, s_det = inv2(s)
        log_det = np.log(s_det)
        candidate = exists & (z_hat[..., 0] <= sensor.max_range_m + cfg.candidate_margin_m)
    else:
        candidate = np.zeros((p, m), dtype=bool)
    taken = np.zeros((p, m), dtype=bool)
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
        take = accept & ~taken[rows, best]
        slots[take, j] = best[take]
        associated[take, j] = True
        taken[rows[take], best[take]] = True
        create = ~accept & far
        slots[create, j] = lm_count[create] + n_new[create]
        new[create, j] = True
        n_new += create
    return Association(slots, associated, new, np.full(nz, -1, dtype=np.int64))
