"""router_config/: every file parses, the router configs route between client sessions, the
secured config admits only sessions with credentials and confines a robot to its own keys,
and `fastslam router` as a real process accepts clients and stops on SIGINT.

Only 127.0.0.1 and free ports: each router config's listen endpoint is replaced."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import pytest
import zenoh

from fastslam.apps.demo import free_port
from fastslam.net.transport import client_config, direct_listen, router_config, service_config

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "router_config"
CREDENTIALS = CONFIGS / "credentials.EXAMPLE.txt"
EXAMPLE_PASSWORD = {u: f"EXAMPLE-{u}-password-not-a-secret" for u in ("cloud", "robot1")}
WAIT_S = 5.0


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def bounded(cfg: zenoh.Config, timeout_ms: int = 5000) -> zenoh.Config:
    """The same config, but failing after `timeout_ms` instead of waiting for ever (so a
    broken router fails the test rather than hanging it)."""
    cfg.insert_json5("connect/timeout_ms", str(timeout_ms))
    return cfg


def with_user(cfg: zenoh.Config, user: str, password: str) -> zenoh.Config:
    cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return cfg


@contextmanager
def opened(cfg: zenoh.Config) -> Iterator[zenoh.Session]:
    session = zenoh.open(cfg)
    try:
        yield session
    finally:
        session.close()


def secured_router(listen: str) -> zenoh.Config:
    """secured.json5 on `listen`, its dictionary file named absolutely (the file's own path
    is relative to the repository root, the router's working directory)."""
    cfg = router_config(listen, CONFIGS / "secured.json5")
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(CREDENTIALS)))
    return cfg


def put_until_received(
    publisher: zenoh.Session, key: str, inbox: queue.Queue, before: tuple[str, ...] = ()
) -> list[str]:
    """Put `before` keys then `key` until `key` arrives in `inbox` (a subscription takes a
    moment to reach the router); every key received up to and including it."""
    got: list[str] = []
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        for k in (*before, key):
            publisher.put(k, k.encode())
        try:
            while True:
                got.append(inbox.get(timeout=0.05))
                if got[-1] == key:
                    return got
        except queue.Empty:
            pass
    raise AssertionError(f"no sample on {key} within {WAIT_S} s (got {got})")


