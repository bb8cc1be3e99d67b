"""Which estimate the robot uses for each frame: the cloud's, or the onboard fallback's when
the cloud's is not back by the deadline (robot_agent.deadline)."""

from __future__ import annotations

import threading

import numpy as np

from robot_agent.deadline import Fallback
from robot_agent.link import CloudLink


class Decider:
    """Which estimate the robot uses for each frame (robot_agent.deadline explains the
    `deadline` policy); with the `cloud` policy, always the cloud's, however late."""

    name = "deadline"

    def __init__(self, deadline_s: float | None, fallback: Fallback | None) -> None:
        self.deadline_s = deadline_s
        self.fallback = fallback
        self.used: dict[int, tuple[np.ndarray, np.ndarray, str, float]] = {}

    def send_now(self, link: CloudLink, frames, i: int) -> bool:
        """Whether frame i goes to the cloud now (the energy policy may keep it back)."""
        return True

    def flush(self, link: CloudLink) -> None:
        """Send what was kept back (nothing, here)."""

    def quiet(self):
        """Until the next frame: None to take the cloud's poses in as they come (this policy
        may need the next one at once), or else the frames whose round trips are being
        measured, for which alone the robot wakes (CloudLink.idle)."""
        return None

    def summary(self) -> dict:
        """The policy's own figures for the metrics (none, here)."""
        return {}

    def decide(self, link: CloudLink, frames, i: int, stop: threading.Event) -> None:
        self.wait_then_fall_back(link, frames, i, stop, link.sent[frames[i].seq])

    def wait_then_fall_back(
        self, link: CloudLink, frames, i: int, stop, sent: float, expected_s: float | None = None
    ) -> None:
        """Wait for the cloud's pose of frame i until the fallback must start to be ready by
        the deadline; then the cloud's pose if it is back, else the fallback's estimate.
        `expected_s`: the fallback's expected time for it, if already known (None: here)."""
        frame = frames[i]
        fb = self.fallback
        if expected_s is None:
            # Frames after this one are not sent yet, so the newest cloud pose is an earlier
            # one's (or this one's, which ends the wait at once).
            since = fb.at if fb.live else link.newest_pose
            expected_s = fb.expected_s(frames[since + 1 : i + 1])
        # Start the fallback early enough to be ready by the deadline (1 ms to spare).
        until = sent + self.deadline_s - expected_s - 1e-3
        while frame.seq not in link.poses and (wait := until - link.now()) > 0:
            if stop.is_set():
                return
            link.drain(wait)
        if frame.seq in link.poses:
            pr = link.poses[frame.seq]
            self.used[frame.seq] = (pr.mean, pr.cov, "cloud", pr.received_s)
            if link.view is not None:
                link.view.used(frame.seq, frame.t_s, pr.mean, "cloud", pr.received_s - sent)
            fb.sleep()
            return
        self.fall_back(link, frames, i, sent)

    def fall_back(self, link: CloudLink, frames, i: int, began: float) -> None:
        """Frame i's estimate from the onboard fallback, seeded from the newest cloud pose if
        it sleeps. `began`: when the frame's wait began (for its latency in the live view)."""
        frame = frames[i]
        fb = self.fallback
        if not fb.live:
            newest = link.newest_pose  # below frame.seq: its own pose is not back
            if newest < 0:
                init = np.asarray(fb.robot.initial_pose, dtype=float)
                fb.seed(0, init, np.zeros((3, 3)))
                fb.at = -1
            else:
                pr = link.poses[newest]
                fb.seed(newest, pr.mean, pr.cov, pr.map_term)
        est = fb.catch_up(frames[fb.at + 1 : i + 1])
        now = link.now()
        self.used[frame.seq] = (est.mean, est.cov, "onboard", now)
        if link.view is not None:
            link.view.used(frame.seq, frame.t_s, est.mean, "onboard", now - began)
