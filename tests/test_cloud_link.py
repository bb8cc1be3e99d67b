"""The robot's emulated link: delays add to every pose's latency, lost frames and poses are
sent again, and the run stays exactly the onboard run."""

import csv
import json

import numpy as np

from tests.cloud_harness import assert_same_run, onboard, run_demo

MAX_TIME_S = 12.0
PARTICLES = 30
SEED = 4
DELAY_MS = 8.0


def test_delay_and_loss_on_the_robot_link(tmp_path):
    out = tmp_path / "demo"
    run_demo(
        out,
        MAX_TIME_S,
        PARTICLES,
        SEED,
        "--workers",
        1,
        "--delay-ms",
        DELAY_MS,
        "--jitter-ms",
        1,
        "--loss",
        0.02,
        "--link-seed",
        3,
        "--resend-s",
        0.1,
    )
    assert_same_run(out, onboard(MAX_TIME_S, PARTICLES, SEED, "known"))
    with open(out / "latency.csv") as fh:
        rows = list(csv.DictReader(fh))
    latency_ms = np.array([float(r["latency_s"]) for r in rows]) * 1e3
    resends = np.array([int(r["resends"]) for r in rows])
    # Up and down, each at least the delay minus the jitter's reach (4 sigma).
    assert latency_ms.min() >= 2 * (DELAY_MS - 4.0)
    assert np.median(latency_ms[resends == 0]) >= 2 * DELAY_MS - 1.0
    # About 2 % of frames and 2 % of poses are lost (the seeded link's draws, not the
    # machine's timing): each costs a resend, none a step (the run above is the exact one).
    metrics = json.loads((out / "metrics.json").read_text())
    lost_up = metrics.get("count_lost_uplink", 0)
    lost_down = metrics.get("count_lost_downlink", 0)
    resent = metrics["count_resent_frames"]
    assert lost_up > 0 and lost_down > 0
    assert resent >= lost_up + lost_down
    assert 0.005 < lost_up / (len(rows) + resent) < 0.05
    assert resends.sum() == resent


def test_a_real_time_robot_recovers_from_loss_behind_a_long_delay(tmp_path):
    """At 100 ms each way and 5 % loss, frames after a lost one wait at the tracker for it;
    their round trips must not feed the resend timeout (it grew to minutes, and the run
    with it: the study's trade-off run at this delay never finished)."""
    out = tmp_path / "demo"
    # fmt: off
    run_demo(
        out, 8.0, PARTICLES, SEED, "--workers", 1, "--realtime-factor", 1,
        "--delay-ms", 100, "--jitter-ms", 20, "--loss", 0.05, "--link-seed", 1,
        timeout_s=90.0,
    )
    # fmt: on
    with open(out / "latency.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 320
    assert sum(int(r["resends"]) for r in rows) > 0
    # Every frame resent was answered within a few resend rounds, not after minutes.
    latency_s = np.array([float(r["latency_s"]) for r in rows])
    assert np.percentile(latency_s, 99) < 5.0, np.sort(latency_s)[-10:]
