"""Services start in any order and wait for each other; `fastslam demo` stops every process
it started when interrupted."""

import os
import re
import signal
import subprocess
import sys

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


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def test_demo_stops_every_process_on_interrupt(tmp_path):
    out = tmp_path / "demo"
    demo = subprocess.Popen(
        [sys.executable, "-m", "fastslam", "demo", "--particles", "30", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        robot_log = out / "logs" / "robot.log"
        wait_until(
            lambda: robot_log.exists() and "welcomed" in robot_log.read_text(),
            60.0,
            "the demo's robot to start",
        )
        children = children_of(demo.pid)
        assert len(children) == 6, children  # router, mapper, tracker, 2 workers, robot
        demo.send_signal(signal.SIGINT)
        _, err = demo.communicate(timeout=30)
        assert demo.returncode == 130, err
        assert re.search(r"interrupted", err)
        wait_until(lambda: not any(alive(p) for p in children), 10.0, "every child to exit")
    finally:
        if demo.poll() is None:
            demo.kill()
