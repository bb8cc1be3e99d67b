"""Quiet frames' poses (the wire's `frame.quiet`): the tracker keeps each and puts it with the
next frame's that is not quiet, all in one `poses` message in frame order, which the robot's
link takes in as one pose each (cloud_tracker.poses.PoseBook.publish)."""

import threading

import numpy as np

from cloud_tracker.poses import PoseBook
from cloud_tracker.track import Track
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.net import wire
from fastslam.net.transport import Counters
from tests.test_wire import valid_fields


class Puts:
    """A publisher that keeps what it was given."""

    def __init__(self) -> None:
        self.data: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.data.append(data)


def pose(seq: int) -> bytes:
    fields = valid_fields("pose") | {"seq": seq, "mean": np.array([seq, 0.0, 0.0])}
    return wire.encode("pose", fields)


def test_quiet_poses_go_with_the_next_one_in_one_message():
    tr = Track.start("robot_1", RobotModel(), FilterConfig(particles=5), ("", ""))
    book = PoseBook(None, threading.Event(), Counters(), None, {"robot_1": tr}, {})
    puts = book._publishers["robot_1"] = Puts()
    for seq, quiet in ((0, False), (1, True), (2, True), (3, False), (4, False)):
        book.publish(tr, seq, pose(seq), quiet)
    kinds = [wire.decode(d, ("pose", "poses")) for d in puts.data]
    assert [m.kind for m in kinds] == ["pose", "poses", "pose"]
    np.testing.assert_array_equal(kinds[1]["seq"], [1, 2, 3])
    np.testing.assert_array_equal(kinds[1]["mean"][:, 0], [1.0, 2.0, 3.0])
    assert [kinds[0]["seq"], kinds[2]["seq"]] == [0, 4]
    assert not tr.quiet_poses and sorted(tr.recent_poses) == [0, 1, 2, 3, 4]  # each kept


class _Session:
    """What CloudLink declares on a session, for the link alone (no network)."""

    def declare_subscriber(self, key, callback):
        return object()

    def declare_publisher(self, key, **kwargs):
        return Puts()


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = type("Payload", (), {"to_bytes": lambda _self: data})()


def test_the_robot_takes_a_poses_message_in_as_one_pose_each():
    from fastslam.core.frames import Frame
    from robot_agent.link import CloudLink

    frames = [Frame.make(k, 0.025 * k, 0.025, [1.0, 0.0], np.zeros((0, 2)), []) for k in range(3)]
    link = CloudLink(_Session(), "robot_1", frames, Counters())
    for frame, quiet in zip(frames, (True, True, False), strict=True):
        link.send(frame, urgent=False, quiet=quiet)
    assert link.quiet == {0, 1}
    tr = Track.start("robot_1", RobotModel(), FilterConfig(particles=5), ("", ""))
    book = PoseBook(None, threading.Event(), Counters(), None, {"robot_1": tr}, {})
    puts = book._publishers["robot_1"] = Puts()
    for frame, quiet in zip(frames, (True, True, False), strict=True):
        book.publish(tr, frame.seq, pose(frame.seq), quiet)
    (data,) = puts.data
    link._take(_Sample(data), link.now())
    assert sorted(link.poses) == [0, 1, 2] and not link.outstanding and link.newest_pose == 2
    assert link.srtt_s is not None  # sampled from frame 2 alone: the quiet ones waited
    assert len(link.received_bytes) == 1  # one message on the radio
