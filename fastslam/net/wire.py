"""The one wire format: versioned msgpack messages, validated field by field on decode.

A message is a msgpack map `{"v": WIRE_VERSION, "type": <name>, <field>: <value>, ...}`.
Arrays travel as `{"dtype": "<f8" | "<i8" | "|b1", "shape": [...], "data": <raw bytes,
little-endian, C order>}`. Each message type has a schema (`SCHEMAS`, documented in
docs/wire.md): field kinds, exact dtypes, shapes with named dimensions that must agree across the
fields of one message, value bounds, finiteness, and a size limit. `decode` returns the fields
only if every check passes, else raises `WireError` saying which field is wrong, so a receiver
can count and log the rejection and change no state.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from fastslam.core.config import (
    ID_LIMIT,
    MAX_SHARDS,
    MOTION_KINDS,
    FilterConfig,
    MotionConfig,
    RobotModel,
    SensorConfig,
)
from fastslam.net.keys import check_name

# 2: known association per particle, no new_ids; 3: sessions resume; 4: the ackermann motion
# model and its offsets, landmark existence; 5: range noise growing with range; 6: the step
# order and the draws from the workers; 7: the weight of an unassociated observation
# (FilterConfig.unmatched_nis); 8: known association's slice request without the poses; 9: a
# track_job carries the frames without observations since its poses (the workers predict);
# 10: the logical shards of the particle set (FilterConfig.shards), which place resampled copies;
# 11: workers keep their rows' maps (held_job, rows_request, map_rows); 12: the pose
# covariance's consider term (the sensor's map_* noise, FilterConfig.consider_map_error, the
# pose's map_term, what the workers' rows hold of the landmarks seen, the rows' weights); 13:
# site maps (the hello names a site, the welcome the version the session starts from;
# site_merge, site_map; held_job says whether the session has a prior map instead of naming it);
# 14: a frame may be quiet (its pose goes with the next one the robot waits for, in a `poses`);
# 15: a site_merge may carry the inherited covariances of the run's first sightings; 16: a site
# served by one mapper among several (site_open, site_run between mappers)
WIRE_VERSION = 16
MIB = 1 << 20


class WireError(ValueError):
    """A message that does not decode or does not match its schema."""


@dataclass(frozen=True)
class Arr:
    """An array field: exact dtype, shape of ints and dimension names, optional value range
    `[lo, hi)` for integers (hi may be a dimension name, e.g. ancestors below "P")."""

    dtype: str
    shape: tuple[int | str, ...]
    lo: int | None = None
    hi: int | str | None = None
    infinite: bool = False  # floats may be infinite (an empty box), never NaN


@dataclass(frozen=True)
class Num:
    """A scalar: int, float or bool; floats must be finite; optional bounds (inclusive)."""

    kind: type
    lo: float | None = None
    hi: float | None = None


@dataclass(frozen=True)
class Str:
    """A string: from `choices`, or a key-safe name (`name=True`, of a robot or of what
    `what` says; `empty=True`: or ""), or any up to `max_len`."""

    choices: tuple[str, ...] | None = None
    name: bool = False
    max_len: int = 256
    empty: bool = False
    what: str = "robot id"


@dataclass(frozen=True)
class Schema:
    fields: Mapping[str, Arr | Num | Str]
    optional: frozenset[str] = field(default_factory=frozenset)
    max_bytes: int = 256 * MIB


F8, I8, B1 = "<f8", "<i8", "|b1"
_DTYPES = {F8: np.float64, I8: np.int64, B1: np.bool_}
_MAX_DIM = 1 << 24

_MOTION_FIELDS = {
    "motion_kind": Str(choices=MOTION_KINDS),
    "wheelbase_m": Num(float, lo=0.0),
    "encoder_offset_m": Num(float),
    "sensor_ahead_m": Num(float),
    "sensor_left_m": Num(float),
    "control_std": Arr(F8, (2,)),
    "noise_window_s": Num(float, lo=0.0),  # 0: per-step noise (MotionConfig None)
}
_ROBOT_FIELDS = {
    **_MOTION_FIELDS,
    "range_std_m": Num(float, lo=0.0),
    "range_std_per_m": Num(float, lo=0.0),
    "bearing_std_rad": Num(float, lo=0.0),
    "max_range_m": Num(float, lo=0.0),
    "fov_rad": Num(float, lo=0.0),
    "map_range_std_m": Num(float, lo=0.0),  # 0: range_std_m's (SensorConfig)
    "map_bearing_std_rad": Num(float, lo=0.0),
    "initial_pose": Arr(F8, (3,)),
}
_FILTER_FIELDS = {
    "particles": Num(int, lo=1, hi=1 << 22),
    "seed": Num(int, lo=0, hi=2**63 - 1),
    "association": Str(choices=("known", "unknown")),
    "resample_threshold": Num(float, lo=0.0, hi=1.0),
    "resampler": Str(choices=("systematic", "stratified")),
    "gate_accept": Num(float, lo=0.0),
    "gate_new": Num(float, lo=0.0),
    "candidate_margin_m": Num(float, lo=0.0),
    "existence_hit": Num(float, lo=0.0),
    "existence_miss": Num(float, lo=0.0),
    "order": Str(choices=("resample_first", "draw_first")),
    "unmatched_nis": Num(float, lo=0.0),  # 0: gate_new's (FilterConfig None)
    "shards": Num(int, lo=1, hi=MAX_SHARDS),
    "consider_map_error": Num(bool),
}
# FilterConfig fields that may be None, sent as 0 (their own checks keep 0 out of use).
_NONE_AS_ZERO = frozenset({"unmatched_nis"})
# A session's prior map, by name in the mapper's maps directory and the SHA-256 of the file the
# robot means ("" and "": none).
_PRIOR_FIELDS = {"prior_map": Str(max_len=128), "prior_map_sha256": Str(max_len=64)}
# A session at a site ("": none): it starts from the site's map, and its map is merged into
# the site when it ends (docs/ARCHITECTURE.md, "Site maps").
_SITE = Str(name=True, empty=True, max_len=64, what="site name")
_SITE_NAME = Str(name=True, max_len=64, what="site name")
# The site version a session starts from (-1: no site; in a start, -1: the current one) and
# how many landmarks that version has.
_SITE_START = {"site": _SITE, "site_version": Num(int, lo=-1), "site_landmarks": Num(int, lo=0)}
_SENSOR_FIELDS = {
    k: _ROBOT_FIELDS[k]
    for k in (
        "range_std_m", "range_std_per_m", "bearing_std_rad", "max_range_m", "fov_rad",
        "map_range_std_m", "map_bearing_std_rad",
    )
}  # fmt: skip
# The filter settings a worker's job needs (FilterConfig fields of the same names).
JOB_FILTER_FIELDS = (
    "association", "gate_accept", "gate_new", "candidate_margin_m", "order", "seed",
    "unmatched_nis",
)  # fmt: skip
# And those of a worker that keeps its rows' maps: the record's application too.
HELD_FILTER_FIELDS = (
    *JOB_FILTER_FIELDS, "existence_hit", "existence_miss",
)  # fmt: skip
# Resampling first: the proposals (Q = P) and their marginal weights, no draw (S = 0). Drawing
# first: no proposals (Q = 0), the draws (S = P) and their weights at the draw.
_TRACK_RESULT = {
    "mean": Arr(F8, ("Q", 3)),
    "chol": Arr(F8, ("Q", 3, 3)),
    "sampled": Arr(F8, ("S", 3)),
    "log_weight": Arr(F8, ("P",)),
    "slots": Arr(I8, ("P", "Z"), lo=-1),
    "associated": Arr(B1, ("P", "Z")),
    "new": Arr(B1, ("P", "Z")),
    # Known association, from workers that keep their rows' maps: what the rows hold of each
    # observation's landmark (fastslam.core.consider.held_moments; H = 0: not sent).
    "held_centre": Arr(F8, ("H", 2)),
    "held_spread": Arr(F8, ("H",)),
}

SCHEMAS: dict[str, Schema] = {
    # robot -> tracker (fastslam/<robot>/session): who the robot is. `resume` false starts
    # the run afresh; true continues the robot's session where the tracker has it (a robot
    # that hears nothing asks again with it, so it finds a tracker that restarted).
    # `frame_rate_hz`: the frames a second it will send (0: lock-step), for admission.
    "hello": Schema(
        {
            "robot": Str(name=True),
            "resume": Num(bool),
            "frame_rate_hz": Num(float, lo=0.0, hi=1e6),
            **_ROBOT_FIELDS,
            **_PRIOR_FIELDS,
            "site": _SITE,
        },
        max_bytes=64 * 1024,
    ),
    # tracker -> robot: the reply to hello; `next_seq`: the frame the tracker takes next (0
    # for a new session), the robot sends from there; the site version the session started
    # from (-1: no site) and its landmarks.
    "welcome": Schema(
        {"robot": Str(name=True), "next_seq": Num(int, lo=0), **_FILTER_FIELDS, **_SITE_START},
        max_bytes=64 * 1024,
    ),
    # robot -> tracker (fastslam/<robot>/frame). `quiet`: nobody waits for its pose (the energy
    # policy's owed frames): the tracker keeps it and publishes it with the next frame's that
    # is not quiet, all in one `poses` message.
    "frame": Schema(
        {
            "seq": Num(int, lo=0, hi=2**62),
            "t_s": Num(float),
            "dt_s": Num(float, lo=0.0, hi=3600.0),
            "control": Arr(F8, (2,)),
            "z": Arr(F8, ("Z", 2)),
            "z_ids": Arr(I8, ("Z",), hi=ID_LIMIT),
            "sent_s": Num(float),
            "quiet": Num(bool),
        },
        max_bytes=1 * MIB,
    ),
    # tracker -> anyone (fastslam/<robot>/pose): the estimate after frame `seq`.
    "pose": Schema(
        {
            "robot": Str(name=True),
            "seq": Num(int, lo=0),
            "t_s": Num(float),
            "mean": Arr(F8, (3,)),
            "cov": Arr(F8, (3, 3)),
            # The consider term in `cov` (fastslam.core.consider): the mixture's is the rest.
            "map_term": Arr(F8, (3, 3)),
            "particles": Num(int, lo=1),
            "map_seq": Num(int, lo=-1),
            "resampled": Num(bool),
            "tracker_s": Num(float, lo=0.0),
            "workers_s": Num(float, lo=0.0),
            "map_wait_s": Num(float, lo=0.0),
        },
        max_bytes=64 * 1024,
    ),
    # tracker -> anyone (fastslam/<robot>/pose?from=S&count=N): the poses of frames S .. S+K-1
    # (a robot started again with --resume writes its whole run from them); and on
    # fastslam/<robot>/pose, the poses of quiet frames with the next frame's after them.
    "poses": Schema(
        {
            "robot": Str(name=True),
            "seq": Arr(I8, ("K",), lo=0),
            "t_s": Arr(F8, ("K",)),
            "mean": Arr(F8, ("K", 3)),
            "cov": Arr(F8, ("K", 3, 3)),
            "map_term": Arr(F8, ("K", 3, 3)),
            "map_seq": Arr(I8, ("K",), lo=-1),
            "resampled": Arr(B1, ("K",)),
            "tracker_s": Arr(F8, ("K",)),
            "workers_s": Arr(F8, ("K",)),
            "map_wait_s": Arr(F8, ("K",)),
        }
    ),
    # tracker -> mapper (fastslam/<robot>/mapper/start): open the robot's maps; `resume` keeps
    # the maps the mapper has for this same session (else they start again). With a `site`
    # the maps start from its version `site_version` (-1: the current one, a new session).
    "start": Schema(
        {
            "robot": Str(name=True),
            "resume": Num(bool),
            **_ROBOT_FIELDS,
            **_FILTER_FIELDS,
            **_PRIOR_FIELDS,
            "site": _SITE,
            "site_version": Num(int, lo=-1),
        }
    ),
    # mapper -> tracker: the reply to start; the newest record in order the mapper holds (-1:
    # none), so a tracker sends the records after it; the site version the maps started from
    # (-1: no site) and its landmarks.
    "started": Schema(
        {
            "robot": Str(name=True),
            "last_seq": Num(int, lo=-1),
            "site_version": Num(int, lo=-1),
            "site_landmarks": Num(int, lo=0),
        },
        max_bytes=1024,
    ),
    # tracker -> mapper (fastslam/<robot>/mapper/slices): the slices for frame `seq`, of the
    # map after record `min_seq` or later, once every record up to `last_record` (the
    # tracker's newest) has arrived, for its `particles` particles. `poses`: their predicted
    # poses for unknown association's range test; none (0 rows) with known association,
    # which looks landmarks up by identity (240 KB a request less at P = 10,000).
    "slice_request": Schema(
        {
            "seq": Num(int, lo=0),
            "min_seq": Num(int, lo=-1),
            "last_record": Num(int, lo=-1),
            "particles": Num(int, lo=1),
            "poses": Arr(F8, ("Q", 3)),
            "z_ids": Arr(I8, ("Z",), hi=ID_LIMIT),
        }
    ),
    # mapper -> tracker: known association per particle (the slot is the identity) and the
    # slices of the associated landmarks.
    "known_slices": Schema(
        {
            "map_seq": Num(int, lo=-1),
            "slots": Arr(I8, ("P", "Z"), lo=-1),
            "associated": Arr(B1, ("P", "Z")),
            "new": Arr(B1, ("P", "Z")),
            "mean": Arr(F8, ("P", "Z", 2)),
            "cov": Arr(F8, ("P", "Z", 2, 2)),
        }
    ),
    # mapper -> tracker: unknown association's candidates, columns in slot order.
    "candidates": Schema(
        {
            "map_seq": Num(int, lo=-1),
            "slots": Arr(I8, ("P", "C"), lo=-1),
            "mean": Arr(F8, ("P", "C", 2)),
            "cov": Arr(F8, ("P", "C", 2, 2)),
            "count": Arr(I8, ("P",), lo=0),
        }
    ),
    # tracker -> worker (fastslam/workers/<id>/job): rows lo..hi of robot's frame `seq`.
    # The slices ride along as a nested known_slices or candidates message. The rows' poses
    # and covariances (Pv = 0 rows: all zero, as drawn) are those before the K frames of
    # `controls` and `dt_s` (the job's own frame last), which the worker predicts them
    # through first; K = 0: already predicted (unknown association).
    "track_job": Schema(
        {
            "robot": Str(name=True),
            "seq": Num(int, lo=0),
            "lo": Num(int, lo=0),
            "hi": Num(int, lo=1),
            **_MOTION_FIELDS,
            **_SENSOR_FIELDS,
            **{k: _FILTER_FIELDS[k] for k in JOB_FILTER_FIELDS},
            "poses": Arr(F8, ("P", 3)),
            "pose_cov": Arr(F8, ("Pv", 3, 3)),
            "controls": Arr(F8, ("K", 2)),
            "dt_s": Arr(F8, ("K",)),
            "z": Arr(F8, ("Z", 2)),
        }
    ),
    # tracker -> worker (fastslam/workers/<id>/job), when the workers keep their rows' maps:
    # rows lo..hi of robot's frame `seq`, tracked on the maps after record `map_seq`, which
    # the worker holds or brings there. `epoch` names the robot's session (maps held for
    # another are not used). The rows' poses and covariances are the worker's own as the
    # record left them (P = 0 rows), or these (a long coast caught up); the K frames of
    # `controls` and `dt_s` move them to the job's. With `base_seq` >= -1 the worker that
    # tracked these rows for record `map_seq` on the maps after `base_seq` brings them up to it
    # itself: `ancestors` (A = 0: no resampling, else hi - lo) are the rows' global parents,
    # and the `parent_*` fields the tracking of the parents from other rows, `parent_rows`
    # (sorted): their proposals (resampling first) or draws (drawing first) and association.
    # `base_seq` = -2: the worker holds the maps after `map_seq` or asks the mapper for them.
    "held_job": Schema(
        {
            "robot": Str(name=True),
            "epoch": Str(max_len=64),
            "seq": Num(int, lo=0),
            "lo": Num(int, lo=0),
            "hi": Num(int, lo=1),
            "particles": Num(int, lo=1, hi=1 << 22),
            **_MOTION_FIELDS,
            **_SENSOR_FIELDS,
            **{k: _FILTER_FIELDS[k] for k in HELD_FILTER_FIELDS},
            "has_prior": Num(bool),  # the session's maps start from landmarks (a prior, a site)
            "poses": Arr(F8, ("P", 3)),
            "pose_cov": Arr(F8, ("Pv", 3, 3)),
            "controls": Arr(F8, ("K", 2)),
            "dt_s": Arr(F8, ("K",)),
            "z": Arr(F8, ("Z", 2)),
            "z_ids": Arr(I8, ("Z",), hi=ID_LIMIT),
            "map_seq": Num(int, lo=-1),
            "base_seq": Num(int, lo=-2),
            "ancestors": Arr(I8, ("A",), lo=0),  # below `particles` (checked with the rows)
            "parent_rows": Arr(I8, ("F",), lo=0),
            "parent_mean": Arr(F8, ("Fq", 3)),
            "parent_chol": Arr(F8, ("Fq", 3, 3)),
            "parent_sampled": Arr(F8, ("Fs", 3)),
            "parent_slots": Arr(I8, ("F", "Y"), lo=-1),
            "parent_associated": Arr(B1, ("F", "Y")),
            "parent_new": Arr(B1, ("F", "Y")),
        }
    ),
    # worker -> mapper (fastslam/<robot>/mapper/rows): the maps of particles `rows` after
    # record `map_seq` (waited for), and with `with_prior` the session's prior map, for a
    # worker that holds no maps of them there.
    "rows_request": Schema(
        {
            "robot": Str(name=True),
            "map_seq": Num(int, lo=-1),
            "rows": Arr(I8, ("N",), lo=0),
            "with_prior": Num(bool),
        }
    ),
    # mapper -> worker: the rows' poses and log-weights after the record, their maps as a pack
    # (fastslam.core.map_pack.MapPack: child and root numbers of the pack, 0 empty, < 0 the
    # prior map's nodes named in `base_keys`), with known association every identity's slot
    # (`ids`, by slot), and the prior map if asked for (else M = 0).
    "map_rows": Schema(
        {
            "robot": Str(name=True),
            "map_seq": Num(int, lo=-1),
            "leaf_size": Num(int, lo=1, hi=4096),
            "fanout": Num(int, lo=2, hi=4096),
            "depth": Num(int, lo=0, hi=64),
            "root": Arr(I8, ("N",)),
            "count": Arr(I8, ("N",), lo=0),
            "level_sizes": Arr(I8, ("D",), lo=0),
            "nodes": Arr(I8, ("G", "F")),
            "node_box": Arr(F8, ("G", 2, 2), infinite=True),
            "leaf": Arr(F8, ("K", "B", 8), infinite=True),
            "leaf_box": Arr(F8, ("K", 2, 2), infinite=True),
            "poses": Arr(F8, ("N", 3)),
            "log_w": Arr(F8, ("N",)),
            "base_keys": Arr(I8, ("J",), lo=0),
            "known": Num(bool),
            "ids": Arr(I8, ("S",)),
            "prior_ids": Arr(I8, ("M",)),
            "prior_mean": Arr(F8, ("M", 2)),
            "prior_cov": Arr(F8, ("M", 2, 2)),
        }
    ),
    # worker -> tracker: the shard's proposals, weights and association.
    "track_result": Schema(
        {
            "robot": Str(name=True),
            "seq": Num(int, lo=0),
            "lo": Num(int, lo=0),
            "hi": Num(int, lo=1),
            "compute_s": Num(float, lo=0.0),
            **_TRACK_RESULT,
        }
    ),
    # tracker -> mapper (fastslam/<robot>/mapper/record): one step record; `prev_seq` is the
    # record before it (-1: the first), so the mapper applies records strictly in order.
    "record": Schema(
        {
            "seq": Num(int, lo=0),
            "prev_seq": Num(int, lo=-1),
            "z": Arr(F8, ("Z", 2)),
            "z_ids": Arr(I8, ("Z",), hi=ID_LIMIT),
            "poses": Arr(F8, ("P", 3)),
            "log_w": Arr(F8, ("P",)),
            "ancestors": Arr(I8, ("A",), lo=0, hi="P"),  # A = 0 (no resampling) or P
            "resample_after": Num(bool),  # draw first: the rows are before resampling
            "slots": Arr(I8, ("P", "Z"), lo=-1),
            "associated": Arr(B1, ("P", "Z")),
            "new": Arr(B1, ("P", "Z")),
        }
    ),
    # mapper -> anyone (fastslam/<robot>/map): landmarks start .. start + M of `total`.
    "map": Schema(
        {
            "robot": Str(name=True),
            "map_seq": Num(int, lo=-1),
            "association": Str(choices=("known", "unknown")),
            "total": Num(int, lo=0),
            "start": Num(int, lo=0),
            "ids": Arr(I8, ("M",)),
            "mean": Arr(F8, ("M", 2)),
            "cov": Arr(F8, ("M", 2, 2)),
        }
    ),
    # robot -> mapper (fastslam/<robot>/site), at the end of its run: merge the robot's map
    # after record `last_seq` into `site`, which the session started from at `site_version`;
    # `poses` is the run's trajectory (where it could see: landmarks of the site in view that
    # it did not observe lose existence, with unknown association). Known association, with
    # the consider term: `inherited_ids` (K,), every landmark the run observed, and `inherited`
    # (K, 2, 2), the inherited position covariance of its first sighting in the run
    # (fastslam.core.consider.sighted_by); the mapper hands the site the run's landmarks with
    # the map's inherited error (consider.placed_error, site_covs). Without them: the mixture.
    "site_merge": Schema(
        {
            "robot": Str(name=True),
            "site": _SITE_NAME,
            "site_version": Num(int, lo=0),
            "last_seq": Num(int, lo=-1),
            "poses": Arr(F8, ("T", 3)),
            "inherited_ids": Arr(I8, ("K",), lo=0),
            "inherited": Arr(F8, ("K", 2, 2)),
        },
        optional=frozenset({"inherited_ids", "inherited"}),
    ),
    # mapper -> robot: the reply to site_merge: the site's version made by the merge and its
    # landmarks, and what the merge did (fastslam.core.site.MergeReport's counts).
    "site_merged": Schema(
        {
            "site": _SITE_NAME,
            "from_version": Num(int, lo=0),
            "version": Num(int, lo=1),
            "landmarks": Num(int, lo=0),
            "continued": Num(int, lo=0),
            "matched": Num(int, lo=0),
            "added": Num(int, lo=0),
            "removed": Num(int, lo=0),
        },
        max_bytes=1024,
    ),
    # mapper -> anyone (fastslam/sites/<site>/map): landmarks start .. start + M of `total` of
    # the site's map at `version` (`versions`: those kept), with each landmark's existence
    # (log-odds) and the number of runs that observed it; `next_id`: the id a new landmark of
    # unknown association gets.
    "site_map": Schema(
        {
            "site": _SITE_NAME,
            "version": Num(int, lo=0),
            "versions": Arr(I8, ("V",), lo=0),
            "association": Str(choices=("known", "unknown")),
            "next_id": Num(int, lo=0),
            "total": Num(int, lo=0),
            "start": Num(int, lo=0),
            "ids": Arr(I8, ("M",)),
            "mean": Arr(F8, ("M", 2)),
            "cov": Arr(F8, ("M", 2, 2)),
            "existence": Arr(F8, ("M",)),
            "seen": Arr(I8, ("M",), lo=0),
        }
    ),
    # mapper -> the mapper that serves the site (fastslam/sites/<site>/mapper/open): the
    # version `robot`'s session starts from (-1: the current one, the site made empty if there
    # is none: a new session, which ends the robot's earlier run there); the reply is that
    # version whole, as one `site_map`.
    "site_open": Schema(
        {
            "robot": Str(name=True),
            "site": _SITE_NAME,
            "association": Str(choices=("known", "unknown")),
            "site_version": Num(int, lo=-1),
        },
        max_bytes=1024,
    ),
    # mapper -> the mapper that serves the site (fastslam/sites/<site>/mapper/merge): merge a
    # robot's map at the end of its run (`robot`'s session, started from `site_version`) into
    # the site (fastslam.core.site.merge): its landmarks; with unknown association `origin`,
    # the site landmark each continues (-1: none; empty with known association); the run's
    # trajectory and the sensor's range and field of view (RunView); `final`: at the end of
    # the run (else one of its merges while it goes on, after record `last_seq`). The reply:
    # site_merged.
    "site_run": Schema(
        {
            "final": Num(bool),
            "robot": Str(name=True),
            "site": _SITE_NAME,
            "site_version": Num(int, lo=0),
            "last_seq": Num(int, lo=-1),
            "association": Str(choices=("known", "unknown")),
            "ids": Arr(I8, ("M",)),
            "mean": Arr(F8, ("M", 2)),
            "cov": Arr(F8, ("M", 2, 2)),
            "origin": Arr(I8, ("K",), lo=-1),
            "poses": Arr(F8, ("T", 3)),
            "max_range_m": Num(float, lo=0.0),
            "fov_rad": Num(float, lo=0.0),
        }
    ),
    # any reply: acknowledged (`ok`) or refused with a reason.
    "ack": Schema({"ok": Num(bool), "detail": Str(max_len=4096)}, max_bytes=64 * 1024),
}
NESTED = {"track_job": ("slices", ("known_slices", "candidates"))}


def _pack_array(spec: Arr, value: Any) -> dict:
    # Straight to the wire's dtype (little-endian): no copy where the array already is. The
    # data goes to msgpack as a view of the array's buffer, which msgpack packs as bin, the
    # same bytes as `tobytes()` would give, one copy fewer: a 15 MB job at P = 100,000
    # encodes in 1.40 ms instead of 1.85 (in a loop).
    arr = np.ascontiguousarray(value, dtype=spec.dtype)
    return {
        "dtype": spec.dtype,
        "shape": list(arr.shape),
        "data": memoryview(arr).cast("B") if arr.size else b"",
    }


# Decoding is compiled once per schema: each field gets a checker specialised on its spec
# (dtype, fixed and named dimensions, bounds), and each message type the set of fields it
# allows. The checks and their messages are those of the schema; what is saved is the
# per-message work of reading the specs (a pose decodes in 15 us, 29 before, of which
# msgpack itself takes 2.4 us).

_ARRAY_KEYS = frozenset({"dtype", "shape", "data"})
_SMALL = 64  # elements up to which an array's values are checked in Python


def _all_finite(arr: np.ndarray, values: list | None) -> bool:
    """Whether every value of `arr` is finite; `values`: its values as a list, or None."""
    if values is not None and math.isfinite(sum(values)):
        return True  # a finite sum proves every value finite (one that overflowed, nothing)
    return bool(np.isfinite(arr).all())


def _array_checker(name: str, spec: Arr):
    """`check(raw, dims)`: the array `raw` holds, validated against `spec`; binds the named
    dimensions in `dims` (they must agree across a message)."""
    dtype, out_dtype = spec.dtype, _DTYPES[spec.dtype]
    itemsize = np.dtype(dtype).itemsize
    ndim = len(spec.shape)
    named = tuple((k, d) for k, d in enumerate(spec.shape) if not isinstance(d, int))
    fixed = tuple((k, d) for k, d in enumerate(spec.shape) if isinstance(d, int))
    lo, hi = spec.lo, spec.hi
    hi_fixed = hi if isinstance(hi, int) else None
    finite, boolean = dtype == F8 and not spec.infinite, dtype == B1
    no_nan = dtype == F8 and spec.infinite

    def check(raw: Any, dims: dict[str, int]) -> np.ndarray:
        if not isinstance(raw, dict) or raw.keys() != _ARRAY_KEYS:
            raise WireError(f"{name}: expected an array {{dtype, shape, data}}")
        if raw["dtype"] != dtype:
            raise WireError(f"{name}: dtype {raw['dtype']!r}, expected {dtype!r}")
        shape = raw["shape"]
        if not isinstance(shape, list) or len(shape) != ndim:
            raise WireError(f"{name}: shape {shape!r}, expected {ndim} dimensions")
        count = 1
        for size in shape:
            if type(size) is not int or not 0 <= size <= _MAX_DIM:
                raise WireError(f"{name}: shape {shape!r}, expected {ndim} dimensions")
            count *= size
        data = raw["data"]
        if not isinstance(data, bytes):
            raise WireError(f"{name}: data must be bytes")
        if len(data) != count * itemsize:
            raise WireError(f"{name}: {len(data)} bytes do not fill shape {shape}")
        for k, dim in fixed:
            if shape[k] != dim:
                raise WireError(f"{name}: dimension is {shape[k]}, expected {dim}")
        for k, dim in named:
            if dims.setdefault(dim, shape[k]) != shape[k]:
                raise WireError(f"{name}: dimension {dim} is {shape[k]}, but {dims[dim]} elsewhere")
        if (
            boolean
            and count
            and (max(data) if count <= _SMALL else np.frombuffer(data, dtype=np.uint8).max()) > 1
        ):
            raise WireError(f"{name}: booleans must be 0 or 1")
        arr = np.frombuffer(data, dtype=dtype).reshape(shape).astype(out_dtype)
        # Small arrays are checked in Python: a numpy reduction costs more than the values.
        values = arr.ravel().tolist() if count <= _SMALL else None
        if finite and not _all_finite(arr, values):
            raise WireError(f"{name}: NaN or infinite values")
        if no_nan and np.isnan(arr).any():
            raise WireError(f"{name}: NaN values")
        if lo is not None and count and (min(values) if values else arr.min()) < lo:
            raise WireError(f"{name}: values below {lo}")
        if hi is not None and count:
            bound = hi_fixed if hi_fixed is not None else dims.get(hi)
            if bound is not None and (max(values) if values else arr.max()) >= bound:
                raise WireError(f"{name}: values must be below {bound}")
        return arr

    return check


def _scalar_checker(name: str, spec: Num | Str):
    """`check(value, dims)`: `value` validated against `spec` (floats as float)."""
    if isinstance(spec, Str):
        max_len, choices, is_name, empty = spec.max_len, spec.choices, spec.name, spec.empty
        what = spec.what

        def check_str(value: Any, dims: dict[str, int]) -> str:
            if not isinstance(value, str) or len(value) > max_len:
                raise WireError(f"{name}: expected a string of at most {max_len} characters")
            if choices is not None and value not in choices:
                raise WireError(f"{name}: {value!r} is not one of {', '.join(choices)}")
            if is_name and not (empty and value == ""):
                try:
                    check_name(value, what)
                except ValueError as exc:
                    raise WireError(f"{name}: {exc}") from None
            return value

        return check_str
    lo, hi = spec.lo, spec.hi

    def bounded(value):
        if lo is not None and value < lo:
            raise WireError(f"{name}: {value} is below {lo}")
        if hi is not None and value > hi:
            raise WireError(f"{name}: {value} is above {hi}")
        return value

    if spec.kind is bool:

        def check_bool(value: Any, dims: dict[str, int]) -> bool:
            if type(value) is not bool:
                raise WireError(f"{name}: expected a boolean")
            return value

        return check_bool
    if spec.kind is int:

        def check_int(value: Any, dims: dict[str, int]) -> int:
            if type(value) is not int:
                raise WireError(f"{name}: expected an integer, got {type(value).__name__}")
            return bounded(value)

        return check_int

    def check_float(value: Any, dims: dict[str, int]) -> float:
        if type(value) not in (int, float):
            raise WireError(f"{name}: expected a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise WireError(f"{name}: must be finite")
        return bounded(value)

    return check_float


@dataclass(frozen=True)
class _Plan:
    """A message type's decoder: the fields it allows, each field's checker in schema order
    (name, checker, optional), and its nested message, if any."""

    allowed: frozenset[str]
    fields: tuple[tuple[str, Any, bool], ...]
    nested: tuple[str, tuple[str, ...]] | None


def _plan(kind: str) -> _Plan:
    schema, nested = SCHEMAS[kind], NESTED.get(kind)
    checks = tuple(
        (
            name,
            (_array_checker if isinstance(spec, Arr) else _scalar_checker)(f"{kind}.{name}", spec),
            name in schema.optional,
        )
        for name, spec in schema.fields.items()
    )
    allowed = frozenset({"v", "type", *schema.fields, *([nested[0]] if nested else [])})
    return _Plan(allowed, checks, nested)


_PLANS = {kind: _plan(kind) for kind in SCHEMAS}


def _encode_fields(kind: str, fields: Mapping[str, Any]) -> dict:
    schema = SCHEMAS[kind]
    out: dict[str, Any] = {"v": WIRE_VERSION, "type": kind}
    for name, spec in schema.fields.items():
        if name not in fields:
            if name in schema.optional:
                continue
            raise WireError(f"{kind}.{name}: missing")
        value = fields[name]
        if isinstance(spec, Arr):
            out[name] = _pack_array(spec, value)
        elif isinstance(spec, Num):
            out[name] = spec.kind(value)
        else:
            out[name] = str(value)
    nested = NESTED.get(kind)
    if nested is not None:
        if nested[0] not in fields:
            raise WireError(f"{kind}.{nested[0]}: missing")
        sub_kind, sub = fields[nested[0]]
        if sub_kind not in nested[1]:
            raise WireError(f"{kind}.{nested[0]}: cannot nest {sub_kind!r}")
        out[nested[0]] = _encode_fields(sub_kind, sub)
    return out


# Whether `encode` decodes what it made (FASTSLAM_WIRE_CHECK=1, which the test suite sets for
# itself and the services it starts). Every receiver validates on decode anyway; a second
# decode on the sender costs about three quarters of an encode (77 of 103 us for a pose), on
# the hot path of every frame, so in service it is left to the tests.
CHECK_ENCODED = os.environ.get("FASTSLAM_WIRE_CHECK") == "1"


def _packed_bound(raw: dict) -> int:
    """More than the packed size of `raw` (its arrays' bytes, plus room for the rest)."""
    size = 64
    for key, value in raw.items():
        size += 64 + len(key)
        if isinstance(value, dict):
            data = value.get("data")
            size += _packed_bound(value) if data is None else 256 + len(data)
        elif isinstance(value, str):
            size += 4 * len(value)  # UTF-8
    return size


def encode(kind: str, fields: Mapping[str, Any]) -> bytes:
    """The wire bytes of message `kind` (with CHECK_ENCODED, checked by `decode` too)."""
    if kind not in SCHEMAS:
        raise WireError(f"unknown message type {kind!r}")
    raw = _encode_fields(kind, fields)
    # msgpack's buffer sized for the whole message at the start. Too small, it is reallocated
    # to twice the length needed (msgpack's pack.h), which for an array of 16 MB or more is
    # past glibc's mmap threshold (32 MiB at most), so it was mapped afresh, with its page
    # faults, on every call: a 21 MB job at P = 100,000 packed in 10 ms, 1.5 ms sized
    # (benchmarks.step_parts).
    packer = msgpack.Packer(use_bin_type=True, autoreset=False, buf_size=_packed_bound(raw))
    packer.pack(raw)
    data = packer.bytes()
    if CHECK_ENCODED:
        decode(data, kind)
    return data


def _decode_fields(raw: Any, expected: tuple[str, ...], dims: dict[str, int]) -> Message:
    if not isinstance(raw, dict):
        raise WireError("message is not a map")
    version = raw.get("v")
    if type(version) is not int or version != WIRE_VERSION:  # not True or 1.0
        raise WireError(f"wire version {version!r}, this build speaks {WIRE_VERSION}")
    kind = raw.get("type")
    if kind not in expected:
        raise WireError(f"message type {kind!r}, expected {' or '.join(expected)}")
    plan = _PLANS[kind]
    unknown = raw.keys() - plan.allowed
    if unknown:
        raise WireError(f"{kind}: unknown fields {sorted(map(str, unknown))}")
    out: dict[str, Any] = {}
    for name, check, optional in plan.fields:
        if name in raw:
            out[name] = check(raw[name], dims)
        elif not optional:
            raise WireError(f"{kind}.{name}: missing")
    nested = plan.nested
    if nested is not None:
        if nested[0] not in raw:
            raise WireError(f"{kind}.{nested[0]}: missing")
        try:
            out[nested[0]] = _decode_fields(raw[nested[0]], nested[1], dims)
        except WireError as exc:
            raise WireError(f"{kind}.{nested[0]}: {exc}") from None
    return Message(kind, out)


@dataclass(frozen=True, eq=False)
class Message:
    """A decoded, validated message: its type and fields (arrays as numpy arrays)."""

    kind: str
    fields: dict[str, Any]

    def __getitem__(self, name: str) -> Any:
        return self.fields[name]


def decode(data: bytes, expected: str | tuple[str, ...]) -> Message:
    """Decode and validate wire bytes as one of the `expected` message types."""
    expected = (expected,) if isinstance(expected, str) else tuple(expected)
    if type(data) is bytes:
        size = len(data)
    elif isinstance(data, bytes | bytearray | memoryview):
        size = memoryview(data).nbytes  # len() of a memoryview counts items, not bytes
    else:
        raise WireError("payload is not bytes")
    limit = (
        SCHEMAS[expected[0]].max_bytes
        if len(expected) == 1
        else max(SCHEMAS[k].max_bytes for k in expected)
    )
    if size > limit:
        raise WireError(f"payload of {size} bytes exceeds the limit of {limit}")
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise WireError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    msg = _decode_fields(raw, expected, {})
    if size > SCHEMAS[msg.kind].max_bytes:
        raise WireError(f"{msg.kind} of {size} bytes exceeds its limit")
    return msg


# Conversions between configuration dataclasses and message fields.


def decode_on_key(data: bytes, expected: str, field: str, named: str) -> Message:
    """`decode` a request that came on the key of `named` (a robot or a site): its `field`
    must name the same (WireError saying both, else)."""
    msg = decode(data, expected)
    if msg[field] != named:
        raise WireError(f"{expected}.{field} {msg[field]!r} on the key of {named!r}")
    return msg


def motion_fields(m: MotionConfig) -> dict[str, Any]:
    return {
        "motion_kind": m.kind,
        "wheelbase_m": m.wheelbase_m,
        "control_std": np.asarray(m.control_std, dtype=float),
        "noise_window_s": 0.0 if m.noise_window_s is None else m.noise_window_s,
        "encoder_offset_m": m.encoder_offset_m,
        "sensor_ahead_m": m.sensor_ahead_m,
        "sensor_left_m": m.sensor_left_m,
    }


def robot_fields(robot: RobotModel) -> dict[str, Any]:
    return {
        **motion_fields(robot.motion),
        **sensor_fields(robot.sensor),
        "initial_pose": np.asarray(robot.initial_pose, dtype=float),
    }


def sensor_fields(s: SensorConfig) -> dict[str, Any]:
    return {
        "range_std_m": s.range_std_m,
        "range_std_per_m": s.range_std_per_m,
        "bearing_std_rad": s.bearing_std_rad,
        "max_range_m": s.max_range_m,
        "fov_rad": s.fov_rad,
        "map_range_std_m": s.map_range_std_m,
        "map_bearing_std_rad": s.map_bearing_std_rad,
    }


def sensor_from(msg: Message) -> SensorConfig:
    try:
        return SensorConfig(
            msg["range_std_m"],
            msg["bearing_std_rad"],
            msg["max_range_m"],
            msg["fov_rad"],
            msg["range_std_per_m"],
            msg["map_range_std_m"],
            msg["map_bearing_std_rad"],
        )
    except ValueError as exc:
        raise WireError(f"{msg.kind}: {exc}") from None


def motion_from(msg: Message) -> MotionConfig:
    """The MotionConfig in a hello, start or track_job message (its own checks apply)."""
    window = msg["noise_window_s"]
    try:
        return MotionConfig(
            msg["motion_kind"],
            msg["wheelbase_m"],
            tuple(float(v) for v in msg["control_std"]),
            None if window == 0 else window,
            msg["encoder_offset_m"],
            msg["sensor_ahead_m"],
            msg["sensor_left_m"],
        )
    except ValueError as exc:
        raise WireError(f"{msg.kind}: {exc}") from None


def robot_from(msg: Message) -> RobotModel:
    """The RobotModel in a hello or start message (its own checks apply)."""
    pose = tuple(float(v) for v in msg["initial_pose"])
    return RobotModel(motion_from(msg), sensor_from(msg), pose)


def filter_value(cfg: FilterConfig, name: str) -> Any:
    """FilterConfig field `name` as a message carries it (None as 0)."""
    value = getattr(cfg, name)
    return 0.0 if value is None and name in _NONE_AS_ZERO else value


def filter_arg(name: str, value: Any) -> Any:
    """A message's value of FilterConfig field `name` as the config takes it (0 as None)."""
    return None if name in _NONE_AS_ZERO and value == 0 else value


def filter_fields(cfg: FilterConfig) -> dict[str, Any]:
    return {name: filter_value(cfg, name) for name in _FILTER_FIELDS}


def filter_from(msg: Message) -> FilterConfig:
    """The FilterConfig in a welcome or start message (its own checks apply)."""
    try:
        return FilterConfig(**{name: filter_arg(name, msg[name]) for name in _FILTER_FIELDS})
    except ValueError as exc:
        raise WireError(f"{msg.kind}: {exc}") from None


def prior_fields(name: str = "", sha256: str = "") -> dict[str, Any]:
    return {"prior_map": name, "prior_map_sha256": sha256}


def site_start_fields(site: tuple[str, int, int] = ("", -1, 0)) -> dict[str, Any]:
    """A welcome's site fields: (name, version started from, its landmarks)."""
    return {"site": site[0], "site_version": site[1], "site_landmarks": site[2]}


def site_start_from(msg: Message) -> tuple[str, int, int]:
    """The (site, version, landmarks) a welcome names, checked: a site and a version, or
    neither."""
    site = (msg["site"], msg["site_version"], msg["site_landmarks"])
    if bool(site[0]) != (site[1] >= 0):
        raise WireError(f"{msg.kind}: site {site[0]!r} with version {site[1]}")
    return site


# The start of a refusal's detail when the mapper holds no maps of the robot (it restarted):
# the tracker then opens them again and sends its records (cloud_tracker.journal).
NO_SESSION = "no session for robot"
# Likewise when records the tracker sent never arrived (another mapper instance took them).
RECORDS_MISSING = "records missing for robot"


def other_version(data: bytes) -> Message | None:
    """A refusal (`ack`, not ok) for a payload of another wire version than this build's,
    saying both (None for any other payload): a peer of another version cannot be talked to,
    and an `ack` is what it would have sent, however it says it."""
    try:
        raw = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception:  # msgpack raises several unrelated types on garbage
        return None
    version = raw.get("v") if isinstance(raw, dict) else None
    if type(version) is not int or version == WIRE_VERSION:
        return None
    detail = raw.get("detail") if raw.get("type") == "ack" else None
    said = f" (it says: {detail[:2000]})" if isinstance(detail, str) and detail else ""
    return Message(
        "ack",
        {
            "ok": False,
            "detail": f"the other side speaks wire version {version}, this build {WIRE_VERSION}"
            + said,
        },
    )


def ack(ok: bool = True, detail: str = "") -> bytes:
    return encode("ack", {"ok": ok, "detail": detail[:4096]})
