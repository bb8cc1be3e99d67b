"""Several trackers and mappers share the robots (rendezvous hashing of the robot id over the
instances' liveliness tokens, fastslam.net.membership): each robot is served by one of each;
when the tracker and the mapper of a robot are killed, its session moves to the others (the
trackers share one journal directory) and every run still equals its onboard run."""

from fastslam.net.membership import owner
from tests.cloud_harness import Cloud, PoseWatch, assert_same_run, onboard, wait_until

MAX_TIME_S = 60.0
PARTICLES = 40
FILTER_SEED = 4
ROBOTS = {"robot1": 11, "robot2": 12, "robot3": 13}  # robot id: simulation seed
TRACKERS, MAPPERS = ("t1", "t2"), ("m1", "m2")


def test_robots_move_to_the_remaining_tracker_and_mapper(tmp_path):
    cloud = Cloud(tmp_path / "logs")
    state = tmp_path / "state"
    try:
        cloud.router()
        for m in MAPPERS:
            cloud.service(m, "cloud_mapper", "--id", m)
        for t in TRACKERS:
            cloud.service(
                t,
                "cloud_tracker",
                "--id",
                t,
                "--particles",
                PARTICLES,
                "--seed",
                FILTER_SEED,
                "--state-dir",
                state,
                # Admission is not what this tests (tests/test_cloud_admission.py does): three
                # robots at 4 x real time are past one tracker's capacity on a slow machine.
                "--max-load",
                10,
                "--max-burst-ms",
                1000,
            )
        cloud.worker("w0")
        for t in TRACKERS:
            cloud.wait_log(t, "tracker ready")
        # Both trackers see each other before the robots come.
        for t in TRACKERS:
            other = next(x for x in TRACKERS if x != t)
            cloud.wait_log(t, rf"tracker {other} joined")
        watch = PoseWatch(cloud)
        try:
            for robot, seed in ROBOTS.items():
                cloud.robot(
                    tmp_path / robot,
                    MAX_TIME_S,
                    seed,
                    "--robot-id",
                    robot,
                    "--realtime-factor",
                    4,
                    name=robot,
                )
            # Every robot admitted (after the first robot has settled) and streaming; then
            # robot1's tracker and mapper go, while every run is under way.
            for robot in ROBOTS:
                cloud.wait_log(robot, "welcomed", 60.0)
            wait_until(lambda: watch.seq >= 300, 90.0, "robot1's run to get going")
            tracker, mapper = owner(TRACKERS, "robot1"), owner(MAPPERS, "robot1")
            cloud.kill(tracker)
            cloud.kill(mapper)
            for robot in ROBOTS:
                assert cloud.wait(robot, 180.0) == 0, cloud.tails()
        finally:
            watch.close()
        survivor = next(x for x in TRACKERS if x != tracker)
        assert "robot robot1: session recovered at frame" in cloud.log(survivor)
        # Each tracker served its own robots while both were up: the survivor never took a
        # frame of robot1 before the kill (it recovered the session from the journal).
        served = {t: [r for r in ROBOTS if owner(TRACKERS, r) == t] for t in TRACKERS}
        for robot in served[survivor]:
            assert f"robot {robot}: session started" in cloud.log(survivor)
        for robot in served[tracker]:
            assert f"robot {robot}: session started" not in cloud.log(survivor)
            assert f"robot {robot}: session recovered at frame" in cloud.log(survivor)
    finally:
        cloud.close()
    for robot, seed in ROBOTS.items():
        assert_same_run(
            tmp_path / robot, onboard(MAX_TIME_S, PARTICLES, seed, "known", FILTER_SEED)
        )
