"""The robot's energy under the four offloading policies (docs/energy.md, "Measured").

    python -m benchmarks.energy_policies [--seconds 20] [--particles 500] [--delays 0,100]
        [--power-profile pi4-wifi] [--cpu-factor 8] [--deadline-ms 20] [--out DIR]
        [--warm-up-s 3]

The same seconds of example_webmap at real time, on a robot `--cpu-factor` times slower than
this machine: onboard (the robot's filter, `--particles`), and through a cloud of 2 workers
at `--particles` with each one-way delay (jitter a fifth of it) for the cloud, deadline and
energy policies (their fallback: 100 particles, robot_agent's default). For each run: energy
and its parts, whether they add up (to 1e-9), the onboard run's compute energy against its
CPU time times the profile's compute power, and the deadline misses: frames whose used
estimate came after the deadline, and frames whose cloud pose did. Then the acceptance
checks: at each delay the energy policy's energy <= 1.05 x the lower of onboard and cloud,
and its misses at most the deadline policy's + 2 points.

Each policy's run is measured in a process of its own, right after a run of the same policy
over the first `--warm-up-s` seconds (its own cloud too), so that every measured run starts
from the same state of the process: the robot's CPU is its process's, and what a process did
before (its first Zenoh session, the imports and caches a first run fills, an earlier run's
garbage) otherwise lands in one policy's count and not another's.
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import threading
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from fastslam.apps.study_common import StudyCloud, StudyConfig, robot_id, webmap
from fastslam.core.config import FilterConfig
from fastslam.evaluation.energy import load_profile
from fastslam.net.link import LinkConfig

FALLBACK_PARTICLES = 100


def drive(rec, policy, endpoint, args, profile, link=None) -> dict:
    from robot_agent.service import run, run_onboard

    stop = threading.Event()
    name = robot_id(f"energy_{policy}_{0 if link is None else link.delay_ms:g}")
    if policy == "onboard":
        cfg = FilterConfig(particles=args.particles, seed=args.seed)
        done = run_onboard(rec, cfg, 1.0, args.cpu_factor, None, stop, name, power_profile=profile)
    else:
        done = run(
            rec,
            name,
            endpoint,
            1.0,
            None,
            stop,
            resend_s=0.2,
            uplink=link,
            downlink=link,
            link_seed=args.seed,
            cpu_factor=args.cpu_factor,
            deadline_s=args.deadline_ms / 1e3,
            fallback_cfg=None
            if policy == "cloud"
            else FilterConfig(particles=FALLBACK_PARTICLES, seed=args.seed),
            energy_policy=policy == "energy",
            power_profile=profile,
        )
    m, rows = done.metrics, done.latency
    deadline_s = args.deadline_ms / 1e3
    parts = m["energy_compute_j"] + m["energy_radio_j"] + m["energy_idle_j"]
    return {
        "policy": policy,
        "energy_j": m["energy_j"],
        "compute_j": m["energy_compute_j"],
        "radio_j": m["energy_radio_j"],
        "idle_j": m["energy_idle_j"],
        "marginal_j": m["energy_marginal_j"],
        "sum_error_j": abs(m["energy_j"] - parts),
        "robot_cpu_s": m["robot_cpu_s"],
        "compute_check_j": abs(m["energy_compute_j"] - m["robot_cpu_s"] * profile.compute_w),
        "used_misses": sum(r["used_latency_s"] > deadline_s for r in rows) / len(rows),
        "cloud_late": sum(r["deadline_miss"] for r in rows) / len(rows),
        "onboard_frames": sum(r["decision"] == "onboard" for r in rows) / len(rows),
        "battery_share_per_h": m["battery_share_per_h"],
    }


def measured(policy: str, delay: float, args: argparse.Namespace) -> dict:
    """`drive`'s row of one policy at one delay, in this process after its warm-up run."""
    profile = load_profile(args.power_profile)
    link = LinkConfig(delay_ms=delay, jitter_ms=0.2 * delay)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        logs = args.out or Path(tmp)
        for tag, seconds in (("warm_up", args.warm_up_s), ("run", args.seconds)):
            rec = webmap(StudyConfig(seed=args.seed), seconds)
            if policy == "onboard":
                rows.append(drive(rec, policy, None, args, profile))
                continue
            # A cloud each: the tracker admits a robot only once the last one has gone.
            where = logs / f"energy_{policy}_{delay:g}_{tag}"
            with StudyCloud(where, args.particles, 2, args.seed) as cloud:
                rows.append(drive(rec, policy, cloud.endpoint, args, profile, link))
    return rows[-1]


