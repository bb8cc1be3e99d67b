"""A tracker past its capacity refuses a hello with the reason: a robot with the cloud policy
exits non-zero naming it, one with the deadline policy runs onboard; the admitted robot's run
is untouched (it equals the onboard run)."""

import json

from tests.cloud_harness import Cloud, PoseWatch, assert_same_run, onboard, wait_until

SEED = 3
PARTICLES = 40


def test_refused_at_capacity_cloud_exits_deadline_runs_onboard(tmp_path):
    cloud = Cloud(tmp_path / "logs")
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper")
        cloud.worker("w0")
        # Any second robot at real time is beyond 1 % of the tracker's time.
        cloud.service(
            "tracker",
            "cloud_tracker",
            "--particles",
            PARTICLES,
            "--seed",
            SEED,
            "--max-load",
            0.01,
        )
        watch = PoseWatch(cloud)
        try:
            cloud.robot(tmp_path / "r1", 12.0, SEED, "--realtime-factor", 1)
            wait_until(lambda: watch.seq >= 120, 60.0, "robot1's frames to be measured")
        finally:
            watch.close()
        common = ("--robot-id", "robot2", "--realtime-factor", 2)
        cloud.robot(tmp_path / "r2", 6.0, SEED, *common, name="refused_cloud")
        assert cloud.wait("refused_cloud", 60.0) == 1, cloud.tails()
        said = cloud.log("refused_cloud")
        assert "the cloud refused the session" in said and "tracker at capacity" in said
        cloud.robot(
            tmp_path / "r3",
            6.0,
            SEED,
            "--robot-id",
            "robot3",
            "--realtime-factor",
            2,
            "--policy",
            "deadline",
            "--deadline-ms",
            50,
            name="refused_deadline",
        )
        assert cloud.wait("refused_deadline", 60.0) == 0, cloud.tails()
        metrics = json.loads((tmp_path / "r3" / "metrics.json").read_text())
        assert metrics["mode"] == "onboard"
        assert metrics["cloud_refused"].endswith("(limit 1 %)")
        assert cloud.wait("robot", 60.0) == 0, cloud.tails()
        assert "session refused: tracker at capacity" in cloud.log("tracker")
    finally:
        cloud.close()
    assert_same_run(tmp_path / "r1", onboard(12.0, PARTICLES, SEED, "known"))
