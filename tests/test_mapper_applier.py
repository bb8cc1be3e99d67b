"""A bug in the mapper's applier stops the mapper (its token goes, its clients fail over)
instead of leaving a process that holds its token and never answers. The mapper runs in
this process (`cloud_mapper.service.run`) with `apply_record` made to fail, behind an
in-process router on loopback; the start and the record go over real Zenoh sessions."""

import threading

import numpy as np
import pytest

import cloud_mapper.service as mapper_service
from fastslam.core.config import FilterConfig
from fastslam.core.mapping import StepRecord
from fastslam.net import keys, wire
from fastslam.net.messages import record_fields
from fastslam.net.transport import open_client, request_until
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO, router_in_process

ROBOT = "robot1"
PARTICLES = 4


@pytest.fixture
def endpoint():
    with router_in_process() as listen:
        yield listen


def a_record() -> bytes:
    """The first record of a robot with one new landmark, identity 7."""
    record = StepRecord(
        seq=5,
        z=np.array([[3.0, 0.1]]),
        z_ids=np.array([7]),
        ancestors=None,
        poses=np.zeros((PARTICLES, 3)),
        log_w=np.full(PARTICLES, -np.log(PARTICLES)),
        slots=np.zeros((PARTICLES, 1), dtype=np.int64),
        associated=np.zeros((PARTICLES, 1), dtype=bool),
        new=np.ones((PARTICLES, 1), dtype=bool),
    )
    return wire.encode("record", record_fields(record, -1))


def test_an_applier_bug_stops_the_mapper(endpoint, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("an applier's bug")

    monkeypatch.setattr(mapper_service, "apply_record", broken)
    stop, ended = threading.Event(), {}

    def serve() -> None:
        ended["stats"] = mapper_service.run(endpoint, stop, direct=False)

    mapper = threading.Thread(target=serve)
    mapper.start()
    client = open_client(endpoint)
    give_up = threading.Event()
    try:
        model = simulate(load_scenario(SCENARIO), 1, max_time_s=1.0).robot
        cfg = FilterConfig(particles=PARTICLES, seed=0)
        start = {
            "robot": ROBOT,
            "resume": False,
            **wire.robot_fields(model),
            **wire.filter_fields(cfg),
            **wire.prior_fields("", ""),
            "site": "",
            "site_version": -1,
        }
        started = request_until(
            client, keys.mapper_start(ROBOT), wire.encode("start", start), "started", give_up,
            timeout_s=2.0,
        )  # fmt: skip
        assert started is not None and started["last_seq"] == -1
        # The receiver acknowledges the record at once; the applier then fails on it.
        ack = request_until(
            client, keys.mapper_record(ROBOT), a_record(), "ack", give_up, timeout_s=2.0
        )
        assert ack is not None and ack["ok"], ack
        mapper.join(30.0)
        assert not mapper.is_alive(), "the mapper did not stop"
        assert stop.is_set()
        assert ended["stats"].counters.get("applier_errors") == 1, ended["stats"].counters
    finally:
        give_up.set()
        stop.set()
        mapper.join(10.0)
        client.close()
