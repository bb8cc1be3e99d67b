"""Accuracy over seeds on example_webmap and on MRCLAM Dataset 6 (docs/accuracy.md).

    python -m benchmarks.accuracy webmap --particles 100 --association known --seeds 10
    python -m benchmarks.accuracy mrclam --particles 100 --seeds 5 [--dataset DIR]
    python -m benchmarks.accuracy victoria --particles 1 10 100 --seeds 3 [--dataset DIR]

Each webmap run simulates the world with seed s and filters it with seed s (two independent
streams); one line per run, then the mean, median and standard deviation of the ATE. Victoria
Park runs unknown association (the data has no identities) with its gates (VICTORIA_FILTER)
and is scored against GPS: a table row per particle count (particles | RMS at every fix,
per seed | mean | RMS at the scans, PHD-SLAM 3.0's rule, per seed | mean | landmarks | wall s).
webmap's unknown association uses the gates of its landmark spacing
(fastslam.sources.spacing), as `fastslam run --scenario` does.
`--gate-accept`, `--gate-new`, `--existence-miss`, `--unmatched-nis` and
`--resample-threshold` override the filter's defaults; `--first-seed` starts the filter seeds
elsewhere (a held-out set); `--range-std-m`, `--range-std-per-m` and `--bearing-std-rad` the
datasets' sensor noise (the range std at range r is range_std_m + range_std_per_m * r);
`--order` the step order.
"""

from __future__ import annotations

import argparse
import statistics
from dataclasses import replace
from pathlib import Path

from fastslam.apps.service_args import add_gate_arguments, gate_overrides
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.frames import truncate
from fastslam.evaluation.runner import evaluate, run_filter
from fastslam.sources.mrclam import MRCLAM_ROBOT_MODEL, load_mrclam
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from fastslam.sources.spacing import spacing_gates
from fastslam.sources.victoria import VICTORIA_FILTER, VICTORIA_ROBOT_MODEL, load_victoria

ROOT = Path(__file__).parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", choices=("webmap", "mrclam", "victoria"))
    parser.add_argument("--particles", type=int, nargs="+", default=[100])
    add_gate_arguments(parser)
    parser.add_argument("--max-time-s", type=float, default=None)
    parser.add_argument("--association", choices=("known", "unknown"), default="known")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument(
        "--first-seed", type=int, default=0, help="filter seeds first..first+seeds-1"
    )
    parser.add_argument(
        "--order", choices=("resample_first", "draw_first"), default="resample_first"
    )
    parser.add_argument(
        "--range-std-m", type=float, default=None, help="datasets: range std at 0 m"
    )
    parser.add_argument(
        "--range-std-per-m", type=float, default=None, help="datasets: range std growth per m"
    )
    parser.add_argument("--bearing-std-rad", type=float, default=None, help="datasets")
    parser.add_argument(
        "--dataset",
        type=Path,
        default=None,
        help="the dataset's directory (default: ../shared/datasets/...)",
    )
    args = parser.parse_args()
    for particles in args.particles:
        one(args, particles)


def one(args: argparse.Namespace, particles: int) -> None:
    shared = ROOT.parent / "shared" / "datasets"
    # Victoria Park has no identities and its own gates; the options override either.
    association = "unknown" if args.source == "victoria" else args.association
    scenario = load_scenario(ROOT / "tests" / "data" / "example_webmap.json")
    base = VICTORIA_FILTER if args.source == "victoria" else {}
    if args.source == "webmap" and association == "unknown":
        base = spacing_gates(scenario)
    gates = base | gate_overrides(args)

    def config(seed: int) -> FilterConfig:
        return FilterConfig(
            particles=particles, seed=seed, association=association, order=args.order, **gates
        )

    def model(base: RobotModel) -> RobotModel:
        noise = {
            "range_std_m": args.range_std_m,
            "range_std_per_m": args.range_std_per_m,
            "bearing_std_rad": args.bearing_std_rad,
        }
        noise = {k: v for k, v in noise.items() if v is not None}
        return replace(base, sensor=replace(base.sensor, **noise))

    if args.source == "victoria":
        recording = load_victoria(
            args.dataset or shared / "victoria_park", args.max_time_s, model(VICTORIA_ROBOT_MODEL)
        )
        errors, at_scans, counts, walls = [], [], [], []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            m = evaluate(run_filter(recording, config(seed), progress=False))
            errors.append(m["fix_rmse_m"])
            at_scans.append(m["scan_fix_rmse_m"])
            counts.append(m["landmarks_mapped"])
            walls.append(m["wall_s"])
        print(
            f"| {particles} | {', '.join(f'{e:.2f}' for e in errors)} | "
            f"{statistics.mean(errors):.2f} | {', '.join(f'{e:.2f}' for e in at_scans)} | "
            f"{statistics.mean(at_scans):.2f} | {', '.join(map(str, counts))} | "
            f"{statistics.mean(walls):.1f} |",
            flush=True,
        )
        return
    if args.source == "webmap":
        ates = []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            m = evaluate(run_filter(simulate(scenario, seed), config(seed), progress=False))
            ates.append(m["ate_rmse_m"])
            print(
                f"seed {seed}: ATE {m['ate_rmse_m']:.3f} m, landmarks {m['landmarks_mapped']}"
                f" (RMSE {m['landmark_rmse_m']:.3f} m), {m['wall_s']:.1f} s",
                flush=True,
            )
        print(
            f"P={particles} {args.association}: mean {statistics.mean(ates):.2f} m, "
            f"median {statistics.median(ates):.2f} m, sd {statistics.pstdev(ates):.2f} m"
        )
        return
    # MRCLAM: one recording per robot, so the spread is the filter's: `--seeds N` filter seeds.
    print(
        "| robot | ATE unaligned m, per filter seed | mean | median | aligned mean | median "
        "| landmarks |"
    )
    print("|---:|---|---:|---:|---:|---:|---|")
    for robot in range(1, 6):
        recording = load_mrclam(
            args.dataset or shared / "mrclam" / "MRCLAM_Dataset6", robot, model(MRCLAM_ROBOT_MODEL)
        )
        if args.max_time_s is not None:
            recording = truncate(recording, args.max_time_s)
        ate, aligned, counts = [], [], []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            m = evaluate(run_filter(recording, config(seed), progress=False))
            ate.append(m["ate_rmse_m"])
            aligned.append(m["ate_rmse_aligned_m"])
            counts.append(m["landmarks_mapped"])
        print(
            f"| {robot} | {', '.join(f'{a:.2f}' for a in ate)} | {statistics.mean(ate):.2f} | "
            f"{statistics.median(ate):.2f} | {statistics.mean(aligned):.2f} | "
            f"{statistics.median(aligned):.2f} | {', '.join(map(str, counts))} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
