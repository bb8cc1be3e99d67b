"""Services start in any order and wait for each other; `fastslam demo` stops every process
it started when interrupted (Ctrl-C) or terminated (SIGTERM)."""

import os
import re
import signal
import subprocess
import sys

import pytest

from tests.cloud_harness import Cloud, assert_same_run, onboard, wait_until

MAX_TIME_S = 15.0
PARTICLES = 30
SEED = 6


def test_services_start_in_any_order(tmp_path):
    cloud = Cloud(tmp_path / "logs")
    try:
        # The robot first, the router last: each waits for what it needs.
        cloud.robot(tmp_path / "out", MAX_TIME_S, SEED)
        cloud.worker("w0")
        cloud.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", SEED)
        cloud.service("mapper", "cloud_mapper")
        cloud.router()
        assert cloud.wait("robot", 120.0) == 0, cloud.tails()
    finally:
        cloud.close()
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is gone for our purpose (its parent has not reaped it yet).
    with open(f"/proc/{pid}/stat") as fh:
        return fh.read().split(")")[-1].split()[0] != "Z"


def descendants_of(pid: int) -> list[int]:
    """Every process below `pid`: the services the launcher forks are the children of its
    fork server, itself a child of the demo."""
    out = subprocess.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True, text=True)
    children: dict[int, list[int]] = {}
    for line in out.stdout.splitlines():
        child, parent = map(int, line.split())
        children.setdefault(parent, []).append(child)
    found, todo = [], [pid]
    while todo:
        below = children.get(todo.pop(), [])
        found += below
        todo += below
    return found


def _default_sigint() -> None:
    # A shell without job control starts background jobs with SIGINT ignored, and the demo
    # would inherit that (Python keeps an ignored SIGINT ignored): undo it in the child.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize(
    ("signum", "status", "message"),
    [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
)
def test_demo_stops_every_process_on_interrupt(tmp_path, signum, status, message):
    out = tmp_path / "demo"
    demo = subprocess.Popen(
        [sys.executable, "-m", "fastslam", "demo", "--particles", "30", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    try:
        robot_log = out / "logs" / "robot.log"
        wait_until(
            lambda: robot_log.exists() and "welcomed" in robot_log.read_text(),
            60.0,
            "the demo's robot to start",
        )
        children = descendants_of(demo.pid)
        # router, mapper, tracker, 2 workers, robot (and the fork server they came from)
        assert len(children) >= 6, children
        demo.send_signal(signum)
        _, err = demo.communicate(timeout=30)
        assert demo.returncode == status, err
        assert re.search(rf"demo {message}; every process stopped", err)
        wait_until(lambda: not any(alive(p) for p in children), 10.0, "every child to exit")
    finally:
        if demo.poll() is None:
            demo.kill()
