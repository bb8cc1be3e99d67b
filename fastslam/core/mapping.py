"""The mapping half of a step, and what tracking needs of the map (ALGORITHM.md, 2 and 7).

The mapper owns the per-particle maps. For each frame with observations it answers the
tracker with map slices (only the landmarks that can be in view, so tracking never touches the
whole map), and afterwards applies the tracker's step record: the resampling ancestry, the
sampled poses and the association. Onboard, `fastslam.core.filter.step` calls the same functions,
so a distributed run reproduces the onboard one exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.association import Association, associate_known, first_uses
from fastslam.core.config import AssociationMode, FilterConfig, SensorConfig
from fastslam.core.identities import IdTable
from fastslam.core.kernels import map_update_kernel
from fastslam.core.state import ParticleState
from fastslam.core.store import Landmarks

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
        return KnownSlices(self.association.rows(lo, hi), self.mean[lo:hi], self.cov[lo:hi])


@dataclass(frozen=True, eq=False)
class Candidates:
    """Unknown association: each particle's landmarks that may be in view, as columns in slot
    order. slots `(P, C)` (-1: empty column), mean `(P, C, 2)`, cov `(P, C, 2, 2)`, and
    count `(P,)`, the slots each particle has used (the slot its next new landmark takes)."""

    slots: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    count: np.ndarray

    def rows(self, lo: int, hi: int) -> Candidates:
        return Candidates(self.slots[lo:hi], self.mean[lo:hi], self.cov[lo:hi], self.count[lo:hi])


MapSlices = KnownSlices | Candidates


def known_slots(ids: IdTable, z_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The slot of each observation's identity `z_ids (Z,)`: `(Z,)`, -1 for an observation
    that is ignored (`first_uses`); an identity the table lacks gets the next free slot, in
    frame order (the slot `IdTable.extend` gives it). Also `(K,)` those new identities."""
    return ids.assign(z_ids, first_uses(z_ids))


def known_slices(state: ParticleState, z_ids: np.ndarray) -> KnownSlices:
    """The known association of `z_ids (Z,)` on the map, and its landmarks' slices."""
    slots, _ = known_slots(state.ids, z_ids)
    mean, cov, has = state.landmarks.grid(slots)  # O(P Z log_F M), whatever the map
    # Zeros where not associated already: the store gives zeros where a particle has no
    # landmark (has False) and for slot -1 (an ignored observation).
    return KnownSlices(associate_known(slots, has), mean, cov)


def candidates(
    state: ParticleState, poses: np.ndarray, sensor: SensorConfig, margin_m: float
) -> Candidates:
    """Each particle's landmarks within `max_range_m + margin_m` (plus a slack) of its
    predicted position `poses (P, 3)`: a range search in the store, whose work grows with the
    landmarks in range, not with the map."""
    reach = sensor.max_range_m + margin_m + CANDIDATE_SLACK_M
    out_slots, mean, cov = state.landmarks.near_columns(poses[:, :2], reach)
    return Candidates(out_slots, mean, cov, state.lm_count.copy())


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
    With `resample_after` (FilterConfig.order "draw_first") the poses, log-weights and
    association are those of the particles before resampling: their maps are updated first,
    then copied by `ancestors`.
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
    resample_after: bool = False


def apply_record(
    state: ParticleState,
    record: StepRecord,
    sensor: SensorConfig,
    cfg: FilterConfig,
    seen: tuple[np.ndarray, np.ndarray] | None = None,
) -> ParticleState:
    """Follow the ancestry, then update and add landmarks given the sampled poses, and (with
    landmark existence, `FilterConfig`) weaken or remove the landmarks in view not seen.

    The association applied: known association is decided again by identity, on this map
    (with staleness 0 it is the tracker's; on a staler map the tracker may have seen as new a
    landmark created since); unknown association keeps the tracker's associated slots (slots
    are never reused, so a stale map's slots hold in the current one) and numbers new
    landmarks after this map's own.

    `seen`: mean `(P, Z, 2)` and cov `(P, Z, 2, 2)` of the record's associated landmarks,
    of the record's rows (after resampling, unless `resample_after`), read from this same map
    (the onboard step has them from tracking): the record's association is then applied as it
    is, and the map is not read again.
    Raises ValueError (and changes nothing) if the record does not fit the map.
    """
    landmarks = state.landmarks
    if record.ancestors is not None and not record.resample_after:
        # The maps follow the ancestry; the poses and weights become the record's.
        landmarks = landmarks.select(record.ancestors)
    p = landmarks.particles
    if record.poses.shape[0] != p or record.slots.shape != record.associated.shape:
        raise ValueError("record does not match the map's particles")
    ids = None
    if cfg.association == "known":
        slots, new_ids = known_slots(state.ids, record.z_ids)
        ids = state.ids.extend(new_ids)
        if seen is None:
            mean, cov, has = landmarks.grid(slots)
            assoc = associate_known(slots, has)
        else:
            assoc = Association(record.slots, record.associated, record.new)
    else:
        new = record.new
        new_slots = landmarks.count[:, None] + np.cumsum(new, axis=1) - 1
        slots = np.where(record.associated, record.slots, np.where(new, new_slots, -1))
        assoc = Association(slots, record.associated, new)
        if seen is None:
            mean, cov, has = landmarks.grid(np.where(assoc.associated, slots, -1))
            if (assoc.associated & ~has).any():
                raise ValueError("record associates an observation with a landmark the map lacks")
    if seen is not None:
        mean, cov = seen
    existence = cfg if cfg.association == "unknown" and cfg.existence_miss > 0 else None
    landmarks = update_map(landmarks, record.poses, record.z, assoc, mean, cov, sensor, existence)
    state = ParticleState(record.poses, np.zeros((p, 3, 3)), record.log_w, landmarks, ids)
    if record.ancestors is not None and record.resample_after:
        state = state.select(record.ancestors)
    return state


