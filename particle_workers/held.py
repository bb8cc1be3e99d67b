"""The maps a particle worker keeps: for each robot, the rows of its recent jobs, their maps
and poses after the newest record it has applied to them, and its tracking of them since
(docs/ARCHITECTURE.md, "Maps held by the workers").

A job names the maps it is tracked on (after record `map_seq`). Held maps after `map_seq`
serve as they are (a job sent again). A worker that tracked the rows for record `map_seq` on
its maps after the record before makes the record's rows itself, from its own tracking and
the tracker's resampling (`fastslam.core.sharded.held_record`), and follows it
(`fastslam.core.sharded.advance_rows`), taking the maps of parents from other rows from the
mapper. Drawing first, the rows' own landmark updates, which do not depend on the
resampling, are made between jobs (`HeldMaps.update_idle`), so that the next job only
resamples. Anything else (a worker that joins, rows that moved to it, a job retried on it, a
robot's new session) comes whole from the mapper. The mapper holds every particle's map
after every record it has applied, so what is held here is only ever a copy of what it can
give back.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fastslam.core.association import Association
from fastslam.core.config import FilterConfig, SensorConfig
from fastslam.core.identities import IdTable
from fastslam.core.map_pack import BaseIndex, MapPack, unpack_maps
from fastslam.core.proposal import Proposal, Sample
from fastslam.core.sharded import advance_rows, held_record, resample_updated, stack_rows
from fastslam.core.state import ParticleState, PriorMap, prior_maps
from fastslam.core.store import Landmarks
from fastslam.net.messages import HeldStep

# (robot, map_seq, rows, with the prior map) -> the rows' maps after record map_seq, the
# identities by slot (known association), the prior map (if asked for), the rows' poses and
# log-weights
Fetch = Callable[
    [str, int, np.ndarray, bool],
    tuple[MapPack, np.ndarray | None, PriorMap | None, np.ndarray, np.ndarray],
]
KEEP = 64  # row ranges kept over all robots: one or two of each robot a worker serves


@dataclass(frozen=True, eq=False)
class Tracked:
    """A job's tracking of the rows (proposals or draws, association) for record `seq`, of
    observations `z (Z, 2)`, `z_ids (Z,)`."""

    seq: int
    z: np.ndarray
    z_ids: np.ndarray
    tracked: Proposal | Sample
    assoc: Association
    # Known association: the slices the tracking read, mean `(n, Z, 2)` and cov
    # `(n, Z, 2, 2)`, which the record's landmark updates then take instead of reading the
    # map again (`fastslam.core.mapping.apply_record`'s `seen`, as onboard).
    seen: tuple[np.ndarray, np.ndarray] | None = None
    # The job's models, for the rows' update while the worker waits (`HeldMaps.update_idle`).
    sensor: SensorConfig | None = None
    cfg: FilterConfig | None = None


@dataclass(frozen=True, eq=False)
class Held:
    """Rows' maps, poses `(n, 3)` and log-weights `(n,)` after record `seq` of the robot's
    session `epoch`, in a store whose prior map (if any) is `base`; `since`: the rows'
    tracking on these maps. The log-weights are the set's up to a constant (the same for
    all of the rows): the rows' weights relative to each other."""

    epoch: str
    seq: int
    landmarks: Landmarks
    ids: IdTable | None
    base: BaseIndex | None
    poses: np.ndarray
    log_w: np.ndarray
    since: Tracked | None = None
    # Drawing first: the rows after `since`'s update of their own draws, before the record's
    # resampling (`fastslam.core.sharded.resample_updated`), made while the worker waited.
    updated: ParticleState | None = None


@dataclass
class HeldCounts:
    """What came from the mapper (whole row ranges; parents' maps at a record) and what the
    worker did itself (records followed; maps reused as they were)."""

    whole: int = 0
    whole_rows: int = 0
    parents: int = 0
    parent_rows: int = 0
    advanced: int = 0
    reused: int = 0
    updated_idle: int = 0  # records whose rows' own update was made while waiting


