"""`fastslam demo` on the paper's largest map: P = 1,000 on a 204,859-landmark prior map, against
the same run on a 1,000-landmark map (issue 11).

    python -m benchmarks.large_demo [--seconds 30] [--particles 1000] [--workers 2]

The world: 204,859 landmarks on 5.6 km² (`fastslam scenario`), Bailey's sensor, so about 50
in view. The small map holds the 1,000 landmarks nearest the stretch driven, every one the
robot sees among them, so both runs see the same landmarks and compute the same numbers: the
trajectories must be equal, and only the map's size differs. Both run through the whole cloud
(router, mapper, tracker, workers, robot as processes), lock-step.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from fastslam.apps import demo
from fastslam.evaluation.outputs import read_tum, write_json, write_map_json
from fastslam.sources.scenario import scenario_document
from fastslam.sources.simulator import true_path
from fastslam.sources.worldgen import WorldSpec, make_world, true_map


def nearest_to_route(world, seconds: float, count: int) -> np.ndarray:
    """Indices of the `count` landmarks nearest to the route's first `seconds`."""
    path = true_path(world, max_steps=int(seconds / world.vehicle.dt_controls_s) + 1)
    dist = np.full(len(world.landmarks), np.inf)
    for pose in path.poses[::40]:
        dist = np.minimum(dist, np.hypot(*(world.landmarks - pose[:2]).T))
    return np.argsort(dist, kind="stable")[:count]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--landmarks", type=int, default=204_859)
    args = parser.parse_args()
    world = make_world(WorldSpec(area_km2=5.6, landmarks=args.landmarks, seed=0), name="world")
    full = true_map(world, std_m=0.1, seed=0)
    near = nearest_to_route(world, args.seconds, 1000)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scenario = tmp / "world.json"
        write_json(scenario, scenario_document(world))
        maps = {"large": tmp / "large" / "map.json", "small": tmp / "small" / "map.json"}
        write_map_json(maps["large"], full.ids, full.means, full.covs)
        write_map_json(maps["small"], full.ids[near], full.means[near], full.covs[near])
        results = {}
        for name, prior in maps.items():
            out = tmp / f"out_{name}"
            start = time.perf_counter()
            metrics = demo.run(
                scenario=scenario,
                workers=args.workers,
                particles=args.particles,
                out=out,
                max_time_s=args.seconds,
                prior_map=prior,
            )
            wall = time.perf_counter() - start
            _, poses = read_tum(out / "estimate.tum")
            rows = (out / "latency.csv").read_text().splitlines()[1:]
            compute = [float(r.split(",")[6]) for r in rows if r.split(",")[2] != "0"]
            results[name] = (metrics, wall, poses, 1e3 * float(np.median(compute)))
            print(f"# {name}: done in {wall:.0f} s", flush=True)
    (large, wall_l, poses_l, comp_l), (small, wall_s, poses_s, comp_s) = (
        results["large"],
        results["small"],
    )
    seen = large["landmarks_mapped"]
    print(
        f"\n{args.particles:,} particles, {args.workers} workers, {args.seconds:.0f} s of the "
        f"route, lock-step; trajectories equal: {np.array_equal(poses_l, poses_s)} "
        f"(max difference {np.abs(poses_l - poses_s).max():.1e})\n"
    )
    print(
        "| prior map | landmarks in the final map | observation frames p50 ms | p95 ms "
        "| all frames p50 ms | tracker compute p50 ms (observation frames) | demo wall s |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for label, m, comp, wall in (
        (f"{args.landmarks:,} landmarks", large, comp_l, wall_l),
        ("1,000 landmarks", small, comp_s, wall_s),
    ):
        print(
            f"| {label} | {m['landmarks_mapped']:,} | {m['obs_latency_p50_ms']:.2f} | "
            f"{m['obs_latency_p95_ms']:.2f} | {m['latency_p50_ms']:.2f} | {comp:.2f} | "
            f"{wall:.0f} |"
        )
    ratio = large["obs_latency_p50_ms"] / small["obs_latency_p50_ms"]
    print(f"\nobservation-frame latency p50, large / small map: x{ratio:.2f} ({seen:,} mapped)")
    print(json.dumps({"ratio_obs_p50": ratio}))


if __name__ == "__main__":
    main()
