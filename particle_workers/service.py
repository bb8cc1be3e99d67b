"""A stateless particle worker: serves tracking jobs on its own key until stopped.

A job carries everything it needs (the shard's predicted poses, their map slices, the frame's
observations, the sensor model, the gates and the step order) and the reply carries the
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

from fastslam.core.config import FilterConfig
from fastslam.core.tracking import sample_particles, track_particles
from fastslam.core.warmup import warm_up
from fastslam.net import keys, wire
from fastslam.net.messages import check_rows, result_fields, slices_from
from fastslam.net.transport import Counters, Inbox, answer_queries, open_service, payload_bytes

log = logging.getLogger("particle_workers")


@dataclass
class WorkerStats:
    worker_id: str
    jobs: int
    counters: dict[str, int]


def compute(job: wire.Message) -> bytes:
    """The reply to one decoded track_job (raises WireError on inconsistent content)."""
    start = time.perf_counter()
    poses = job["poses"]
    check_rows(job, poses.shape[0])
    slices = slices_from(job["slices"])
    if (job["association"] == "known") != (job["slices"].kind == "known_slices"):
        raise wire.WireError("track_job: slices do not match the association mode")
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
    fields = result_fields(job["robot"], job["seq"], job["lo"], tracked, assoc)
    fields["compute_s"] = time.perf_counter() - start
    return wire.encode("track_result", fields)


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
        answer = compute(wire.decode(payload_bytes(query), "track_job"))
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