def in_own_process(policy: str, delay: float, args: argparse.Namespace) -> dict:
    spawn = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=spawn) as pool:
        return pool.submit(measured, policy, delay, args).result()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--particles", type=int, default=500)
    parser.add_argument("--delays", default="0,100", help="one-way delays, ms, comma-separated")
    parser.add_argument("--power-profile", default="pi4-wifi")
    parser.add_argument("--cpu-factor", type=float, default=8.0)
    parser.add_argument("--deadline-ms", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="services' logs (default: temp)")
    parser.add_argument(
        "--warm-up-s", type=float, default=3.0, help="the unmeasured run before each measured one"
    )
    args = parser.parse_args()
    profile = load_profile(args.power_profile)
    delays = [float(d) for d in args.delays.split(",")]
    onboard = in_own_process("onboard", 0.0, args)
    results = {}
    for delay in delays:
        results[delay] = [onboard]
        for policy in ("cloud", "deadline", "energy"):
            results[delay].append(in_own_process(policy, delay, args))
    print(
        f"{args.seconds:g} s of example_webmap at real time, {args.particles} particles, "
        f"--robot-cpu-factor {args.cpu_factor:g}, --power-profile {profile.name}, "
        f"deadline {args.deadline_ms:g} ms (fallback {FALLBACK_PARTICLES} particles)"
    )
    print()
    print(
        "| delay ms | policy | energy J | compute J | radio J | idle J | above idle J | "
        "sum error J | onboard frames | used late | cloud late | battery %/h |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for delay, rows in results.items():
        for r in rows:
            print(
                f"| {delay:g} | {r['policy']} | {r['energy_j']:.3f} | {r['compute_j']:.3f} | "
                f"{r['radio_j']:.3f} | {r['idle_j']:.3f} | {r['marginal_j']:.3f} | "
                f"{r['sum_error_j']:.1e} | {100 * r['onboard_frames']:.1f} % | "
                f"{100 * r['used_misses']:.1f} % | {100 * r['cloud_late']:.1f} % | "
                f"{100 * r['battery_share_per_h']:.2f} |"
            )
    print()
    print(
        f"onboard: robot CPU {onboard['robot_cpu_s']:.3f} s x {profile.compute_w:.4f} W = "
        f"{onboard['robot_cpu_s'] * profile.compute_w:.4f} J; compute energy "
        f"{onboard['compute_j']:.4f} J (difference {onboard['compute_check_j']:.1e} J)"
    )
    ok = all(r["sum_error_j"] <= 1e-9 for rows in results.values() for r in rows)
    ok &= onboard["compute_check_j"] <= 1e-9
    for delay, rows in results.items():
        by = {r["policy"]: r for r in rows}
        lower = min(by["onboard"]["energy_j"], by["cloud"]["energy_j"])
        ratio = by["energy"]["energy_j"] / lower
        extra = 100 * (by["energy"]["used_misses"] - by["deadline"]["used_misses"])
        print(
            f"delay {delay:g} ms: energy policy / lower of onboard and cloud = {ratio:.4f} "
            f"(<= 1.05: {ratio <= 1.05}); its used-late misses - the deadline policy's = "
            f"{extra:+.1f} points (<= 2: {extra <= 2})"
        )
        ok &= ratio <= 1.05 and extra <= 2
    print(f"acceptance: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
