"""Soak: several robots for a long accelerated run; every service's memory stays flat, no frame
is lost, latency stays steady.

    python -m benchmarks.soak [--robots 4] [--minutes 30] [--realtime-factor 3]
                              [--particles 50] [--sample-s 5] [--max-load 0.7]
                              [--max-burst-ms 40]

A generated world (`fastslam scenario`: 0.04 km², 150 landmarks, the route driven until it
lasts `--minutes`), a router, a mapper, two workers and a tracker (journalling under
`--state-dir`, admission limits as given), each its own process on loopback, and `--robots`
robots each driving the whole route at `--realtime-factor` times real time, each started
once the one before has been answered. Every `--sample-s` the resident memory (VmRSS) and
the CPU time of every process are read from /proc.
Reported: per service, the RSS at the start of the second half and at the end and its
least-squares slope over the second half (MB per minute); per robot, whether it was
admitted, the poses written against the frames, and the observation-frame latency p95 in
each quarter of its run; per process its CPU share by quarter; the tracker's load lines.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from fastslam.apps.procstat import cpu_s, rss_mb
from fastslam.sources.scenario import load_scenario, scenario_document
from fastslam.sources.simulator import simulate
from fastslam.sources.worldgen import WorldSpec, make_world
from tests.cloud_harness import Cloud

SERVICES = ("router", "mapper", "tracker", "w0", "w1")


def slope_mb_per_min(t_s: np.ndarray, mb: np.ndarray) -> float:
    return float(np.polyfit(t_s / 60.0, mb, 1)[0]) if len(t_s) > 1 else math.nan


def world(path: Path, minutes: float) -> Path:
    """A small world whose route lasts at least `minutes`."""
    spec = WorldSpec(area_km2=0.04, landmarks=150, seed=1)
    one = simulate(make_world(spec, "soak"), 0).frames[-1].t_s
    spec = WorldSpec(area_km2=0.04, landmarks=150, seed=1, loops=math.ceil(60 * minutes / one))
    path.write_text(json.dumps(scenario_document(make_world(spec, "soak"))))
    return path


def run(
    robots: int,
    minutes: float,
    factor: float,
    particles: int,
    sample_s: float,
    max_load: float = 0.7,
    max_burst_ms: float = 40.0,
) -> dict:
    """One soak: {"frames", "wall_s", "t_s" (samples), "rss_mb" (service: samples),
    "robots" (rows), "tracker_counters"}."""
    with tempfile.TemporaryDirectory() as tmp:
        scenario = world(Path(tmp) / "soak.json", minutes)
        frames = len(simulate(load_scenario(scenario), 1, max_time_s=60 * minutes).frames)
        cloud = Cloud(Path(tmp) / "logs")
        samples: list[tuple[float, dict[str, float]]] = []
        cpu: list[tuple[float, dict[str, float]]] = []
        try:
            cloud.router()
            cloud.service("mapper", "cloud_mapper")
            cloud.worker("w0")
            cloud.worker("w1")
            cloud.service(
                "tracker",
                "cloud_tracker",
                "--particles",
                particles,
                "--state-dir",
                Path(tmp) / "state",
                "--max-load",
                max_load,
                "--max-burst-ms",
                max_burst_ms,
            )
            cloud.wait_log("tracker", "tracker ready", 60.0)
            names = [f"robot{i + 1}" for i in range(robots)]
            start = time.monotonic()
            for seed, name in enumerate(names, 1):
                cloud.service(
                    name,
                    "robot_agent",
                    "--scenario",
                    scenario,
                    "--max-time-s",
                    60 * minutes,
                    "--seed",
                    seed,
                    "--robot-id",
                    name,
                    "--realtime-factor",
                    factor,
                    "--out",
                    Path(tmp) / name,
                )
                # The next robot starts once this one has its answer: a robot builds its
                # whole route before its hello, and that work on this shared machine would
                # inflate the step times an admission decision measures.
                cloud.wait_log(name, r"welcomed|refused", 300.0)
            while any(cloud.procs[n].poll() is None for n in names):
                now = time.monotonic() - start
                samples.append((now, {s: rss_mb(cloud.procs[s].pid) for s in SERVICES}))
                cpu.append((now, {n: cpu_s(cloud.procs[n].pid) for n in (*SERVICES, *names)}))
                time.sleep(sample_s)
            wall_s = time.monotonic() - start
            status = {n: cloud.wait(n, 60.0) for n in names}
            rows = [_robot_row(Path(tmp) / n, n, status[n], frames, cloud) for n in names]
            cloud.stop("tracker")
            tracker_log = cloud.log("tracker")
            counters = re.search(r"tracker stopped: .*? (\{.*\})", tracker_log)
        finally:
            cloud.close()
    return {
        "frames": frames,
        "wall_s": wall_s,
        "t_s": np.array([x[0] for x in samples]),
        "rss_mb": {s: np.array([x[1][s] for x in samples]) for s in SERVICES},
        "robots": rows,
        "cpu_share": _cpu_shares(cpu),
        "tracker_loads": re.findall(r"load: (.*)", tracker_log),
        "tracker_counters": counters.group(1) if counters else "",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=4)
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--realtime-factor", type=float, default=3.0)
    parser.add_argument("--particles", type=int, default=50)
    parser.add_argument("--sample-s", type=float, default=5.0)
    parser.add_argument("--max-load", type=float, default=0.7, help="the tracker's --max-load")
    parser.add_argument(
        "--max-burst-ms", type=float, default=40.0, help="the tracker's --max-burst-ms"
    )
    args = parser.parse_args()
    got = run(
        args.robots,
        args.minutes,
        args.realtime_factor,
        args.particles,
        args.sample_s,
        args.max_load,
        args.max_burst_ms,
    )
    t, frames = got["t_s"], got["frames"]
    half = t >= t[-1] / 2
    print(
        f"{args.robots} robots x {args.minutes:g} min of a generated world (0.04 km², 150 "
        f"landmarks) at {args.realtime_factor:g} x real time, {args.particles} particles, "
        f"2 workers; {got['wall_s'] / 60:.1f} min wall, RSS sampled every {args.sample_s:g} s\n"
    )
    print(
        "| service | RSS MB at half time | RSS MB at the end | slope over the second half MB/min |"
    )
    print("|---|---:|---:|---:|")
    for s in SERVICES:
        mb = got["rss_mb"][s]
        print(
            f"| {s} | {mb[half][0]:.1f} | {mb[-1]:.1f} | "
            f"{slope_mb_per_min(t[half], mb[half]):+.2f} |"
        )
    print(
        "\n| robot | poses / frames | admitted | obs p95 ms by quarter of the run "
        "| of which in the tracker (p95) |"
    )
    print("|---|---|---|---|---|")
    for r in got["robots"]:
        print(
            f"| {r['robot']} | {r['poses']} / {frames} | {r['admitted']} | {r['quarters']} "
            f"| {r.get('tracker', '')} |"
        )
    print("\n| process | CPU % of one core by quarter of the run |\n|---|---|")
    for name, shares in got["cpu_share"].items():
        print(f"| {name} | {', '.join(f'{100 * x:.0f}' for x in shares)} |")
    print("\nthe tracker's load, every 5 s (each tenth line):")
    for line in got["tracker_loads"][::10]:
        print(f"    {line}")
    print(f"\ntracker's counters: {got['tracker_counters']}")


def _cpu_shares(cpu: list[tuple[float, dict[str, float]]]) -> dict[str, list[float]]:
    """Each process's CPU seconds per wall second in each quarter of the sampled time."""
    if len(cpu) < 5:
        return {}
    t = np.array([c[0] for c in cpu])
    edges = np.searchsorted(t, np.linspace(t[0], t[-1], 5))
    edges[-1] = len(t) - 1
    shares = {}
    for name in cpu[0][1]:
        used = np.array([c[1][name] for c in cpu])
        for i in range(1, len(used)):  # a process that ended keeps its last reading
            if not np.isfinite(used[i]):
                used[i] = used[i - 1]
        shares[name] = [
            (used[b] - used[a]) / (t[b] - t[a]) if b > a else math.nan
            for a, b in itertools.pairwise(edges)
        ]
    return shares


def _robot_row(out: Path, name: str, status: int, frames: int, cloud: Cloud) -> dict:
    if status != 0:
        refused = re.search(r"refused the session: (.*)", cloud.log(name))
        why = refused.group(1) if refused else f"exit {status}"
        return {"robot": name, "poses": 0, "admitted": why, "quarters": "", "tracker": ""}
    tum = (out / "estimate.tum").read_text().splitlines()
    poses = sum(1 for line in tum if line and not line.startswith("#"))
    with open(out / "latency.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["observations"])]
    quarters = np.array_split(np.array([float(r["latency_s"]) for r in rows]) * 1e3, 4)
    tracker = np.array_split(np.array([float(r["compute_s"]) for r in rows]) * 1e3, 4)
    return {
        "robot": name,
        "poses": poses,
        "admitted": "yes",
        "quarters": ", ".join(f"{np.percentile(q, 95):.1f}" for q in quarters),
        "tracker": ", ".join(f"{np.percentile(q, 95):.1f}" for q in tracker),
    }


if __name__ == "__main__":
    main()
