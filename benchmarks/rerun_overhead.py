"""Does logging to Rerun slow tracking? The tracker's per-step latency with and without
`--rerun save:DIR` (tracker, mapper and robot logging to files), in the same run.

    python -m benchmarks.rerun_overhead [--particles 100 1000] [--max-time-s 20] [--repeats 2]
"""

from __future__ import annotations

import argparse
import csv
import statistics
import tempfile
from pathlib import Path

import numpy as np

from fastslam.apps import demo
from fastslam.apps.viz import RerunTarget

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


def obs_tracker_ms(out: Path) -> tuple[float, float]:
    with open(out / "latency.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["observations"])]
    return (
        float(np.median([float(r["compute_s"]) for r in rows]) * 1e3),
        float(np.median([float(r["latency_s"]) for r in rows]) * 1e3),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--max-time-s", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    print(
        "| P | tracker p50 ms, no rerun | with rerun | ratio | robot latency p50 ms, no rerun "
        "| with rerun | ratio |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for p in args.particles:
            got = {False: [], True: []}
            for r in range(args.repeats):
                for with_rerun in (False, True):  # interleaved, so drift hits both alike
                    out = Path(tmp) / f"p{p}_{r}_{with_rerun}"
                    demo.run(
                        scenario=SCENARIO,
                        particles=p,
                        seed=1,
                        out=out,
                        max_time_s=args.max_time_s,
                        rerun=RerunTarget("save", str(out / "rr")) if with_rerun else None,
                    )
                    got[with_rerun].append(obs_tracker_ms(out))
            base = [statistics.median(v) for v in zip(*got[False], strict=True)]
            logged = [statistics.median(v) for v in zip(*got[True], strict=True)]
            print(
                f"| {p:,} | {base[0]:.2f} | {logged[0]:.2f} | {logged[0] / base[0]:.2f} | "
                f"{base[1]:.2f} | {logged[1]:.2f} | {logged[1] / base[1]:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