def get_until_answered(session: zenoh.Session, key: str) -> bytes:
    """The first reply to `get(key)`, asking again until the queryable is known."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        for answer in session.get(key, timeout=1.0):
            if answer.ok is not None:
                return answer.ok.payload.to_bytes()
        time.sleep(0.02)  # the queryable's declaration is still on its way
    raise AssertionError(f"no reply on {key} within {WAIT_S} s")


def assert_refused(session: zenoh.Session, key: str, allowed: str) -> None:
    """No reply to `get(key)`, where `get(allowed)` on the same session and router is
    answered before and after: the query waits 20 times the allowed one's round trip (at
    least a second), so a slow router cannot pass for a refusing one."""
    start = time.monotonic()
    get_until_answered(session, allowed)
    round_trip_s = time.monotonic() - start
    replies = [a for a in session.get(key, timeout=max(1.0, 20 * round_trip_s)) if a.ok is not None]
    assert replies == [], f"{key} answered: {replies}"
    get_until_answered(session, allowed)


def echo_queryable(session: zenoh.Session, key: str):
    def answer(query: zenoh.Query) -> None:
        with query:
            query.reply(query.key_expr, b"echo:" + str(query.key_expr).encode())

    return session.declare_queryable(key, answer)


def samples_into(session: zenoh.Session, key: str, inbox: queue.Queue):
    return session.declare_subscriber(key, lambda s: inbox.put(str(s.key_expr)))


def round_trip(a: zenoh.Config, b: zenoh.Config) -> None:
    """Session `a` subscribes and serves a queryable; `b` publishes to it and queries it."""
    with opened(a) as sa, opened(b) as sb:
        inbox: queue.Queue = queue.Queue()
        held = [samples_into(sa, "fastslam/*/frame", inbox), echo_queryable(sa, "fastslam/*/map")]
        assert put_until_received(sb, "fastslam/r1/frame", inbox)[-1] == "fastslam/r1/frame"
        assert get_until_answered(sb, "fastslam/r1/map") == b"echo:fastslam/r1/map"
        held.clear()


@pytest.mark.parametrize("name", sorted(p.name for p in CONFIGS.glob("*.json5")))
def test_every_config_file_parses(name):
    cfg = zenoh.Config.from_file(str(CONFIGS / name))
    mode = json.loads(cfg.get_json("mode"))
    assert mode == ("client" if name.startswith("client") else "router")
    scouting = json.loads(cfg.get_json("scouting"))
    assert scouting["multicast"]["enabled"] is False
    # The open routers tell the services where the others are (they link up directly); the
    # secured ones do not: their clients exchange everything through them, under their rules.
    assert scouting["gossip"]["enabled"] is (name in ("loopback.json5", "multi_machine.json5"))
    if mode == "client":
        assert json.loads(cfg.get_json("connect/timeout_ms")) == -1
        assert len(json.loads(cfg.get_json("connect/endpoints"))) == 1


def test_documented_endpoints():
    def get(name: str, path: str):
        return json.loads(zenoh.Config.from_file(str(CONFIGS / name)).get_json(path))

    assert get("loopback.json5", "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get("multi_machine.json5", "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    assert get("client.json5", "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get("client_remote.json5", "connect/endpoints") == ["tcp/192.168.1.10:7447"]


def test_example_credentials_file_lists_the_example_users():
    lines = CREDENTIALS.read_text().splitlines()
    users = dict(line.split(":", 1) for line in lines)
    assert users == {**EXAMPLE_PASSWORD, "robot2": "EXAMPLE-robot2-password-not-a-secret"}
    cfg = zenoh.Config.from_file(str(CONFIGS / "client_secured.json5"))
    assert json.loads(cfg.get_json("transport/auth/usrpwd/password")) == EXAMPLE_PASSWORD["cloud"]
    # secured.json5 names it relative to the repository root, the router's working directory.
    cfg = zenoh.Config.from_file(str(CONFIGS / "secured.json5"))
    assert ROOT / json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")) == CREDENTIALS


@pytest.mark.parametrize("name", ["loopback.json5", "multi_machine.json5"])
def test_router_config_routes_between_clients(name):
    listen = endpoint()
    cfg = router_config(listen, CONFIGS / name)
    assert json.loads(cfg.get_json("listen/endpoints")) == [listen]
    with opened(cfg):
        round_trip(bounded(client_config(listen)), bounded(client_config(listen)))


def test_client_config_files_connect_once_pointed_at_the_router():
    listen = endpoint()
    with opened(router_config(listen, CONFIGS / "loopback.json5")):
        configs = []
        for name in ("client.json5", "client_remote.json5"):
            cfg = client_config(config_file=CONFIGS / name)
            cfg.insert_json5("connect/endpoints", json.dumps([listen]))
            configs.append(bounded(cfg))
        round_trip(*configs)


def test_secured_router_admits_only_sessions_with_credentials():
    listen = endpoint()
    with opened(secured_router(listen)):
        services = client_config(config_file=CONFIGS / "client_secured.json5")
        services.insert_json5("connect/endpoints", json.dumps([listen]))
        cloud = with_user(client_config(listen), "cloud", EXAMPLE_PASSWORD["cloud"])
        round_trip(bounded(services), bounded(cloud))
        for cfg in (
            client_config(listen),  # no credentials
            with_user(client_config(listen), "cloud", "wrong-password"),
            with_user(client_config(listen), "nobody", EXAMPLE_PASSWORD["cloud"]),
        ):
            with pytest.raises(zenoh.ZError):
                zenoh.open(bounded(cfg, timeout_ms=1000)).close()


def test_secured_router_confines_a_robot_to_its_namespace():
    listen = endpoint()
    with ExitStack() as stack:
        stack.enter_context(opened(secured_router(listen)))
        cloud = stack.enter_context(
            opened(bounded(with_user(client_config(listen), "cloud", EXAMPLE_PASSWORD["cloud"])))
        )
        robot = stack.enter_context(
            opened(bounded(with_user(client_config(listen), "robot1", EXAMPLE_PASSWORD["robot1"])))
        )
        frames: queue.Queue = queue.Queue()
        poses: queue.Queue = queue.Queue()
        held = [
            samples_into(cloud, "fastslam/*/frame", frames),
            echo_queryable(cloud, "fastslam/*/session"),
            echo_queryable(cloud, "fastslam/*/mapper/start"),
            samples_into(robot, "fastslam/robot1/pose", poses),
            echo_queryable(robot, "fastslam/robot1/fake"),
        ]
        # Its own frames reach the cloud; those it sends as robot2, in the same stream just
        # before, do not.
        got = put_until_received(
            robot, "fastslam/robot1/frame", frames, before=("fastslam/robot2/frame",)
        )
        assert set(got) == {"fastslam/robot1/frame"}
        assert put_until_received(cloud, "fastslam/robot1/pose", poses)
        assert get_until_answered(robot, "fastslam/robot1/session").startswith(b"echo:")
        # The cloud reaches the mapper's keys; the robot does not, nor another robot's.
        assert get_until_answered(cloud, "fastslam/robot1/mapper/start").startswith(b"echo:")
        for key in ("fastslam/robot1/mapper/start", "fastslam/robot2/session"):
            assert_refused(robot, key, allowed="fastslam/robot1/session")
        # A robot cannot serve queries (its queryable is never declared to the cloud), where
        # an allowed session's queryable on a key beside it is answered.
        held.append(echo_queryable(cloud, "fastslam/robot1/fake2"))
        assert_refused(cloud, "fastslam/robot1/fake", allowed="fastslam/robot1/fake2")
        held.clear()


@contextmanager
def router_process(*args: str, cwd: Path = ROOT) -> Iterator[tuple[subprocess.Popen, queue.Queue]]:
    """`fastslam router ARGS` run in `cwd`, with its stderr lines in a queue."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "fastslam", "router", *args],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(x) for x in proc.stderr], daemon=True)
    reader.start()
    try:
        yield proc, lines
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=5)
        reader.join(timeout=5)
        proc.stderr.close()


