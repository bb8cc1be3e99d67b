"""A stateless particle worker: serves tracking jobs on its own key until stopped.

A job carries everything it needs (the shard's poses and the frames that move them to the
job's, which the worker predicts; their map slices, the frame's observations, the motion and
sensor models, the gates and the step order) and the reply carries the
shard's proposals (resampling first) or draws (drawing first), weights and association.
Random numbers come from counter-based streams keyed by global particle index: drawing first
the worker draws them for its rows, resampling first the tracker draws after resampling; so
which worker served which rows never matters.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from dataclasses import dataclass

import numpy as np

from fastslam.core.coast import COAST_FRAMES, catch_up
from fastslam.core.config import FilterConfig
from fastslam.core.consider import held_moments
from fastslam.core.mapping import KnownSlices, map_slices
from fastslam.core.state import ParticleState
from fastslam.core.tracking import sample_particles, track_particles
from fastslam.core.warmup import warm_up
from fastslam.net import keys, transport, wire
from fastslam.net.messages import (
    check_rows,
    held_step_from,
    map_rows_from,
    result_fields,
    slices_from,
)
from fastslam.net.transport import Counters, Inbox, answer_queries, open_service, payload_bytes
from particle_workers.held import HeldCounts, HeldMaps, Tracked

log = logging.getLogger("particle_workers")
FETCH_TIMEOUT_S = 10.0  # a fetch waits for the mapper to apply the record it names


@dataclass
class WorkerStats:
    worker_id: str
    jobs: int
    counters: dict[str, int]
    held: HeldCounts


def _filter_config(job: wire.Message, **more) -> FilterConfig:
    try:
        return FilterConfig(
            association=job["association"],
            gate_accept=job["gate_accept"],
            gate_new=max(job["gate_new"], job["gate_accept"]),
            candidate_margin_m=job["candidate_margin_m"],
            order=job["order"],
            seed=job["seed"],
            unmatched_nis=wire.filter_arg("unmatched_nis", job["unmatched_nis"]),
            **more,
        )
    except ValueError as exc:
        raise wire.WireError(f"{job.kind}: {exc}") from None


def _predicted(job: wire.Message, poses, pose_cov, motion) -> tuple[np.ndarray, np.ndarray]:
    """The job's rows, `poses (n, 3)` and `pose_cov (n or 0, 3, 3)` (0: all zero), predicted
    through its frames without observations and its own (fastslam.core.coast), after the
    checks of their shapes."""
    rows = poses.shape[0]
    check_rows(job, rows)
    if pose_cov.shape[0] not in (0, rows):
        raise wire.WireError(f"{job.kind}: pose_cov has {pose_cov.shape[0]} rows, poses {rows}")
    controls, dt_s = job["controls"], job["dt_s"]
    if controls.shape[0] > COAST_FRAMES + 1 or (dt_s < 0).any():
        raise wire.WireError(f"{job.kind}: {controls.shape[0]} frames to predict, or dt_s < 0")
    return catch_up(
        poses, pose_cov if pose_cov.shape[0] else np.zeros((rows, 3, 3)), controls, dt_s, motion
    )


def _track(job, poses, pose_cov, slices, sensor, cfg):
    if cfg.order == "draw_first":
        return sample_particles(
            poses, pose_cov, job["z"], slices, sensor, cfg, np.arange(job["lo"], job["hi"]),
            job["seq"],
        )  # fmt: skip
    return track_particles(poses, pose_cov, job["z"], slices, sensor, cfg)


def _result(job, start, tracked, assoc, held=None) -> bytes:
    fields = result_fields(job["robot"], job["seq"], job["lo"], tracked, assoc, held)
    fields["compute_s"] = time.perf_counter() - start
    return wire.encode("track_result", fields)


def compute(job: wire.Message) -> bytes:
    """The reply to one decoded track_job (raises WireError on inconsistent content)."""
    start = time.perf_counter()
    sensor, motion = wire.sensor_from(job), wire.motion_from(job)
    cfg = _filter_config(job)
    poses, pose_cov = _predicted(job, job["poses"], job["pose_cov"], motion)
    slices = slices_from(job["slices"])
    if (job["association"] == "known") != (job["slices"].kind == "known_slices"):
        raise wire.WireError("track_job: slices do not match the association mode")
    return _result(job, start, *_track(job, poses, pose_cov, slices, sensor, cfg))


def compute_held(job: wire.Message, held: HeldMaps) -> bytes:
    """The reply to one decoded held_job, on the rows' maps that `held` keeps (brought up to
    the job's record, or fetched); raises WireError on inconsistent content."""
    start = time.perf_counter()
    sensor, motion = wire.sensor_from(job), wire.motion_from(job)
    cfg = _filter_config(
        job,
        particles=job["particles"],
        existence_hit=job["existence_hit"],
        existence_miss=job["existence_miss"],
    )
    if job["hi"] > job["particles"]:
        raise wire.WireError("held_job: rows beyond the particles")
    if job["poses"].shape[0] == 0 and job["pose_cov"].shape[0]:
        raise wire.WireError("held_job: covariances without the poses")
    step = held_step_from(job)
    robot, lo, hi = job["robot"], job["lo"], job["hi"]
    try:
        maps = held.maps(
            robot, job["epoch"], lo, hi, job["map_seq"], step, job["has_prior"], sensor,
            cfg,
        )  # fmt: skip
    except ValueError as exc:  # WireError included: the step does not fit, or no maps
        raise wire.WireError(f"held_job: {exc}") from None
    if job["poses"].shape[0]:  # the tracker's, moved by a long coast
        poses, pose_cov = _predicted(job, job["poses"], job["pose_cov"], motion)
    else:
        poses, pose_cov = _predicted(job, maps.poses, job["pose_cov"], motion)
    mine = ParticleState(poses, pose_cov, np.zeros(poses.shape[0]), maps.landmarks, maps.ids)
    slices = map_slices(mine, poses, job["z_ids"], sensor, cfg.association, cfg.candidate_margin_m)
    tracked, assoc = _track(job, poses, pose_cov, slices, sensor, cfg)
    seen = (slices.mean, slices.cov) if isinstance(slices, KnownSlices) else None
    since = Tracked(job["seq"], job["z"], job["z_ids"], tracked, assoc, seen, sensor, cfg)
    held.tracked(robot, lo, hi, since)
    # What the rows hold of the landmarks seen, weighed as the tracker will weigh them (the
    # pose covariance's consider term, fastslam.core.consider).
    moments = None if seen is None else held_moments(*seen, maps.log_w + tracked.log_weight)
    return _result(job, start, tracked, assoc, moments)


