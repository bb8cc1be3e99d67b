"""Conversions between the core's types and wire messages (fastslam.net.wire), with the checks
that need more than one field (a shard's rows, a record's ancestry)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.association import Association
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.frames import Frame
from fastslam.core.map_pack import MapPack
from fastslam.core.mapping import Candidates, KnownSlices, MapSlices, StepRecord
from fastslam.core.proposal import Proposal, Sample
from fastslam.core.state import PriorMap
from fastslam.core.store import StoreLayout
from fastslam.net.wire import (
    HELD_FILTER_FIELDS,
    JOB_FILTER_FIELDS,
    Message,
    WireError,
    filter_value,
    motion_fields,
    sensor_fields,
)


@dataclass(frozen=True, eq=False)
class HeldStep:
    """What brings a worker's maps of rows lo..hi from the record before (`base_seq`) to the
    job's: the rows' global `ancestors (hi - lo,)` (None: no resampling) and the tracking of
    `parents (F,)`, the parents from other rows, sorted: their proposals or draws and
    association (fastslam.core.sharded.held_record)."""

    base_seq: int
    ancestors: np.ndarray | None
    tracked: Proposal | Sample
    assoc: Association
    parents: np.ndarray


def frame_fields(frame: Frame, sent_s: float, quiet: bool = False) -> dict:
    """A frame message; `quiet`: its pose may wait for the next frame's (the wire's `frame`)."""
    return {
        "seq": frame.seq,
        "t_s": frame.t_s,
        "dt_s": frame.dt_s,
        "control": frame.control,
        "z": frame.z,
        "z_ids": frame.z_ids,
        "sent_s": sent_s,
        "quiet": quiet,
    }


def frame_from(msg: Message) -> Frame:
    if msg["z"].size and msg["z"][:, 0].min() < 0:
        raise WireError("frame.z: negative range")
    return Frame(msg["seq"], msg["t_s"], msg["dt_s"], msg["control"], msg["z"], msg["z_ids"])


def slices_fields(slices: MapSlices, map_seq: int) -> tuple[str, dict]:
    if isinstance(slices, KnownSlices):
        a = slices.association
        return "known_slices", {
            "map_seq": map_seq,
            "slots": a.slots,
            "associated": a.associated,
            "new": a.new,
            "mean": slices.mean,
            "cov": slices.cov,
        }
    return "candidates", {
        "map_seq": map_seq,
        "slots": slices.slots,
        "mean": slices.mean,
        "cov": slices.cov,
        "count": slices.count,
    }


def slices_from(msg: Message) -> MapSlices:
    if msg.kind == "known_slices":
        if (msg["associated"] & msg["new"]).any():
            raise WireError("known_slices: an observation both associated and new")
        taken = msg["associated"] | msg["new"]
        if (taken & (msg["slots"] < 0)).any():
            raise WireError("known_slices.slots: an associated or new observation without a slot")
        assoc = Association(msg["slots"], msg["associated"], msg["new"])
        return KnownSlices(assoc, msg["mean"], msg["cov"])
    slots = msg["slots"]
    if slots.size and (slots >= msg["count"][:, None]).any():
        raise WireError("candidates.slots: a slot beyond the particle's landmark count")
    return Candidates(slots, msg["mean"], msg["cov"], msg["count"])


def job_fields(
    robot: str,
    seq: int,
    lo: int,
    hi: int,
    model: RobotModel,
    cfg: FilterConfig,
    poses: np.ndarray,
    pose_cov: np.ndarray,
    moves: tuple[np.ndarray, np.ndarray],
    z: np.ndarray,
    slices: MapSlices,
    map_seq: int,
) -> dict:
    """The track_job for rows lo..hi of the set `poses (P, 3)`, `pose_cov (P, 3, 3)` (no rows:
    all zero) that `moves`, controls `(K, 2)` and dt_s `(K,)`, take to the frame (the worker
    predicts), with its map `slices` (of the map after record `map_seq`) and the frame's
    `z (Z, 2)`."""
    kind, fields = slices_fields(slices.rows(lo, hi), map_seq)
    controls, dt_s = moves
    return {
        "robot": robot,
        "seq": seq,
        "lo": lo,
        "hi": hi,
        **motion_fields(model.motion),
        **sensor_fields(model.sensor),
        **{k: filter_value(cfg, k) for k in JOB_FILTER_FIELDS},
        "poses": poses[lo:hi],
        "pose_cov": pose_cov[lo:hi],
        "controls": controls,
        "dt_s": dt_s,
        "z": z,
        "slices": (kind, fields),
    }


def result_fields(
    robot: str,
    seq: int,
    lo: int,
    tracked: Proposal | Sample,
    assoc: Association,
    held: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """A shard's result: its proposals (resampling first) or its draws (drawing first), and
    what its rows hold of the landmarks seen (`fastslam.core.consider.held_moments`; None:
    not sent)."""
    if held is None:
        held = np.zeros((0, 2)), np.zeros(0)
    rows = assoc.slots.shape[0]
    if isinstance(tracked, Proposal):
        mean, chol, sampled = tracked.mean, tracked.chol, np.zeros((0, 3))
    else:
        mean, chol, sampled = np.zeros((0, 3)), np.zeros((0, 3, 3)), tracked.poses
    return {
        "robot": robot,
        "seq": seq,
        "lo": lo,
        "hi": lo + rows,
        "mean": mean,
        "chol": chol,
        "sampled": sampled,
        "log_weight": tracked.log_weight,
        "slots": assoc.slots,
        "associated": assoc.associated,
        "new": assoc.new,
        "held_centre": held[0],
        "held_spread": held[1],
    }


def tracked_from(msg: Message, order: str) -> Proposal | Sample:
    """A track_result's proposals or draws, as the step `order` needs (WireError if it
    carries the other)."""
    p = msg["log_weight"].shape[0]
    if order == "draw_first":
        if msg["sampled"].shape[0] != p or msg["mean"].shape[0] != 0:
            raise WireError("track_result: drawing first needs the draws and no proposals")
        return Sample(msg["sampled"], msg["log_weight"])
    if msg["mean"].shape[0] != p or msg["sampled"].shape[0] != 0:
        raise WireError("track_result: resampling first needs the proposals and no draws")
    return Proposal(msg["mean"], msg["chol"], msg["log_weight"])


def check_rows(msg: Message, rows: int) -> None:
    """A shard's `lo`, `hi` must span exactly its `rows` particles."""
    if msg["hi"] - msg["lo"] != rows:
        raise WireError(f"{msg.kind}: lo..hi spans {msg['hi'] - msg['lo']} rows, carries {rows}")


