"""Real processes on loopback for the integration tests: a router on a free port, services,
and a plain Zenoh client session for the test itself. No mocks."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from fastslam.apps.launch import ForkedProcess, Launcher
from fastslam.core.angles import wrap_angle
from fastslam.core.config import FilterConfig
from fastslam.evaluation.outputs import read_map_json, read_pose_cov_csv, read_tum
from fastslam.evaluation.runner import run_filter
from fastslam.net.transport import run_router
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from fastslam.sources.spacing import spacing_gates

DATA = Path(__file__).parent / "data"
SCENARIO = DATA / "example_webmap.json"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@contextmanager
def router_in_process() -> Iterator[str]:
    """A Zenoh router in this process (`fastslam.net.transport.run_router`) on a free
    loopback port, for tests that run a service's loop in-process: its endpoint."""
    listen = f"tcp/127.0.0.1:{free_port()}"
    stop, ready = threading.Event(), threading.Event()
    router = threading.Thread(target=run_router, args=(listen, None, stop, ready.set))
    router.start()
    try:
        assert ready.wait(20.0), "the router did not start"
        yield listen
    finally:
        stop.set()
        router.join(10.0)


def wait_until(predicate, timeout_s: float, what: str, interval_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    event = threading.Event()
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        event.wait(interval_s)


@dataclass
class Cloud:
    """Processes started by one test, all stopped at the end (SIGINT, then SIGKILL). The
    router listens on `host` (loopback unless the test made other hosts: fastslam.apps.hosts)."""

    log_dir: Path
    host: str = "127.0.0.1"
    port: int = 0  # 0: a free one
    procs: dict[str, subprocess.Popen | ForkedProcess] = field(default_factory=dict)
    launcher: Launcher = field(default_factory=Launcher)

    def __post_init__(self) -> None:
        self.port = self.port or free_port(self.host)

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.host}:{self.port}"

    def start(self, name: str, *args, wrap=None) -> subprocess.Popen | ForkedProcess:
        """`python -m args...`, or `wrap` of that command line (e.g. in another host), as
        the demo starts its services (fastslam.apps.launch: forked from a warm server)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        proc = self.launcher.start(
            list(args),
            self.log_dir / f"{name}.log",
            # Tracebacks of every thread on SIGABRT: `stop` sends it to a process that does not
            # end, so the log says where it hung.
            os.environ | {"PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"},
            wrap,
        )
        self.procs[name] = proc
        return proc

    def router(self) -> subprocess.Popen:
        proc = self.start("router", "fastslam", "router", "--listen", self.endpoint)

        def listening() -> bool:
            assert proc.poll() is None, self.log("router")
            with socket.socket() as s:
                return s.connect_ex((self.host, self.port)) == 0

        wait_until(listening, 20.0, "the router to listen")
        return proc

    def service(self, name: str, module: str, *args, wrap=None) -> subprocess.Popen:
        return self.start(name, module, "--connect", self.endpoint, *args, wrap=wrap)

    def robot(self, out: Path, max_time_s: float, seed: int, *args, name: str = "robot"):
        """A robot driving the first `max_time_s` of the example world (lock-step unless
        `args` say otherwise)."""
        return self.service(
            name,
            "robot_agent",
            "--scenario",
            SCENARIO,
            "--max-time-s",
            max_time_s,
            "--seed",
            seed,
            "--out",
            out,
            *(args or ("--realtime-factor", 0)),
        )

    def worker(self, name: str, wrap=None) -> subprocess.Popen:
        return self.service(name, "particle_workers", "--id", name, wrap=wrap)

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text() if path.exists() else ""

    def log_mark(self, name: str) -> int:
        """Where `name`'s log ends now: `wait_log(..., since=mark)` looks only at what follows."""
        return len(self.log(name))

    def wait_log(
        self, name: str, pattern: str, timeout_s: float = 30.0, since: int = 0
    ) -> re.Match:
        found: list[re.Match] = []

        def seen() -> bool:
            m = re.search(pattern, self.log(name)[since:])
            if m:
                found.append(m)
            return bool(m)

        wait_until(seen, timeout_s, f"{pattern!r} in {name}.log")
        return found[0]

    def kill(self, name: str) -> None:
        proc = self.procs[name]
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)

    def stop(self, name: str, timeout_s: float = 10.0) -> int:
        """Interrupt `name` and wait for it to end; one still running after `timeout_s` is
        aborted, which dumps its threads' tracebacks into its log, and the test fails."""
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)
            proc.wait(timeout=10)
            raise AssertionError(
                f"{name} still running {timeout_s} s after SIGINT:\n" + self.tails(60)
            ) from None

    def wait(self, name: str, timeout_s: float) -> int:
        try:
            return self.procs[name].wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{name} still running after {timeout_s} s:\n" + self.tails()
            ) from None

    def tails(self, lines: int = 15) -> str:
        return "\n".join(
            f"== {name}\n" + "\n".join(self.log(name).splitlines()[-lines:]) for name in self.procs
        )

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def client(self) -> zenoh.Session:
        """A plain Zenoh client session for the test itself."""
        cfg = {
            "mode": "client",
            "connect": {"endpoints": [self.endpoint]},
            "scouting": {"delay": 0, "multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


class PoseWatch:
    """The newest pose sequence number a robot's tracker published, seen by a plain client."""

    def __init__(self, cloud: Cloud, robot: str = "robot1") -> None:
        self.seq = -1
        self.session = cloud.client()
        self._sub = self.session.declare_subscriber(f"fastslam/{robot}/pose", self._on)

    def _on(self, sample) -> None:
        msg = msgpack.unpackb(sample.payload.to_bytes())
        self.seq = max(self.seq, msg["seq"])

    def close(self) -> None:
        self.session.close()


def run_demo(
    out: Path, max_time_s: float, particles: int, seed: int, *args, timeout_s: float = 300.0
) -> str:
    """`fastslam demo` on the first `max_time_s` of the example world, as a real process; its
    output. One still running after `timeout_s` is interrupted (it then stops its services)
    and fails."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fastslam",
            "demo",
            "--scenario",
            str(SCENARIO),
            "--max-time-s",
            str(max_time_s),
            "--particles",
            str(particles),
            "--seed",
            str(seed),
            "--out",
            str(out),
            *map(str, args),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        output, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            output, _ = proc.communicate(timeout=15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            output, _ = proc.communicate()
        raise AssertionError(
            f"fastslam demo still running after {timeout_s} s:\n{output}"
        ) from None
    assert proc.returncode == 0, output
    return output


def cli_gates(association: str) -> dict[str, float]:
    """The gates `fastslam run --scenario SCENARIO` and the demo take: the world's spacing
    gates with unknown association (fastslam.sources.spacing), else the defaults."""
    return spacing_gates(load_scenario(SCENARIO)) if association == "unknown" else {}


def onboard(
    max_time_s: float,
    particles: int,
    seed: int,
    association: str,
    filter_seed: int | None = None,
    order: str = "resample_first",
):
    """The onboard run the cloud must reproduce (same scenario, seed and particles); the
    simulation uses `seed`, the filter `filter_seed` (default the same). With unknown
    association the gates are the world's, as `fastslam run --scenario` and the demo take."""
    recording = simulate(load_scenario(SCENARIO), seed, max_time_s=max_time_s)
    filter_seed = seed if filter_seed is None else filter_seed
    cfg = FilterConfig(
        particles=particles,
        seed=filter_seed,
        association=association,
        order=order,
        **cli_gates(association),
    )
    return run_filter(recording, cfg, progress=False)


def assert_same_run(out_dir: Path, result, tol: float = 1e-9) -> None:
    """The robot's files hold the onboard run's trajectory, pose covariances and map, to
    `tol` (the covariances to `tol` relative to their largest entry)."""
    t_s, poses = read_tum(out_dir / "estimate.tum")
    np.testing.assert_array_equal(t_s, result.t_s)
    cov_t_s, covs = read_pose_cov_csv(out_dir / "pose_cov.csv")
    np.testing.assert_array_equal(cov_t_s, result.t_s)
    scale = max(float(np.abs(result.pose_covs).max(initial=0.0)), 1e-300)
    np.testing.assert_allclose(covs / scale, result.pose_covs / scale, rtol=0, atol=tol)
    np.testing.assert_allclose(poses[:, :2], result.poses[:, :2], rtol=0, atol=tol)
    heading_diff = wrap_angle(poses[:, 2] - result.poses[:, 2])
    np.testing.assert_allclose(heading_diff, 0.0, rtol=0, atol=tol)
    ids, means, covs = read_map_json(out_dir / "map.json")
    np.testing.assert_array_equal(ids, result.landmarks.ids)
    np.testing.assert_allclose(means, result.landmarks.means, rtol=0, atol=tol)
    np.testing.assert_allclose(covs, result.landmarks.covs, rtol=0, atol=tol)
