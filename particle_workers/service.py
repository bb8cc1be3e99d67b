"""A stateless particle worker: serves tracking jobs on its own key until stopped.

A job carries everything it needs (the shard's predicted poses, the frame's observations, the
sensor model, the gates, the step order, and the request for its rows' map slices, which the
worker sends the mapper itself: the slices, the biggest part of a job, then take one hop
instead of two through the tracker) and the reply carries the shard's proposals (resampling
first) or draws (drawing first), weights and association, and which map they came from.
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

from fastslam.core.config import FilterConfig
from fastslam.core.tracking import sample_particles, track_particles
from fastslam.core.warmup import warm_up
from fastslam.net import keys, transport, wire
from fastslam.net.messages import check_job, result_fields, slices_from
from fastslam.net.transport import (
    MAP_READY_TIMEOUT_S,
    Counters,
    Inbox,
    answer_queries,
    open_service,
    payload_bytes,
)

log = logging.getLogger("particle_workers")


@dataclass
class WorkerStats:
    worker_id: str
    jobs: int
    counters: dict[str, int]


def compute(job: wire.Message, slices_msg: wire.Message, map_wait_s: float) -> bytes:
    """The reply to one decoded track_job, given the mapper's reply to its slice request
    (raises WireError on inconsistent content)."""
    start = time.perf_counter()
    request = check_job(job)
    poses = request["poses"]
    if (job["association"] == "known") != (slices_msg.kind == "known_slices"):
        raise wire.WireError("track_job: slices do not match the association mode")
    if slices_msg["mean"].shape[0] != poses.shape[0]:
        raise wire.WireError(
            f"{slices_msg.kind}: slices of {slices_msg['mean'].shape[0]} particles for a shard "
            f"of {poses.shape[0]}"
        )
    if slices_msg.kind == "known_slices" and slices_msg["slots"].shape[1] != job["z"].shape[0]:
        raise wire.WireError("known_slices: not one column per observation of the job")
    slices = slices_from(slices_msg)
    sensor = wire.sensor_from(job)
    cfg = FilterConfig(
        association=job["association"],
        gate_accept=job["gate_accept"],
        gate_new=max(job["gate_new"], job["gate_accept"]),
        candidate_margin_m=job["candidate_margin_m"],
        order=job["order"],
        seed=job["seed"],
        unmatched_nis=wire.filter_arg("unmatched_nis", job["unmatched_nis"]),
    )
    if cfg.order == "draw_first":
        rows = np.arange(job["lo"], job["hi"])
        tracked, assoc = sample_particles(
            poses, job["pose_cov"], job["z"], slices, sensor, cfg, rows, job["seq"]
        )
    else:
        tracked, assoc = track_particles(poses, job["pose_cov"], job["z"], slices, sensor, cfg)
    fields = result_fields(
        job["robot"], job["seq"], job["lo"], tracked, assoc, slices_msg["map_seq"], map_wait_s
    )
    fields["compute_s"] = time.perf_counter() - start
    return wire.encode("track_result", fields)


# Longer than the mapper waits for a map before it refuses (MAP_READY_TIMEOUT_S): a mapper that
# is up answers within it, one that is not gets the job refused and the tracker tries again.
SLICES_TIMEOUT_S = MAP_READY_TIMEOUT_S + 5.0


def serve_job(session, job: wire.Message, counters: Counters) -> bytes:
    """The reply to a decoded track_job: its rows' slices from the mapper, then `compute`; a
    refusal (wire.MAPPER_REFUSED, wire.MAPPER_SILENT) if the mapper refuses or is silent."""
    request = check_job(job)
    asked = time.perf_counter()
    try:
        slices = transport.request(
            session,
            keys.mapper_slices(job["robot"]),
            wire.encode("slice_request", request.fields),
            ("known_slices", "candidates"),
            SLICES_TIMEOUT_S,
        )
    except transport.Refused as exc:
        counters.add("mapper_refusals")
        return wire.ack(False, wire.MAPPER_REFUSED + exc.detail)
    if slices is None:
        counters.add("mapper_silent")
        log.warning("frame %d of %s: the mapper sent no slices", job["seq"], job["robot"])
        return wire.ack(False, wire.MAPPER_SILENT)
    return compute(job, slices, time.perf_counter() - asked)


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
    session = open_service(connect, config_file, direct)
    jobs = [0]

    def serve(query, key: str) -> bytes:
        answer = serve_job(session, wire.decode(payload_bytes(query), "track_job"), counters)
        jobs[0] += 1
        return answer

    held: list = []
    try:
        key = keys.worker_job(worker_id)
        # Declared entities live as long as their Python objects: hold them.
        held += [
            session.declare_queryable(key, inbox.callback("job")),
            session.liveliness().declare_token(keys.worker_token(worker_id)),
        ]
        log.info("worker %s serving %s", worker_id, key)
        answer_queries(inbox, stop, {"job": serve}, log, counters)
    finally:
        held.clear()
        session.close()
    log.info("worker %s stopped after %d jobs", worker_id, jobs[0])
    return WorkerStats(worker_id, jobs[0], counters.snapshot())
