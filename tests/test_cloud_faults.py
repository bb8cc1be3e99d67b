"""Workers come and go mid-run (SIGKILL, late start, none at all for a while): the run
finishes with no step lost and equals the fault-free (onboard) run."""

import re

import pytest

from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO, Cloud, PoseWatch, assert_same_run, onboard, wait_until

MAX_TIME_S = 60.0
PARTICLES = 60
SEED = 5


@pytest.fixture
def cloud(tmp_path):
    c = Cloud(tmp_path / "logs")
    c.router()
    c.service("mapper", "cloud_mapper")
    c.service("tracker", "cloud_tracker", "--particles", PARTICLES, "--seed", SEED)
    yield c
    c.close()


def start_robot(cloud: Cloud, out):
    return cloud.robot(out, MAX_TIME_S, SEED)


def jobs_served(cloud: Cloud, name: str) -> int:
    cloud.stop(name)
    m = re.search(r"stopped after (\d+) jobs", cloud.log(name))
    assert m, cloud.log(name)
    return int(m.group(1))


def test_worker_killed_mid_run_and_worker_joining(cloud, tmp_path):
    cloud.worker("w0")
    cloud.worker("w1")
    watch = PoseWatch(cloud)
    try:
        start_robot(cloud, tmp_path / "out")
        wait_until(lambda: watch.seq >= 600, 60.0, "the run to get going")
        cloud.kill("w0")
        at_kill = watch.seq
        cloud.worker("w2")
        cloud.wait_log("tracker", r"worker w2 joined")
        assert cloud.wait("robot", 120.0) == 0, cloud.tails()
    finally:
        watch.close()
    frames = int(MAX_TIME_S / 0.025)
    assert at_kill < frames - 200, "the kill came too late to test anything"
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))
    assert jobs_served(cloud, "w2") > 0
    assert "worker w0 left" in cloud.log("tracker")


def test_all_workers_gone_then_one_returns(cloud, tmp_path):
    cloud.worker("w0")
    # A robot started before the tracker hears of w0 makes its first frames wait for a
    # worker too; the frame this test is about is the one waiting after the kill.
    cloud.wait_log("tracker", r"worker w0 joined")
    watch = PoseWatch(cloud)
    try:
        start_robot(cloud, tmp_path / "out")
        wait_until(lambda: watch.seq >= 400, 60.0, "the run to get going")
        mark = cloud.log_mark("tracker")
        cloud.kill("w0")
        m = cloud.wait_log(
            "tracker", r"no particle workers alive: frame (\d+) of robot robot1 waits", since=mark
        )
        waiting = int(m.group(1))
        # The frame that waits is one with observations (the work of workers); every frame
        # before it has its pose, and none after it passes while no worker is alive (frames
        # without observations need no worker: at most the 7 between two observation frames
        # passed since the kill).
        recording = simulate(load_scenario(SCENARIO), SEED, max_time_s=MAX_TIME_S)
        assert len(recording.frames[waiting].z) > 0
        wait_until(lambda: watch.seq == waiting - 1, 30.0, "the poses before the waiting frame")
        stalled = watch.seq
        # The tracker says it again after 5 s of no worker: still nothing has passed.
        again = rf"frame {waiting} of robot robot1 waits for one(?s:.*)frame {waiting} of robot"
        cloud.wait_log("tracker", again, timeout_s=30.0, since=mark)
        assert watch.seq == stalled
        assert cloud.procs["robot"].poll() is None
        cloud.worker("w1")
        cloud.wait_log("tracker", r"workers back after [\d.]+ s", since=mark)
        assert cloud.wait("robot", 120.0) == 0, cloud.tails()
    finally:
        watch.close()
    assert stalled < int(MAX_TIME_S / 0.025) - 1
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))
    assert jobs_served(cloud, "w1") > 0
