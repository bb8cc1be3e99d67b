"""The step with every logical shard's maps in a landmark store of its own, as workers that
keep their shards' maps would run it (docs/ARCHITECTURE.md, "Logical shards").

Each shard tracks its rows on its own maps (association, proposal and weight, or the draw),
the tracker's part stays whole (`fastslam.core.tracking.conclude`), and each shard then
brings its maps up to the record: copies whose ancestor is another shard's take that
ancestor's map through a pack (`fastslam.core.map_pack`), and the landmark updates of its
rows go into its own store. Every piece is elementwise over rows, so this equals
`fastslam.core.filter.step` bit for bit (tests/test_sharded.py): the one-store step stays the
onboard filter, and this is the reference for a worker's share of it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, fields, replace

import numpy as np

from fastslam.core.association import Association
from fastslam.core.coast import Coast, catch_up, coast_moves, next_coast
from fastslam.core.config import FilterConfig, RobotModel, SensorConfig
from fastslam.core.frames import Frame
from fastslam.core.identities import IdTable
from fastslam.core.map_pack import BaseIndex, pack_maps, stack_maps, unpack_maps
from fastslam.core.mapping import StepRecord, apply_record, known_slots, map_slices
from fastslam.core.proposal import Proposal, Sample, draw
from fastslam.core.shards import shard_bounds
from fastslam.core.state import ParticleState, PriorMap, prior_maps, weights_from_log
from fastslam.core.store import Landmarks, StoreLayout
from fastslam.core.tracking import conclude, conclude_drawn, sample_particles, track_particles


@dataclass(frozen=True, eq=False)
class ShardMaps:
    """Rows `[lo, hi)` of the set: their maps, in a store of their own, and that store's
    prior map (`base`, None without one)."""

    lo: int
    hi: int
    landmarks: Landmarks
    base: BaseIndex | None


@dataclass(frozen=True, eq=False)
class ShardedState:
    """The particle set as the tracker holds it (poses `(P, 3)`, pose_cov `(P, 3, 3)`,
    log_w `(P,)`, the coast, and with known association the identities' slots) and the
    non-empty logical shards' maps, in row order."""

    poses: np.ndarray
    pose_cov: np.ndarray
    log_w: np.ndarray
    ids: IdTable | None
    shards: tuple[ShardMaps, ...]
    coast: Coast | None = None

    def whole(self) -> ParticleState:
        """The set with its maps in one store (for reading it as onboard)."""
        parts = [
            unpack_maps(pack_maps(s.landmarks, np.arange(s.hi - s.lo)), self.shards[0].landmarks)
            for s in self.shards[1:]
        ]
        maps = stack_maps([self.shards[0].landmarks, *parts])
        return ParticleState(self.poses, self.pose_cov, self.log_w, maps, self.ids, self.coast)


def initial_sharded(
    state: ParticleState,
    cfg: FilterConfig,
    prior: PriorMap | None = None,
    layout: StoreLayout | None = None,
) -> ShardedState:
    """`state` (`fastslam.core.state.initial_state`) with each logical shard's maps, the same
    start, built in a store of its own."""
    bounds = shard_bounds(cfg.particles, cfg.shards)
    shards = []
    for lo, hi in itertools.pairwise(bounds):
        if hi > lo:
            maps, _ = prior_maps(prior, replace(cfg, particles=int(hi - lo)), layout)
            base = BaseIndex.of(maps) if prior is not None and prior.ids.size else None
            shards.append(ShardMaps(int(lo), int(hi), maps, base))
    return ShardedState(state.poses, state.pose_cov, state.log_w, state.ids, tuple(shards))


def stack_rows(parts: list) -> object:
    """One dataclass of row arrays (proposals, draws, associations) from the rows of `parts`,
    in order."""
    kind = type(parts[0])
    return kind(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(kind)))


def take_rows(part, rows: np.ndarray) -> object:
    """The dataclass of row arrays `part` (proposals, draws, association) at `rows`."""
    return type(part)(*(getattr(part, f.name)[rows] for f in fields(part)))


def follow_ancestry(shards: tuple[ShardMaps, ...], ancestors: np.ndarray) -> tuple[ShardMaps, ...]:
    """Each shard's maps as copies of its rows' `ancestors (P,)`: its own particles' from its
    store, the others' packed from their shard's store (each distinct map once, less the
    prior both hold) and unpacked into its own."""
    out = []
    for shard in shards:
        anc = ancestors[shard.lo : shard.hi]
        index = np.empty(anc.shape[0], dtype=np.int64)
        home = (anc >= shard.lo) & (anc < shard.hi)
        index[home] = anc[home] - shard.lo
        parts, offset = [shard.landmarks], shard.hi - shard.lo
        for source in shards:
            taken = ~home & (anc >= source.lo) & (anc < source.hi)
            if source is shard or not taken.any():
                continue
            needed = np.unique(anc[taken])
            pack = pack_maps(source.landmarks, needed - source.lo, source.base)
            parts.append(unpack_maps(pack, shard.landmarks, shard.base))
            index[taken] = offset + np.searchsorted(needed, anc[taken])
            offset += needed.shape[0]
        maps = stack_maps(parts).select(index)
        out.append(replace(shard, landmarks=maps))
    return tuple(out)


