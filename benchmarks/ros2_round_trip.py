"""What the ROS 2 adapter adds to a lock-step frame: `fastslam demo --ros2` against
`fastslam demo`, alternately, on the first seconds of example_webmap.

    python -m benchmarks.ros2_round_trip [--max-time-s 40] [--pairs 5] [--workers 1]

Both runs are the whole cloud on this machine (router, mapper, tracker, workers). The plain
run's robot is `fastslam robot`; the ROS 2 run's is the replaying ROS 2 robot
(ros2_adapter.robot), whose odometry and landmark topics go through the adapter
(ros2_adapter) and whose poses come back through it: two more processes on the frame's way
and two more Zenoh hops each way. The time is each robot's wall time for its frames, lock-step
(each frame goes once the previous pose is back), ms per frame; the pairs alternate so that
the machine's drift falls on both (docs/benchmarks.md, "The ROS 2 adapter's round trip").
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from fastslam.apps import demo


def ms_per_frame(out: Path, max_time_s: float, workers: int, ros2: bool) -> float:
    metrics = demo.run(out=out, max_time_s=max_time_s, workers=workers, ros2=ros2)
    return 1e3 * metrics["wall_s"] / metrics["steps"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-time-s", type=float, default=40.0)
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    plain, ros = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.pairs):
            plain.append(
                ms_per_frame(Path(tmp) / f"plain{k}", args.max_time_s, args.workers, False)
            )
            ros.append(ms_per_frame(Path(tmp) / f"ros{k}", args.max_time_s, args.workers, True))
    print(
        f"# example_webmap, first {args.max_time_s:g} s, {args.workers} worker(s), "
        f"{args.pairs} pair(s); ms per lock-step frame"
    )
    print("| robot | per pair | median |")
    print("|---|---|---:|")
    for name, times in (("fastslam robot", plain), ("ROS 2 robot + adapter", ros)):
        row = ", ".join(f"{t:.2f}" for t in times)
        print(f"| {name} | {row} | {statistics.median(times):.2f} |")
    added = [r - p for p, r in zip(plain, ros, strict=True)]
    print(f"| the adapter adds | {', '.join(f'{a:.2f}' for a in added)} | "
          f"{statistics.median(added):.2f} |")  # fmt: skip


if __name__ == "__main__":
    main()
