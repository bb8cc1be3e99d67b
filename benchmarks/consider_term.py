"""The published pose covariance with the consider term (fastslam.core.consider; docs/accuracy.md,
"The map's inherited error") against the particles' mixture alone
(FilterConfig.consider_map_error off): the same runs, the same estimates, and so the same ATE.

    python -m benchmarks.consider_term [--mrclam DIR] [--robots 1 2 3 4 5]
        [--webmap-seeds 4] [--particles 100 1000] [--max-time-s S]

Known association. MRCLAM Dataset 6 (the dataset's noise model, whose consider term places the
landmarks with R inflated for the correlation of the errors in time, fitted on robots 1-3 only:
fastslam.sources.mrclam; 100 particles, filter seed 0) and example_webmap (the simulation's own
noise model, world and filter seeded alike): per run, the fraction of frames inside the 3-dof
95 % region and the median NEES, and over the webmap seeds the horizon of their average NEES
(fastslam.evaluation.metrics.consistency_horizon), each for the mixture and as published.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.evaluation.metrics import ate_rmse_m, consistency_horizon, nees_summary, pose_nees
from fastslam.evaluation.runner import run_filter
from fastslam.sources.mrclam import load_mrclam
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent
MRCLAM = ROOT.parent / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6"
WEBMAP = ROOT / "tests" / "data" / "example_webmap.json"
KINDS = ("mixture", "published")


def measure(recording, particles: int, seed: int) -> dict:
    """One recording run twice, the term off and on: the ATE (the same both ways) and the
    NEES of each covariance."""
    runs = {
        kind: run_filter(
            recording,
            FilterConfig(particles=particles, seed=seed, consider_map_error=kind == "published"),
            progress=False,
            innovations=False,
        )
        for kind in KINDS
    }
    mixture, published = runs["mixture"], runs["published"]
    if not np.array_equal(mixture.poses, published.poses):
        raise AssertionError("the consider term changed the estimates")
    truth = recording.truth_poses
    nees = {k: pose_nees(r.poses, r.pose_covs, truth) for k, r in runs.items()}
    return {
        "t_s": mixture.t_s,
        "ate_m": ate_rmse_m(mixture.poses, truth),
        "nees": nees,
        "summary": {k: nees_summary(v, 3) for k, v in nees.items()},
    }


def row(source: str, particles: int, runs: list[dict], horizon: dict | None = None) -> str:
    def each(key: str, fmt: str) -> str:
        return " | ".join(f"{np.mean([r['summary'][k][key] for r in runs]):{fmt}}" for k in KINDS)

    cells = [
        source,
        f"{particles:,}",
        f"{np.mean([r['ate_m'] for r in runs]):.3f}",
        each("pose_in_95", ".1%"),
        each("median_pose_nees", ".2f"),
    ]
    cells.append(" | ".join("-" if horizon is None else f"{horizon[k]:.1f}" for k in KINDS))
    return "| " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mrclam", type=Path, default=MRCLAM, help="MRCLAM Dataset 6 directory")
    parser.add_argument("--robots", type=int, nargs="*", default=[1, 2, 3, 4, 5])
    parser.add_argument("--webmap-seeds", type=int, default=4)
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--max-time-s", type=float, default=None, help="the webmap runs' length")
    args = parser.parse_args(argv)
    kinds = "mixture | published"
    print(
        f"| source | particles | ATE m | in 95 %: {kinds} | median NEES: {kinds} "
        f"| horizon s: {kinds} |"
    )
    print("|---|---:|---:|" + "---:|" * 6)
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
            for k in KINDS
        }
        print(row(f"webmap, {args.webmap_seeds} seeds", particles, runs, horizon))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
