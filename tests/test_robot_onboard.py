"""The `onboard` policy: the robot tracks itself, never touches the network, equals
`fastslam run`, and a CPU factor F makes every step F times as long."""

import csv
import json
import subprocess
import sys

import numpy as np

from tests.cloud_harness import SCENARIO, assert_same_run, free_port, onboard

MAX_TIME_S = 10.0
PARTICLES = 40
SEED = 8


def robot(out, *args):
    # A router address nobody listens on: a robot that tried to connect would wait forever.
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "robot_agent",
            "--policy",
            "onboard",
            "--connect",
            f"tcp/127.0.0.1:{free_port()}",
            "--scenario",
            str(SCENARIO),
            "--max-time-s",
            str(MAX_TIME_S),
            "--seed",
            str(SEED),
            "--onboard-particles",
            str(PARTICLES),
            "--realtime-factor",
            "0",
            "--out",
            str(out),
            *map(str, args),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


def compute_ms(out) -> np.ndarray:
    with open(out / "latency.csv") as fh:
        return np.array([float(r["compute_s"]) for r in csv.DictReader(fh)]) * 1e3


def test_onboard_policy_needs_no_network_and_equals_fastslam_run(tmp_path):
    proc = robot(tmp_path / "f1")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "connecting" not in proc.stderr
    assert_same_run(tmp_path / "f1", onboard(MAX_TIME_S, PARTICLES, SEED, "known"))


def test_cpu_factor_stretches_each_step(tmp_path):
    """A robot F times slower: the same numbers, each step reported as F times what this
    machine took, and really waited for. Checked within each run (reported against elapsed
    time of the same step), not by comparing two processes' wall clocks."""
    slow = robot(tmp_path / "f4", "--robot-cpu-factor", 4)
    assert slow.returncode == 0, slow.stderr
    fast = robot(tmp_path / "f1")
    assert fast.returncode == 0, fast.stderr
    # The same run (the factor changes time, not numbers) ...
    assert (tmp_path / "f4" / "estimate.tum").read_text() == (
        tmp_path / "f1" / "estimate.tum"
    ).read_text()
    # ... and in each run a step's pose is ready when its reported time says: the wait of
    # (F - 1) x the step is taken (elapsed >= reported), and the reported time is the
    # factored one (elapsed is not F times the reported). A scheduler stall only adds. The
    # second is judged on the observation steps (0.9-1.2 ms reported here): on a predict-only
    # step a sleep's own overhead on a loaded machine (0.1 ms or so) is as long as the step
    # (seen: a median of 2.3 over every step, the predict-only ones reported at 0.06-0.1 ms).
    for name in ("f4", "f1"):
        with open(tmp_path / name / "latency.csv") as fh:
            rows = list(csv.DictReader(fh))
        reported = np.array([float(r["compute_s"]) for r in rows])
        elapsed = np.array([float(r["received_s"]) - float(r["sent_s"]) for r in rows])
        assert (elapsed >= 0.9 * reported - 1e-4).all(), name
        if name == "f4":
            observed = np.array([int(r["observations"]) > 0 for r in rows])
            assert observed.sum() >= 10
            assert np.median(elapsed[observed] / reported[observed]) < 2.0
    metrics = {n: json.loads((tmp_path / n / "metrics.json").read_text()) for n in ("f4", "f1")}
    assert metrics["f4"]["robot_cpu_factor"] == 4 and metrics["f1"]["robot_cpu_factor"] == 1
