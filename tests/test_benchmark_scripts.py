"""The benchmark scripts still run (tiny sizes): a benchmark that breaks should break here,
not when its numbers are next needed."""

import importlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def test_map_size_runs_in_both_association_modes():
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "benchmarks.map_size",
            "--particles",
            "8",
            "--landmarks",
            "40",
            "90",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    rows = [
        line
        for line in proc.stdout.splitlines()
        if line.startswith("| known") or line.startswith("| unknown")
    ]
    assert len(rows) == 4


def run_benchmark(*args: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-m", *args], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def table_rows(text: str, first: str) -> list[list[str]]:
    return [
        [cell.strip() for cell in line.strip("|").split("|")]
        for line in text.splitlines()
        if line.startswith(f"| {first} |")
    ]


def test_cloud_latency_reports_latency_and_cpu_per_process():
    out = run_benchmark(
        "benchmarks.cloud_latency", "--particles", "30", "--workers", "1", "--max-time-s", "4",
        "--order", "draw_first", "--links", "direct", "router",
    )  # fmt: skip
    rows = table_rows(out, "30")
    latency, cpu = rows[:2], rows[2:]
    assert [r[2] for r in latency] == [r[2] for r in cpu] == ["direct", "router"]
    for row in latency:
        assert len(row) == 15 and float(row[3]) > float(row[5]) > 0  # cloud > onboard
    for row in cpu:
        tracker, mapper, workers, router, serial = map(float, row[3:])
        assert min(tracker, mapper, workers, router) > 0  # every service worked in the run
        assert 0 < serial < 1
        # The serial share of the unrounded seconds: every figure is printed to 0.005.
        serial_in = tracker + mapper + np.array([-0.01, 0.01])
        lo, hi = serial_in / (serial_in + workers + np.array([0.005, -0.005]))
        assert lo - 0.005 <= serial <= hi + 0.005, (tracker, mapper, workers, serial)


def test_the_scaling_model_matches_its_one_worker_run():
    out = run_benchmark(
        "benchmarks.scaling", "--particles", "40", "--workers", "1", "--predict", "4",
        "--max-time-s", "4",
    )  # fmt: skip
    (one,) = table_rows(out, "1")
    (four,) = table_rows(out, "4")
    assert one[7] == one[8]  # the rest is taken from the one-worker run: model = measured
    assert four[8] == "-" and int(four[1]) == 10  # 40 particles in 4 shards


def test_clusters_join_landmarks_transitively():
    from benchmarks.mrclam_clusters import clusters

    points = np.array([[0.0, 0.0], [0.4, 0.0], [0.8, 0.0], [5.0, 5.0], [5.0, 5.45]])
    assert clusters(points, 0.5).tolist() == [0, 0, 0, 3, 3]
    assert clusters(points, 0.3).tolist() == [0, 1, 2, 3, 4]


def test_mrclam_clusters_runs_on_the_excerpt():
    out = run_benchmark(
        "benchmarks.mrclam_clusters", "--seeds", "1", "--robots", "1",
        "--dataset", "tests/data/mrclam6_excerpt",
    )  # fmt: skip
    (row,) = table_rows(out, "1")
    assert 0.0 <= float(row[5]) <= float(row[6]) <= 1.0  # same identity <= same cluster
    assert "6 clusters of 15 landmarks" in out


def test_the_identity_rule_maps_each_identity_once():
    """The rule starts a landmark only for an identity not mapped before, so the map ends with
    one landmark per identity seen, whatever the sightings were associated with (with pruning
    off, none goes)."""
    from benchmarks.mrclam_new_or_old import run_identity_rule
    from fastslam.core.config import FilterConfig
    from fastslam.core.frames import truncate
    from fastslam.sources.mrclam import MRCLAM_ROBOT_MODEL, load_mrclam

    recording = truncate(load_mrclam("tests/data/mrclam6_excerpt", 1, MRCLAM_ROBOT_MODEL), 60.0)
    seen = {int(k) for f in recording.frames for k in f.z_ids if k >= 0}
    cfg = FilterConfig(particles=20, seed=3, association="unknown", gate_new=50.0)
    result = run_identity_rule(recording, cfg)
    assert len(seen) >= 3
    assert len(result.landmarks.means) == len(seen)
    assert np.isfinite(result.poses).all()


def test_mrclam_new_or_old_runs_on_the_excerpt():
    out = run_benchmark(
        "benchmarks.mrclam_new_or_old", "--seeds", "1", "--robots", "1",
        "--dataset", "tests/data/mrclam6_excerpt", "--max-time-s", "60",
    )  # fmt: skip
    (row,) = table_rows(out, "1")
    known, target = float(row[1]), float(row[2])
    assert target == pytest.approx(max(1.5 * known, known + 0.3), abs=0.011)
    assert float(row[3]) == float(row[4]) > 0  # one seed: its ATE is the mean


def test_step_parts_splits_the_mappers_apply():
    out = run_benchmark("benchmarks.step_parts", "--particles", "50")
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()]
    parts = {row[0]: float(row[1].replace(",", "")) for row in cells[4:] if len(row) == 2}
    assert cells[2] == ["part", "P = 50"], cells[:4]
    assert parts["landmark updates"] > 0 and parts["job MB"] > 0
    # The EKF updates and the writes are parts of update_map, itself a part of apply_record.
    assert parts["update_map: EKF updates"] < parts["apply_record: update_map"]
    assert parts["apply_record: update_map"] < parts["apply_record"]


