"""Chaos: SIGKILL a random service every few seconds of one run, start it again, and check that
the run still equals the fault-free (onboard) run.

    python -m benchmarks.chaos [--max-time-s 120] [--every-s 3] [--seed 1] [--particles 60]
                               [--realtime-factor 0]

A router, a mapper, two workers and a tracker (`--state-dir`), each its own process on
loopback, and one robot driving the first `--max-time-s` of example_webmap. Every `--every-s`
(jittered +-50 %) one of router, mapper, tracker, w0, w1 (seeded choice) is killed with
SIGKILL and started again at once with the same command line. At the end the robot's files
must equal the onboard run's to 1e-9. Reported: the kills, the run's wall time against the
same run without faults, and the robot's resends.
"""

from __future__ import annotations

import argparse
import json
import random
import tempfile
import time
from pathlib import Path

from tests.cloud_harness import Cloud, assert_same_run, onboard

SERVICES = ("router", "mapper", "tracker", "w0", "w1")


def start_cloud(cloud: Cloud, particles: int, seed: int, state: Path) -> dict[str, tuple]:
    """Start every service; the command line of each, to start it again."""
    commands = {
        "mapper": ("cloud_mapper",),
        "tracker": (
            "cloud_tracker",
            "--particles",
            particles,
            "--seed",
            seed,
            "--state-dir",
            state,
        ),
        "w0": ("particle_workers", "--id", "w0"),
        "w1": ("particle_workers", "--id", "w1"),
    }
    cloud.router()
    for name, args in commands.items():
        cloud.service(name, *args)
    return commands


def run(
    max_time_s: float,
    every_s: float,
    seed: int,
    particles: int,
    factor: float,
    chaos: bool,
    schedule: tuple[str, ...] | None = None,
) -> dict:
    """One run (with kills if `chaos`: seeded choices, or the services of `schedule` in
    order, until it is used up); its kills, wall time and resends. Raises AssertionError if
    the run does not end or does not equal the onboard run."""
    rng = random.Random(seed)
    todo = list(schedule) if schedule is not None else None
    with tempfile.TemporaryDirectory() as tmp:
        cloud = Cloud(Path(tmp) / "logs")
        kills: list[str] = []
        try:
            commands = start_cloud(cloud, particles, seed, Path(tmp) / "state")
            out = Path(tmp) / "out"
            start = time.monotonic()
            robot = cloud.robot(out, max_time_s, seed, "--realtime-factor", factor)
            while chaos and robot.poll() is None and todo != []:
                time.sleep(every_s * rng.uniform(0.5, 1.5))
                if robot.poll() is not None:
                    break
                victim = rng.choice(SERVICES) if todo is None else todo.pop(0)
                cloud.kill(victim)
                kills.append(victim)
                if victim == "router":
                    cloud.router()
                else:
                    cloud.service(victim, *commands[victim])
            status = cloud.wait("robot", 10 * max_time_s + 300)
            wall_s = time.monotonic() - start
            if status != 0:
                raise AssertionError(f"robot exited {status}:\n{cloud.tails()}")
            assert_same_run(out, onboard(max_time_s, particles, seed, "known"))
            metrics = json.loads((out / "metrics.json").read_text())
        finally:
            cloud.close()
    return {"kills": kills, "wall_s": wall_s, "resends": metrics.get("resent_frames", 0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-time-s", type=float, default=120.0)
    parser.add_argument("--every-s", type=float, default=3.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--particles", type=int, default=60)
    parser.add_argument("--realtime-factor", type=float, default=0.0)
    args = parser.parse_args()
    common = (args.max_time_s, args.every_s, args.seed, args.particles, args.realtime_factor)
    calm = run(*common, chaos=False)
    wild = run(*common, chaos=True)
    counts = {s: wild["kills"].count(s) for s in SERVICES}
    print(
        f"example_webmap, first {args.max_time_s:g} s, {args.particles} particles, seed "
        f"{args.seed}, realtime factor {args.realtime_factor:g}; a kill every "
        f"{args.every_s:g} s +-50 %\n"
    )
    print("| run | kills | router | mapper | tracker | w0 | w1 | wall s | equals onboard |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    print(f"| no faults | 0 | 0 | 0 | 0 | 0 | 0 | {calm['wall_s']:.1f} | yes (1e-9) |")
    print(
        f"| chaos | {len(wild['kills'])} | "
        + " | ".join(str(counts[s]) for s in SERVICES)
        + f" | {wild['wall_s']:.1f} | yes (1e-9) |"
    )
    print(f"\nkill order: {' '.join(wild['kills'])}")


if __name__ == "__main__":
    main()
