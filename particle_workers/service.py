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
    poses, pose_cov = job["poses"], job["pose_cov"]
    rows = poses.shape[0]
    check_rows(job, rows)
    if pose_cov.shape[0] not in (0, rows):
        raise wire.WireError(f"track_job: pose_cov has {pose_cov.shape[0]} rows, poses {rows}")
    controls, dt_s = job["controls"], job["dt_s"]
    if controls.shape[0] > COAST_FRAMES + 1 or (dt_s < 0).any():
        raise wire.WireError(f"track_job: {controls.shape[0]} frames to predict, or dt_s < 0")
    slices = slices_from(job["slices"])
    if (job["association"] == "known") != (job["slices"].kind == "known_slices"):
        raise wire.WireError("track_job: slices do not match the association mode")
    sensor, motion = wire.sensor_from(job), wire.motion_from(job)
    cfg = FilterConfig(
        association=job["association"],
        gate_accept=job["gate_accept"],
        gate_new=max(job["gate_new"], job["gate_accept"]),
        candidate_margin_m=job["candidate_margin_m"],
        order=job["order"],
        seed=job["seed"],
        unmatched_nis=wire.filter_arg("unmatched_nis", job["unmatched_nis"]),
    )
    # The frames without observations since the poses, and this job's (fastslam.core.coast).
    poses, pose_cov = catch_up(
        poses, pose_cov if pose_cov.shape[0] else np.zeros((rows, 3, 3)), controls, dt_s, motion
    )
    if cfg.order == "draw_first":
        tracked, assoc = sample_particles(
            poses, pose_cov, job["z"], slices, sensor, cfg, np.arange(job["lo"], job["hi"]),
            job["seq"],
        )  # fmt: skip
    else:
        tracked, assoc = track_particles(poses, pose_cov, job["z"], slices, sensor, cfg)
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
