"""The bytes of an observation step's messages, with the workers keeping their rows' maps,
against the slice path's map data (docs/benchmarks.md, "Bytes of a step").

    python -m benchmarks.step_bytes [--particles 10000] [--workers 2] [--max-time-s 20]
                                    [--order draw_first]

Over the first `--max-time-s` of example_webmap (seed 1, known association) the tracker's and
the workers' parts run in one process (`benchmarks.held_local`) beside the onboard filter.
For each observation step: the jobs (the frame and the resampling, for every worker), the
results, and the step record (which now goes to the mapper off the step's path); and what
the slice path put on the step's path for the same frame: the mapper's slices of the whole
set (`known_slices`, read from the onboard maps) and the record. Medians over the steps,
and over the steps whose jobs carry a resampling (the record before resampled); the
resampling's moves (the workers' fetches of parents'
maps) are `python -m benchmarks.migration`'s.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks.held_local import LocalCloud
from fastslam.core.config import FilterConfig
from fastslam.core.filter import step
from fastslam.core.mapping import map_slices
from fastslam.core.state import initial_state
from fastslam.net import wire
from fastslam.net.messages import slices_fields
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


def step_bytes(particles: int, workers: int, max_time_s: float, order: str) -> list[dict]:
    rec = simulate(load_scenario(SCENARIO), 1, max_time_s=max_time_s)
    cfg = FilterConfig(particles=particles, seed=1, order=order)
    state = initial_state(rec.robot, cfg)
    cloud = LocalCloud(rec.robot, cfg, state, -1, workers)
    rows = []
    carried = False  # whether this frame's jobs carry a resampling (the record before's)
    for frame in rec.frames:
        before = state
        state, _ = step(state, frame, rec.robot, cfg)
        got = cloud.frame(frame, state)
        if got is None:
            continue
        # The slice path: the slices of the map before this frame, for the predicted set.
        slices = map_slices(before, before.poses, frame.z_ids, rec.robot.sensor, "known", 0.0)
        kind, fields = slices_fields(slices, -1)
        rows.append(
            {
                "jobs": sum(len(j) for j in got.jobs),
                "results": sum(len(r) for r in got.results),
                "record": got.record_bytes,
                "slices": len(wire.encode(kind, fields)),
                "resampled": carried,
            }
        )
        carried = got.record.ancestors is not None
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=10000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--max-time-s", type=float, default=20.0)
    parser.add_argument("--order", choices=("resample_first", "draw_first"), default="draw_first")
    args = parser.parse_args()
    rows = step_bytes(args.particles, args.workers, args.max_time_s, args.order)
    print(
        f"P = {args.particles:,}, {args.workers} workers, order {args.order}: "
        f"{len(rows)} observation steps, {sum(r['resampled'] for r in rows)} carry a "
        "resampling; "
        "medians, kB\n"
    )
    print("| steps | jobs (frame, resampling) | results | record (off the path) | "
          "slice path: slices + record | jobs / (slices + record) |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    for name, keep in (("all", lambda r: True), ("resampling", lambda r: r["resampled"])):
        sel = [r for r in rows if keep(r)]
        if not sel:
            continue
        med = {k: float(np.median([r[k] for r in sel])) for k in ("jobs", "results", "record")}
        today = float(np.median([r["slices"] + r["record"] for r in sel]))
        print(
            f"| {name} | {med['jobs'] / 1e3:.1f} | {med['results'] / 1e3:.1f} | "
            f"{med['record'] / 1e3:.1f} | {today / 1e3:.1f} | {med['jobs'] / today:.3f} |"
        )


if __name__ == "__main__":
    main()