def missed_in_view(
    landmarks: Landmarks, poses: np.ndarray, assoc: Association, sensor: SensorConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each particle's landmarks in the sensor's field of view from `poses (P, 3)` (within
    max_range_m, bearing within fov_rad / 2) that no observation of the frame was associated
    with (`assoc`): particle indices `(K,)` and slots `(K,)`, by particle, then slot, and
    those landmarks' mean `(K, 2)`, cov `(K, 2, 2)` and existence score `(K,)`."""
    p_idx, slots, mean, cov, score = landmarks.near_scored(poses[:, :2], sensor.max_range_m)
    d = mean - poses[p_idx, :2]
    bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - poses[p_idx, 2])
    in_view = np.abs(bearing) <= 0.5 * sensor.fov_rad
    width = landmarks.capacity
    seen_p, seen_j = np.nonzero(assoc.associated)
    seen = seen_p * width + assoc.slots[seen_p, seen_j]
    missed = in_view & ~np.isin(p_idx * width + slots, seen)
    return p_idx[missed], slots[missed], mean[missed], cov[missed], score[missed]


def update_map(
    landmarks: Landmarks,
    sampled: np.ndarray,
    z: np.ndarray,
    assoc: Association,
    prior_mean: np.ndarray,
    prior_cov: np.ndarray,
    sensor: SensorConfig,
    existence: FilterConfig | None = None,
) -> Landmarks:
    """Step 7: EKF updates of the associated landmarks (their values before the frame,
    `prior_mean (P, Z, 2)`, `prior_cov (P, Z, 2, 2)`, where associated) and the new
    landmarks, given the sampled poses `(P, 3)` and the frame's observations `z (Z, 2)`,
    written to the store in one call (compiled: `fastslam.core.kernels.map_update_kernel`).
    With `existence` (its existence_hit and existence_miss) also the landmarks' existence
    scores: raised for those seen, lowered for those in view not seen (`missed_in_view`),
    which go when below 0."""
    n = int(assoc.associated.sum() + assoc.new.sum())
    out_p = np.empty(n, dtype=np.int64)
    out_slot = np.empty(n, dtype=np.int64)
    out_mean = np.empty((n, 2))
    out_cov = np.empty((n, 2, 2))
    map_update_kernel(
        np.ascontiguousarray(sampled, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        np.ascontiguousarray(assoc.associated),
        np.ascontiguousarray(assoc.new),
        np.ascontiguousarray(assoc.slots, dtype=np.int64),
        np.ascontiguousarray(prior_mean, dtype=np.float64),
        np.ascontiguousarray(prior_cov, dtype=np.float64),
        np.ascontiguousarray(sensor.obs_covs(z), dtype=np.float64),
        out_p,
        out_slot,
        out_mean,
        out_cov,
    )
    if existence is None:
        return landmarks.write(out_p, out_slot, out_mean, out_cov)
    # A new landmark's slot is empty, score 0: it starts at existence_hit.
    score = landmarks.scores(out_p, out_slot) + existence.existence_hit
    miss_p, miss_slot, miss_mean, miss_cov, miss_score = missed_in_view(
        landmarks, sampled, assoc, sensor
    )
    miss_score = miss_score - existence.existence_miss
    return landmarks.write(
        np.concatenate([out_p, miss_p]),
        np.concatenate([out_slot, miss_slot]),
        np.concatenate([out_mean, miss_mean]),
        np.concatenate([out_cov, miss_cov]),
        used=np.concatenate([np.ones(n, dtype=bool), miss_score >= 0.0]),
        score=np.concatenate([score, miss_score]),
    )
