"""The maps a particle worker keeps: for each robot, the rows of its recent jobs, after the
newest record it has applied to them (docs/ARCHITECTURE.md, "Maps held by the workers").

A job names the maps it is tracked on (after record `map_seq`) and, with the record's rows,
the maps they are brought from (after `base_seq`). Held maps after `map_seq` serve as they
are (a job sent again); held maps after `base_seq` follow the record
(`fastslam.core.sharded.advance_rows`), taking the maps of parents from other rows from the
mapper; anything else (a worker that joins, rows that moved to it, a robot's new session)
comes whole from the mapper. The mapper holds every particle's map after every record it has
applied, so what is held here is only ever a copy of what it can give back.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from fastslam.core.config import FilterConfig, SensorConfig
from fastslam.core.identities import IdTable
from fastslam.core.map_pack import BaseIndex, MapPack, unpack_maps
from fastslam.core.mapping import StepRecord
from fastslam.core.sharded import advance_rows, foreign_parents
from fastslam.core.state import PriorMap, prior_maps
from fastslam.core.store import Landmarks

# (robot, map_seq, rows, with the prior map) -> the rows' maps after record map_seq, the
# identities by slot (known association) and the prior map (if asked for)
Fetch = Callable[[str, int, np.ndarray, bool], tuple[MapPack, np.ndarray | None, PriorMap | None]]
KEEP = 8  # row ranges kept over all robots (a worker serves one or two of each robot's)


@dataclass(frozen=True, eq=False)
class Held:
    """Rows' maps after record `seq` of the robot's session `epoch`, in a store whose prior
    map (if any) is `base`."""

    epoch: str
    seq: int
    landmarks: Landmarks
    ids: IdTable | None
    base: BaseIndex | None


@dataclass
class HeldCounts:
    """What came from the mapper: whole row ranges, and parents' maps at a record."""

    whole: int = 0
    whole_rows: int = 0
    parents: int = 0
    parent_rows: int = 0
    advanced: int = 0
    reused: int = 0


class HeldMaps:
    def __init__(self, fetch: Fetch, keep: int = KEEP) -> None:
        self._fetch = fetch
        self._keep = keep
        self._held: OrderedDict[tuple[str, int, int], Held] = OrderedDict()
        self.counts = HeldCounts()

    def maps(
        self,
        robot: str,
        epoch: str,
        lo: int,
        hi: int,
        map_seq: int,
        base_seq: int,
        part: StepRecord | None,
        has_prior: bool,
        sensor: SensorConfig,
        cfg: FilterConfig,
    ) -> Held:
        """Rows `[lo, hi)`'s maps after record `map_seq` (raises ValueError if the record's
        rows do not fit them, or the fetch's own errors)."""
        key = (robot, lo, hi)
        held = self._held.get(key)
        if held is not None and held.epoch != epoch:
            for other in [k for k, h in self._held.items() if k[0] == robot and h.epoch != epoch]:
                del self._held[other]  # a new session of the robot: its old maps are no use
            held = None
        if held is not None and held.seq == map_seq:
            self.counts.reused += 1
            out = held
        elif held is not None and part is not None and held.seq == base_seq:
            out = self._advance(robot, held, lo, hi, map_seq, part, sensor, cfg)
        else:
            out = self._whole(robot, epoch, lo, hi, map_seq, has_prior, cfg)
        self._held[key] = out
        self._held.move_to_end(key)
        while len(self._held) > self._keep:
            self._held.popitem(last=False)
        return out

    def _advance(self, robot, held, lo, hi, map_seq, part, sensor, cfg) -> Held:
        foreign = None
        if part.ancestors is not None:
            parents = foreign_parents(part.ancestors, lo, hi)
            if parents.size:
                pack, _, _ = self._fetch(robot, held.seq, parents, False)
                foreign = unpack_maps(pack, held.landmarks, held.base)
                self.counts.parents += 1
                self.counts.parent_rows += int(parents.size)
        state = advance_rows(held.landmarks, held.ids, lo, hi, part, foreign, sensor, cfg)
        self.counts.advanced += 1
        return Held(held.epoch, map_seq, state.landmarks, state.ids, held.base)

    def _whole(self, robot, epoch, lo, hi, map_seq, has_prior, cfg) -> Held:
        rows = np.arange(lo, hi, dtype=np.int64)
        pack, ids, prior = self._fetch(robot, map_seq, rows, has_prior)
        if has_prior and prior is None:
            raise ValueError("the mapper sent no prior map for a session that has one")
        # A store of this worker's own with the prior map once, which the pack's maps share.
        start, _ = prior_maps(prior, replace(cfg, particles=1, shards=1))
        base = BaseIndex.of(start) if prior is not None else None
        landmarks = unpack_maps(pack, start, base)
        self.counts.whole += 1
        self.counts.whole_rows += int(rows.size)
        return Held(epoch, map_seq, landmarks, None if ids is None else IdTable.of(ids), base)
