"""The adapter: the cloud's robot side for a ROS 2 robot on rmw_zenoh.

It is a ROS 2 node to the robot (fastslam.ros2.node): it subscribes to the robot's odometry
(`NS/odom`, nav_msgs/msg/Odometry) and landmark observations (`NS/landmarks`,
fastslam_msgs/msg/RangeBearingArray), turns them into frames in time order
(fastslam.ros2.frames.FrameAssembler), and feeds the cloud as `robot_agent` does (the same
hello, frames, selective repeat and poses: robot_agent.link.CloudLink). Each pose that
comes back is published as `NS/fastslam/pose` (geometry_msgs/msg/PoseWithCovarianceStamped,
stamped with its frame's time); the map, every `map_every_s`, as `NS/fastslam/map`
(visualization_msgs/msg/MarkerArray, stamped with the newest frame whose observations it
holds, and never behind the poses published). Both are transient local with depth 1, so RViz
started late still shows them.

The robot's motion and sensor description (what the hello carries) is given, not read from
ROS: `fastslam ros2 --description FILE`, or the source options of `fastslam robot`.
Bad ROS input (no attachment, truncated CDR, NaN, a stamp out of its topic's order) is
rejected, counted and logged, and the run goes on.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import zenoh

from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.consider import applies
from fastslam.core.frames import Frame
from fastslam.net import keys, wire
from fastslam.net.transport import Counters, Inbox, client_config, reject
from fastslam.ros2.estimates import map_message, pose_message
from fastslam.ros2.frames import FrameAssembler, RosInputError, observations, odometry_control
from fastslam.ros2.node import NodeName, RosNode
from fastslam.ros2.rmw import AttachmentError, QoS
from fastslam.ros2.types import (
    MARKER_ARRAY,
    ODOMETRY,
    POSE_WITH_COVARIANCE_STAMPED,
    RANGE_BEARING_ARRAY,
    RosDecodeError,
    RosTypes,
)
from robot_agent.link import CloudLink
from robot_agent.maps import MERGE_TIMEOUT_S, map_pages, merge_into_site, sighted_error
from robot_agent.resend import resend_overdue
from robot_agent.session import hello_until_welcome

log = logging.getLogger("ros2_adapter")

INPUT_QOS = QoS(depth=10)
LATCHED = QoS(transient_local=True, depth=1)
POSE_TOPIC = "fastslam/pose"
MAP_TOPIC = "fastslam/map"
TIMERS_S = 0.01  # the longest the loop sleeps with nothing in: the hold and resend timers


class Adapter:
    """One robot's adapter: ROS in, cloud frames out, cloud poses and map back to ROS."""

    def __init__(self, session, types: RosTypes, node: RosNode, robot_id: str, counters):
        self.session, self.types, self.node, self.robot_id = session, types, node, robot_id
        self.counters = counters
        self.frames: list[Frame] = []
        self.assembler = FrameAssembler()
        # One queue for the ROS inputs and the cloud's poses, so that whichever comes first
        # wakes the adapter (two queues polled in turn cost up to a poll each way per frame).
        self.inbox = Inbox()
        self.link = CloudLink(session, robot_id, self.frames, counters, inbox=self.inbox)
        self.published = 0  # poses published up to (not including) this seq
        self.observed_published = -1  # the newest frame with observations whose pose is out
        self.arrivals: deque[tuple[float, int]] = deque()  # (monotonic s, stamp ns) of inputs
        self.early_counted = 0  # of assembler.dropped_early
        self.pose_pub = node.publisher(POSE_TOPIC, POSE_WITH_COVARIANCE_STAMPED, LATCHED)
        self.map_pub = node.publisher(MAP_TOPIC, MARKER_ARRAY, LATCHED)
        self.keys = {
            "odom": node.subscriber(
                "odom", ODOMETRY, self.inbox.callback("odom"), INPUT_QOS, any_type=True
            ),
            "landmarks": node.subscriber(
                "landmarks",
                RANGE_BEARING_ARRAY,
                self.inbox.callback("landmarks"),
                INPUT_QOS,
                any_type=True,
            ),
        }

    def take(self, tag: str, sample) -> None:
        """One ROS sample into the assembler; its complete frames to the cloud."""
        key = self.keys[tag]
        try:
            got = str(sample.key_expr)
            if got != key:  # another type, or another definition of it (its hash)
                raise RosInputError(
                    "type "
                    + "/".join(got.split("/")[-2:])
                    + " is not "
                    + "/".join(key.split("/")[-2:])
                )
            typename = ODOMETRY if tag == "odom" else RANGE_BEARING_ARRAY
            _, msg = self.node.decode(sample, typename)
            if tag == "odom":
                t_ns, control = odometry_control(msg)
                frames = self.assembler.odometry(t_ns, control)
            else:
                t_ns, z, ids = observations(msg)
                frames = self.assembler.observations(t_ns, z, ids)
        except (AttachmentError, RosDecodeError, RosInputError) as exc:
            reject(log, self.counters, key, str(exc))
            return
        self.counters.add(f"ros_{tag}")
        early = self.assembler.dropped_early - self.early_counted
        if early:  # before the first odometry: the run had not started
            self.early_counted += early
            self.counters.add("ros_early", early)
            log.info("%d observation message(s) before the first odometry: not used", early)
        self.arrivals.append((time.monotonic(), t_ns))
        self.send(frames)

    def release_held(self, hold_s: float) -> None:
        """Frames whose stamp came more than `hold_s` ago go without the other topic (a
        detector that publishes only when it sees something leaves the landmarks topic
        silent for a while)."""
        cut = None
        now = time.monotonic()
        while self.arrivals and now - self.arrivals[0][0] > hold_s:
            cut = self.arrivals.popleft()[1]
        if cut is not None and self.assembler.pending:
            self.send(self.assembler.flush_until(cut))

    def send(self, frames: list[Frame]) -> None:
        for frame in frames:
            self.frames.append(frame)
            self.link.send(frame)

    def publish_poses(self) -> None:
        """The poses back from the cloud, in frame order (a pose waits for the ones before)."""
        while self.published in self.link.poses:
            seq = self.published
            pr = self.link.poses[seq]
            self.pose_pub.put(
                pose_message(self.types, self.assembler.stamps_ns[seq], pr.mean, pr.cov)
            )
            if self.frames[seq].z.shape[0]:
                self.observed_published = seq
            self.published += 1

    def publish_maps(self, every_s: float, stop: threading.Event) -> None:
        """Every `every_s`, the mapper's map as markers (a thread of its own: a slow map query
        must not hold frames up). The map holds at least every observation whose pose is out
        (the mapper applies records behind the poses), and it is stamped with the newest frame
        whose observations it holds, so a robot knows which map goes with which pose."""
        wait_s = 1.0  # one query at a time, each waited for at most this (the next comes)
        while not stop.wait(every_s):
            got = map_pages(
                self.session,
                self.robot_id,
                f"min_seq={self.observed_published}&wait_s={wait_s}",
                timeout_s=wait_s + 1.0,  # the mapper's refusal, rather than no answer
            )
            stamps = self.assembler.stamps_ns
            # A map after one of this run's records: that frame's stamp (a map the mapper
            # still has of another run, before this session's start reaches it, is not shown).
            if got is not None and 0 <= got[0] < len(stamps):
                record, landmarks = got
                self.map_pub.put(map_message(self.types, stamps[record], landmarks))


