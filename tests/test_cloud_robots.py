"""Several robots share one cloud without mixing: each gets exactly its own onboard run."""

from fastslam.apps.service_args import gate_argv
from tests.cloud_harness import Cloud, assert_same_run, cli_gates, onboard

MAX_TIME_S = 30.0
PARTICLES = 30
FILTER_SEED = 7


def test_two_robots_share_one_cloud(tmp_path):
    cloud = Cloud(tmp_path / "logs")
    try:
        cloud.router()
        cloud.service("mapper", "cloud_mapper")
        cloud.service(
            "tracker",
            "cloud_tracker",
            "--particles",
            PARTICLES,
            "--seed",
            FILTER_SEED,
            "--association",
            "unknown",
            *gate_argv(cli_gates("unknown")),  # the world's gates, as onboard takes them
        )
        cloud.worker("w0")
        cloud.worker("w1")
        for robot, seed in (("alpha", 1), ("bravo", 2)):
            cloud.robot(
                tmp_path / robot,
                MAX_TIME_S,
                seed,
                "--robot-id",
                robot,
                "--realtime-factor",
                0,
                name=robot,
            )
        for robot in ("alpha", "bravo"):
            assert cloud.wait(robot, 120.0) == 0, cloud.tails()
    finally:
        cloud.close()
    for robot, seed in (("alpha", 1), ("bravo", 2)):
        want = onboard(MAX_TIME_S, PARTICLES, seed, "unknown", filter_seed=FILTER_SEED)
        assert_same_run(tmp_path / robot, want)