def test_deadline_counts_choose_the_largest_count_within_each_deadline():
    out = run_benchmark("benchmarks.deadline_counts", "--quick")
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()]
    rows = [r for r in cells if len(r) == 4 and r[0].replace(",", "").isdigit()]
    latency = {int(r[0]): [float(v) for v in r[1:]] for r in rows if "." in r[1]}
    choices = [r for r in rows if "." not in r[1]]
    assert sorted(latency) == [30, 100] and len(choices) == 4, out
    for deadline, delay, *counts in choices:
        column = {"0": 1, "20": 2}[delay]  # onboard is column 0, then the delays
        for chosen, col in zip(counts, (0, column), strict=True):
            # The table shows 0.1 ms: a latency shown within 0.05 ms of the deadline may be on
            # either side of it, so either count is right there.
            allowed = set()
            for margin in (-0.05, 0.05):
                within = [p for p, v in latency.items() if v[col] <= float(deadline) + margin]
                allowed.add(f"{max(within):,}" if within else "-")
            assert chosen in allowed, (deadline, delay, out)


def test_idle_gap_times_both_parts_after_each_gap():
    out = run_benchmark(
        "benchmarks.idle_gap", "--particles", "20", "--gaps-ms", "0", "1", "--calls", "5"
    )
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()]
    rows = [r for r in cells if len(r) == 4 and r[1] in ("asleep", "spinning")]
    assert [(r[0], r[1]) for r in rows] == [
        ("worker: decode + compute", "asleep"),
        ("worker: decode + compute", "spinning"),
        ("onboard step", "asleep"),
        ("onboard step", "spinning"),
    ], out
    assert all(float(v) > 0 for r in rows for v in r[2:])


def test_ros2_round_trip_times_both_robots_in_pairs():
    out = run_benchmark("benchmarks.ros2_round_trip", "--max-time-s", "1", "--pairs", "1")
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()]
    rows = {r[0]: r[1:] for r in cells if len(r) == 3 and r[0] not in ("robot", "---")}
    assert list(rows) == ["fastslam robot", "ROS 2 robot + adapter", "the adapter adds"], out
    plain, ros, added = (float(rows[k][1]) for k in rows)
    assert plain > 0 and ros > 0 and added == pytest.approx(ros - plain, abs=0.011), out


def test_consistency_reports_a_horizon_per_source_and_particle_count(tmp_path):
    summary_path, png = tmp_path / "c.json", tmp_path / "c.png"
    out = run_benchmark(
        "benchmarks.consistency", "--quick", "--sources", "webmap", "world", "--jobs", "1",
        "--json", str(summary_path), "--plot", str(png),
    )  # fmt: skip
    import json

    from scipy.stats import chi2

    summary = json.loads(summary_path.read_text())
    assert [(c["source"], c["particles"]) for c in summary] == [
        ("webmap", 10), ("webmap", 100), ("world", 10), ("world", 100),
    ]  # fmt: skip
    lo, hi = chi2.ppf([0.025, 0.975], 3 * 3) / 3
    for c in summary:
        assert c["runs"] == 3
        np.testing.assert_allclose(c["band"], [lo, hi])
        assert 1.0 <= c["horizon_s"] <= c["run_s"] <= 15.0
        assert c["censored"] == (c["anees_end"] >= lo and c["anees_end"] <= hi)
        assert 0.0 <= c["frames_in_95"] <= 1.0
    assert len(table_rows(out, "webmap")) == 2 and len(table_rows(out, "world")) == 2
    assert png.stat().st_size > 10_000


def test_consistency_horizon_is_where_the_average_leaves_the_band_for_good():
    from fastslam.evaluation.metrics import band_horizon as horizon
    from fastslam.evaluation.metrics import consistency_horizon, nees_bounds

    t = np.arange(6.0)
    assert horizon(t, np.array([2, 9, 2, 9, 9, 9.0]), 1, 5) == (3.0, False)  # back in once
    assert horizon(t, np.array([2, 9, 9, 9, 9, 0.5]), 1, 5) == (1.0, False)  # below counts
    assert horizon(t, np.array([9, 9, 9, np.nan, 9, 9]), 1, 5) == (0.0, False)  # never in
    assert horizon(t, np.array([9, 9, 9, 9, 9, 3.0]), 1, 5) == (5.0, True)  # ends inside
    # Over runs: the average against the band for that many runs, the first second left out.
    lo, hi = nees_bounds(3, 2)
    runs = np.array([[50, 3, 3, 3, 50, 50], [50, 3, 3, 3, 50, 50.0]])
    assert consistency_horizon(t + 10, runs) == (4.0, False)
    assert consistency_horizon(t, runs * 0 + (lo + hi) / 2) == (5.0, True)


@pytest.mark.parametrize(
    "module",
    sorted(
        p.stem
        for p in (Path(__file__).parents[1] / "benchmarks").glob("*.py")
        if p.stem != "__init__"
    ),
)
def test_every_benchmark_imports(module):
    """A benchmark without a test of its own still imports: the names it takes exist."""
    importlib.import_module(f"benchmarks.{module}")


def test_consider_term_reports_both_covariances_per_source():
    out = run_benchmark(
        "benchmarks.consider_term", "--mrclam", "tests/data/mrclam6_excerpt",
        "--robots", "1", "--webmap-seeds", "2", "--particles", "30", "--max-time-s", "20",
    )  # fmt: skip
    rows = table_rows(out, "MRCLAM robot 1") + table_rows(out, "webmap, 2 seeds")
    assert [r[1] for r in rows] == ["100", "30"]
    for r in rows:
        inside, published = (float(c.rstrip("%")) for c in r[3:5])
        median, median_published = map(float, r[5:7])
        # The term adds a covariance: no frame's NEES grows.
        assert published >= inside and median_published <= median, r
    assert rows[0][7:] == ["-"] * 2 and float(rows[1][8]) > 0
