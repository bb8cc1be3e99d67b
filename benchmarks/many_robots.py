"""Many robots at real time on one cloud: who is admitted, and do the admitted keep their latency?

    python -m benchmarks.many_robots [--robots 16] [--max-time-s 60] [--particles 100]
                                     [--workers 2] [--max-load 0.7] [--stagger-s 0]

A router, a mapper, `--workers` workers and a tracker (`--max-load`), each its own process on
loopback, and `--robots` robots started together (or `--stagger-s` apart), each driving the
first `--max-time-s` of example_webmap at real time with the cloud policy. Every robot must
either end with all its poses or be refused at its hello with the reason (exit status 1); none
may stall. Reported per robot: admitted or refused, poses written, observation-frame latency
p50 / p95; and the tracker's load as it logs it.
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from tests.cloud_harness import SCENARIO, Cloud


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=16)
    parser.add_argument("--max-time-s", type=float, default=60.0)
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-load", type=float, default=0.7)
    parser.add_argument("--stagger-s", type=float, default=0.0)
    args = parser.parse_args()
    frames = len(simulate(load_scenario(SCENARIO), 1, max_time_s=args.max_time_s).frames)
    with tempfile.TemporaryDirectory() as tmp:
        cloud = Cloud(Path(tmp) / "logs")
        try:
            cloud.router()
            cloud.service("mapper", "cloud_mapper")
            for w in range(args.workers):
                cloud.worker(f"w{w}")
            cloud.service(
                "tracker",
                "cloud_tracker",
                "--particles",
                args.particles,
                "--max-load",
                args.max_load,
            )
            cloud.wait_log("tracker", "tracker ready", 60.0)
            names = [f"robot{i + 1}" for i in range(args.robots)]
            start = time.monotonic()
            for seed, name in enumerate(names, 1):
                time.sleep(args.stagger_s if seed > 1 else 0.0)  # robots start apart
                cloud.robot(
                    Path(tmp) / name,
                    args.max_time_s,
                    seed,
                    "--robot-id",
                    name,
                    "--realtime-factor",
                    1,
                    name=name,
                )
            limit_s = 3 * args.max_time_s + 60
            status = {n: cloud.wait(n, max(limit_s - (time.monotonic() - start), 1)) for n in names}
            wall_s = time.monotonic() - start
            rows = [_row(cloud, Path(tmp) / n, n, status[n], frames) for n in names]
            loads = re.findall(r"load: (.*)", cloud.log("tracker"))
        finally:
            cloud.close()
    print(
        f"{args.robots} robots x {args.max_time_s:g} s of example_webmap at real time, "
        f"{args.particles} particles, {args.workers} workers, --max-load {args.max_load}, "
        f"started {args.stagger_s:g} s apart; "
        f"all ended within {wall_s:.0f} s\n"
    )
    print("| robot | admitted | poses | obs p50 ms | obs p95 ms | refusal |")
    print("|---|---|---:|---:|---:|---|")
    for r in rows:
        print(
            f"| {r['robot']} | {r['admitted']} | {r['poses']} | {r['p50']} | {r['p95']} "
            f"| {r['refusal']} |"
        )
    print("\nThe tracker's load, as it logged it every 5 s:\n")
    for line in loads:
        print(f"    {line}")
    admitted = [r for r in rows if r["admitted"] == "yes"]
    whole = all(r["poses"] == frames for r in admitted)
    worst = max((float(r["p95"]) for r in admitted), default=float("nan"))
    print(
        f"\nadmitted {len(admitted)} of {len(rows)}; every admitted robot has all {frames} "
        f"poses: {whole}; worst admitted observation-frame p95 {worst:.1f} ms; refused "
        f"{sum(r['admitted'] == 'no' for r in rows)}; other endings "
        f"{sum(r['admitted'] not in ('yes', 'no') for r in rows)}"
    )


def _row(cloud: Cloud, out: Path, name: str, status: int, frames: int) -> dict:
    said = cloud.log(name)
    refused = re.search(r"the cloud refused the session: [^:]*: (.*)", said)
    row = {"robot": name, "poses": 0, "p50": "", "p95": "", "refusal": ""}
    if status == 0:
        metrics = json.loads((out / "metrics.json").read_text())
        tum = (out / "estimate.tum").read_text().splitlines()
        poses = sum(1 for line in tum if line and not line.startswith("#"))
        if poses != frames:
            row["refusal"] = f"{poses} poses for {frames} frames"
        row |= {
            "admitted": "yes",
            "poses": poses,
            "p50": f"{metrics['obs_latency_p50_ms']:.1f}",
            "p95": f"{metrics['obs_latency_p95_ms']:.1f}",
        }
    elif status == 1 and refused:
        row |= {"admitted": "no", "refusal": refused.group(1)}
    else:
        row |= {"admitted": f"exit {status}"}
    return row


if __name__ == "__main__":
    main()
