"""The particle counts a deadline allows, onboard and through the cloud: the study's experiment
f without its ATE runs (`fastslam.apps.study_accuracy.deadline_counts`).

    python -m benchmarks.deadline_counts [--quick] [--out DIR]

For each particle count of the study (30 to 10,000), 30 s of example_webmap in lock-step on a
robot 8 times slower than this machine, and through a cloud of 2 workers with 0, 5 and 20 ms
of delay each way on the robot's link: the pose latency p95 of the observation steps; then,
per deadline (10, 20, 50, 100 ms) and delay, the largest count that meets it. Whether a change
moves these counts says whether the study's table f must be run again.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from fastslam.apps.study import StudyConfig
from fastslam.apps.study_accuracy import deadline_counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the quick study's sizes")
    parser.add_argument("--out", type=Path, default=None, help="services' logs (default: temp)")
    args = parser.parse_args()
    cfg = StudyConfig.make(args.quick)
    with tempfile.TemporaryDirectory() as tmp:
        rows, choices = deadline_counts(cfg, args.out or Path(tmp))
    delays = cfg.accuracy_delays_ms
    print("Observation steps' pose latency p95, ms")
    print()
    print("| particles | onboard | " + " | ".join(f"cloud, {d:g} ms delay" for d in delays) + " |")
    print("|---:|---:|" + "---:|" * len(delays))
    for row in rows:
        cloud = " | ".join(f"{row[f'cloud_obs_p95_ms_d{d:g}']:.1f}" for d in delays)
        print(f"| {row['particles']:,} | {row['onboard_obs_p95_ms']:.1f} | {cloud} |")
    print()
    print("| deadline ms | delay ms | onboard particles | cloud particles |")
    print("|---:|---:|---:|---:|")
    for deadline, delay, onboard, cloud in choices:
        shown = ["-" if p is None else f"{p:,}" for p in (onboard, cloud)]
        print(f"| {deadline:g} | {delay:g} | {shown[0]} | {shown[1]} |")


if __name__ == "__main__":
    main()
