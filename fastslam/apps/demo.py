"""`fastslam demo`: the whole cloud on this machine, one process per service.

It starts a router on a free loopback port, the mapper, the tracker, N workers and the robot
(lock-step by default), waits for the robot to finish its run, stops every process (on Ctrl-C
or SIGTERM too, see `fastslam.apps.cli.stop_on_sigterm`), and prints a summary. The output
directory holds the same files as `fastslam run` plus latency.csv.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from fastslam.apps.hosts import Hosts
from fastslam.apps.launch import ForkedProcess, Launcher
from fastslam.apps.procstat import cpu_s
from fastslam.apps.progress import DemoProgress
from fastslam.apps.progress import say as progress_say

log = logging.getLogger("fastslam.apps.demo")

STOP_GRACE_S = 20.0


def default_scenario() -> Path:
    return Path(str(resources.files("fastslam") / "data" / "example_webmap.json"))


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_for_port(
    port: int, timeout_s: float, proc: subprocess.Popen, host: str = "127.0.0.1"
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"router exited with {proc.returncode}")
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.02)
    raise TimeoutError(f"router not listening on port {port} after {timeout_s} s")


@dataclass
class Cloud:
    """The processes of one demo, stopped in reverse order of start."""

    procs: list[tuple[str, subprocess.Popen | ForkedProcess]]
    launcher: Launcher = field(default_factory=Launcher)

    def start(
        self, name: str, args: list[str], log_dir: Path | None, wrap=None
    ) -> subprocess.Popen | ForkedProcess:
        """`python -m args...` (or `wrap` of that command line: in another host), through
        the launcher (fastslam.apps.launch: forked from its warm server)."""
        log = log_dir / f"{name}.log" if log_dir else None
        proc = self.launcher.start(args, log, os.environ | {"PYTHONUNBUFFERED": "1"}, wrap)
        self.procs.append((name, proc))
        return proc

    def start_services(
        self,
        port: int,
        log_dir: Path | None,
        particles: int,
        seed: int,
        workers: int,
        association: str = "known",
        staleness: int = 0,
        mapper_delay_s: float = 0.0,
        rerun_args=lambda name: [],
        maps_dir: Path | None = None,
        tracker_args: list[str] | None = None,
        via_router: bool = False,
        hosts: Hosts | None = None,
        state_dir: Path | None = None,
    ) -> None:
        """A router on loopback `port`, then the mapper (with the prior maps in `maps_dir`),
        the tracker and `workers` particle workers connected to it (linked directly, or
        `via_router`). `rerun_args(name)`: extra options for the mapper and the tracker
        (fastslam demo's Rerun recording). `hosts`: worker i runs in host i, and the router
        listens on their bridge's address instead of loopback."""
        address = "127.0.0.1" if hosts is None else hosts.lan_ip
        endpoint = f"tcp/{address}:{port}"
        conn = ["--connect", endpoint, *(["--via-router"] if via_router else [])]
        router = self.start("router", ["fastslam", "router", "--listen", endpoint], log_dir)
        wait_for_port(port, 15.0, router, address)
        self.start(
            "mapper",
            [
                "cloud_mapper",
                *conn,
                "--apply-delay-s",
                str(mapper_delay_s),
                *(["--maps-dir", str(maps_dir)] if maps_dir is not None else []),
                *(["--state-dir", str(state_dir)] if state_dir is not None else []),
                *rerun_args("mapper"),
            ],
            log_dir,
        )
        self.start(
            "tracker",
            [
                "cloud_tracker",
                *rerun_args("tracker"),
                *conn,
                "--particles",
                str(particles),
                "--seed",
                str(seed),
                "--association",
                association,
                "--staleness",
                str(staleness),
                *(tracker_args or []),
            ],
            log_dir,
        )
        for i in range(workers):
            wrap = None if hosts is None else (lambda argv, i=i: hosts.command(i, argv))
            self.start(f"worker{i}", ["particle_workers", *conn, "--id", f"w{i}"], log_dir, wrap)

    def wait_ready(self, log_dir: Path, timeout_s: float = 60.0) -> None:
        """Until the mapper, the tracker and every worker have logged that they serve (their
        kernels compiled or loaded): what they use from then on is the run's."""
        ready = {"mapper": "mapper ready", "tracker": "tracker ready"}
        names = [n for n, _ in self.procs if n in ready or n.startswith("worker")]
        deadline = time.monotonic() + timeout_s
        while names:
            text = (log_dir / f"{names[0]}.log").read_text()
            if ready.get(names[0], " serving ") in text:
                names.pop(0)
            elif time.monotonic() > deadline:
                raise TimeoutError(f"{names[0]} not ready after {timeout_s} s")
            else:
                time.sleep(0.05)

    def cpu_s(self) -> dict[str, float]:
        """CPU seconds each running process has used so far."""
        return {name: cpu_s(proc.pid) for name, proc in self.procs if proc.poll() is None}

    def interrupt(self) -> None:
        """Ask every process to stop (SIGINT), without waiting (`stop` waits)."""
        for _, proc in reversed(self.procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)

    def stop_first(self, name: str, timeout_s: float) -> None:
        """Stop process `name` (SIGINT) and wait for it, before the others: the ROS 2 adapter
        at a site merges its run when it stops, which needs the mapper."""
        for own, proc in self.procs:
            if own == name and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop in %.0f s", name, timeout_s)

    def stop(self) -> None:
        """Stop every process (SIGINT), the router last, so that the services close their
        sessions while it still routes; STOP_GRACE_S for all of them, then each left is
        killed."""
        deadline = time.monotonic() + STOP_GRACE_S
        services = [(n, p) for n, p in self.procs if n != "router"]
        routers = [(n, p) for n, p in self.procs if n == "router"]
        for group in (services, routers):
            for _, proc in reversed(group):
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)
            for name, proc in reversed(group):
                try:
                    proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop; killing it", name)
                    proc.kill()
                    proc.wait()


