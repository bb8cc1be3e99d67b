"""The stream loop: frames sent at the sensor's pace (or in lock-step), each decided on when
there is a deadline, overdue ones sent again."""

from __future__ import annotations

import threading
import time

from fastslam.core.frames import Recording
from robot_agent.decider import Decider
from robot_agent.link import CloudLink
from robot_agent.resend import await_poses, resend_overdue


def stream(
    link: CloudLink,
    recording: Recording,
    factor: float,
    resend_s: float,
    stop: threading.Event,
    decider: Decider | None = None,
    start_at: int = 0,
) -> bool:
    """Send frames `start_at` onwards, paced; True once every frame has its pose."""
    frames = recording.frames
    if any(f.seq != i for i, f in enumerate(frames)):
        raise ValueError("frames must be numbered 0, 1, 2, ... in order")
    t_first = frames[start_at].t_s if start_at < len(frames) else 0.0
    origin = link.now()
    for i, frame in list(enumerate(frames))[start_at:]:
        if stop.is_set():
            return False
        watched = None  # what a quiet robot waits for (robot_agent.decider.Decider.quiet)
        if factor > 0:
            due = origin + (frame.t_s - t_first) / factor
            watched = None if decider is None else decider.quiet()
            if watched is not None:
                link.idle(due, stop, watched)
            while (wait := due - link.now()) > 0 and not stop.is_set():
                link.drain(wait)
        link.begin(frame.seq)
        if decider is None or decider.send_now(link, frames, i):
            link.send(frame)
        if decider is not None:
            decider.decide(link, frames, i, stop)
        elif factor == 0:
            await_poses(link, frames[i : i + 1], resend_s, stop)
        if watched is None:  # (a quiet robot takes in what came at the next frame's start)
            link.drain(0.0)
        resend_overdue(link, resend_s)
    end_s = link.now()
    if decider is not None:
        decider.flush(link)  # frames it kept back (the energy policy's) go now
    done = await_poses(link, frames, resend_s, stop)
    # The run's end, for its energy: the last frame's span ends with the loop, and its CPU
    # holds what came after, the kept-back frames sent and the last poses taken in (their
    # bytes count in it too), so that no work done for the run goes uncounted.
    link.loop_end = (end_s, time.process_time())
    return done
