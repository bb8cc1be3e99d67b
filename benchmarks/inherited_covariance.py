"""The published pose covariance against the same with the map's inherited error added as a
consider term (fastslam.evaluation.inherited; docs/accuracy.md, "The map's inherited error"),
computed after each run from its own published covariances: the estimates, and so the ATE,
are the same.

    python -m benchmarks.inherited_covariance [--mrclam DIR] [--robots 1 2 3 4 5]
        [--webmap-seeds 4] [--particles 100 1000] [--max-time-s S]

Known association. MRCLAM Dataset 6 (the dataset's noise model, 100 particles, filter seed 0)
and example_webmap (the simulation's own noise model, world and filter seeded alike): per
run, the fraction of frames inside the 3-dof 95 % region and the median NEES, and over the
webmap seeds the horizon of their average NEES (fastslam.evaluation.metrics
.consistency_horizon), each for the mixture's covariance and with the term.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.evaluation.inherited import inherited_covs
from fastslam.evaluation.metrics import ate_rmse_m, consistency_horizon, nees_summary, pose_nees
from fastslam.evaluation.runner import run_filter
from fastslam.sources.mrclam import load_mrclam
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent
MRCLAM = ROOT.parent / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6"
WEBMAP = ROOT / "tests" / "data" / "example_webmap.json"


def measure(recording, particles: int, seed: int) -> dict:
    """One run's NEES with the mixture's covariance and with the consider term."""
    result = run_filter(recording, FilterConfig(particles=particles, seed=seed), progress=False)
    truth = recording.truth_poses
    with_term = inherited_covs(
        result.poses, result.pose_covs, recording.frames, recording.robot.sensor
    )
    nees = {
        "mixture": pose_nees(result.poses, result.pose_covs, truth),
        "inherited": pose_nees(result.poses, with_term, truth),
    }
    return {
        "t_s": result.t_s,
        "ate_m": ate_rmse_m(result.poses, truth),
        "nees": nees,
        "summary": {k: nees_summary(v, 3) for k, v in nees.items()},
    }


def row(source: str, particles: int, runs: list[dict], horizon: dict | None = None) -> str:
    def both(key: str, fmt: str) -> str:
        values = {
            k: np.mean([r["summary"][k][key] for r in runs]) for k in ("mixture", "inherited")
        }
        return f"{values['mixture']:{fmt}} | {values['inherited']:{fmt}}"

    cells = [
        source,
        f"{particles:,}",
        f"{np.mean([r['ate_m'] for r in runs]):.3f}",
        both("pose_in_95", ".1%"),
        both("median_pose_nees", ".2f"),
    ]
    cells.append(
        "- | -" if horizon is None else f"{horizon['mixture']:.1f} | {horizon['inherited']:.1f}"
    )
    return "| " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mrclam", type=Path, default=MRCLAM, help="MRCLAM Dataset 6 directory")
    parser.add_argument("--robots", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    parser.add_argument("--webmap-seeds", type=int, default=4)
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--max-time-s", type=float, default=None, help="the webmap runs' length")
    args = parser.parse_args(argv)
    print(
        "| source | particles | ATE m | in 95 %: mixture | with the term "
        "| median NEES: mixture | with the term | horizon s: mixture | with the term |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    if args.robots and args.mrclam.is_dir():
        for robot in args.robots:
            run = measure(load_mrclam(args.mrclam, robot), 100, 0)
            print(row(f"MRCLAM robot {robot}", 100, [run]))
    elif args.robots:
        print(f"(no MRCLAM at {args.mrclam}: its rows left out)")
    scenario = load_scenario(WEBMAP)
    for particles in args.particles:
        runs = [
            measure(simulate(scenario, seed, max_time_s=args.max_time_s), particles, seed)
            for seed in range(args.webmap_seeds)
        ]
        horizon = {
            k: consistency_horizon(runs[0]["t_s"], np.array([r["nees"][k] for r in runs]))[0]
            for k in ("mixture", "inherited")
        }
        print(row(f"webmap, {args.webmap_seeds} seeds", particles, runs, horizon))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
