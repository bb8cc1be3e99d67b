"""The robot's link to the cloud (CloudLink): frames out, poses in, through the emulated
network link when there is one (NetLink), with the round-trip estimate that sets the resend
timeout (robot_agent.resend sends the frames again)."""

from __future__ import annotations

import heapq
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from fastslam.core.rng import Stream
from fastslam.net import keys, wire
from fastslam.net.link import Link, LinkConfig
from fastslam.net.messages import frame_fields
from fastslam.net.transport import Counters, Inbox, payload_bytes, reject
from robot_agent.live_view import LiveView
from robot_agent.session import Prober

log = logging.getLogger("robot_agent")

# Resend rounds with no pose back in between: each doubles the wait before the next, up to
# 2 ** MAX_BACKOFF_DOUBLINGS x resend_s (robot_agent.resend counts the rounds).
MAX_BACKOFF_DOUBLINGS = 3


@dataclass
class NetLink:
    """The emulated link's two directions (fastslam.net.link), each with its own random stream."""

    up: Link
    down: Link

    @staticmethod
    def make(up: LinkConfig, down: LinkConfig, seed: int) -> NetLink | None:
        if up.ideal and down.ideal:
            return None
        return NetLink(Link(up, seed, Stream.LINK_UP), Link(down, seed, Stream.LINK_DOWN))


# A `poses` message's columns that a PoseRecord takes (and the seq).
POSE_COLUMNS = (
    "seq", "t_s", "mean", "cov", "map_term", "tracker_s", "workers_s", "map_wait_s", "map_seq",
    "resampled",
)  # fmt: skip


@dataclass(frozen=True)
class PoseRecord:
    mean: np.ndarray
    cov: np.ndarray  # with the consider term `map_term` (fastslam.core.consider)
    map_term: np.ndarray
    received_s: float
    tracker_s: float
    workers_s: float
    map_wait_s: float
    map_seq: int
    resampled: bool


