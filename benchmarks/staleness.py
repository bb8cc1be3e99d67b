"""Tracking on an older map: ATE and tracking latency against the staleness bound K.

    python -m benchmarks.staleness [--staleness 0 1 2 5] [--mapper-delay-s 0 0.02]
                                   [--seeds 1 2 3] [--particles 100] [--max-time-s T]

Each run is a whole cloud (`fastslam demo`, 2 workers, lock-step robot) over example_webmap
(2 loops unless `--max-time-s`). `--mapper-delay-s` delays each record's application in the
mapper, standing for a mapper slower than the tracker (with no delay the mapper keeps up and K
hardly matters). Reported per (delay, K), over the seeds: mean ATE, the latency of
observation frames (p50, p95), the mean wait for the mapper's slices, and how old the maps were
(mean lag in records).
"""

from __future__ import annotations

import argparse
import csv
import statistics
import tempfile
from pathlib import Path

import numpy as np

from fastslam.apps import demo

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--staleness", type=int, nargs="+", default=[0, 1, 2, 5])
    parser.add_argument("--mapper-delay-s", type=float, nargs="+", default=[0.0, 0.02])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--max-time-s", type=float, default=None)
    args = parser.parse_args()
    print(
        "| mapper delay ms | K | ATE m (mean over seeds) | obs latency p50 ms | p95 ms "
        "| mapper wait ms (mean) | map lag (mean records) |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for delay in args.mapper_delay_s:
            for k in args.staleness:
                ates, lat, wait, lag = [], [], [], []
                for seed in args.seeds:
                    out = Path(tmp) / f"d{delay}_k{k}_s{seed}"
                    m = demo.run(
                        scenario=SCENARIO,
                        workers=2,
                        particles=args.particles,
                        seed=seed,
                        out=out,
                        staleness=k,
                        max_time_s=args.max_time_s,
                        mapper_delay_s=delay,
                    )
                    ates.append(m["ate_rmse_m"])
                    with open(out / "latency.csv") as fh:
                        rows = [r for r in csv.DictReader(fh) if int(r["observations"])]
                    lat += [float(r["latency_s"]) for r in rows]
                    wait += [float(r["map_wait_s"]) for r in rows]
                    lag += [int(r["map_lag"]) for r in rows]
                lat_ms = np.array(lat) * 1e3
                print(
                    f"| {delay * 1e3:g} | {k} | {statistics.mean(ates):.2f} "
                    f"({', '.join(f'{a:.2f}' for a in ates)}) | {np.median(lat_ms):.2f} | "
                    f"{np.percentile(lat_ms, 95):.2f} | {np.mean(wait) * 1e3:.2f} | "
                    f"{np.mean(lag):.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