def record_fields(record: StepRecord, prev_seq: int) -> dict:
    return {
        "seq": record.seq,
        "prev_seq": prev_seq,
        "z": record.z,
        "z_ids": record.z_ids,
        "poses": record.poses,
        "log_w": record.log_w,
        "ancestors": np.zeros(0, dtype=np.int64) if record.ancestors is None else record.ancestors,
        "resample_after": record.resample_after,
        "slots": record.slots,
        "associated": record.associated,
        "new": record.new,
    }


def record_from(msg: Message) -> StepRecord:
    p = msg["poses"].shape[0]
    ancestors = msg["ancestors"]
    if ancestors.shape[0] not in (0, p):
        raise WireError(f"record.ancestors: {ancestors.shape[0]} entries for {p} particles")
    if msg["prev_seq"] >= msg["seq"]:
        raise WireError("record.prev_seq must be below seq")
    if (msg["associated"] & msg["new"]).any():
        raise WireError("record: an observation both associated and new")
    if (msg["associated"] & (msg["slots"] < 0)).any():
        raise WireError("record.slots: an associated observation without a slot")
    return StepRecord(
        msg["seq"],
        msg["z"],
        msg["z_ids"],
        ancestors if ancestors.shape[0] else None,
        msg["poses"],
        msg["log_w"],
        msg["slots"],
        msg["associated"],
        msg["new"],
        msg["resample_after"],
    )


def held_job_fields(
    robot: str,
    epoch: str,
    seq: int,
    lo: int,
    hi: int,
    model: RobotModel,
    cfg: FilterConfig,
    has_prior: bool,
    poses: np.ndarray | None,
    pose_cov: np.ndarray,
    moves: tuple[np.ndarray, np.ndarray],
    frame: Frame,
    map_seq: int,
    step: HeldStep | None,
) -> dict:
    """The held_job for rows lo..hi of the set: tracked on the maps after record `map_seq`,
    from `poses (P, 3)` and `pose_cov (P, 3, 3)` (no rows: all zero) that `moves` take to the
    frame, or (`poses` None) from the worker's own; `step`: how the worker that tracked the
    rows for that record brings its maps up to it (None: it holds them or asks the mapper)."""
    controls, dt_s = moves
    none = HeldStep(-2, None, Proposal(np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)),
                    Association(np.zeros((0, 0), np.int64), np.zeros((0, 0), bool),
                                np.zeros((0, 0), bool)), np.zeros(0, np.int64))  # fmt: skip
    step = step or none
    tracked = step.tracked
    mean, chol, sampled = (
        (tracked.mean, tracked.chol, np.zeros((0, 3)))
        if isinstance(tracked, Proposal)
        else (np.zeros((0, 3)), np.zeros((0, 3, 3)), tracked.poses)
    )
    return {
        "robot": robot,
        "epoch": epoch,
        "seq": seq,
        "lo": lo,
        "hi": hi,
        "particles": cfg.particles,
        **motion_fields(model.motion),
        **sensor_fields(model.sensor),
        **{k: filter_value(cfg, k) for k in HELD_FILTER_FIELDS},
        "has_prior": has_prior,
        "poses": np.zeros((0, 3)) if poses is None else poses[lo:hi],
        "pose_cov": pose_cov[:0] if poses is None else pose_cov[lo:hi],
        "controls": controls,
        "dt_s": dt_s,
        "z": frame.z,
        "z_ids": frame.z_ids,
        "map_seq": map_seq,
        "base_seq": step.base_seq,
        "ancestors": np.zeros(0, np.int64) if step.ancestors is None else step.ancestors,
        "parent_rows": step.parents,
        "parent_mean": mean,
        "parent_chol": chol,
        "parent_sampled": sampled,
        "parent_slots": step.assoc.slots,
        "parent_associated": step.assoc.associated,
        "parent_new": step.assoc.new,
    }


