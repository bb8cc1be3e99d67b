"""Per-step tracking latency through the cloud against the onboard filter, in the same run.

    python -m benchmarks.cloud_latency [--particles 100 500 1000 10000] [--workers 1 2 4]
                                       [--max-time-s 20] [--staleness 0]
                                       [--order resample_first|draw_first]
                                       [--links direct router hosts] [--repeats 1]
                                       [--association known|unknown]

For each particle count the onboard filter (`fastslam.core.filter.step`) is timed frame by frame
over the first `--max-time-s` seconds of example_webmap; then for each worker count a whole
cloud (`fastslam demo`: router, mapper, tracker, workers and a lock-step robot, each its own
process on loopback) runs the same frames, and the robot's latency.csv gives, per frame, the
time from sending the frame to receiving its pose. Reported over the frames with
observations (the tracking steps that go to the workers) and over the others (prediction only,
answered by the tracker alone):
- latency p50 / p95, and onboard p50 / p95 of the same frames;
- overhead p50: latency minus the onboard time of the same frame (serialisation, transport,
  the mapper's slices and the job round trips);
- the parts: workers (the slowest shard's compute), slices (the tracker's wait for the
  mapper's slices: a round trip and the mapper's work), tracker (frame in to pose out) and
  transport (latency minus tracker).
A second table gives the CPU each process used per frame (from /proc, from the moment every
service was ready to the end of the robot's run: `fastslam.apps.demo.run(measure_cpu=True)`),
and the serial fraction: the tracker's and the mapper's share of the CPU of the tracker,
mapper and workers (the router's is shown apart).
`--links`: the services linked directly (the default), through the router (`--via-router`),
and/or linked directly with each worker on a host of its own (`--worker-hosts`: a network
namespace on a bridge, real TCP through the kernel's stack; needs root), each cloud run
`--repeats` times, alternately. `--association unknown` takes the world's gates
(fastslam.sources.spacing), onboard and in the cloud, as `fastslam demo` does.
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from fastslam.apps import demo
from fastslam.apps.service_args import gate_argv
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.state import initial_state
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate
from fastslam.sources.spacing import spacing_gates

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


def onboard_times(
    recording, particles: int, seed: int, order: str, association: str, gates: dict
) -> np.ndarray:
    """Seconds per frame of the onboard filter, `(T,)`."""
    cfg = FilterConfig(
        particles=particles, seed=seed, order=order, association=association, **gates
    )
    state = initial_state(recording.robot, cfg)
    times = np.empty(len(recording.frames))
    for i, frame in enumerate(recording.frames):
        start = time.perf_counter()
        state, _ = step(state, frame, recording.robot, cfg)
        times[i] = time.perf_counter() - start
    return times


def read_latency(path: Path) -> dict[str, np.ndarray]:
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    text = {"decision"}  # the one column that is not a number
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k not in text}


def ms(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q) * 1e3) if values.size else float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, nargs="+", default=[100, 500, 1000, 10000])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--max-time-s", type=float, default=20.0)
    parser.add_argument("--staleness", type=int, default=0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--order", choices=("resample_first", "draw_first"), default="resample_first"
    )
    parser.add_argument(
        "--links", choices=("direct", "router", "hosts"), nargs="+", default=["direct"]
    )
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--association", choices=("known", "unknown"), default="known")
    args = parser.parse_args()

    scenario = load_scenario(SCENARIO)
    gates = spacing_gates(scenario) if args.association == "unknown" else {}
    recording = simulate(scenario, args.seed, max_time_s=args.max_time_s)
    obs = np.array([f.z.shape[0] > 0 for f in recording.frames])
    print(
        f"example_webmap, first {args.max_time_s:g} s: {len(obs)} frames, {obs.sum()} with "
        f"observations; staleness {args.staleness}; order {args.order}; "
        f"{args.association} association; times in ms\n"
    )
    print(
        "| P | workers | links | obs p50 | obs p95 | onboard obs p50 | onboard obs p95 "
        "| overhead p50 | workers p50 | slices p50 | slices p95 | tracker p50 | transport p50 "
        "| predict-only p50 | onboard predict p50 |"
    )
    print("|---:|---:|---" + "|---:" * 12 + "|")
    cpu_rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for p in args.particles:
            onboard = onboard_times(recording, p, args.seed, args.order, args.association, gates)
            runs = [(w, k) for w in args.workers for _ in range(args.repeats) for k in args.links]
            for i, (w, links) in enumerate(runs):
                out = Path(tmp) / f"p{p}_w{w}_{i}"
                demo.run(
                    scenario=SCENARIO,
                    workers=w,
                    particles=p,
                    seed=args.seed,
                    out=out,
                    staleness=args.staleness,
                    max_time_s=args.max_time_s,
                    association=args.association,
                    tracker_args=[*gate_argv(gates), "--order", args.order],
                    measure_cpu=True,
                    via_router=links == "router",
                    worker_hosts=links == "hosts",
                )
                cpu = json.loads((out / "cpu.json").read_text())["cpu_s"]
                cpu_rows.append((p, w, links, cpu))
                lat = read_latency(out / "latency.csv")
                o = lat["observations"] > 0
                overhead = lat["latency_s"][o] - onboard[o]
                print(
                    f"| {p:,} | {w} | {links} | {ms(lat['latency_s'][o], 50):.2f} | "
                    f"{ms(lat['latency_s'][o], 95):.2f} | {ms(onboard[o], 50):.2f} | "
                    f"{ms(onboard[o], 95):.2f} | {ms(overhead, 50):.2f} | "
                    f"{ms(lat['workers_s'][o], 50):.2f} | {ms(lat['map_wait_s'][o], 50):.2f} | "
                    f"{ms(lat['map_wait_s'][o], 95):.2f} | {ms(lat['compute_s'][o], 50):.2f} | "
                    f"{ms(lat['transport_s'][o], 50):.2f} | {ms(lat['latency_s'][~o], 50):.2f} | "
                    f"{ms(onboard[~o], 50):.2f} |",
                    flush=True,
                )
    frames = len(recording.frames)
    print(f"\nCPU per frame, ms (over all {frames} frames, {obs.sum()} with observations)\n")
    print("| P | workers | links | tracker | mapper | workers (sum) | router | serial fraction |")
    print("|---:|---:|---" + "|---:" * 5 + "|")
    for p, w, links, cpu in cpu_rows:
        per = {k: v / frames * 1e3 for k, v in cpu.items()}
        work = sum(v for k, v in per.items() if k.startswith("worker"))
        serial = per["tracker"] + per["mapper"]
        print(
            f"| {p:,} | {w} | {links} | {per['tracker']:.2f} | {per['mapper']:.2f} | {work:.2f} | "
            f"{per['router']:.2f} | {serial / (serial + work):.2f} |"
        )


if __name__ == "__main__":
    main()
