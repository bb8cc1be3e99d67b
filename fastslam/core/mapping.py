"""The mapping half of a step, and what tracking needs of the map (ALGORITHM.md, 2 and 7).

The mapper owns the per-particle maps. For each frame with observations it answers the
tracker with map slices (only the landmarks that can be in view, so tracking never touches the
whole map), and afterwards applies the tracker's step record: the resampling ancestry, the
sampled poses and the association. Onboard, `fastslam.core.filter.step` calls the same functions,
so a distributed run reproduces the onboard one exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fastslam.core.association import Association, associate_known
from fastslam.core.config import AssociationMode, SensorConfig
from fastslam.core.landmarks import ekf_update
from fastslam.core.observation import landmark_from_observation
from fastslam.core.state import ParticleState, gather, widen_boxes, with_capacity

# The mapper's range filter is looser than the association's exact candidate test, so that
# round-off in either never drops a landmark the association would consider.
CANDIDATE_SLACK_M = 1.0


@dataclass(frozen=True, eq=False)
class KnownSlices:
    """Known association, decided by identity on the map: `association` `(P, Z)`, and the
    slices of the associated landmarks, mean `(P, Z, 2)`, cov `(P, Z, 2, 2)` (zeros where an
    observation is not associated)."""

    association: Association
    mean: np.ndarray
    cov: np.ndarray

    def rows(self, lo: int, hi: int) -> KnownSlices:
        a = self.association
        shard = Association(a.slots[lo:hi], a.associated[lo:hi], a.new[lo:hi], a.new_ids)
        return KnownSlices(shard, self.mean[lo:hi], self.cov[lo:hi])


@dataclass(frozen=True, eq=False)
class Candidates:
    """Unknown association: each particle's landmarks that may be in view, as columns in slot
    order. slots `(P, C)` (-1: empty column), mean `(P, C, 2)`, cov `(P, C, 2, 2)`, and
    count `(P,)`, the landmarks each particle has (the slot its next new landmark takes)."""

    slots: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    count: np.ndarray

    def rows(self, lo: int, hi: int) -> Candidates:
        return Candidates(self.slots[lo:hi], self.mean[lo:hi], self.cov[lo:hi], self.count[lo:hi])


MapSlices = KnownSlices | Candidates


def known_slices(state: ParticleState, z_ids: np.ndarray) -> KnownSlices:
    """The known association of `z_ids (Z,)` on the map, and its landmarks' slices."""
    assoc = associate_known(z_ids, state.lm_ids, int(state.lm_count[0]), state.particles)
    mean, cov = gather(state.lm_mean, state.lm_cov, np.where(assoc.associated, assoc.slots, -1))
    return KnownSlices(assoc, mean, cov)


def candidates(
    state: ParticleState, poses: np.ndarray, sensor: SensorConfig, margin_m: float
) -> Candidates:
    """Each particle's landmarks within `max_range_m + margin_m` (plus a slack) of its
    predicted position `poses (P, 3)`."""
    p, m = state.particles, state.capacity
    reach = sensor.max_range_m + margin_m + CANDIDATE_SLACK_M
    if state.lm_box is None:
        pool = np.arange(m)
    else:
        # Slots whose box meets the particles' positions grown by the reach: O(M), not O(P M).
        lo = poses[:, :2].min(axis=0) - reach
        hi = poses[:, :2].max(axis=0) + reach
        box = state.lm_box
        pool = np.nonzero(np.all((box[:, 0] <= hi) & (box[:, 1] >= lo), axis=1))[0]
    exists = pool[None, :] < state.lm_count[:, None]
    d = state.lm_mean[:, pool] - poses[:, None, :2]
    near = exists & (np.einsum("pmi,pmi->pm", d, d) <= reach * reach)
    width = int(near.sum(axis=1).max()) if pool.size else 0
    slots = np.full((p, width), -1, dtype=np.int64)
    mean = np.zeros((p, width, 2))
    cov = np.zeros((p, width, 2, 2))
    if width:
        p_idx, k_idx = np.nonzero(near)  # row-major: slot order within each particle
        col = (np.cumsum(near, axis=1) - 1)[p_idx, k_idx]
        s_idx = pool[k_idx]
        slots[p_idx, col] = s_idx
        mean[p_idx, col] = state.lm_mean[p_idx, s_idx]
        cov[p_idx, col] = state.lm_cov[p_idx, s_idx]
    return Candidates(slots, mean, cov, state.lm_count.copy())


def map_slices(
    state: ParticleState,
    poses: np.ndarray,
    z_ids: np.ndarray,
    sensor: SensorConfig,
    association: AssociationMode,
    margin_m: float,
) -> MapSlices:
    """What tracking a frame needs of the map, for the predicted `poses (P, 3)`."""
    if association == "known":
        return known_slices(state, z_ids)
    return candidates(state, poses, sensor, margin_m)