def wait_for_line(lines: queue.Queue, text: str, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 15.0
    seen = []
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            assert proc.poll() is None, f"router exited with {proc.returncode}: {seen}"
            continue
        seen.append(line)
        if text in line:
            return
    raise AssertionError(f"router never said {text!r}: {seen}")


@pytest.mark.parametrize("config", [None, "loopback.json5"])
def test_router_command_serves_clients_and_stops_on_sigint(config):
    listen = endpoint()
    args = ["--listen", listen] + (["--config", str(CONFIGS / config)] if config else [])
    with router_process(*args) as (proc, lines):
        wait_for_line(lines, "listening on", proc)
        round_trip(bounded(client_config(listen)), bounded(client_config(listen)))
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5) == 0  # within 5 s, or wait raises
        # ... and it has stopped serving: its port refuses connections.
        host, port = listen.removeprefix("tcp/").rsplit(":", 1)
        with socket.socket() as s:
            assert s.connect_ex((host, int(port))) != 0


def wait_for_peer(session: zenoh.Session, other: zenoh.Session) -> None:
    deadline = time.monotonic() + WAIT_S
    while str(other.info.zid()) not in {str(z) for z in session.info.peers_zid()}:
        assert time.monotonic() < deadline, "the services did not link up directly"
        time.sleep(0.02)


def test_services_link_up_directly_and_robots_stay_clients():
    """Two service sessions learn of each other from the router and link up: they still
    exchange samples and queries after the router is gone, which only a direct link can do;
    a robot's session is the router's client and reaches them through it."""
    ep = endpoint()
    router = zenoh.open(router_config(ep))
    with opened(service_config(ep)) as tracker, opened(service_config(ep)) as mapper:
        wait_for_peer(tracker, mapper)
        wait_for_peer(mapper, tracker)
        with opened(bounded(client_config(ep))) as robot:
            assert json.loads(client_config(ep).get_json("mode")) == "client"
            inbox: queue.Queue = queue.Queue()
            held = [samples_into(tracker, "fastslam/*/frame", inbox)]
            assert put_until_received(robot, "fastslam/r1/frame", inbox)[-1] == "fastslam/r1/frame"
            held.clear()
        router.close()
        inbox = queue.Queue()
        held = [
            samples_into(mapper, "fastslam/*/frame", inbox),
            echo_queryable(mapper, "fastslam/*/map"),
        ]
        assert put_until_received(tracker, "fastslam/r1/frame", inbox)[-1] == "fastslam/r1/frame"
        assert get_until_answered(tracker, "fastslam/r1/map") == b"echo:fastslam/r1/map"
        held.clear()


def test_service_sessions_via_the_router_or_a_file_are_what_they_say():
    ep = endpoint()
    assert json.loads(service_config(ep).get_json("mode")) == "peer"
    assert json.loads(service_config(ep).get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(service_config(ep, direct=False).get_json("mode")) == "client"
    secured = service_config(ep, CONFIGS / "client_secured.json5")
    assert json.loads(secured.get_json("mode")) == "client"
    assert direct_listen("tcp/localhost:7447") == "tcp/127.0.0.1:0"
    assert direct_listen("tcp/[::1]:7447") == "tcp/127.0.0.1:0"
    # Elsewhere: the address this host reaches the router from (one of its own: it binds),
    # or every interface where there is no route to it.
    listen = direct_listen("tcp/192.0.2.77:7447")
    if listen != "tcp/0.0.0.0:0":
        local = listen.removeprefix("tcp/").rsplit(":", 1)[0]
        with socket.socket() as s:
            s.bind((local, 0))
        assert not local.startswith("127.") and local != "0.0.0.0"