def held_step_from(job: Message) -> HeldStep | None:
    """How a held_job's maps are brought up to its record (None: they are not), checked: the
    parents are those of its ancestors from other rows, tracked as the step order tracks."""
    if job["base_seq"] == -2:
        return None
    lo, hi, p = job["lo"], job["hi"], job["particles"]
    anc, parents = job["ancestors"], job["parent_rows"]
    if job["base_seq"] >= job["map_seq"]:
        raise WireError("held_job: base_seq must be below map_seq")
    if anc.shape[0] not in (0, hi - lo):
        raise WireError(f"held_job.ancestors: {anc.shape[0]} entries for {hi - lo} rows")
    if anc.size and anc.max() >= p:
        raise WireError(f"held_job.ancestors: beyond the {p} particles")
    outside = anc[(anc < lo) | (anc >= hi)]
    if not np.array_equal(parents, np.unique(outside)):
        raise WireError("held_job.parent_rows: not the parents from other rows")
    f = parents.shape[0]
    if job["order"] == "draw_first":
        if job["parent_sampled"].shape[0] != f or job["parent_mean"].shape[0]:
            raise WireError("held_job: drawing first, the parents' draws and no proposals")
        tracked = Sample(job["parent_sampled"], np.zeros(f))
    else:
        if job["parent_mean"].shape[0] != f or job["parent_sampled"].shape[0]:
            raise WireError("held_job: resampling first, the parents' proposals and no draws")
        tracked = Proposal(job["parent_mean"], job["parent_chol"], np.zeros(f))
    if (job["parent_associated"] & job["parent_new"]).any():
        raise WireError("held_job: an observation both associated and new")
    assoc = Association(job["parent_slots"], job["parent_associated"], job["parent_new"])
    return HeldStep(job["base_seq"], anc if anc.size else None, tracked, assoc, parents)


def map_rows_fields(
    robot: str,
    map_seq: int,
    poses: np.ndarray,
    log_w: np.ndarray,
    pack: MapPack,
    ids: np.ndarray | None,
    prior: PriorMap | None,
) -> dict:
    """A map_rows reply: the rows' poses and log-weights, `pack`, the identities by slot
    (known association) and the prior."""
    none = PriorMap(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2, 2)))
    prior = prior or none
    return {
        "robot": robot,
        "map_seq": map_seq,
        "leaf_size": pack.layout.leaf,
        "fanout": pack.layout.fanout,
        "depth": pack.depth,
        "root": pack.root,
        "count": pack.count,
        "level_sizes": pack.level_sizes,
        "nodes": pack.nodes,
        "node_box": pack.node_box,
        "leaf": pack.leaf,
        "leaf_box": pack.leaf_box,
        "poses": poses,
        "log_w": log_w,
        "base_keys": pack.base_keys,
        "known": ids is not None,
        "ids": np.zeros(0, np.int64) if ids is None else ids,
        "prior_ids": prior.ids,
        "prior_mean": prior.means,
        "prior_cov": prior.covs,
    }


def map_rows_from(
    msg: Message,
) -> tuple[MapPack, np.ndarray | None, PriorMap | None, np.ndarray, np.ndarray]:
    """A map_rows reply's pack, identities by slot (None: unknown association), prior map
    (None if not sent), the rows' poses and log-weights."""
    if msg["log_w"].shape[0] != msg["poses"].shape[0]:
        raise WireError("map_rows: log-weights and poses of different rows")
    try:
        layout = StoreLayout(msg["leaf_size"], msg["fanout"])
    except ValueError as exc:
        raise WireError(f"map_rows: {exc}") from None
    if msg["leaf"].shape[1] not in (0, layout.leaf) or msg["nodes"].shape[1] not in (
        0,
        layout.fanout,
    ):
        raise WireError("map_rows: nodes or leaves do not match the layout")
    if (
        msg["level_sizes"].shape[0] != msg["depth"]
        or msg["level_sizes"].sum() != msg["nodes"].shape[0]
    ):
        raise WireError("map_rows: level sizes do not add up to the nodes")
    int32 = np.iinfo(np.int32)
    for name in ("root", "nodes"):
        if msg[name].size and (msg[name].min() < int32.min or msg[name].max() > int32.max):
            raise WireError(f"map_rows.{name}: beyond int32")
    pack = MapPack(
        layout, msg["depth"], msg["root"].astype(np.int32), msg["count"], msg["level_sizes"],
        msg["nodes"].astype(np.int32), msg["node_box"], msg["leaf"], msg["leaf_box"],
        msg["base_keys"],
    )  # fmt: skip
    prior = None
    if msg["prior_ids"].shape[0]:
        prior = PriorMap(msg["prior_ids"], msg["prior_mean"], msg["prior_cov"])
    return pack, msg["ids"] if msg["known"] else None, prior, msg["poses"], msg["log_w"]
