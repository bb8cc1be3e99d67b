"""Selective repeat: the frames whose pose is not back go again (resend_overdue), and the
wait until every pose is back (await_poses)."""

from __future__ import annotations

import logging
import threading

from robot_agent.link import MAX_BACKOFF_DOUBLINGS, CloudLink

log = logging.getLogger("robot_agent")

# From PROBE_AFTER_ROUNDS quiet resend rounds on, the robot asks the tracker where it has the
# session.
PROBE_AFTER_ROUNDS = 2
RESEND_BURST = 32  # frames sent again at one timeout, at most


def resend_overdue(link: CloudLink, resend_s: float) -> None:
    """Selective repeat, with one timer on the oldest outstanding frame (as TCP's, RFC 6298):
    when the oldest frame whose pose is not back has not changed for the resend timeout, send
    it again with the outstanding frames after it that were last sent longer ago than that
    (at most RESEND_BURST; the tracker keeps frames that come after a gap, so only lost ones
    need sending), and double the timeout until the oldest changes. A cloud that is slow
    rather than lossy therefore sees a few resends, not a storm; after PROBE_AFTER_ROUNDS
    rounds the robot asks the tracker where it has the session, and a tracker that lacks
    frames (it restarted) gets every one from the frame it names."""
    welcome = link.prober.take() if link.prober is not None else None
    if welcome is not None:
        link.welcome = welcome
        log.info("the tracker takes frame %d next: sending from there", welcome["next_seq"])
        link.rewind(welcome["next_seq"])
    if not link.outstanding:
        return
    now = link.now()
    oldest = min(link.outstanding)
    if oldest != link.timer_seq:  # progress: the timer starts again
        link.timer_seq, link.timer_t, link.quiet_rounds = oldest, now, 0
    timeout_s = link.resend_after_s(resend_s)
    if now - link.timer_t <= timeout_s:
        return
    base_s = timeout_s / 2 ** min(link.quiet_rounds, MAX_BACKOFF_DOUBLINGS)
    link.quiet_rounds += 1
    link.timer_t = now
    if link.quiet_rounds >= PROBE_AFTER_ROUNDS and link.prober is not None:
        link.prober.ask()
    due = [
        f
        for seq, f in sorted(link.outstanding.items())  # a copy: sending may take poses in
        if seq == oldest or now - link.last_sent[seq] > base_s
    ]
    for frame in due[:RESEND_BURST]:
        link.send(frame)


def await_poses(link: CloudLink, frames, resend_s: float, stop: threading.Event) -> bool:
    """Wait until every frame's pose is back, sending overdue ones again."""
    missing = [f for f in frames if f.seq not in link.poses]
    while missing and not stop.is_set():
        link.drain(0.05)
        resend_overdue(link, resend_s)
        missing = [f for f in missing if f.seq not in link.poses]
    return not missing
