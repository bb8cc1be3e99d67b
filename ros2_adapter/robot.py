"""A replaying ROS 2 robot, to try the adapter without one (docs/operations.md, "A ROS 2
robot"): it publishes a recording (scenario, MRCLAM or Victoria Park) as a ROS 2 robot on
rmw_zenoh would: its odometry on `NS/odom` and its landmark observations on `NS/landmarks` (a
message every frame, empty where nothing is seen), with rmw_zenoh's keys, tokens, attachments
and CDR; it takes the adapter's poses from `NS/fastslam/pose` and map from `NS/fastslam/map`,
and writes the usual output files (estimate.tum, groundtruth.tum, map.json, metrics.json).

It waits to publish until the adapter's subscriptions show in the ROS graph (their MS
tokens). Lock-step (`realtime_factor` 0) sends a frame once the pose of the one before is
back; X > 0 paces the frames at X times real time.

    python -m ros2_adapter.robot --scenario FILE [--robot-id ID] [--out DIR] [--connect EP]
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from fastslam.core.config import FilterConfig
from fastslam.core.estimate import MapEstimate
from fastslam.core.frames import Recording
from fastslam.evaluation import energy
from fastslam.evaluation.runner import RunResult, write_outputs
from fastslam.net.transport import Inbox, open_client, payload_bytes, stop_on_signals
from fastslam.ros2.estimates import map_of, pose_of
from fastslam.ros2.frames import (
    ns_of,
    observations_message,
    odometry_message,
    recording_messages,
)
from fastslam.ros2.node import NodeName, RosNode
from fastslam.ros2.rmw import ADMIN_SPACE, AttachmentError, mangle
from fastslam.ros2.types import (
    MARKER_ARRAY,
    ODOMETRY,
    POSE_WITH_COVARIANCE_STAMPED,
    RANGE_BEARING_ARRAY,
    RosDecodeError,
    RosTypes,
)
from ros2_adapter.service import INPUT_QOS, LATCHED, MAP_TOPIC, POSE_TOPIC

log = logging.getLogger("ros2_adapter.robot")


def wait_for_subscribers(session, name: NodeName, topics: list[str], stop, timeout_s: float):
    """Until an MS token of every topic (fully qualified) is in the graph; False if not."""
    want = {mangle(name.topic(t)) for t in topics}
    deadline = time.monotonic() + timeout_s
    while not stop.is_set() and time.monotonic() < deadline:
        seen = set()
        for reply in session.liveliness().get(f"{ADMIN_SPACE}/{name.domain}/**", timeout=1.0):
            if reply.ok is None:
                continue
            parts = str(reply.ok.key_expr).split("/")
            if len(parts) > 10 and parts[5] == "MS":
                seen.add(parts[9])
        if want <= seen:
            return True
        stop.wait(0.1)
    return False


def run(
    recording: Recording,
    robot_id: str = "robot1",
    name: NodeName | None = None,
    connect: str = "tcp/127.0.0.1:7447",
    config_file: Path | None = None,
    realtime_factor: float = 0.0,
    out_dir: Path | None = None,
    association: str = "known",
    stop: threading.Event | None = None,
    timeout_s: float = 60.0,
    profile=None,
) -> dict | None:
    """Replay `recording`; the metrics (also written to `out_dir`), or None if stopped or a
    pose did not come within `timeout_s`. `profile` (fastslam.evaluation.energy.PowerProfile):
    count the robot's energy from the bytes it put and took and its process's CPU time per
    frame (docs/energy.md), into the metrics and energy.csv."""
    if realtime_factor < 0:
        raise ValueError(f"realtime factor must be >= 0, got {realtime_factor}")
    stop = stop or threading.Event()
    name = name or NodeName(namespace=f"/{robot_id}", name="fastslam_replay")
    types = RosTypes.load()
    session = open_client(connect, config_file, stop)
    node = RosNode(session, types, name)
    try:
        odom = node.publisher("odom", ODOMETRY, INPUT_QOS)
        landmarks = node.publisher("landmarks", RANGE_BEARING_ARRAY, INPUT_QOS)
        inbox = Inbox()
        node.subscriber(POSE_TOPIC, POSE_WITH_COVARIANCE_STAMPED, inbox.callback("pose"), LATCHED)
        node.subscriber(MAP_TOPIC, MARKER_ARRAY, inbox.callback("map"), LATCHED)
        if not wait_for_subscribers(session, name, ["odom", "landmarks"], stop, timeout_s):
            log.error("no adapter subscribes to %s within %.0f s", name.topic("odom"), timeout_s)
            return None
        frames = recording.frames
        seq_of = {ns_of(f.t_s): f.seq for f in frames}
        poses: dict[int, tuple] = {}
        latest_map: list[tuple[int, MapEstimate]] = []  # (stamp ns, map) of the newest
        # Per frame, for its energy: when it started, the process's CPU by then, bytes.
        began_s, began_cpu_s = [0.0] * len(frames), [0.0] * len(frames)
        bytes_up, bytes_down = [0] * len(frames), [0] * len(frames)
        current = None  # the frame whose messages are going out

        def take(timeout: float) -> None:
            item = inbox.get(timeout)
            while item is not None:
                tag, sample = item[0], item[1]
                bytes_down[current or 0] += len(payload_bytes(sample))
                typename = POSE_WITH_COVARIANCE_STAMPED if tag == "pose" else MARKER_ARRAY
                try:
                    _, msg = node.decode(sample, typename)
                except (AttachmentError, RosDecodeError) as exc:
                    log.warning("rejected %s: %s", tag, exc)
                else:
                    if tag == "pose":
                        t_ns, mean, cov = pose_of(msg)
                        if t_ns in seq_of:
                            poses[seq_of[t_ns]] = (mean, cov)
                    else:
                        latest_map[:] = [map_of(msg)]
                item = inbox.get(0.0)

        def wait_pose(seq: int) -> bool:
            until = time.monotonic() + timeout_s
            while seq not in poses and not stop.is_set() and time.monotonic() < until:
                take(0.05)
            return seq in poses

        start = time.perf_counter()
        for msg in recording_messages(frames, every_frame=True):
            k = seq_of.get(msg[1])  # None: the first odometry, at the run's start
            if k is not None and k != current:  # frame k's first message: pace, or lock-step
                if realtime_factor > 0:
                    due = start + (frames[k].t_s - frames[0].t_s) / realtime_factor
                    while (wait := due - time.perf_counter()) > 0 and not stop.is_set():
                        take(wait)
                elif k and not wait_pose(k - 1):
                    log.error("no pose of frame %d within %.0f s", k - 1, timeout_s)
                    return None
                current = k
                began_s[k], began_cpu_s[k] = time.perf_counter() - start, time.process_time()
            if msg[0] == "odom":
                sent = odom.put(odometry_message(types, msg[1], msg[2]))
            else:
                sent = landmarks.put(observations_message(types, msg[1], msg[2], msg[3]))
            bytes_up[current or 0] += sent
            take(0.0)
        if not wait_pose(len(frames) - 1) or any(f.seq not in poses for f in frames):
            log.error("poses missing: %d of %d back", len(poses), len(frames))
            return None
        wall_s = time.perf_counter() - start
        end_cpu_s = time.process_time()
        # The map that holds the last observations: stamped with their frame's time (the
        # adapter publishes every map_every_s; the mapper applies records behind the poses).
        observed = [f for f in frames if f.z.shape[0]]
        if not observed:  # nothing seen, nothing mapped
            latest_map[:] = [(0, MapEstimate.empty())]
        last_ns = ns_of(observed[-1].t_s) if observed else 0

        def final_map() -> bool:
            return bool(latest_map) and latest_map[0][0] >= last_ns

        until = time.monotonic() + timeout_s
        while not final_map() and time.monotonic() < until and not stop.is_set():
            take(0.1)
        if not final_map():
            log.error("no map holds the observations of %d ns within %.0f s", last_ns, timeout_s)
            return None
    finally:
        node.close()
        session.close()
    means = np.array([poses[f.seq][0] for f in frames])
    covs = np.array([poses[f.seq][1] for f in frames])
    lm = latest_map[0][1]
    result = RunResult(
        recording,
        FilterConfig(association=association),
        np.array([f.t_s for f in frames]),
        means,
        covs,
        lm,
        0,
        wall_s,
    )
    # A ROS 2 robot does not learn the cloud's filter: those metrics are unknown here.
    unknown = {"particles": None, "seed": None, "resamples": None}
    extra = {"mode": "ros2", "robot_id": robot_id, "steps": len(frames), **unknown}
    rows = []
    if profile is not None:
        spans = energy.frame_spans_s(began_s, wall_s)
        cpu = energy.frame_spans_s(began_cpu_s, end_cpu_s)
        usages = [
            energy.FrameUsage(w, c, u, d)
            for w, c, u, d in zip(spans, cpu, bytes_up, bytes_down, strict=True)
        ]
        energies = energy.account(profile, usages)
        extra |= energy.energy_summary(profile, energies, math.fsum(spans))
        rows = [
            {"seq": f.seq, "t_s": f.t_s, **energy.energy_columns(u, e)}
            for f, u, e in zip(frames, usages, energies, strict=True)
        ]
    if out_dir is None:
        return extra
    if rows:
        energy.write_energy_csv(Path(out_dir) / "energy.csv", rows)
    return write_outputs(out_dir, result, extra)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from fastslam.apps.cli import add_source_arguments
    from fastslam.apps.service_args import add_connection_arguments, add_power_profile_argument

    add_source_arguments(parser)
    add_connection_arguments(parser)
    add_ros_arguments(parser)
    parser.add_argument("--seed", type=int, default=0, help="simulation seed (scenario)")
    parser.add_argument(
        "--realtime-factor",
        type=float,
        default=0.0,
        help="X > 0: X times real time; 0: lock-step (each frame once the pose before is back)",
    )
    parser.add_argument("--out", type=Path, default=None, help="write the run's files here")
    parser.add_argument("--timeout-s", type=float, default=60.0, help="wait for a pose so long")
    parser.add_argument(
        "--association",
        choices=("known", "unknown"),
        default=None,
        help="the cloud's association, to score the map (default: the source's)",
    )
    add_power_profile_argument(parser)


def add_ros_arguments(parser: argparse.ArgumentParser) -> None:
    """--robot-id, --namespace, --domain (both sides)."""
    parser.add_argument("--robot-id", default="robot1", help="the robot's key chunk in the cloud")
    parser.add_argument("--namespace", default=None, help="ROS namespace (default /ROBOT_ID)")
    parser.add_argument(
        "--domain",
        type=int,
        default=int(os.environ.get("ROS_DOMAIN_ID", "0")),
        help="ROS domain id (default: ROS_DOMAIN_ID, else 0)",
    )


def handle(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from fastslam.apps.cli import association_of, load_source
    from fastslam.apps.service_args import power_profile, setup_logging

    setup_logging(args.verbose)
    recording = load_source(args, parser)
    name = NodeName(args.domain, args.namespace or f"/{args.robot_id}", "fastslam_replay")
    with stop_on_signals(threading.Event()) as stop:
        metrics = run(
            recording,
            args.robot_id,
            name,
            args.connect,
            args.config,
            args.realtime_factor,
            args.out,
            association_of(args),
            stop,
            args.timeout_s,
            power_profile(args, parser),
        )
    if metrics is None:
        return 1
    log.info("%d poses back -> %s", metrics["steps"], args.out)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ros2_adapter.robot", description=__doc__)
    add_arguments(parser)
    return handle(parser.parse_args(argv), parser)


if __name__ == "__main__":
    sys.exit(main())