class CloudLink:
    """The robot's side of the conversation: send frames, collect poses, through the emulated
    network link when there is one.

    The emulation is in-process, on the robot's side: a frame is put on Zenoh when the uplink
    model says it reaches the router, and a pose is taken in when the downlink model says it
    reaches the robot (lost ones never are). In-process rather than a TCP proxy because it
    needs no extra process or port, is exact to the model (a proxy adds its own scheduling),
    and delays only the robot's link, not the cloud's internal traffic.
    """

    def __init__(
        self,
        session,
        robot_id: str,
        frames: list,
        counters: Counters,
        net: NetLink | None = None,
        view: LiveView | None = None,
        inbox: Inbox | None = None,
    ) -> None:
        """`inbox`: the queue the poses arrive on (tag "pose"), when the caller waits on one
        queue for its own inputs too and hands the poses to `arrive` (then it must not call
        `drain`, which takes every item as a pose); a new one of the link's own if None."""
        self.robot_id = robot_id
        self.recording_frames = frames  # frame seq is its index: to send again from a seq
        self.view = view
        self.counters = counters
        self.net = net
        self._up: list[tuple] = []  # (due, order, data, seq, publisher)
        self._down: list[tuple[float, int, object]] = []
        self._held = 0
        self.inbox = Inbox() if inbox is None else inbox
        self.key = keys.pose(robot_id)
        self._sub = session.declare_subscriber(self.key, self.inbox.callback("pose"))
        self._pub = session.declare_publisher(
            keys.frame(robot_id), express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        # Frames that are not waited for (the energy policy's owed ones, sent a few at once):
        # Zenoh may batch them into one write instead of one each.
        self._pub_batched = session.declare_publisher(
            keys.frame(robot_id), express=False, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.t0 = time.monotonic()
        self.poses: dict[int, PoseRecord] = {}
        self.newest_pose = -1  # the highest frame whose cloud pose is back
        self.sent: dict[int, float] = {}
        self.resends: dict[int, int] = {}
        self.outstanding: dict[int, object] = {}  # frames sent whose pose is not back
        self.quiet: set[int] = set()  # frames sent quiet (the wire's `frame`)
        self.last_sent: dict[int, float] = {}
        self.quiet_rounds = 0  # resend rounds since the oldest outstanding frame changed
        self.timer_seq, self.timer_t = -1, 0.0  # the oldest outstanding frame, since when
        # Smoothed round trip and its variation (Jacobson's, as TCP's RFC 6298), from frames
        # sent once (Karn: a resent frame's round trip is ambiguous).
        self.srtt_s: float | None = None
        self.rttvar_s = 0.0
        # When a frame last went again. A frame sent before it may have waited at the tracker
        # behind the lost one (frames after a gap wait for it there), so its round trip is
        # not the link's: sampling it would grow the timeout, which delays the next resend,
        # whose waiters grow it more (at 100 ms each way and 5 % loss, to minutes).
        self.last_resend_s = -math.inf
        self.prober: Prober | None = None
        # The tracker's newest welcome (a tracker that restarted may have opened the session
        # again): the site version the session's maps started from is its.
        self.welcome = None
        # For the robot's energy (docs/energy.md): when each frame began (link time, and the
        # process's CPU time then), and what the radio sent (frames, resends and lost ones
        # included) and took in (poses, map pages), each as (when, bytes): a byte counts in
        # the frame during which it went, whichever frame it carries.
        self.started: dict[int, float] = {}
        self.started_cpu: dict[int, float] = {}
        self.sent_bytes: list[tuple[float, int]] = []
        self.received_bytes: list[tuple[float, int]] = []
        self.loop_end: tuple[float, float] | None = None  # (link time, CPU) the stream ended

    def now(self) -> float:
        return time.monotonic() - self.t0

    def begin(self, seq: int) -> None:
        """Frame `seq` begins now (its energy's span and CPU time start here)."""
        self.started[seq] = self.now()
        self.started_cpu[seq] = time.process_time()

    def send(self, frame, urgent: bool = True, quiet: bool = False) -> None:
        """Send `frame` (again, if it went before); `urgent`: someone waits for its pose (else
        Zenoh may batch it with others); `quiet`: its pose may wait for the next frame's that
        is not quiet (the wire's `frame`; a frame sent again is never quiet)."""
        pub = self._pub if urgent else self._pub_batched
        if frame.seq in self.sent:
            self.resends[frame.seq] = self.resends.get(frame.seq, 0) + 1
            self.counters.add("resent_frames")
            self.last_resend_s = self.now()
            quiet = False
        else:
            self.sent[frame.seq] = self.now()
            self.outstanding[frame.seq] = frame
            if quiet:
                self.quiet.add(frame.seq)
        self.last_sent[frame.seq] = self.now()
        data = wire.encode("frame", frame_fields(frame, self.now(), quiet))
        self.sent_bytes.append((self.now(), len(data)))
        if self.net is None:
            pub.put(data)
            return
        due = self.net.up.send(len(data), self.now())
        if due is None:
            self.counters.add("lost_uplink")
            return
        self._held += 1
        heapq.heappush(self._up, (due, self._held, data, frame.seq, pub))
        self._pump()

    def _pump(self) -> None:
        """Release what the emulated link has delivered by now."""
        if not self._up and not self._down:
            return
        now = self.now()
        while self._up and self._up[0][0] <= now:
            _, _, data, _, pub = heapq.heappop(self._up)
            pub.put(data)
        while self._down and self._down[0][0] <= now:
            due, _, sample = heapq.heappop(self._down)
            self._take(sample, due)

    def _next_due(self) -> float:
        return min((h[0][0] for h in (self._up, self._down) if h), default=np.inf)

    def drain(self, timeout_s: float) -> None:
        """Take the poses that arrived, waiting up to `timeout_s` for the first."""
        if timeout_s <= 0:  # what is there now (every frame, twice): no wait, one pass
            self._pump()
            while (item := self.inbox.get(0.0)) is not None:
                self.arrive(item[1], self.now() - self.inbox.waited_s)
            self._pump()
            return
        until = self.now() + timeout_s
        while True:
            before = len(self.poses)
            self._pump()
            wait = min(until, self._next_due()) - self.now()
            item = self.inbox.get(max(wait, 0.0))
            while item is not None:
                self.arrive(item[1], self.now() - self.inbox.waited_s)
                item = self.inbox.get(0.0)
            self._pump()
            if len(self.poses) > before or self.now() >= until:
                return

    def idle(self, until_s: float, stop, watched=()) -> None:
        """Wait until link time `until_s` without waking for the cloud, then take in what
        came: for a robot that needs no pose before then (the `energy` policy computing
        onboard). Each wake-up costs the robot CPU (60-130 us on this machine's VMs, more
        than a tenth of a frame's work), and a pose taken in later keeps the time it arrived
        (its round trip is the same). The emulated uplink puts its frames on Zenoh then too,
        except the `watched` ones (round trips being measured): for those it wakes on time."""
        while (wait := until_s - self.now()) > 0 and not stop.is_set():
            due = min((u[0] for u in self._up if u[3] in watched), default=math.inf)
            stop.wait(max(min(wait, due - self.now()), 0.0))
            self._pump()
        self.drain(0.0)

    def arrive(self, sample, at_s: float | None = None) -> None:
        """A pose sample from the cloud that reached the robot's side at link time `at_s`
        (None: now): taken in, or kept until the emulated downlink delivers it."""
        at_s = self.now() if at_s is None else at_s
        if self.net is None:
            self._take(sample, at_s)
            return
        due = self.net.down.send(len(payload_bytes(sample)), at_s)
        if due is None:
            self.counters.add("lost_downlink")
            return
        self._held += 1
        heapq.heappush(self._down, (due, self._held, sample))

    def _take(self, sample, received: float) -> None:
        """A pose that reached the robot at link time `received` (it may be taken in later)."""
        data = payload_bytes(sample)
        try:
            msg = wire.decode(data, ("pose", "poses"))
            if msg["robot"] != self.robot_id:
                raise wire.WireError(f"pose of robot {msg['robot']!r}")
        except wire.WireError as exc:
            reject(log, self.counters, self.key, str(exc))
            return
        if msg.kind == "pose":
            entries = [msg.fields]
        else:  # quiet frames' poses, and the next frame's (the wire's `frame`)
            # Column by column (a burst's poses, up to a second's: indexing numpy scalars one
            # at a time cost the robot more than the message's decode).
            cols = [msg[n].tolist() if msg[n].ndim == 1 else list(msg[n]) for n in POSE_COLUMNS]
            entries = [dict(zip(POSE_COLUMNS, row, strict=True)) for row in zip(*cols, strict=True)]
        counted = False
        for entry in entries:
            seq = int(entry["seq"])
            if seq not in self.sent:
                continue
            if not counted:
                self.received_bytes.append((received, len(data)))
                counted = True
            self._take_pose(seq, entry, received)

    def _take_pose(self, seq: int, msg: dict, received: float) -> None:
        if seq in self.poses:  # sent again to a tracker that starts from an earlier frame
            self.outstanding.pop(seq, None)
            return
        # Karn, and no resend since; a quiet frame's pose waited for another's on purpose.
        sampled = not self.resends.get(seq) and self.sent[seq] > self.last_resend_s
        if sampled and seq not in self.quiet:
            self._sample_round_trip(received - self.sent[seq])
        if self.view is not None:  # the latency latency.csv gives this pose
            self.view.arrived(seq, msg["t_s"], msg["mean"], received - self.sent[seq])
        self.outstanding.pop(seq, None)
        self.newest_pose = max(self.newest_pose, seq)
        self.poses[seq] = PoseRecord(
            msg["mean"],
            msg["cov"],
            msg["map_term"],
            received,
            float(msg["tracker_s"]),
            float(msg["workers_s"]),
            float(msg["map_wait_s"]),
            int(msg["map_seq"]),
            bool(msg["resampled"]),
        )

    def _sample_round_trip(self, r: float) -> None:
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = r, r / 2
        else:
            self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - r)
            self.srtt_s = 0.875 * self.srtt_s + 0.125 * r

    def resend_after_s(self, resend_s: float) -> float:
        """How long the oldest outstanding frame waits before it goes again: `resend_s`, or
        the round trip plus four times its variation when the cloud is slower than that (a
        slow cloud is not a lossy one: no resend storm), doubled per quiet round."""
        base = resend_s
        if self.srtt_s is not None:
            base = max(resend_s, self.srtt_s + 4 * self.rttvar_s)
        return base * 2 ** min(self.quiet_rounds, MAX_BACKOFF_DOUBLINGS)

    def rewind(self, next_seq: int) -> None:
        """The tracker takes frame `next_seq` next: every frame sent from there on goes again,
        at once, in order (poses the robot has are kept; the tracker's repeat them)."""
        again = {seq: self.recording_frames[seq] for seq in self.sent if seq >= next_seq}
        self.outstanding.update(again)
        for seq in sorted(again):
            if seq in self.outstanding:  # sending may take poses in
                self.send(again[seq])
        self.quiet_rounds = 0
        self.timer_t = self.now()
