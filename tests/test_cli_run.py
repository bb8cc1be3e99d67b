"""`fastslam run`: the public interface and its output files, run as a real process."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fastslam.evaluation.outputs import read_map_json, read_tum

DATA = Path(__file__).parent / "data"
SCENARIO = DATA / "example_webmap.json"


def fastslam(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "fastslam", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
    )


@pytest.mark.parametrize("association", ["known", "unknown"])
def test_run_writes_the_documented_files(tmp_path, association):
    out = tmp_path / "run"
    proc = fastslam(
        "run",
        "--scenario",
        SCENARIO,
        "--max-time-s",
        40,
        "--particles",
        50,
        "--seed",
        3,
        "--association",
        association,
        "--out",
        out,
    )
    assert proc.returncode == 0, proc.stderr
    t_est, est = read_tum(out / "estimate.tum")
    t_gt, gt = read_tum(out / "groundtruth.tum")
    np.testing.assert_array_equal(t_est, t_gt)
    assert len(t_est) == 40 / 0.025  # one line per control step
    metrics = json.loads((out / "metrics.json").read_text())
    for key in (
        "ate_rmse_m",
        "heading_rmse_rad",
        "final_error_m",
        "landmark_rmse_m",
        "steps",
        "particles",
        "wall_s",
    ):
        assert key in metrics
    assert metrics["steps"] == len(t_est) and metrics["particles"] == 50
    # The metrics are those of the written trajectory.
    ate = np.sqrt(np.mean(np.sum((est[:, :2] - gt[:, :2]) ** 2, axis=1)))
    assert metrics["ate_rmse_m"] == pytest.approx(ate, rel=1e-9)
    ids, _, covs = read_map_json(out / "map.json")
    assert len(ids) == metrics["landmarks_mapped"] > 0
    assert np.all(np.linalg.eigvalsh(covs) > 0)


def test_same_seed_same_files_and_other_seed_differs(tmp_path):
    runs = []
    for name, seed in (("a", 4), ("b", 4), ("c", 5)):
        proc = fastslam(
            "run",
            "--scenario",
            SCENARIO,
            "--max-time-s",
            20,
            "--particles",
            30,
            "--seed",
            seed,
            "--out",
            tmp_path / name,
        )
        assert proc.returncode == 0, proc.stderr
        runs.append((tmp_path / name / "estimate.tum").read_bytes())
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_invalid_scenario_names_the_field(tmp_path):
    bad = json.loads(SCENARIO.read_text())
    bad["sensor"]["range_std_m"] = -1
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(bad))
    proc = fastslam("run", "--scenario", path, "--out", tmp_path / "o")
    assert proc.returncode == 2
    assert "sensor.range_std_m" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_bad_arguments_are_rejected_clearly(tmp_path):
    proc = fastslam("run", "--mrclam", DATA / "mrclam6_excerpt", "--out", tmp_path / "o")
    assert proc.returncode == 2 and "--robot" in proc.stderr
    proc = fastslam("run", "--scenario", SCENARIO, "--particles", 0, "--out", tmp_path / "o")
    assert proc.returncode == 2 and "particles" in proc.stderr


def test_mrclam_excerpt_runs_and_stays_within_a_metre(tmp_path):
    out = tmp_path / "mr"
    proc = fastslam(
        "run", "--mrclam", DATA / "mrclam6_excerpt", "--robot", 1, "--particles", 50, "--out", out
    )
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["landmarks_mapped"] >= 5
    assert np.isfinite(metrics["ate_rmse_m"]) and metrics["ate_rmse_m"] < 1.0
