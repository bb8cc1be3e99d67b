"""Zenoh plumbing shared by the services: sessions, inboxes, queries with retries, stop signals.

Zenoh facts this relies on (checked in ../shared/notes/zenoh-and-rerun.md): callbacks run on
Zenoh's threads and must not block, so every callback here only puts the sample or query in a
queue that the service's own thread drains; a query stays open until it is replied to and
dropped, from any thread; `get()` ends with no reply when the queryable's process dies.
"""

from __future__ import annotations

import json
import logging
import queue
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from fastslam.net import wire
from fastslam.net.keys import DEFAULT_ENDPOINT

log = logging.getLogger("fastslam.net.transport")

# The signals a service stops on (stop_on_signals), held off while a thread waits on a queue.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

# Clients discover nothing: they name their router (fast open, no stray peers in tests).
_NO_SCOUTING = {"delay": 0, "multicast": {"enabled": False}, "gossip": {"enabled": False}}
# The cloud's services are peers that learn of one another from the router (gossip, one hop)
# and link up directly: their messages then skip the router's hop and its copies.
_GOSSIP = {
    "delay": 0,
    "multicast": {"enabled": False},
    "gossip": {
        "enabled": True,
        "multihop": False,
        "autoconnect": {"peer": ["router", "peer"]},
        # One of two peers dials the other: when both do at once, each pair gets two links
        # and the services' messages were measured no faster than through the router.
        "autoconnect_strategy": {"peer": {"to_router": "always", "to_peer": "greater-zid"}},
    },
}
_ROUTER_GOSSIP = {"delay": 0, "multicast": {"enabled": False}, "gossip": {"enabled": True}}


def client_config(connect: str = DEFAULT_ENDPOINT, config_file: Path | None = None) -> zenoh.Config:
    """A client session's configuration: from `config_file` (zenohd-style JSON5) if given,
    else connecting to `connect`, waiting for the router however long it takes to appear."""
    if config_file is not None:
        return zenoh.Config.from_file(str(config_file))
    cfg = {
        "mode": "client",
        "connect": {"endpoints": [connect], "timeout_ms": -1},
        "scouting": _NO_SCOUTING,
        # A robot (or a tool) and its router are on machines of their own: shared memory,
        # which only serves one host, would cost the robot its watchdog's thread for nothing.
        "transport": {"shared_memory": {"enabled": False}},
    }
    return zenoh.Config.from_json5(json.dumps(cfg))


def direct_listen(connect: str) -> str:
    """Where a service takes the other services' direct links: a free port on the address its
    router is reached from (loopback when the router is on loopback; on another network, the
    interface that routes to the router: the cloud's network, not every interface), or on
    every interface if the router's address does not resolve yet."""
    host = connect.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")
    if host in ("localhost", "::1") or host.startswith("127."):
        return "tcp/127.0.0.1:0"
    try:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_DGRAM) as probe:
            probe.connect((host, 9))  # UDP: picks the route, sends nothing
            local = probe.getsockname()[0]
    except OSError:
        return "tcp/0.0.0.0:0"
    return f"tcp/[{local}]:0" if ":" in local else f"tcp/{local}:0"


def service_config(
    connect: str = DEFAULT_ENDPOINT, config_file: Path | None = None, direct: bool = True
) -> zenoh.Config:
    """A cloud service's session (tracker, mapper, worker). `direct`: a peer that connects to
    the router at `connect`, waits for it however long it takes, and links up directly with the
    other services the router tells it of (`direct_listen`); the robots stay clients of the
    router, under its access rules. Not `direct`, or with `config_file`: `client_config`."""
    if config_file is not None or not direct:
        return client_config(connect, config_file)
    cfg = {
        "mode": "peer",
        # A peer's open returns at once unless a failed connect is fatal; with no timeout
        # it then waits for the router as a client does.
        "connect": {"endpoints": [connect], "timeout_ms": -1, "exit_on_failure": True},
        "listen": {"endpoints": [direct_listen(connect)]},
        "scouting": _GOSSIP,
    }
    return zenoh.Config.from_json5(json.dumps(cfg))


def router_config(listen: str | None = None, config_file: Path | None = None) -> zenoh.Config:
    """A router's configuration: `config_file` (its `mode` should say router), with `listen`
    replacing its endpoints if given."""
    if config_file is not None:
        cfg = zenoh.Config.from_file(str(config_file))
        if listen is not None:
            cfg.insert_json5("listen/endpoints", json.dumps([listen]))
        return cfg
    cfg = {
        "mode": "router",
        "listen": {"endpoints": [listen or DEFAULT_ENDPOINT]},
        "scouting": _ROUTER_GOSSIP,  # tells the services where to reach one another
    }
    return zenoh.Config.from_json5(json.dumps(cfg))


class StoppedBeforeOpen(SystemExit):
    """The process was asked to stop while its session waited for the router: it ends, with
    status 0, as it would have a moment later (SystemExit: every `finally` on the way runs)."""

    def __init__(self) -> None:
        super().__init__(0)