class HeldMaps:
    def __init__(self, fetch: Fetch, keep: int = KEEP) -> None:
        self._fetch = fetch
        self._keep = keep
        self._held: OrderedDict[tuple[str, int, int], Held] = OrderedDict()
        self._to_update: OrderedDict[tuple[str, int, int], None] = OrderedDict()
        self._newest: dict[tuple[str, str], int] = {}  # (robot, epoch): newest frame tracked
        self.counts = HeldCounts()

    def maps(
        self,
        robot: str,
        epoch: str,
        lo: int,
        hi: int,
        map_seq: int,
        step: HeldStep | None,
        has_prior: bool,
        sensor: SensorConfig,
        cfg: FilterConfig,
    ) -> Held:
        """Rows `[lo, hi)`'s maps and poses after record `map_seq` (raises ValueError if the
        step does not fit them, or the fetch's own errors)."""
        key = (robot, lo, hi)
        held = self._held.get(key)
        if held is not None and held.epoch != epoch:
            for other in [k for k, h in self._held.items() if k[0] == robot and h.epoch != epoch]:
                del self._held[other]  # a new session of the robot: its old maps are no use
            held = None
        if held is not None and held.seq == map_seq:
            self.counts.reused += 1
            out = held
        elif (
            held is not None
            and step is not None
            and held.seq == step.base_seq
            and held.since is not None
            and held.since.seq == map_seq
        ):
            out = self._advance(robot, held, lo, hi, map_seq, step, sensor, cfg)
        else:
            out = self._whole(robot, epoch, lo, hi, map_seq, has_prior, cfg)
        self._keep_held(key, out)
        return out

    def held(self, robot: str, lo: int, hi: int) -> Held | None:
        """What is held of rows `[lo, hi)` of `robot`, if anything."""
        return self._held.get((robot, lo, hi))

    def snapshot(self) -> OrderedDict:
        """Everything held, to `restore` (the values are immutable)."""
        return OrderedDict(self._held)

    def restore(self, snapshot: OrderedDict) -> None:
        self._held = OrderedDict(snapshot)

    def tracked(self, robot: str, lo: int, hi: int, since: Tracked) -> None:
        """Note the rows' tracking on the maps held for them (the job's, just done)."""
        key = (robot, lo, hi)
        held = self._held.get(key)
        if held is not None:
            self._held[key] = replace(held, since=since, updated=None)
            session = (robot, held.epoch)
            self._newest[session] = max(self._newest.get(session, -1), since.seq)
            if isinstance(since.tracked, Sample) and since.cfg is not None:
                self._to_update[key] = None

    def update_idle(self) -> bool:
        """While no job waits: the update of the rows tracked last (drawing first, their own
        draws' landmark updates, which the next record begins with and which do not depend on
        its resampling), so that the next job only resamples them. One row range a call;
        whether there was one to update. Its result equals the update the job would make (the
        same arithmetic, elementwise over rows; `fastslam.core.sharded.resample_updated`)."""
        while self._to_update:
            key, _ = self._to_update.popitem()  # the newest first
            held = self._held.get(key)
            if held is None or held.since is None or held.updated is not None:
                continue
            since = held.since
            if since.seq < self._newest.get((key[0], held.epoch), -1):
                continue  # rows this worker no longer serves (its newest job was for others)
            lo, hi = key[1], key[2]
            part, _ = held_record(
                since.seq, since.z, since.z_ids, since.tracked, since.assoc, None, lo, hi,
                since.cfg,
            )  # fmt: skip
            updated = advance_rows(
                held.landmarks, held.ids, lo, hi, part, None, since.sensor, since.cfg, since.seen
            )
            self._held[key] = replace(held, updated=updated)
            return True
        return False

    def _keep_held(self, key, held: Held) -> None:
        self._held[key] = held
        self._held.move_to_end(key)
        while len(self._held) > self._keep:
            self._held.popitem(last=False)

    def _advance(self, robot, held, lo, hi, map_seq, step, sensor, cfg) -> Held:
        since = held.since
        if type(step.tracked) is not type(since.tracked):
            raise ValueError("the parents were tracked in another step order")
        tracked = stack_rows([since.tracked, step.tracked])
        assoc = since.assoc
        if step.parents.size:
            if step.assoc.slots.shape[1] != assoc.slots.shape[1]:
                raise ValueError("the parents' association is of another frame")
            assoc = stack_rows([assoc, step.assoc])
        part, poses = held_record(
            map_seq, since.z, since.z_ids, tracked, assoc, step.ancestors, lo, hi, cfg
        )
        foreign, seen = None, None
        if step.parents.size:
            pack, _, _, _, _ = self._fetch(robot, held.seq, step.parents, False)
            foreign = unpack_maps(pack, held.landmarks, held.base)
            self.counts.parents += 1
            self.counts.parent_rows += int(step.parents.size)
        elif since.seen is not None:  # every row's slices are at hand (no parents elsewhere)
            mean, cov = since.seen
            if step.ancestors is not None and isinstance(since.tracked, Proposal):
                mean, cov = mean[step.ancestors - lo], cov[step.ancestors - lo]
            seen = mean, cov
        if held.updated is not None:  # the rows' own update made while waiting
            state = resample_updated(held.updated, held.ids, lo, hi, part, foreign, sensor, cfg)
            self.counts.updated_idle += 1
        else:
            state = advance_rows(held.landmarks, held.ids, lo, hi, part, foreign, sensor, cfg, seen)
        # The rows' weights after the record (fastslam.core.tracking.conclude): uniform after
        # a resampling, else the weights before times the frame's factor.
        if step.ancestors is not None:
            log_w = np.zeros(hi - lo)
        else:
            log_w = held.log_w + since.tracked.log_weight[: hi - lo]
        self.counts.advanced += 1
        return Held(held.epoch, map_seq, state.landmarks, state.ids, held.base, poses, log_w)

    def _whole(self, robot, epoch, lo, hi, map_seq, has_prior, cfg) -> Held:
        rows = np.arange(lo, hi, dtype=np.int64)
        pack, ids, prior, poses, log_w = self._fetch(robot, map_seq, rows, has_prior)
        if has_prior and prior is None:
            raise ValueError("the mapper sent no prior map for a session that has one")
        # A store of this worker's own with the prior map once, which the pack's maps share.
        start, _ = prior_maps(prior, replace(cfg, particles=1, shards=1))
        base = BaseIndex.of(start) if prior is not None else None
        landmarks = unpack_maps(pack, start, base)
        self.counts.whole += 1
        self.counts.whole_rows += int(rows.size)
        table = None if ids is None else IdTable.of(ids)
        return Held(epoch, map_seq, landmarks, table, base, poses, log_w)