@dataclass(frozen=True, eq=False)
class StepRecord:
    """What the tracker decided in one frame with observations, for the mapper to apply.

    ancestors `(P,)` (None: no resampling), then for the particles after resampling: the
    sampled poses `(P, 3)`, log-weights `(P,)`, and the association, `slots (P, Z)`,
    `associated (P, Z)`, `new (P, Z)`, of the frame's observations z `(Z, 2)`, z_ids `(Z,)`.
    """

    seq: int
    z: np.ndarray
    z_ids: np.ndarray
    ancestors: np.ndarray | None
    poses: np.ndarray
    log_w: np.ndarray
    slots: np.ndarray
    associated: np.ndarray
    new: np.ndarray


def _record_association(
    state: ParticleState, record: StepRecord, association: AssociationMode
) -> Association:
    """The association to apply on the mapper's map (after resampling).

    Known association is decided again by identity, on this map: with staleness 0 it is the
    tracker's; on a staler map the tracker may have seen as new a landmark created since.
    Unknown association keeps the tracker's associated slots (slots are append-only, so a
    stale map's slots hold in the current one) and numbers new landmarks after this map's own.
    """
    if association == "known":
        return associate_known(record.z_ids, state.lm_ids, int(state.lm_count[0]), state.particles)
    if record.slots.shape != record.associated.shape or record.poses.shape[0] != state.particles:
        raise ValueError("record does not match the map's particles")
    beyond = record.associated & (record.slots >= state.lm_count[:, None])
    if beyond.any():
        raise ValueError("record associates an observation with a landmark the map lacks")
    new = record.new
    new_slots = state.lm_count[:, None] + np.cumsum(new, axis=1) - 1
    slots = np.where(record.associated, record.slots, np.where(new, new_slots, -1))
    return Association(slots, record.associated, new, np.full(new.shape[1], -1, dtype=np.int64))


def apply_record(
    state: ParticleState,
    record: StepRecord,
    obs_cov: np.ndarray,
    association: AssociationMode,
) -> ParticleState:
    """Follow the ancestry, then update and add landmarks given the sampled poses."""
    if record.ancestors is not None:
        state = state.select(record.ancestors)
    assoc = _record_association(state, record, association)
    sel_mean, sel_cov = gather(
        state.lm_mean, state.lm_cov, np.where(assoc.associated, assoc.slots, -1)
    )
    state = update_map(state, record.poses, record.z, assoc, sel_mean, sel_cov, obs_cov)
    return replace(
        state,
        poses=record.poses,
        pose_cov=np.zeros_like(state.pose_cov),
        log_w=record.log_w,
    )


def update_map(
    state: ParticleState,
    sampled: np.ndarray,
    z: np.ndarray,
    assoc: Association,
    sel_mean: np.ndarray,
    sel_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> ParticleState:
    """Step 7: EKF updates and new landmarks given the sampled poses `(P, 3)`; sel_mean
    `(P, Z, 2)`, sel_cov `(P, Z, 2, 2)` are the associated landmarks' slices."""
    n_new = assoc.new.sum(axis=1)
    state = with_capacity(state, int((state.lm_count + n_new).max()))
    lm_mean, lm_cov = state.lm_mean.copy(), state.lm_cov.copy()
    lm_box = None if state.lm_box is None else state.lm_box.copy()
    if assoc.associated.any():
        p_idx, j_idx = np.nonzero(assoc.associated)
        mean, cov = ekf_update(
            sampled[p_idx], z[j_idx], sel_mean[p_idx, j_idx], sel_cov[p_idx, j_idx], obs_cov
        )
        lm_mean[p_idx, assoc.slots[p_idx, j_idx]] = mean
        lm_cov[p_idx, assoc.slots[p_idx, j_idx]] = cov
        widen_boxes(lm_box, assoc.slots[p_idx, j_idx], mean)
    lm_ids = state.lm_ids
    if assoc.any_new:
        p_idx, j_idx = np.nonzero(assoc.new)
        mean, cov = landmark_from_observation(sampled[p_idx], z[j_idx], obs_cov)
        lm_mean[p_idx, assoc.slots[p_idx, j_idx]] = mean
        lm_cov[p_idx, assoc.slots[p_idx, j_idx]] = cov
        widen_boxes(lm_box, assoc.slots[p_idx, j_idx], mean)
        new_cols = np.nonzero(assoc.new_ids >= 0)[0]
        if new_cols.size:
            lm_ids = lm_ids.copy()
            lm_ids[assoc.slots[0, new_cols]] = assoc.new_ids[new_cols]
    return replace(
        state,
        lm_mean=lm_mean,
        lm_cov=lm_cov,
        lm_count=state.lm_count + n_new,
        lm_ids=lm_ids,
        lm_box=lm_box,
    )
