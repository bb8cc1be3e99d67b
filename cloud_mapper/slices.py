"""The slice path's pieces on the mapper (staleness above 0: the workers are sent slices of
the mapper's maps, docs/ARCHITECTURE.md, "Maps held by the workers"): the slices of a request,
which particle of an older map each current one descends from, and which served slices a
record's landmark updates can take instead of reading the map again."""

from __future__ import annotations

import numpy as np

from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.mapping import MapSlices, StepRecord, candidates, known_slices
from fastslam.core.state import ParticleState
from fastslam.net import wire
from fastslam.net.messages import slices_fields


def rows_through(ancestry: list[np.ndarray], p: int) -> np.ndarray:
    """The particle of the older map that each current particle descends from."""
    rows = np.arange(p)
    for ancestors in reversed(ancestry):
        rows = ancestors[rows]
    return rows


def seen_of(served, map_seq: int, record: StepRecord):
    """The landmarks that `record` updates, as the slices served for its frame read them from
    the map it applies to (`apply_record`'s `seen`: of its rows after resampling, unless it
    resamples after the draw); None if those slices were read from another map."""
    if served is None or served[:2] != (record.seq, map_seq):
        return None
    slices = served[2]
    if record.ancestors is None or record.resample_after:
        return slices.mean, slices.cov
    return slices.mean[record.ancestors], slices.cov[record.ancestors]


def slices_reply(
    state: ParticleState, cfg: FilterConfig, model: RobotModel, request, map_seq, rows: np.ndarray
) -> tuple[bytes, MapSlices, bool]:
    """The reply to a slice request on `state` (the map after record `map_seq`) for the
    tracker's particles, which descend from its `rows`; the slices, and whether they were
    read from the whole map as it is (no ancestry between)."""
    if request["particles"] != rows.shape[0]:
        raise wire.WireError("slice_request: particle count does not match the robot's")
    if cfg.association == "unknown" and request["poses"].shape[0] != rows.shape[0]:
        raise wire.WireError("slice_request: unknown association needs a pose per particle")
    whole = np.array_equal(rows, np.arange(state.particles))
    view = state if whole else state.select(rows)
    if cfg.association == "known":
        slices = known_slices(view, request["z_ids"])
    else:
        slices = candidates(view, request["poses"], model.sensor, cfg.candidate_margin_m)
    kind, fields = slices_fields(slices, map_seq)
    return wire.encode(kind, fields), slices, whole