def run(
    scenario: Path | None = None,
    workers: int = 2,
    particles: int = 100,
    seed: int = 0,
    association: str = "known",
    out: Path = Path("out/demo"),
    staleness: int = 0,
    max_time_s: float | None = None,
    realtime_factor: float = 0.0,
    mrclam: Path | None = None,
    robot: int | None = None,
    victoria: Path | None = None,
    mapper_delay_s: float = 0.0,
    robot_args: list[str] | None = None,
    tracker_args: list[str] | None = None,
    rerun=None,
    prior_map: Path | None = None,
    site: str | None = None,
    sites_dir: Path | None = None,
    ros2: bool = False,
    measure_cpu: bool = False,
    via_router: bool = False,
    worker_hosts: bool = False,
    show: bool = False,
) -> dict:
    """Run the demo; returns the robot's metrics (also in `out/metrics.json`). `rerun`: a
    fastslam.apps.viz.RerunTarget (save: a directory), or None. `prior_map`: the robot's
    session starts from this map (the mapper gets its directory as its maps directory).
    `site`: the session starts from this site's map and merges into it at the end; the
    mapper keeps the sites in `sites_dir` (its --state-dir), so that they outlive the demo.
    `ros2`: the robot is the replaying ROS 2 robot (ros2_adapter.robot), served by the
    adapter (ros2_adapter), which are the cloud's robot side for it. `measure_cpu`: the robot
    starts once the services are ready, and `out/cpu.json` gets the CPU seconds each service
    used from then until the robot's run ended (`{"cpu_s": {name: seconds}}`). `via_router`:
    the services exchange everything through the router instead of linking up directly.
    `worker_hosts`: each worker runs on a host of its own (fastslam.apps.hosts: a network
    namespace on a bridge, needs root), so their traffic is real TCP between hosts.
    `show`: the phases on stderr and a bar of the frames (fastslam.apps.progress)."""
    out = Path(out)
    log_dir = out / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    say = progress_say if show else lambda text: None
    say("loading the compiled kernels (compiling them the first time: about a minute)")
    cloud = Cloud([])
    cloud.launcher.ready()  # the processes below start with the kernels loaded
    net = Hosts(workers) if worker_hosts else None
    address = "127.0.0.1" if net is None else net.lan_ip
    port = free_port(address)
    endpoint = f"tcp/{address}:{port}"
    conn = ["--connect", endpoint]

    def rerun_args(name: str) -> list[str]:
        """The tracker's, mapper's and robot's Rerun options: one recording (this demo's id).
        save:DIR writes a file each; spawn starts a viewer from the tracker (the first of
        them to start) that the others connect to; connect[:URL] sends all to a viewer."""
        if rerun is None:
            return []
        ident = ["--recording-id", f"demo-{port}"]
        if rerun.mode == "save":
            Path(rerun.arg).mkdir(parents=True, exist_ok=True)
            return ["--rerun", f"save:{Path(rerun.arg) / (name + '.rrd')}", *ident]
        if rerun.mode == "spawn":
            return ["--rerun", "spawn" if name == "tracker" else "connect", *ident]
        return ["--rerun", "connect" + (f":{rerun.arg}" if rerun.arg else ""), *ident]

    watch = robot_proc = None
    try:
        say(f"starting the router on {endpoint}, the mapper, the tracker and {workers} workers")
        cloud.start_services(
            port,
            log_dir,
            particles,
            seed,
            workers,
            association,
            staleness,
            mapper_delay_s,
            rerun_args,
            None if prior_map is None else Path(prior_map).resolve().parent,
            tracker_args,
            via_router,
            net,
            None if site is None else Path(sites_dir or "out/sites"),
        )
        if mrclam is not None:
            source = ["--mrclam", str(mrclam), "--robot", str(robot)]
        elif victoria is not None:
            source = ["--victoria", str(victoria)]
        else:
            source = ["--scenario", str(scenario or default_scenario())]
        description = list(source)  # the adapter's: the robot, not how long it drives
        if max_time_s is not None:
            source += ["--max-time-s", str(max_time_s)]
        if measure_cpu:
            cloud.wait_ready(log_dir)
            cpu_before = cloud.cpu_s()
        say(f"starting the robot ({' '.join(source)}); logs in {log_dir}")
        if show:
            services = [n for n, _ in cloud.procs if n != "router"]
            watch = DemoProgress(endpoint, log_dir, services, "robot1")
        robot_module = "robot_agent"
        if ros2:
            robot_module = "ros2_adapter.robot"
            at_site = ["--site", site] if site is not None else []
            cloud.start(
                "adapter",
                ["ros2_adapter", *conn, *description, "--seed", str(seed), *at_site],
                log_dir,
            )
        robot_proc = cloud.start(
            "robot",
            [
                robot_module,
                *rerun_args("robot"),
                *conn,
                *source,
                "--seed",
                str(seed),
                "--out",
                str(out),
                "--realtime-factor",
                str(realtime_factor),
                *(["--prior-map", str(prior_map)] if prior_map is not None else []),
                *(["--site", site] if site is not None and not ros2 else []),
                *(robot_args or []),
            ],
            log_dir,
        )
        cpu_last: dict[str, float] = {}
        while robot_proc.poll() is None:
            for name, proc in cloud.procs:
                if proc is not robot_proc and proc.poll() is not None:
                    raise RuntimeError(
                        f"{name} exited with {proc.returncode}; see {log_dir / (name + '.log')}"
                    )
            if measure_cpu:  # the services' CPU up to the robot's last moments
                cpu_last = cloud.cpu_s()
            if watch is not None:
                watch.update()
            time.sleep(0.1)
        if measure_cpu:
            used = {n: cpu_last[n] - cpu_before[n] for n in cpu_before if n in cpu_last}
            (out / "cpu.json").write_text(json.dumps({"cpu_s": used}, indent=1))
        if robot_proc.returncode != 0:
            raise RuntimeError(
                f"robot exited with {robot_proc.returncode}; see {log_dir / 'robot.log'}"
            )
    finally:
        if watch is not None:
            watch.close(robot_proc is not None and robot_proc.poll() == 0)
        say("stopping the services")
        if ros2 and site is not None:
            cloud.stop_first("adapter", 40.0)  # its merge (robot_agent.maps.MERGE_TIMEOUT_S)
        cloud.stop()
        if net is not None:
            net.close()
    return json.loads((out / "metrics.json").read_text())
