"""A robot started again (`--resume`) takes the poses of the frames the tracker already has."""

from __future__ import annotations

import numpy as np

from fastslam.net import keys
from fastslam.net.transport import Refused, request_until
from robot_agent.link import CloudLink, PoseRecord
from robot_agent.session import SessionRefused


def resume_from(session, link: CloudLink, robot_id: str, next_seq: int, stop) -> bool:
    """The cloud's poses of frames 0 .. next_seq - 1 into `link`, page by page (False if
    stopped). Raises SessionRefused if the tracker no longer has them all."""
    seq = 0
    while seq < next_seq:
        try:
            msg = request_until(
                session,
                keys.pose(robot_id),
                b"",
                "poses",
                stop,
                what="the earlier poses",
                parameters=f"from={seq}&count={min(2000, next_seq - seq)}",
            )
        except Refused as exc:
            raise SessionRefused(f"cannot resume: {exc}") from None
        if msg is None:
            return False
        if msg["seq"].size == 0 or msg["seq"][0] != seq:
            raise SessionRefused(f"cannot resume: the tracker sent poses from {msg['seq'][:1]}")
        for i, s in enumerate(msg["seq"]):
            link.poses[int(s)] = PoseRecord(
                msg["mean"][i],
                msg["cov"][i],
                msg["map_term"][i],
                np.nan,
                msg["tracker_s"][i],
                msg["workers_s"][i],
                msg["map_wait_s"][i],
                int(msg["map_seq"][i]),
                bool(msg["resampled"][i]),
            )
        seq = int(msg["seq"][-1]) + 1
    link.newest_pose = next_seq - 1
    return True
