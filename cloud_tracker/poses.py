"""The tracker's poses: each robot's publisher, the newest pose and the recent ones, and the
pose queries (the newest pose, or a page of earlier ones for a robot that resumes)."""

from __future__ import annotations

import logging
import threading
from urllib.parse import parse_qs

import numpy as np
import zenoh

from cloud_tracker.journal import SessionJournal
from cloud_tracker.track import RECENT_POSES, Track
from fastslam.net import keys, wire
from fastslam.net.membership import Membership
from fastslam.net.transport import Counters, Inbox, reject, reply

log = logging.getLogger("cloud_tracker")


class PoseBook:
    """`tracks` and `journals`: the tracker's own dicts (robot -> Track, SessionJournal)."""

    def __init__(
        self,
        session,
        stop: threading.Event,
        counters: Counters,
        members: Membership | None,
        tracks: dict[str, Track],
        journals: dict[str, SessionJournal],
    ) -> None:
        self.session = session
        self.stop = stop
        self.counters = counters
        self.members = members
        self.tracks = tracks
        self.journals = journals
        self.queries = Inbox()
        self._poses_lock = threading.Lock()
        self._latest: dict[str, bytes] = {}
        self._publishers: dict[str, object] = {}

    def declare(self, robot: str) -> None:
        # Block rather than drop under congestion: a dropped pose costs the robot a resend.
        self._publishers[robot] = self.session.declare_publisher(
            keys.pose(robot), express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )

    def forget(self, robot: str) -> None:
        self._publishers.pop(robot, None)

    def republish(self, robot: str, pose: bytes) -> None:
        self._publishers[robot].put(pose)

    def publish(self, tr: Track, seq: int, pose: bytes, quiet: bool = False) -> None:
        """Put frame `seq`'s pose; a quiet frame's waits for the next one put, and they go
        together as one `poses` message (one message for the robot to take in, not one a
        frame: each costs a robot's CPU)."""
        with self._poses_lock:  # the pose query thread reads both
            tr.remember_pose(seq, pose)
            self._latest[tr.robot] = pose
        if quiet:
            tr.quiet_poses.append(pose)
            return
        if tr.quiet_poses:
            data = poses_message(tr.robot, [*tr.quiet_poses, pose])
            tr.quiet_poses.clear()
            self.counters.add("quiet_poses_sent")
            pose = data
        self._publishers[tr.robot].put(pose)

    def answer_queries(self) -> None:
        while not self.stop.is_set():
            item = self.queries.get(0.2)
            if item is None:
                continue
            _, query = item
            try:
                robot = keys.robot_of(str(query.key_expr))
            except ValueError as exc:
                reply(query, wire.ack(False, str(exc)))
                continue
            if self.members is not None and not self.members.mine(robot):
                query.drop()  # another tracker's robot: it answers
                continue
            params = {k: v[-1] for k, v in parse_qs(str(query.parameters)).items()}
            if "from" in params:
                try:
                    reply(query, self._pose_history(robot, params))
                except (ValueError, wire.WireError) as exc:
                    reject(log, self.counters, str(query.key_expr), str(exc))
                    reply(query, wire.ack(False, str(exc)))
                continue
            with self._poses_lock:
                data = self._latest.get(robot)
            reply(query, data if data is not None else wire.ack(False, f"no pose of {robot}"))

    POSE_PAGE = 2000

    def _pose_history(self, robot: str, params: dict[str, str]) -> bytes:
        """`poses` of frames from..from+count-1 (count at most POSE_PAGE), every one of them
        or a refusal: from the session's journal, or without one the last RECENT_POSES."""
        try:
            lo, count = int(params["from"]), int(params.get("count", self.POSE_PAGE))
        except ValueError:
            raise ValueError(f"pose parameters must be integers: {params}") from None
        if lo < 0 or not 0 < count <= self.POSE_PAGE:
            raise ValueError(f"pose page from={lo} count={count} out of range")
        tr = self.tracks.get(robot)
        if tr is None:
            raise ValueError(f"no session of {robot}")
        hi = min(lo + count, tr.next_seq)
        journal = self.journals.get(robot)
        if journal is not None:
            data = journal.poses(lo, hi)
        else:
            with self._poses_lock:
                data = [tr.recent_poses[s] for s in range(lo, hi) if s in tr.recent_poses]
        if len(data) != max(hi - lo, 0):
            raise ValueError(
                f"poses {lo}..{hi - 1} of {robot} are not all kept here (without --state-dir "
                f"the tracker keeps the last {RECENT_POSES})"
            )
        return poses_message(robot, data)


def poses_message(robot: str, data: list[bytes]) -> bytes:
    """One `poses` message of the `pose` messages `data`, in their order."""
    msgs = [wire.decode(d, "pose") for d in data]
    col = lambda name, dtype=float: np.array([m[name] for m in msgs], dtype=dtype)  # noqa: E731
    return wire.encode(
        "poses",
        {
            "robot": robot,
            "seq": col("seq", np.int64),
            "t_s": col("t_s"),
            "mean": col("mean").reshape(-1, 3),
            "cov": col("cov").reshape(-1, 3, 3),
            "map_term": col("map_term").reshape(-1, 3, 3),
            "map_seq": col("map_seq", np.int64),
            "resampled": col("resampled", bool),
            "tracker_s": col("tracker_s"),
            "workers_s": col("workers_s"),
            "map_wait_s": col("map_wait_s"),
        },
    )
