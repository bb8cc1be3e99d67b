"""The umbrella command line: `fastslam run ...` (more subcommands join as services land)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from fastslam.config import FilterConfig
from fastslam.frames import Recording


def add_source_arguments(parser: argparse.ArgumentParser) -> None:
    """--scenario FILE | --mrclam DIR --robot N, shared by every command that drives a robot."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--scenario", type=Path, help="scenario JSON file (simulated robot)")
    source.add_argument("--mrclam", type=Path, help="UTIAS MRCLAM dataset directory")
    parser.add_argument("--robot", type=int, help="MRCLAM robot number 1-5 (with --mrclam)")
    parser.add_argument(
        "--max-time-s", type=float, default=None, help="use only the first seconds of the source"
    )


def add_filter_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--particles", type=int, default=100, help="number of particles")
    parser.add_argument("--seed", type=int, default=0, help="random seed (simulation and filter)")
    parser.add_argument("--association", choices=("known", "unknown"), default="known")


def load_source(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Recording:
    """The recording named by --scenario or --mrclam/--robot; parser errors name the cause."""
    if args.scenario is not None:
        if args.robot is not None:
            parser.error("--robot goes with --mrclam, not --scenario")
        from fastslam.scenario import ScenarioError, load_scenario
        from fastslam.simulator import simulate

        try:
            scenario = load_scenario(args.scenario)
        except ScenarioError as exc:
            parser.error(f"{args.scenario}: {exc}")
        return simulate(scenario, args.seed, max_time_s=args.max_time_s)
    if args.robot is None:
        parser.error("--mrclam needs --robot N")
    from fastslam.mrclam import load_mrclam

    try:
        recording = load_mrclam(args.mrclam, args.robot)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    if args.max_time_s is not None:
        from fastslam.mrclam import truncate

        recording = truncate(recording, args.max_time_s)
    return recording


def filter_config(args: argparse.Namespace, parser: argparse.ArgumentParser) -> FilterConfig:
    try:
        return FilterConfig(particles=args.particles, seed=args.seed, association=args.association)
    except ValueError as exc:
        parser.error(str(exc))


def cmd_run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.runner import run_filter, write_outputs

    recording = load_source(args, parser)
    cfg = filter_config(args, parser)
    result = run_filter(recording, cfg)
    summary = write_outputs(args.out, result)
    print(
        f"{recording.name}: {summary['steps']} steps, {cfg.particles} particles, "
        f"ATE {summary['ate_rmse_m']:.3f} m, landmarks {summary['landmarks_mapped']} "
        f"(RMSE {summary['landmark_rmse_m']:.3f} m), {summary['wall_s']:.1f} s -> {args.out}"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fastslam", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run FastSLAM 2.0 onboard (offline) over a source")
    add_source_arguments(run)
    add_filter_arguments(run)
    run.add_argument("--out", type=Path, default=Path("out/run"), help="output directory")
    run.set_defaults(handler=cmd_run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    return args.handler(args, parser)


if __name__ == "__main__":
    sys.exit(main())
