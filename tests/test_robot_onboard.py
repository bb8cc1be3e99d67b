"""The `onboard` policy: the robot tracks itself, never touches the network, equals
`fastslam run`, and a CPU factor F makes every step F times as long."""

import csv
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
    slow = robot(tmp_path / "f4", "--robot-cpu-factor", 4)
    assert slow.returncode == 0, slow.stderr
    fast = robot(tmp_path / "f1")
    assert fast.returncode == 0, fast.stderr
    # The same run (the factor changes time, not numbers) ...
    assert (tmp_path / "f4" / "estimate.tum").read_text() == (
        tmp_path / "f1" / "estimate.tum"
    ).read_text()
    # ... with each step's time four times what this machine took (measured apart, so
    # compare medians, generously).
    ratio = np.median(compute_ms(tmp_path / "f4")) / np.median(compute_ms(tmp_path / "f1"))
    assert 2.5 < ratio < 6.0, ratio
    with open(tmp_path / "f4" / "latency.csv") as fh:
        rows = list(csv.DictReader(fh))
    waited = np.array([float(r["received_s"]) - float(r["sent_s"]) for r in rows])
    np.testing.assert_array_less(0.9 * compute_ms(tmp_path / "f4") / 1e3, waited + 1e-4)
