"""A service's query loop (`fastslam.net.transport.answer_queries`) outlives a bug in one of
its handlers: that query is refused with the error named, and the next is answered. Real
Zenoh sessions through an in-process router on loopback."""

import logging
import threading

import pytest

from fastslam.net import wire
from fastslam.net.transport import (
    Counters,
    Inbox,
    answer_queries,
    open_client,
    payload_bytes,
)
from tests.cloud_harness import router_in_process, wait_until

KEY = "fastslam/test/answer"


def handler(query, key: str) -> bytes:
    data = payload_bytes(query)
    if data == b"bug":
        raise KeyError("a handler's bug")
    if data == b"bad":
        raise wire.WireError("bad input")
    return wire.ack(True, data.decode())


def ask(session, data: bytes) -> wire.Message:
    replies = list(session.get(KEY, payload=data, timeout=10.0))
    assert len(replies) == 1 and replies[0].ok is not None, replies
    return wire.decode(replies[0].ok.payload.to_bytes(), "ack")


def reachable(session) -> bool:
    """Whether the queryable answers yet (its declaration reaches the client through the
    router a moment after it is made; until then a query gets no reply)."""
    return bool(list(session.get(KEY, payload=b"probe", timeout=1.0)))


@pytest.fixture
def endpoint():
    with router_in_process() as listen:
        yield listen


def test_a_handler_bug_is_refused_and_the_loop_goes_on(endpoint, caplog):
    server, client = open_client(endpoint), open_client(endpoint)
    stop, inbox, counters = threading.Event(), Inbox(), Counters()
    logger = logging.getLogger("test_service")
    queryable = server.declare_queryable(KEY, inbox.callback("q"))
    loop = threading.Thread(
        target=answer_queries, args=(inbox, stop, {"q": handler}, logger, counters)
    )
    loop.start()
    try:
        wait_until(lambda: reachable(client), 20.0, "the queryable")
        with caplog.at_level(logging.ERROR, logger="test_service"):
            refused = ask(client, b"bug")
        assert not refused["ok"]
        assert "test_service error" in refused["detail"] and "a handler's bug" in refused["detail"]
        assert any(r.exc_info for r in caplog.records), "the traceback is logged"
        assert ask(client, b"bad")["detail"] == "bad input"
        answered = ask(client, b"next")
        assert answered["ok"] and answered["detail"] == "next"
        assert loop.is_alive()
        counts = counters.snapshot()
        assert counts.get("handler_errors") == 1, counts
    finally:
        stop.set()
        loop.join(5.0)
        del queryable
        server.close()
        client.close()


def test_a_peer_of_another_wire_version_is_a_refusal_naming_both(endpoint):
    """A robot of this build meeting a cloud of a later wire version is refused, saying both
    versions (the cloud's own refusal of the hello included), instead of asking forever."""
    import msgpack

    from fastslam.sources.scenario import load_scenario
    from fastslam.sources.simulator import simulate
    from robot_agent.service import run
    from robot_agent.session import SessionRefused
    from tests.cloud_harness import SCENARIO

    newer = wire.WIRE_VERSION + 1
    said = f"wire version {wire.WIRE_VERSION}, this build speaks {newer}"
    refusal = msgpack.packb({"v": newer, "type": "ack", "ok": False, "detail": said})
    cloud = open_client(endpoint)
    try:
        queryable = cloud.declare_queryable(  # noqa: F841 (held: it lives as long as this)
            "fastslam/robot1/session", lambda query: query.reply(query.key_expr, refusal)
        )
        wait_until(lambda: bool(list(cloud.get("fastslam/robot1/session", timeout=1.0))),
                   10.0, "the queryable")  # fmt: skip
        recording = simulate(load_scenario(SCENARIO), 0, max_time_s=1.0)
        with pytest.raises(SessionRefused) as exc:
            run(recording, "robot1", endpoint, 0.0)
    finally:
        cloud.close()
    assert f"the other side speaks wire version {newer}, this build {wire.WIRE_VERSION}" in str(
        exc.value
    )
    assert f"(it says: {said})" in str(exc.value)
    assert wire.other_version(wire.ack(False, "x")) is None  # this build's own: not that
    assert wire.other_version(b"\xc1") is None


def test_idle_work_runs_between_queries_a_piece_at_a_time(endpoint, caplog):
    # Each piece of idle work runs only while no query waits, after the queries answered; it
    # stops when it says there is none left and starts again after the next query; a bug in
    # it is logged and counted, and the loop goes on answering.
    server, client = open_client(endpoint), open_client(endpoint)
    stop, inbox, counters = threading.Event(), Inbox(), Counters()
    logger = logging.getLogger("test_service")
    pieces: list[int] = []
    todo = [3]  # pieces left: three after each query
    broken = [False]

    def answer(query, key):
        todo[0] = 3
        return handler(query, key)

    def idle() -> bool:
        if broken[0]:
            raise KeyError("an idle bug")
        if todo[0] == 0:
            return False
        todo[0] -= 1
        pieces.append(todo[0])
        return True

    queryable = server.declare_queryable(KEY, inbox.callback("q"))
    loop = threading.Thread(
        target=answer_queries, args=(inbox, stop, {"q": answer}, logger, counters, idle)
    )
    loop.start()
    try:
        wait_until(lambda: reachable(client), 20.0, "the queryable")
        wait_until(lambda: len(pieces) >= 3, 10.0, "the idle work after the probes")
        before = len(pieces)
        assert ask(client, b"one")["ok"]
        wait_until(lambda: len(pieces) == before + 3, 10.0, "the idle work after a query")
        assert pieces[-3:] == [2, 1, 0]  # three pieces, then none until the next query
        broken[0] = True
        with caplog.at_level(logging.ERROR, logger="test_service"):
            assert ask(client, b"two")["ok"]
            wait_until(lambda: counters.snapshot().get("idle_errors") == 1, 10.0, "the bug")
        assert ask(client, b"three")["detail"] == "three"
        assert loop.is_alive()
    finally:
        stop.set()
        loop.join(5.0)
        del queryable
        server.close()
        client.close()
