"""The published pose covariance against the same with the map's inherited error added as a
consider term (fastslam.evaluation.inherited; docs/accuracy.md, "The map's inherited error"),
computed after each run from its own published covariances: the estimates, and so the ATE,
are the same.

    python -m benchmarks.inherited_covariance [--mrclam DIR] [--robots 1 2 3 4 5]
        [--webmap-seeds 4] [--particles 100 1000] [--max-time-s S]

Known association. MRCLAM Dataset 6 (the dataset's noise model, 100 particles, filter seed
0; the term's first-sighting covariance with R inflated for the correlation of the
measurement errors in time, `MRCLAM_CORRELATED_ROBOT_MODEL`, fitted on robots 1-3 only) and
example_webmap (the simulation's own noise model, world and filter seeded alike): per
run, the fraction of frames inside the 3-dof 95 % region and the median NEES, and over the
webmap seeds the horizon of their average NEES (fastslam.evaluation.metrics
.consistency_horizon): each for the mixture's covariance, with the term, and with the share
of the term that the particles no longer hold (each landmark's spread over them subtracted).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.evaluation.inherited import inherited_covs
from fastslam.evaluation.metrics import ate_rmse_m, consistency_horizon, nees_summary, pose_nees
from fastslam.evaluation.runner import run_filter
from fastslam.sources.mrclam import MRCLAM_CORRELATED_ROBOT_MODEL as CORRELATED
from fastslam.sources.mrclam import load_mrclam
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

ROOT = Path(__file__).resolve().parent.parent
MRCLAM = ROOT.parent / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6"
WEBMAP = ROOT / "tests" / "data" / "example_webmap.json"
# The covariances compared: the particles' mixture (as published), with the consider term
# whole, and with only the share of it that the particles no longer hold.
KINDS = ("mixture", "inherited", "lost")


def held_traces(state, frame) -> np.ndarray:
    """`(Z,)`: for each landmark `frame` sees, the trace of its position covariance over the
    particles of `state` (their mixture, fastslam.core.store.Landmarks.mixture); 0 where none
    holds it yet."""
    slots, _, cov = state.landmarks.mixture(state.weights())
    traces = np.trace(cov, axis1=1, axis2=2)
    by_id = dict(zip(state.ids.ids_of_slots()[slots].tolist(), traces, strict=True))
    return np.array([by_id.get(int(i), 0.0) for i in frame.z_ids])


def measure(recording, particles: int, seed: int, term_sensor=None) -> dict:
    """One run's NEES with the mixture's covariance and with the consider term, whole and
    less what the particles still hold; the landmarks' first-sighting covariance from
    `term_sensor`'s noise (None: the recording's own model)."""
    held: list[np.ndarray] = []

    def step_keeping_spread(state, frame, robot, cfg):
        after, info = step(state, frame, robot, cfg)
        held.append(held_traces(after, frame) if frame.z.shape[0] else np.zeros(0))
        return after, info

    cfg = FilterConfig(particles=particles, seed=seed)
    result = run_filter(recording, cfg, progress=False, step_fn=step_keeping_spread)
    truth, frames = recording.truth_poses, recording.frames
    sensor = term_sensor or recording.robot.sensor
    whole = inherited_covs(result.poses, result.pose_covs, frames, sensor)
    lost = inherited_covs(result.poses, result.pose_covs, frames, sensor, held)
    nees = {
        "mixture": pose_nees(result.poses, result.pose_covs, truth),
        "inherited": pose_nees(result.poses, whole, truth),
        "lost": pose_nees(result.poses, lost, truth),
    }
    return {
        "t_s": result.t_s,
        "ate_m": ate_rmse_m(result.poses, truth),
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
    kinds = "mixture | with the term | with the lost share"
    print(
        f"| source | particles | ATE m | in 95 %: {kinds} | median NEES: {kinds} "
        f"| horizon s: {kinds} |"
    )
    print("|---|---:|---:|" + "---:|" * 9)
    if args.robots and args.mrclam.is_dir():
        for robot in args.robots:
            run = measure(load_mrclam(args.mrclam, robot), 100, 0, CORRELATED.sensor)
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
