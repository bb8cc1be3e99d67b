"""The tracker or the mapper killed (SIGKILL) mid-run and started again with the same command
line: the run ends with every pose and equals the fault-free (onboard) run to 1e-9. The
tracker's journal (`--state-dir`) carries the sessions over; the robot finds the new tracker by
itself."""

import csv
import json
import re

import pytest

from tests.cloud_harness import Cloud, PoseWatch, assert_same_run, onboard, wait_until

MAX_TIME_S = 30.0
PARTICLES = 60
SEED = 7
FRAMES = int(MAX_TIME_S / 0.025)


@pytest.fixture
def cloud(tmp_path):
    c = Cloud(tmp_path / "logs")
    c.router()
    c.service("mapper", "cloud_mapper")
    c.worker("w0")
    yield c
    c.close()


def tracker_args(state_dir):
    return ("cloud_tracker", "--particles", PARTICLES, "--seed", SEED, "--state-dir", state_dir)


def kill_and_restart(cloud: Cloud, name: str, args, at_pose: int, watch: PoseWatch) -> int:
    """SIGKILL `name` once the run has passed pose `at_pose`, start it again (same command,
    log `<name>2`); the newest pose at the kill."""
    wait_until(lambda: watch.seq >= at_pose, 90.0, "the run to get going")
    cloud.kill(name)
    at_kill = watch.seq
    cloud.service(f"{name}2", *args)
    return at_kill


def test_tracker_killed_and_started_again(cloud, tmp_path):
    state = tmp_path / "state"
    cloud.service("tracker", *tracker_args(state))
    watch = PoseWatch(cloud)
    try:
        cloud.robot(tmp_path / "out", MAX_TIME_S, SEED)
        at_kill = kill_and_restart(cloud, "tracker", tracker_args(state), 400, watch)
        assert cloud.wait("robot", 180.0) == 0, cloud.tails()
    finally:
        watch.close()
    assert at_kill < FRAMES - 200, "the kill came too late to test anything"
    assert "session recovered at frame" in cloud.log("tracker2")
    # The frame in flight at the kill went again, by itself: on the resend timer, which a
    # tracker back within its first rounds answers (CI, 2026-12-20: back in 0.6 s, one
    # frame resent), or after the robot asked where the session stands ("the tracker takes
    # frame N next"; test_tracker_without_journal_starts_the_session_again needs that path).
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["count_resent_frames"] >= 1
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))


def test_mapper_killed_and_started_again(cloud, tmp_path):
    cloud.service("tracker", *tracker_args(tmp_path / "state"))
    watch = PoseWatch(cloud)
    try:
        cloud.robot(tmp_path / "out", MAX_TIME_S, SEED)
        at_kill = kill_and_restart(cloud, "mapper", ("cloud_mapper",), 400, watch)
        assert cloud.wait("robot", 180.0) == 0, cloud.tails()
    finally:
        watch.close()
    assert at_kill < FRAMES - 200, "the kill came too late to test anything"
    assert "mapper had records up to -1; sent it" in cloud.log("tracker")
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))


def test_tracker_without_journal_starts_the_session_again(cloud, tmp_path):
    """No --state-dir: the new tracker has no session, the robot (streaming at 4 x real time,
    not lock-step) hears nothing, asks, and sends every frame again from frame 0."""
    args = ("cloud_tracker", "--particles", PARTICLES, "--seed", SEED)
    cloud.service("tracker", *args)
    watch = PoseWatch(cloud)
    try:
        cloud.robot(tmp_path / "out", MAX_TIME_S, SEED, "--realtime-factor", 4)
        at_kill = kill_and_restart(cloud, "tracker", args, 300, watch)
        assert cloud.wait("robot", 180.0) == 0, cloud.tails()
    finally:
        watch.close()
    assert at_kill < FRAMES - 200, "the kill came too late to test anything"
    assert "the tracker takes frame 0 next" in cloud.log("robot")
    assert "this tracker did not have the session" in cloud.log("tracker2")
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))


def test_router_killed_and_started_again(cloud, tmp_path):
    """Every session reconnects by itself (clients wait for their router); the robot's resends
    and the tracker's retries carry the run over the gap."""
    cloud.service("tracker", *tracker_args(tmp_path / "state"))
    watch = PoseWatch(cloud)
    try:
        cloud.robot(tmp_path / "out", MAX_TIME_S, SEED)
        wait_until(lambda: watch.seq >= 400, 90.0, "the run to get going")
        cloud.kill("router")
        at_kill = watch.seq
        cloud.router()
        assert cloud.wait("robot", 180.0) == 0, cloud.tails()
    finally:
        watch.close()
    assert at_kill < FRAMES - 200, "the kill came too late to test anything"
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))


def test_robot_killed_and_started_again_with_resume(cloud, tmp_path):
    """The robot killed mid-run; started again with --resume it takes its earlier poses from
    the tracker's journal and sends from the frame the tracker takes next."""
    cloud.service("tracker", *tracker_args(tmp_path / "state"))
    watch = PoseWatch(cloud)
    try:
        cloud.robot(tmp_path / "out", MAX_TIME_S, SEED, "--realtime-factor", 4)
        wait_until(lambda: watch.seq >= 300, 90.0, "the run to get going")
        cloud.kill("robot")
        at_kill = watch.seq
        cloud.robot(
            tmp_path / "out", MAX_TIME_S, SEED, "--realtime-factor", 4, "--resume", name="robot2"
        )
        assert cloud.wait("robot2", 180.0) == 0, cloud.tails()
    finally:
        watch.close()
    assert at_kill < FRAMES - 200, "the kill came too late to test anything"
    resumed = re.search(r"resumed, the cloud had frames 0-(\d+)", cloud.log("robot2"))
    assert resumed and int(resumed.group(1)) >= at_kill
    with open(tmp_path / "out" / "latency.csv") as fh:
        rows = list(csv.DictReader(fh))
    decisions = [r["decision"] for r in rows]
    n = int(resumed.group(1)) + 1
    assert decisions[:n] == ["resumed"] * n and set(decisions[n:]) == {"cloud"}
    assert_same_run(tmp_path / "out", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))
