"""python -m robot_agent (--scenario FILE | --mrclam DIR --robot N | --victoria DIR)
[--realtime-factor X] [--robot-id ID] [--out DIR] [--connect ENDPOINT]: a robot streaming to
the cloud."""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

from fastslam.apps.memory import keep_freed_memory
from fastslam.apps.service_args import (
    add_connection_arguments,
    add_link_arguments,
    add_power_profile_argument,
    add_rerun_arguments,
    gate_overrides,
    link_config,
    open_rerun,
    power_profile,
    setup_logging,
)
from fastslam.net.transport import stop_on_signals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from fastslam.apps.cli import add_source_arguments

    add_source_arguments(parser)
    add_connection_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (scenario)")
    parser.add_argument("--robot-id", default="robot1", help="this robot's key chunk")
    parser.add_argument(
        "--realtime-factor",
        type=float,
        default=1.0,
        help="X > 0: X times real time; 0: lock-step, as fast as the cloud answers",
    )
    parser.add_argument("--out", type=Path, default=None, help="write the run's files here")
    parser.add_argument(
        "--print-description",
        action="store_true",
        help="print the robot's motion and sensor description (the hello's fields, JSON) and "
        "exit: `fastslam ros2 --description FILE` takes it",
    )
    parser.add_argument(
        "--prior-map",
        type=Path,
        default=None,
        help="start from this map (map.json); in the cloud, the mapper's --maps-dir holds a "
        "file of the same name and content",
    )
    parser.add_argument(
        "--site",
        default=None,
        help="a site's map kept by the mapper (a name): start from its current map, and merge "
        "this run's map into it at the end (not with --prior-map)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="started again after being killed: continue the session the cloud has (its "
        "earlier poses from the tracker; a new run if it has none)",
    )
    policy = parser.add_argument_group("offloading")
    policy.add_argument(
        "--policy",
        choices=("cloud", "onboard", "deadline", "energy"),
        default="cloud",
        help="cloud: the cloud tracks; onboard: the robot tracks itself, no network; deadline: "
        "the cloud, and the onboard fallback when its pose misses the deadline; energy: each "
        "frame the cloud or onboard, whichever costs less energy within the deadline "
        "(docs/energy.md; needs --power-profile)",
    )
    policy.add_argument(
        "--robot-cpu-factor",
        type=float,
        default=1.0,
        help="the robot's computer is F times slower than this one (F >= 1)",
    )
    policy.add_argument(
        "--deadline-ms",
        type=float,
        default=None,
        help="per-step deadline (needed by --policy deadline and energy)",
    )
    policy.add_argument(
        "--miss-target",
        type=float,
        default=0.05,
        help="the energy policy meets the deadline with probability >= 1 - this (default 0.05)",
    )
    add_power_profile_argument(policy)
    policy.add_argument(
        "--onboard-particles", type=int, default=100, help="particles of the onboard filter"
    )
    policy.add_argument(
        "--association",
        choices=("known", "unknown"),
        default=None,
        help="the onboard filter's data association (default: known; unknown with --victoria, "
        "which has no ids)",
    )
    policy.add_argument(
        "--filter-seed", type=int, default=None, help="the onboard filter's seed (default: --seed)"
    )
    add_link_arguments(parser)
    add_rerun_arguments(parser)


def description(robot) -> dict:
    """The robot's fields of the hello (fastslam.net.wire.robot_fields), JSON-ready."""
    from fastslam.net import wire

    return {
        k: v.tolist() if hasattr(v, "tolist") else v for k, v in wire.robot_fields(robot).items()
    }


def handle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.apps import cli
    from fastslam.apps.cli import association_of, energy_text, load_prior, load_source
    from fastslam.core.config import FilterConfig
    from fastslam.net.keys import check_map_name, check_name
    from robot_agent.service import run, run_onboard
    from robot_agent.session import SessionRefused

    setup_logging(args.verbose)
    keep_freed_memory()  # MB-sized buffers every frame (fastslam.apps.memory)
    if args.realtime_factor < 0:
        parser.error("--realtime-factor must be >= 0")
    if not args.robot_cpu_factor >= 1:
        parser.error("--robot-cpu-factor must be >= 1")
    try:
        check_name(args.robot_id)
    except ValueError as exc:
        parser.error(str(exc))
    recording = load_source(args, parser)
    if args.print_description:
        print(json.dumps(description(recording.robot), indent=2))
        return 0
    cli.check_site(args, parser)
    if args.site is not None and args.policy == "onboard":
        parser.error("--site needs the cloud (the site's map is the mapper's)")
    prior = load_prior(args, parser)  # checked here, whichever computer runs the filter
    if prior is not None:
        try:
            check_map_name(args.prior_map.name)
        except ValueError as exc:
            parser.error(str(exc))
    link = link_config(args, parser)
    try:
        onboard_cfg = FilterConfig(
            particles=args.onboard_particles,
            seed=args.seed if args.filter_seed is None else args.filter_seed,
            association=association_of(args),
            **gate_overrides(args),  # the source's own gates (VICTORIA_FILTER), if any
        )
    except ValueError as exc:
        parser.error(str(exc))
    if args.policy in ("deadline", "energy") and not (args.deadline_ms or 0) > 0:
        parser.error(f"--policy {args.policy} needs --deadline-ms D > 0")
    if not 0 <= args.miss_target < 1:
        parser.error("--miss-target must be in [0, 1)")
    profile = power_profile(args, parser)
    if args.policy == "energy" and profile is None:
        parser.error("--policy energy needs --power-profile NAME|FILE")
    deadline_s = None if args.deadline_ms is None else args.deadline_ms / 1e3
    # Poses, latencies and decisions are logged live; the trajectories when the run ends.
    viz = open_rerun(args, parser)
    with stop_on_signals(threading.Event()) as stop:

        def onboard(cloud_refused: str | None = None):
            return run_onboard(
                recording,
                onboard_cfg,
                args.realtime_factor,
                args.robot_cpu_factor,
                args.out,
                stop,
                args.robot_id,
                viz,
                prior,
                cloud_refused=cloud_refused,
                power_profile=profile,
            )

        if args.policy == "onboard":
            done = onboard()
        else:
            try:
                done = run(
                    recording,
                    args.robot_id,
                    args.connect,
                    args.realtime_factor,
                    args.out,
                    stop,
                    args.config,
                    args.resend_s,
                    uplink=link,
                    downlink=link,
                    link_seed=args.link_seed,
                    cpu_factor=args.robot_cpu_factor,
                    viz=viz,
                    deadline_s=deadline_s,
                    fallback_cfg=onboard_cfg if args.policy in ("deadline", "energy") else None,
                    prior_map=args.prior_map,
                    resume=args.resume,
                    power_profile=profile,
                    energy_policy=args.policy == "energy",
                    miss_target=args.miss_target,
                    site=args.site,
                )
            except SessionRefused as exc:
                print(f"{args.robot_id}: the cloud refused the session: {exc}", file=sys.stderr)
                if args.policy not in ("deadline", "energy"):
                    if viz is not None:
                        viz.close()
                    return 1
                # The deadline and energy policies promise a pose by the deadline: onboard.
                print(f"{args.robot_id}: running onboard instead", file=sys.stderr)
                done = onboard(cloud_refused=str(exc))
    if viz is not None:
        from fastslam.apps.viz import energy_series, log_robot_run, send_series

        if done is not None:
            viz.put(log_robot_run, args.robot_id, done.result)
            if profile is not None:
                viz.put(send_series, energy_series(args.robot_id, done.latency))
        viz.close()
    if done is None:
        print("robot stopped before the end of its run")
        return 130
    m = done.metrics
    print(
        f"{args.robot_id}: {len(recording.frames)} frames, "
        f"ATE {m.get('ate_rmse_m', float('nan')):.3f} m, "
        f"latency p50 {m['latency_p50_ms']:.2f} ms p95 {m['latency_p95_ms']:.2f} ms "
        f"(observation frames p50 {m['obs_latency_p50_ms']:.2f} ms)"
        + (f" -> {args.out}" if args.out else "")
        + energy_text(m)
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="robot_agent", description=__doc__)
    add_arguments(parser)
    return handle(parser.parse_args(argv), parser)


if __name__ == "__main__":
    raise SystemExit(main())
