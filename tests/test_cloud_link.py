"""The robot's emulated link: delays add to every pose's latency, lost frames and poses are
sent again, and the run stays exactly the onboard run."""

import csv
import subprocess
import sys

import numpy as np

from tests.cloud_harness import SCENARIO, assert_same_run, onboard

MAX_TIME_S = 12.0
PARTICLES = 30
SEED = 4
DELAY_MS = 8.0


def test_delay_and_loss_on_the_robot_link(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "fastslam",
            "demo",
            "--workers",
            "1",
            "--scenario",
            str(SCENARIO),
            "--max-time-s",
            str(MAX_TIME_S),
            "--particles",
            str(PARTICLES),
            "--seed",
            str(SEED),
            "--out",
            str(out),
            "--delay-ms",
            str(DELAY_MS),
            "--jitter-ms",
            "1",
            "--loss",
            "0.02",
            "--link-seed",
            "3",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert_same_run(out, onboard(MAX_TIME_S, PARTICLES, SEED, "known"))
    with open(out / "latency.csv") as fh:
        rows = list(csv.DictReader(fh))
    latency_ms = np.array([float(r["latency_s"]) for r in rows]) * 1e3
    resends = np.array([int(r["resends"]) for r in rows])
    # Up and down, each at least the delay minus the jitter's reach (4 sigma).
    assert latency_ms.min() >= 2 * (DELAY_MS - 4.0)
    assert np.median(latency_ms[resends == 0]) >= 2 * DELAY_MS - 1.0
    # About 2 % of frames and 2 % of poses are lost: each costs a resend, none a step.
    assert 0.01 < (resends > 0).mean() < 0.08
