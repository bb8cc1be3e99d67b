"""What a pause costs: one observation step's parts, timed after the process has been idle.

    python -m benchmarks.idle_gap [--particles 100] [--gaps-ms 0 0.5 2 5 20] [--calls 300]

A service runs its handler once per message, and between messages it waits. The filter
(drawing first) runs onboard over the first 30 s of example_webmap, as in
`benchmarks.step_parts`. Then the next frame with observations is timed, `--calls` times
after each idle gap: the worker's handling of its job (decode and compute, as
`particle_workers.service` does) and the onboard step of that frame. Each gap is spent
either asleep (`time.sleep`, as a service waits on its inbox) or spinning on the clock (the
CPU busy, nothing else touched). Medians, ms. The step_parts and bench_step loops time the
calls back to back, at gap 0 (docs/benchmarks.md, "What a pause costs").
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.step_parts import after_warmup
from fastslam.core.coast import coast_moves
from fastslam.core.filter import step
from fastslam.core.mapping import map_slices
from fastslam.net import wire
from fastslam.net.messages import job_fields
from particle_workers.service import compute


def after_gap(call, gap_s: float, spin: bool, calls: int) -> float:
    """Median seconds of `call()` run `calls` times, each after `gap_s` asleep or spinning."""
    for _ in range(20):
        call()
    times = []
    for _ in range(calls):
        if spin:
            end = time.perf_counter() + gap_s
            while time.perf_counter() < end:
                pass
        elif gap_s > 0:
            time.sleep(gap_s)
        began = time.perf_counter()
        call()
        times.append(time.perf_counter() - began)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--gaps-ms", type=float, nargs="+", default=[0, 0.5, 2, 5, 20])
    parser.add_argument("--calls", type=int, default=300)
    args = parser.parse_args()
    rec, cfg, state, frame = after_warmup(args.particles)
    sensor, margin_m = rec.robot.sensor, cfg.candidate_margin_m
    slices = map_slices(state, state.poses, frame.z_ids, sensor, cfg.association, margin_m)
    moves = coast_moves(state.coast, frame.control, frame.dt_s)
    job = wire.encode(
        "track_job",
        job_fields(
            "robot", frame.seq, 0, args.particles, rec.robot, cfg, state.poses,
            state.pose_cov[:0], moves, frame.z, slices, 0,
        ),
    )  # fmt: skip
    parts = {
        "worker: decode + compute": lambda: compute(wire.decode(job, "track_job")),
        "onboard step": lambda: step(state, frame, rec.robot, cfg),
    }
    print(
        f"P = {args.particles}, one observation frame of example_webmap; medians of "
        f"{args.calls} calls, ms"
    )
    print()
    print("| part | idle as | " + " | ".join(f"gap {g:g} ms" for g in args.gaps_ms) + " |")
    print("|---|---|" + "---:|" * len(args.gaps_ms))
    for name, call in parts.items():
        for spin in (False, True):
            row = [after_gap(call, g / 1e3, spin, args.calls) * 1e3 for g in args.gaps_ms]
            print(
                f"| {name} | {'spinning' if spin else 'asleep'} | "
                + " | ".join(f"{t:.3f}" for t in row)
                + " |",
                flush=True,
            )


if __name__ == "__main__":
    main()