def fetcher(session, timeout_s: float = FETCH_TIMEOUT_S):
    """`HeldMaps`' fetch over Zenoh: the mapper's rows (WireError if it does not answer)."""

    def fetch(robot: str, map_seq: int, rows: np.ndarray, with_prior: bool):
        request = wire.encode(
            "rows_request",
            {"robot": robot, "map_seq": map_seq, "rows": rows, "with_prior": with_prior},
        )
        try:
            msg = transport.request(
                session, keys.mapper_rows(robot), request, "map_rows", timeout_s
            )
        except transport.Refused as exc:
            raise wire.WireError(f"the mapper refused rows: {exc.detail}") from None
        if msg is None:
            raise wire.WireError(f"no answer from the mapper for the maps after {map_seq}")
        if msg["map_seq"] != map_seq or msg["poses"].shape[0] != rows.shape[0]:
            raise wire.WireError("the mapper answered for other rows")
        return map_rows_from(msg)

    return fetch


def run(
    connect: str = "tcp/127.0.0.1:7447",
    worker_id: str | None = None,
    stop: threading.Event | None = None,
    config_file=None,
    direct: bool = True,
) -> WorkerStats:
    """Serve jobs on `fastslam/workers/<id>/job` and hold the liveliness token
    `fastslam/workers/<id>` until `stop` is set."""
    stop = stop or threading.Event()
    worker_id = keys.check_name(worker_id or f"w{uuid.uuid4().hex[:8]}", "worker id")
    counters = Counters()
    inbox = Inbox()
    warm_up()  # compiled kernels ready before this service says it is
    session = open_service(connect, config_file, direct, stop)
    jobs = [0]

    held = HeldMaps(fetcher(session))

    def serve(query, key: str) -> bytes:
        job = wire.decode(payload_bytes(query), ("track_job", "held_job"))
        answer = compute(job) if job.kind == "track_job" else compute_held(job, held)
        jobs[0] += 1
        return answer

    declared: list = []
    try:
        key = keys.worker_job(worker_id)
        # Declared entities live as long as their Python objects: hold them.
        declared += [
            session.declare_queryable(key, inbox.callback("job")),
            session.liveliness().declare_token(keys.worker_token(worker_id)),
        ]
        log.info("worker %s serving %s", worker_id, key)
        # Between jobs the worker makes its rows' next update (particle_workers.held).
        answer_queries(inbox, stop, {"job": serve}, log, counters, held.update_idle)
    finally:
        declared.clear()
        session.close()
    log.info("worker %s stopped after %d jobs; maps held: %s", worker_id, jobs[0], held.counts)
    return WorkerStats(worker_id, jobs[0], counters.snapshot(), held.counts)