def update_shards(
    shards: tuple[ShardMaps, ...],
    record: StepRecord,
    ids: IdTable | None,
    robot: RobotModel,
    cfg: FilterConfig,
) -> tuple[ShardMaps, ...]:
    """Each shard's landmark updates for its rows of `record` (whose rows are the shards' rows
    as they stand: no ancestry left to follow), read from and written to its own store."""
    out = []
    for shard in shards:
        lo, hi = shard.lo, shard.hi
        rows = replace(
            record, ancestors=None, resample_after=False, poses=record.poses[lo:hi],
            log_w=record.log_w[lo:hi], slots=record.slots[lo:hi],
            associated=record.associated[lo:hi], new=record.new[lo:hi],
        )  # fmt: skip
        n = hi - lo
        mine = ParticleState(rows.poses, np.zeros((n, 3, 3)), rows.log_w, shard.landmarks, ids)
        after = apply_record(mine, rows, robot.sensor, cfg)
        out.append(replace(shard, landmarks=after.landmarks))
    return tuple(out)


def foreign_parents(ancestors: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """The distinct parents, sorted, outside rows `[lo, hi)` of those rows' `ancestors (n,)`."""
    outside = ancestors[(ancestors < lo) | (ancestors >= hi)]
    return np.unique(outside).astype(np.int64)


def held_record(
    seq: int,
    z: np.ndarray,
    z_ids: np.ndarray,
    tracked: Proposal | Sample,
    assoc: Association,
    ancestors: np.ndarray | None,
    lo: int,
    hi: int,
    cfg: FilterConfig,
) -> tuple[StepRecord, np.ndarray]:
    """What the holder of rows `[lo, hi)`'s maps needs of the record of frame `seq`, made by
    it from the tracking it did for them and the tracker's `ancestors` (global,
    `(hi - lo,)`, or None): `tracked` and `assoc` are the rows `[lo, hi)` then
    `foreign_parents(ancestors, lo, hi)` (their rows, which the tracker sends). The record's
    rows are the children `[lo, hi)` (resampling first) or, drawing first, the rows as drawn,
    `[lo, hi)` then the parents from other rows, whose maps are updated before they are
    copied. Resampling first, the poses are drawn here as `fastslam.core.tracking.conclude`
    draws them (each global row's normals), so they are the tracker's to the bit. The
    record's weights are not known here and not needed for the maps (zeros). Also the rows'
    poses after the step `(hi - lo, 3)`."""
    n = hi - lo
    local = np.arange(n)
    if ancestors is not None:
        parents = foreign_parents(ancestors, lo, hi)
        inside = (ancestors >= lo) & (ancestors < hi)
        local = np.where(inside, ancestors - lo, n + np.searchsorted(parents, ancestors))
    if isinstance(tracked, Proposal):  # resampling first: the record's rows are the children
        poses = draw(tracked.mean, tracked.chol, local, cfg.seed, seq, first=lo)
        part_assoc = assoc.select(local)
        record = StepRecord(
            seq, z, z_ids, ancestors, poses, np.zeros(n), part_assoc.slots,
            part_assoc.associated, part_assoc.new,
        )  # fmt: skip
        return record, poses
    rows = tracked.poses.shape[0]
    if ancestors is None:
        rows = n
    record = StepRecord(
        seq, z, z_ids, ancestors, tracked.poses[:rows], np.zeros(rows), assoc.slots[:rows],
        assoc.associated[:rows], assoc.new[:rows], resample_after=True,
    )  # fmt: skip
    return record, tracked.poses[local]


def advance_rows(
    maps: Landmarks,
    ids: IdTable | None,
    lo: int,
    hi: int,
    part: StepRecord,
    foreign: Landmarks | None,
    sensor: SensorConfig,
    cfg: FilterConfig,
    seen: tuple[np.ndarray, np.ndarray] | None = None,
) -> ParticleState:
    """Rows `[lo, hi)`'s maps (and identities) after a record, from `maps` (their `hi - lo`
    maps after the record before it) and `part` (`held_record`'s record of those rows):
    copies of parents from other rows take their maps from `foreign` (the maps of
    `foreign_parents(part.ancestors, lo, hi)` after the record before, in the store of
    `maps`; None if there are none); `seen`: `apply_record`'s, for the rows it applies to.
    Elementwise over rows, as `follow_ancestry` and `update_shards` are, so it equals the
    one-store step's maps of those rows bit for bit. The state's poses
    and weights are the record's, not the set's after resampling."""
    n = hi - lo
    anc = part.ancestors
    parents = foreign_parents(anc, lo, hi) if anc is not None else np.zeros(0, dtype=np.int64)
    if parents.size:
        if foreign is None or foreign.particles != parents.size:
            raise ValueError(f"{parents.size} parents from other rows, not their maps")
        maps = stack_maps([maps, foreign])
    plain = replace(part, ancestors=None, resample_after=False)
    if anc is not None:
        inside = (anc >= lo) & (anc < hi)
        local = np.where(inside, anc - lo, n + np.searchsorted(parents, anc))
    if anc is not None and not part.resample_after:
        maps = maps.select(local)
    rows = part.poses.shape[0]
    if maps.particles != rows:
        raise ValueError(f"record rows ({rows}) do not match the maps ({maps.particles})")
    state = ParticleState(part.poses, np.zeros((rows, 3, 3)), part.log_w, maps, ids)
    state = apply_record(state, plain, sensor, cfg, seen)
    if anc is not None and part.resample_after:
        state = state.select(local)
    return state


def resample_updated(
    updated: ParticleState,
    ids: IdTable | None,
    lo: int,
    hi: int,
    part: StepRecord,
    foreign: Landmarks | None,
    sensor: SensorConfig,
    cfg: FilterConfig,
) -> ParticleState:
    """`advance_rows` drawing first (`part.resample_after`) for rows whose own update is done
    already: `updated`, `advance_rows` of rows `[lo, hi)` with their own draws and no
    resampling (what a worker does while it waits for the tracker's resampling); `ids`: the
    identities before the record. The parents from other rows (`foreign`, as for
    `advance_rows`) get their update, then the rows follow the ancestry. Elementwise over
    rows, so it equals `advance_rows` bit for bit."""
    anc = part.ancestors
    if anc is None:
        return updated
    n = hi - lo
    parents = foreign_parents(anc, lo, hi)
    state = updated
    if parents.size:
        if foreign is None or foreign.particles != parents.size:
            raise ValueError(f"{parents.size} parents from other rows, not their maps")
        theirs = replace(
            part, ancestors=None, resample_after=False, poses=part.poses[n:],
            log_w=part.log_w[n:], slots=part.slots[n:], associated=part.associated[n:],
            new=part.new[n:],
        )  # fmt: skip
        k = parents.size
        moved = ParticleState(theirs.poses, np.zeros((k, 3, 3)), theirs.log_w, foreign, ids)
        moved = apply_record(moved, theirs, sensor, cfg)
        state = ParticleState(
            np.concatenate([updated.poses, moved.poses]),
            np.zeros((n + k, 3, 3)),
            np.concatenate([updated.log_w, moved.log_w]),
            stack_maps([updated.landmarks, moved.landmarks]),
            updated.ids,
        )
    inside = (anc >= lo) & (anc < hi)
    return state.select(np.where(inside, anc - lo, n + np.searchsorted(parents, anc)))


def sharded_step(
    state: ShardedState, frame: Frame, robot: RobotModel, cfg: FilterConfig
) -> tuple[ShardedState, StepRecord | None]:
    """`fastslam.core.filter.step` with the maps kept by shard; its estimate is the
    tracker's (`conclude`'s), so only the new state and the record are returned."""
    if frame.z.shape[0] == 0:
        poses, pose_cov, coast = next_coast(
            state.poses, state.pose_cov, lambda: weights_from_log(state.log_w), state.coast,
            frame.control, frame.dt_s, robot.motion,
        )  # fmt: skip
        return replace(state, poses=poses, pose_cov=pose_cov, coast=coast), None
    moves = coast_moves(state.coast, frame.control, frame.dt_s)
    poses, pose_cov = catch_up(state.poses, state.pose_cov, *moves, robot.motion)
    tracked, assocs = [], []
    for shard in state.shards:
        lo, hi = shard.lo, shard.hi
        mine = ParticleState(
            poses[lo:hi], pose_cov[lo:hi], state.log_w[lo:hi], shard.landmarks, state.ids
        )
        slices = map_slices(
            mine, poses[lo:hi], frame.z_ids, robot.sensor, cfg.association, cfg.candidate_margin_m
        )
        if cfg.order == "draw_first":
            part, assoc = sample_particles(
                poses[lo:hi], pose_cov[lo:hi], frame.z, slices, robot.sensor, cfg,
                np.arange(lo, hi), frame.seq,
            )  # fmt: skip
        else:
            part, assoc = track_particles(
                poses[lo:hi], pose_cov[lo:hi], frame.z, slices, robot.sensor, cfg
            )
        tracked.append(part)
        assocs.append(assoc)
    whole, assoc = stack_rows(tracked), stack_rows(assocs)
    finish = conclude_drawn if cfg.order == "draw_first" else conclude
    done = finish(state.log_w, whole, assoc, frame.seq, frame.z, frame.z_ids, cfg)
    record = done.record
    ids = state.ids
    if cfg.association == "known":  # new identities get the next slots, as in apply_record
        ids = state.ids.extend(known_slots(state.ids, frame.z_ids)[1])
    shards = state.shards
    if record.ancestors is not None and not record.resample_after:
        shards = follow_ancestry(shards, record.ancestors)
    shards = update_shards(shards, record, state.ids, robot, cfg)
    poses, log_w = record.poses, record.log_w
    if record.ancestors is not None and record.resample_after:
        shards = follow_ancestry(shards, record.ancestors)
        p = record.ancestors.shape[0]
        poses, log_w = poses[record.ancestors], np.full(p, -np.log(p))
    after = ShardedState(poses, np.zeros_like(state.pose_cov), log_w, ids, shards)
    return after, record