def open_session(cfg: zenoh.Config, stop: threading.Event | None = None) -> zenoh.Session:
    """`zenoh.open(cfg)`, in a thread of its own while this one waits on it: opening may
    wait for a router for as long as it takes to appear, and Python runs a signal's handler
    (Ctrl-C's KeyboardInterrupt, the services' `stop_on_signals`) only in the main thread
    between bytecodes, never inside a call into Zenoh, so a service waiting for its router
    could not be stopped. `stop` set meanwhile: StoppedBeforeOpen."""
    opened: dict[str, object] = {}

    def opening() -> None:
        try:
            opened["session"] = zenoh.open(cfg)
        except BaseException as exc:  # handed to the caller's thread
            opened["error"] = exc

    thread = threading.Thread(target=opening, name="zenoh-open", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(0.05)
        if stop is not None and stop.is_set():
            log.info("stopped before the session opened")
            raise StoppedBeforeOpen
    if "error" in opened:
        raise opened["error"]
    return opened["session"]


def open_client(
    connect: str = DEFAULT_ENDPOINT,
    config_file: Path | None = None,
    stop: threading.Event | None = None,
) -> zenoh.Session:
    """A client session (`client_config`); `stop`: as for `open_session`."""
    log.info("connecting to %s", config_file or connect)
    return open_session(client_config(connect, config_file), stop)


def open_service(
    connect: str = DEFAULT_ENDPOINT,
    config_file: Path | None = None,
    direct: bool = True,
    stop: threading.Event | None = None,
) -> zenoh.Session:
    """A cloud service's session (`service_config`); `stop`: as for `open_session`."""
    cfg = service_config(connect, config_file, direct)
    log.info("connecting to %s as a %s", config_file or connect, json.loads(cfg.get_json("mode")))
    return open_session(cfg, stop)


@dataclass
class Counters:
    """Per-kind counts of rejected messages (and anything else worth counting), thread-safe."""

    counts: dict[str, int] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, kind: str, n: int = 1) -> None:
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + n

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


def reject(logger: logging.Logger, counters: Counters, key: str, reason: str) -> None:
    """Count and log a rejected message; the caller changes no state."""
    counters.add("rejected")
    counters.add(f"rejected:{key.split('/')[-1]}")
    logger.warning("rejected message on %s: %s", key, reason)


class Inbox:
    """One queue fed by any number of Zenoh callbacks, drained by the service's own thread.
    Items are `(tag, sample_or_query)`. A bounded callback drops what arrives while
    `max_queued` items wait (counted in `dropped`): a service that falls behind loses
    frames, which their senders send again, instead of its memory. `waited_s` is how long
    the item `get` returned last had waited in the queue (a service's queueing delay, which
    its own step times do not show)."""

    def __init__(self, max_queued: int = 10_000) -> None:
        # SimpleQueue (C, one lock) rather than Queue (Python, a Condition): measured 25-35 us
        # less per hand-off from Zenoh's callback thread (benchmarks.transport_floor).
        self._queue: queue.SimpleQueue[tuple[str, Any, float]] = queue.SimpleQueue()
        self.max_queued = max_queued
        self.dropped = 0
        self.waited_s = 0.0

    def callback(self, tag: str, bounded: bool = False) -> Callable[[Any], None]:
        put, clock = self._queue.put, time.monotonic
        if not bounded:
            return lambda item: put((tag, item, clock()))

        def put_bounded(item) -> None:
            if self._queue.qsize() >= self.max_queued:
                self.dropped += 1  # one callback thread per subscriber: no race on the count
                return
            put((tag, item, clock()))

        return put_bounded

    def empty(self) -> bool:
        return self._queue.empty()

    def get(self, timeout_s: float) -> tuple[str, Any] | None:
        if timeout_s <= 0 and self._queue.empty():  # polled often: no exception to raise
            return None
        try:
            tag, item, arrived = get_with_timeout(self._queue, timeout_s)
        except queue.Empty:
            return None
        self.waited_s = time.monotonic() - arrived
        return tag, item


