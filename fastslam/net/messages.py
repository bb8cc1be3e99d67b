"""Conversions between the core's types and wire messages (fastslam.net.wire), with the checks
that need more than one field (a shard's rows, a record's ancestry)."""

from __future__ import annotations

import numpy as np

from fastslam.core.association import Association
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.frames import Frame
from fastslam.core.mapping import Candidates, KnownSlices, MapSlices, StepRecord
from fastslam.core.proposal import Proposal, Sample
from fastslam.net.wire import (
    JOB_FILTER_FIELDS,
    Message,
    WireError,
    filter_value,
    motion_fields,
    sensor_fields,
)


def frame_fields(frame: Frame, sent_s: float) -> dict:
    return {
        "seq": frame.seq,
        "t_s": frame.t_s,
        "dt_s": frame.dt_s,
        "control": frame.control,
        "z": frame.z,
        "z_ids": frame.z_ids,
        "sent_s": sent_s,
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
    robot: str, seq: int, lo: int, tracked: Proposal | Sample, assoc: Association
) -> dict:
    """A shard's result: its proposals (resampling first) or its draws (drawing first)."""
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
