"""A worker asks the mapper for its job's slices itself (issue 12): what it does when the
mapper answers, refuses or is silent. A real router and a real worker (its `run` in this
process, so its timeout can be shortened); the test's own queryable stands for the mapper."""

import threading
import time

import numpy as np
import pytest

import particle_workers.service as worker_service
from fastslam.core.config import FilterConfig
from fastslam.core.mapping import known_slices
from fastslam.core.motion import predict
from fastslam.core.state import initial_state
from fastslam.net import keys, wire
from fastslam.net.messages import job_fields, slices_fields
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO, Cloud, wait_until

ROBOT, WORKER, PARTICLES, SILENT_AFTER_S = "r1", "wslices", 12, 1.0


@pytest.fixture(scope="module")
def cloud(tmp_path_factory):
    c = Cloud(tmp_path_factory.mktemp("worker_slices") / "logs")
    c.router()
    saved = worker_service.SLICES_TIMEOUT_S
    worker_service.SLICES_TIMEOUT_S = SILENT_AFTER_S
    stop = threading.Event()
    stats = []
    thread = threading.Thread(
        target=lambda: stats.append(worker_service.run(c.endpoint, WORKER, stop)), daemon=True
    )
    thread.start()
    session = c.client()
    wait_until(
        lambda: any(True for _ in session.liveliness().get(keys.worker_token(WORKER))),
        30.0,
        "the worker's token",
    )
    yield c, session, stats
    session.close()
    stop.set()
    thread.join(timeout=10)
    worker_service.SLICES_TIMEOUT_S = saved
    c.close()


@pytest.fixture(scope="module")
def frame_state():
    """A predicted particle set on a frame with observations, its job and its slices."""
    rec = simulate(load_scenario(SCENARIO), 1, max_time_s=5.0)
    cfg = FilterConfig(particles=PARTICLES, seed=1)
    state = initial_state(rec.robot, cfg)
    frame = next(f for f in rec.frames if len(f.z))
    poses, pose_cov = predict(
        state.poses, state.pose_cov, frame.control, frame.dt_s, rec.robot.motion
    )
    lo, hi = 4, 10
    job = job_fields(
        ROBOT, frame.seq, lo, hi, rec.robot.sensor, cfg, poses, pose_cov, frame.z, frame.z_ids,
        -1, -1,
    )  # fmt: skip
    sliced = known_slices(state.select(np.arange(lo, hi)), frame.z_ids)
    return wire.encode("track_job", job), wire.encode(*slices_fields(sliced, -1))


def ask_worker(session, job: bytes) -> tuple[wire.Message, float]:
    start = time.monotonic()
    replies = [r for r in session.get(keys.worker_job(WORKER), payload=job, timeout=20.0)]
    took = time.monotonic() - start
    (reply,) = [r for r in replies if r.ok is not None]
    return wire.decode(reply.ok.payload.to_bytes(), ("track_result", "ack")), took


def mapper_answering(session, answer: bytes, asked: list):
    def on_query(query):
        asked.append(wire.decode(query.payload.to_bytes(), "slice_request"))
        query.reply(query.key_expr, answer)
        query.drop()

    return session.declare_queryable(keys.mapper_slices(ROBOT), on_query)


def test_without_a_mapper_the_job_is_refused_as_silent(cloud, frame_state):
    _, session, _ = cloud
    job, _ = frame_state
    msg, took = ask_worker(session, job)
    assert msg.kind == "ack" and not msg["ok"]
    assert msg["detail"].startswith(wire.MAPPER_SILENT)
    assert SILENT_AFTER_S <= took < 10 * SILENT_AFTER_S  # it kept asking, then gave up


def test_a_mapper_refusal_is_passed_on_with_its_reason(cloud, frame_state):
    _, session, _ = cloud
    job, _ = frame_state
    asked = []
    reason = f"{wire.NO_SESSION} {ROBOT!r}"
    queryable = mapper_answering(session, wire.ack(False, reason), asked)
    try:
        msg, _ = ask_worker(session, job)
    finally:
        queryable.undeclare()
    assert msg.kind == "ack" and msg["detail"] == wire.MAPPER_REFUSED + reason
    assert len(asked) == 1


def test_the_slices_of_the_jobs_rows_are_asked_for_and_used(cloud, frame_state):
    _, session, _ = cloud
    job, slices = frame_state
    asked = []
    queryable = mapper_answering(session, slices, asked)
    try:
        msg, _ = ask_worker(session, job)
    finally:
        queryable.undeclare()
    decoded = wire.decode(job, "track_job")
    (request,) = asked
    assert (request["seq"], request["lo"]) == (decoded["seq"], 4)
    np.testing.assert_array_equal(request["poses"], decoded["slice_request"]["poses"])
    assert msg.kind == "track_result" and (msg["lo"], msg["hi"], msg["map_seq"]) == (4, 10, -1)
    assert msg["map_wait_s"] > 0
    # What the worker computed is what compute() gives on those slices, to the bit.
    want = wire.decode(
        worker_service.compute(decoded, wire.decode(slices, "known_slices"), 0.0), "track_result"
    )
    for name in ("mean", "chol", "log_weight", "slots", "associated", "new"):
        assert msg[name].tobytes() == want[name].tobytes(), name