def merge_at_stop(
    adapter: Adapter, robot_id: str, site, counters: Counters, cfg: FilterConfig, sensor
) -> None:
    """The run's map (after the newest observation whose pose went out) merged into its site,
    the trajectory of the poses published, and with the consider term (the tracker's `cfg`)
    the inherited error of every landmark the published frames observed, as robot_agent
    sends them; given MERGE_TIMEOUT_S (the adapter is stopping)."""
    published = range(adapter.published)
    poses = [adapter.link.poses[seq].mean for seq in published]
    inherited = None
    if applies(cfg):
        frames = [adapter.frames[seq] for seq in published]
        inherited = sighted_error(frames, adapter.link.poses, sensor)
    give_up = threading.Event()
    timer = threading.Timer(MERGE_TIMEOUT_S, give_up.set)
    timer.start()
    try:
        trajectory = np.array(poses).reshape(-1, 3)
        merged = merge_into_site(
            adapter.session, robot_id, site, adapter.observed_published, trajectory, give_up,
            inherited,
        )  # fmt: skip
    finally:
        timer.cancel()
    if merged is None or isinstance(merged, str):
        counters.add("site_merge_refused")
        log.error("robot %s: the run's map was not merged into site %s: %s", robot_id, site[0],
                  merged or "no answer")  # fmt: skip
        return
    counters.add("site_merged")
    log.info(
        "robot %s: merged into site %s: version %d, %d landmarks (%d added)",
        robot_id, site[0], merged["version"], merged["landmarks"], merged["added"],
    )  # fmt: skip