def get_with_timeout(q: queue.SimpleQueue, timeout_s: float) -> Any:
    """`q.get(timeout=timeout_s)` (queue.Empty when nothing came), with the stop signals held
    off while it waits. CPython's SimpleQueue.get, interrupted by a signal, works out the time
    left and, when the deadline has passed meanwhile, waits with a negative timeout, which
    means forever (Modules/_queuemodule.c, unlike threading.Lock.acquire, which checks): a
    service idle in 1 ms waits missed its SIGINT about one time in fifty (3-8 in 300) and
    hung until a message came (tests/test_signals.py). Held off, the signal goes to another
    thread, or waits for the mask to come back, and its handler runs as soon as `get`
    returns."""
    try:
        return q.get_nowait()  # what is there already costs no mask
    except queue.Empty:
        if timeout_s <= 0:
            raise
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        return q.get(timeout=timeout_s)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def answer_queries(
    inbox: Inbox,
    stop: threading.Event,
    handlers: dict[str, Callable[[Any, str], bytes]],
    logger: logging.Logger,
    counters: Counters,
    idle: Callable[[], bool] | None = None,
) -> None:
    """Answer the queries in `inbox` until `stop`: `handlers[tag](query, key)` returns the
    reply (None: none, the query is another instance's); a WireError or ValueError is
    counted, logged and answered with a refusal. Any other exception is a bug here: it is
    logged with its traceback, counted (`handler_errors`) and answered with a refusal too,
    and the service goes on. Were it to end this thread, the process would keep its
    liveliness token and never answer again: its clients would wait instead of failing over.
    `idle()`: work to do while no query waits, a piece a call (whether it did one); an
    exception from it is logged and counted (`idle_errors`), and it is not called again
    until the next query."""
    more = idle is not None
    while not stop.is_set():
        if more and inbox.empty():
            try:
                more = idle()
            except Exception:
                logger.exception("idle work")
                counters.add("idle_errors")
                more = False
            continue
        item = inbox.get(0.2)
        if item is None:
            continue
        tag, query = item
        key = str(query.key_expr)
        try:
            answer = handlers[tag](query, key)
        except (wire.WireError, ValueError) as exc:
            reject(logger, counters, key, str(exc))
            answer = wire.ack(False, str(exc))
        except Exception as exc:
            logger.exception("query on %s", key)
            counters.add("handler_errors")
            answer = wire.ack(False, f"{logger.name} error: {exc!r}")
        if answer is None:  # not this instance's robot: another one answers
            query.drop()
            continue
        reply(query, answer)
        more = idle is not None


def payload_bytes(obj: Any) -> bytes:
    """The payload of a sample or query as bytes (empty if none)."""
    payload = getattr(obj, "payload", None)
    return b"" if payload is None else payload.to_bytes()


def reply(query: zenoh.Query, data: bytes) -> None:
    """Reply once and finish the query."""
    try:
        query.reply(query.key_expr, data)
    finally:
        query.drop()


def request(
    session: zenoh.Session,
    key: str,
    data: bytes,
    expected: str | tuple[str, ...],
    timeout_s: float,
    parameters: str = "",
) -> wire.Message | None:
    """One query; its decoded reply, or None (no reply, a timeout, only error or invalid
    replies, each logged). The query goes to every matching queryable (instances that do not
    serve the robot answer nothing, fastslam.net.membership); an answer wins over a refusal
    (`ack` with ok false). A refusal is returned where an `ack` is expected, else raises
    Refused. A reply in another wire version (a peer older or newer than this build) is a
    refusal saying both versions: asking again would get the same."""
    kinds = (expected,) if isinstance(expected, str) else tuple(expected)
    selector = f"{key}?{parameters}" if parameters else key
    refusal = None
    replies = session.get(
        selector,
        payload=data,
        timeout=timeout_s,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    for answer in replies:
        if answer.ok is None:
            log.debug("error reply on %s: %s", key, payload_bytes(answer.err)[:200])
            continue
        data = answer.ok.payload.to_bytes()
        try:
            msg = wire.decode(data, (*kinds, "ack"))
        except wire.WireError as exc:
            log.warning("invalid reply on %s: %s", key, exc)
            refusal = refusal or wire.other_version(data)
            continue
        if msg.kind == "ack" and not msg["ok"]:
            refusal = refusal or msg
            continue
        return msg
    if refusal is not None:
        if "ack" in kinds:
            return refusal
        raise Refused(key, refusal["detail"])
    return None


class Refused(RuntimeError):
    """The other side decoded the request and refused it; `detail` says why."""

    def __init__(self, key: str, detail: str) -> None:
        super().__init__(f"{key}: {detail}")
        self.detail = detail


def request_until(
    session: zenoh.Session,
    key: str,
    data: bytes,
    expected: str | tuple[str, ...],
    stop: threading.Event,
    timeout_s: float = 5.0,
    what: str = "",
    parameters: str = "",
    log_every_s: float = 5.0,
) -> wire.Message | None:
    """`request` again and again until it is answered (None only if `stop` is set), saying
    every few seconds what it waits for."""
    first = time.monotonic()
    said = first
    while not stop.is_set():
        msg = request(session, key, data, expected, timeout_s, parameters)
        if msg is not None:
            if time.monotonic() - first > log_every_s:
                log.info("%s answered after %.1f s", what or key, time.monotonic() - first)
            return msg
        now = time.monotonic()
        if now - said >= log_every_s:
            log.info("waiting for %s (%.0f s)", what or key, now - first)
            said = now
        stop.wait(0.05)
    return None


@contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[threading.Event]:
    """Set `stop` on SIGINT or SIGTERM while inside (main thread only)."""
    handler = lambda signum, frame: stop.set()  # noqa: E731
    old = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_router(
    listen: str | None = None,
    config_file: Path | None = None,
    stop: threading.Event | None = None,
    ready: Callable[[], None] | None = None,
) -> None:
    """A Zenoh router through the Python API (no zenohd binary needed), until `stop`."""
    stop = stop or threading.Event()
    session = zenoh.open(router_config(listen, config_file))
    log.info("router %s listening on %s", session.info.zid(), listen or config_file)
    if ready is not None:
        ready()
    try:
        stop.wait()
    finally:
        session.close()
