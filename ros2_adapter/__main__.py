"""python -m ros2_adapter (--description FILE | --scenario FILE | --mrclam DIR --robot N |
--victoria DIR) [--robot-id ID] [--namespace NS] [--domain N] [--connect ENDPOINT]: the
adapter that lets a ROS 2 robot on rmw_zenoh use the cloud (ros2_adapter.service)."""

from __future__ import annotations

import argparse
import json
import sys
import threading
from pathlib import Path

import numpy as np

from fastslam.core.config import RobotModel
from fastslam.net import wire
from fastslam.net.transport import stop_on_signals
from fastslam.ros2.node import NodeName


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from fastslam.apps.cli import add_source_arguments
    from fastslam.apps.service_args import add_connection_arguments
    from ros2_adapter.robot import add_ros_arguments

    # The robot's description: from a file, or from a source as `fastslam robot` takes it.
    source = add_source_arguments(parser, max_time=False)
    source.add_argument(
        "--description",
        type=Path,
        help="the robot's motion and sensor description (JSON, as `fastslam robot ... "
        "--print-description` writes it)",
    )
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (scenario)")
    add_connection_arguments(parser)
    add_ros_arguments(parser)
    parser.add_argument("--resend-s", type=float, default=0.5, help="frame resend timeout")
    parser.add_argument("--map-every-s", type=float, default=0.5, help="publish the map so often")
    parser.add_argument(
        "--hold-s",
        type=float,
        default=0.5,
        help="a frame waits for the other topic at most this long after its own message",
    )
    parser.add_argument(
        "--frame-rate-hz",
        type=float,
        default=0.0,
        help="frames a second, for admission (0: unknown)",
    )
    parser.add_argument(
        "--site",
        default=None,
        help="a site's map kept by the mapper: start from it, and merge the run's map into it "
        "when the adapter stops",
    )


def description_model(path: Path) -> RobotModel:
    """The RobotModel in a description file, checked as the cloud checks a hello."""
    try:
        fields = json.loads(Path(path).read_text())
        if not isinstance(fields, dict):
            raise ValueError("not a JSON object")
        for name in ("control_std", "initial_pose"):  # arrays on the wire
            if name in fields:
                fields[name] = np.asarray(fields[name], dtype=np.float64)
        fields = {**fields, "robot": "description", "resume": False, "frame_rate_hz": 0.0}
        fields = {**wire.prior_fields(), "site": "", **fields}
        return wire.robot_from(wire.decode(wire.encode("hello", fields), "hello"))
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"{path}: not a robot description: {exc}") from None


def robot_model(args: argparse.Namespace, parser: argparse.ArgumentParser) -> RobotModel:
    if args.description is not None:
        try:
            return description_model(args.description)
        except ValueError as exc:
            parser.error(str(exc))
    from fastslam.apps.cli import load_source

    args.max_time_s = 1.0  # only the robot's description is needed from the source
    return load_source(args, parser).robot


def handle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.apps.memory import keep_freed_memory
    from fastslam.apps.service_args import setup_logging
    from robot_agent.session import SessionRefused
    from ros2_adapter.service import run

    setup_logging(args.verbose)
    keep_freed_memory()  # MB-sized buffers every frame (fastslam.apps.memory)
    robot = robot_model(args, parser)
    if args.site is not None:
        from fastslam.net.keys import check_name

        try:
            check_name(args.site, "site name")
        except ValueError as exc:
            parser.error(f"--site: {exc}")
    name = NodeName(args.domain, args.namespace or f"/{args.robot_id}", "fastslam_cloud")
    with stop_on_signals(threading.Event()) as stop:
        try:
            run(
                robot,
                args.robot_id,
                name,
                args.connect,
                args.config,
                stop,
                args.resend_s,
                args.map_every_s,
                args.hold_s,
                args.frame_rate_hz,
                args.site,
            )
        except SessionRefused as exc:
            print(f"{args.robot_id}: the cloud refused the session: {exc}", file=sys.stderr)
            return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ros2_adapter", description=__doc__)
    add_arguments(parser)
    return handle(parser.parse_args(argv), parser)


if __name__ == "__main__":
    raise SystemExit(main())