def run(
    robot: RobotModel,
    robot_id: str = "robot1",
    name: NodeName | None = None,
    connect: str = "tcp/127.0.0.1:7447",
    config_file: Path | None = None,
    stop: threading.Event | None = None,
    resend_s: float = 0.5,
    map_every_s: float = 0.5,
    hold_s: float = 0.5,
    frame_rate_hz: float = 0.0,
    site: str | None = None,
) -> Counters:
    """Serve one ROS 2 robot until `stop`; returns the counters (frames, rejections).

    `hold_s`: a frame waits for the other topic at most this long after its own message came
    (a robot that sees no landmarks may publish none), then goes as it is. `site`: the session
    starts from the site's current map, and when the adapter stops, the map after the newest
    observation whose pose it published is merged into the site (docs/ARCHITECTURE.md, "Site
    maps")."""
    keys.check_name(robot_id)
    stop = stop or threading.Event()
    name = name or NodeName(namespace=f"/{robot_id}")
    counters = Counters()
    types = RosTypes.load()
    config = client_config(connect, config_file)
    # The latched pose and map (transient local) are advanced publishers with a cache, which
    # stamps samples: Zenoh wants timestamping on for that.
    config.insert_json5("timestamping/enabled", "true")
    session = zenoh.open(config)
    node = None
    try:
        description = {
            "robot": robot_id,
            "frame_rate_hz": frame_rate_hz,
            **wire.robot_fields(robot),
            **wire.prior_fields(),
            "site": site or "",
        }
        welcome, prober = hello_until_welcome(session, description, False, stop)
        if welcome is None:
            return counters
        at_site = wire.site_start_from(welcome)
        if site is not None:
            log.info("robot %s: at site %s, from its version %d (%d landmarks)", robot_id, *at_site)
        log.info(
            "robot %s: welcomed (%d particles); ROS node %s in %s, domain %d",
            robot_id, welcome["particles"], name.name, name.namespace, name.domain,
        )  # fmt: skip
        node = RosNode(session, types, name)
        adapter = Adapter(session, types, node, robot_id, counters)
        # A tracker that restarts is found again as robot_agent finds it: after quiet resend
        # rounds a resuming hello asks where it has the session, and the frames go from there.
        adapter.link.prober = prober
        log.info("listening on %s", ", ".join(adapter.keys.values()))
        mapper = threading.Thread(
            target=adapter.publish_maps, args=(map_every_s, stop), daemon=True
        )
        mapper.start()
        while not stop.is_set():
            item = adapter.inbox.get(TIMERS_S)
            while item is not None:
                if item[0] == "pose":
                    adapter.link.arrive(item[1])
                else:
                    adapter.take(item[0], item[1])
                item = adapter.inbox.get(0.0)
            adapter.release_held(hold_s)
            adapter.publish_poses()
            resend_overdue(adapter.link, resend_s)
        mapper.join(timeout=5.0)
        if site is not None:
            cfg = wire.filter_from(welcome)
            merge_at_stop(adapter, robot_id, at_site, counters, cfg, robot.sensor)
        counters.add("frames", len(adapter.frames))
        log.info(
            "stopped after %d frames (%d poses published); counts %s",
            len(adapter.frames), adapter.published, counters.snapshot(),
        )  # fmt: skip
    finally:
        if node is not None:
            node.close()
        session.close()
    return counters
