"""Accuracy over seeds on example_webmap and on MRCLAM Dataset 6 (docs/accuracy.md).

    python -m benchmarks.accuracy webmap --particles 100 --association known --seeds 10
    python -m benchmarks.accuracy mrclam --particles 100 --seeds 5 [--dataset DIR]

Each webmap run simulates the world with seed s and filters it with seed s (two independent
streams); one line per run, then the mean, median and standard deviation of the ATE.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from fastslam.core.config import FilterConfig
from fastslam.evaluation.runner import evaluate, run_filter
from fastslam.sources.mrclam import load_mrclam
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

ROOT = Path(__file__).parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", choices=("webmap", "mrclam"))
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--association", choices=("known", "unknown"), default="known")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument(
        "--dataset",
        type=Path,
        default=ROOT.parent / "shared" / "datasets" / "mrclam" / "MRCLAM_Dataset6",
    )
    args = parser.parse_args()
    if args.source == "webmap":
        scenario = load_scenario(ROOT / "tests" / "data" / "example_webmap.json")
        ates = []
        for seed in range(args.seeds):
            cfg = FilterConfig(particles=args.particles, seed=seed, association=args.association)
            m = evaluate(run_filter(simulate(scenario, seed), cfg, progress=False))
            ates.append(m["ate_rmse_m"])
            print(
                f"seed {seed}: ATE {m['ate_rmse_m']:.3f} m, landmarks {m['landmarks_mapped']}"
                f" (RMSE {m['landmark_rmse_m']:.3f} m), {m['wall_s']:.1f} s",
                flush=True,
            )
        print(
            f"P={args.particles} {args.association}: mean {statistics.mean(ates):.2f} m, "
            f"median {statistics.median(ates):.2f} m, sd {statistics.pstdev(ates):.2f} m"
        )
        return
    # MRCLAM: one recording per robot, so the spread is the filter's: `--seeds N` filter seeds.
    print("| robot | ATE unaligned m, per filter seed | mean | median | aligned mean | median |")
    print("|---:|---|---:|---:|---:|---:|")
    for robot in range(1, 6):
        recording = load_mrclam(args.dataset, robot)
        ate, aligned = [], []
        for seed in range(args.seeds):
            cfg = FilterConfig(particles=args.particles, seed=seed)
            m = evaluate(run_filter(recording, cfg, progress=False))
            ate.append(m["ate_rmse_m"])
            aligned.append(m["ate_rmse_aligned_m"])
        print(
            f"| {robot} | {', '.join(f'{a:.2f}' for a in ate)} | {statistics.mean(ate):.2f} | "
            f"{statistics.median(ate):.2f} | {statistics.mean(aligned):.2f} | "
            f"{statistics.median(aligned):.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
