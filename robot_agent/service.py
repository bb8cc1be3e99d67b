"""The robot: streams its frames to the cloud, collects the poses, and writes the same files
as `fastslam run` (plus latency.csv) for the run it drove.

It says hello with its own description (motion and sensor model, noise, initial pose), so the
cloud needs no copy of its configuration. Frames go out at the sensor's pace scaled by the
real-time factor (0: lock-step, each frame once the previous pose is back). A frame whose
pose does not come back within the resend timeout (`resend_s`, or the measured round trip
when the cloud is slower) is sent again (the tracker ignores repeats and re-publishes their
pose, and keeps the frames after a gap until the lost one comes), so a lost message delays a
step but never loses one. While the oldest frame's pose does not come the resends back off
(doubling, up to 8 x), and after two unanswered rounds the robot asks the tracker, off its
own thread, where it has the session (a hello that resumes): a tracker that restarted from
its journal answers with the frame it takes next, one that lost the session starts it again
from frame 0, and the robot sends from there. Either way
the run ends with every pose, the same as without the fault.
"""

from __future__ import annotations

import csv
import heapq
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from fastslam.apps.viz import Series, observation_rays, send_series
from fastslam.core.config import FilterConfig
from fastslam.core.estimate import MapEstimate, state_map
from fastslam.core.frames import Recording
from fastslam.core.rng import Stream
from fastslam.core.state import PriorMap
from fastslam.core.warmup import warm_up
from fastslam.evaluation.runner import RunResult, write_outputs
from fastslam.net import keys, wire
from fastslam.net.link import Link, LinkConfig
from fastslam.net.messages import frame_fields
from fastslam.net.transport import (
    Counters,
    Inbox,
    Refused,
    open_client,
    payload_bytes,
    reject,
    request,
    request_until,
)
from fastslam.sources.prior import read_prior_map
from robot_agent.deadline import Fallback
from robot_agent.onboard import OnboardFilter

log = logging.getLogger("robot_agent")

# The fallback's map: the cloud's landmarks within this distance of the newest cloud pose.
FALLBACK_MAP_RADIUS_M = 300.0
# Resend rounds with no pose back in between: each doubles the wait before the next, up to
# 2 ** MAX_BACKOFF_DOUBLINGS x resend_s; from PROBE_AFTER_ROUNDS on the robot asks the tracker
# where it has the session.
MAX_BACKOFF_DOUBLINGS = 3
PROBE_AFTER_ROUNDS = 2
RESEND_BURST = 32  # frames sent again at one timeout, at most
PROBE_TIMEOUT_S = 2.0

LATENCY_COLUMNS = (
    "seq",
    "t_s",
    "observations",
    "sent_s",
    "received_s",
    "latency_s",
    "compute_s",
    "workers_s",
    "map_wait_s",
    "transport_s",
    "map_seq",
    "map_lag",
    "resends",
    "decision",
    "used_latency_s",
    "deadline_miss",
)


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


@dataclass(frozen=True)
class PoseRecord:
    mean: np.ndarray
    cov: np.ndarray
    received_s: float
    tracker_s: float
    workers_s: float
    map_wait_s: float
    map_seq: int
    resampled: bool


@dataclass
class RobotRun:
    """What the robot saw: the run (same shape as `fastslam run`'s), per-frame latency rows,
    the metrics written, and counters."""

    result: RunResult
    latency: list[dict]
    metrics: dict
    counters: dict[str, int]


def decision_for(source: str, used_latency_s: float, deadline_s: float | None) -> str:
    """`cloud`, `onboard` or `resumed` (taken before a restart, `--resume`) by where the
    estimate came from; `late` for a cloud pose used after the deadline (the `cloud` policy
    waits for it however late; the `deadline` policy only when its own thread ran past the
    deadline and found the cloud's pose there)."""
    if source == "cloud" and deadline_s is not None and used_latency_s > deadline_s:
        return "late"
    return source


class LiveView:
    """What the robot logs to Rerun as it happens (fastslam.apps.viz): each cloud pose and its
    latency when it arrives, and each frame's estimate, observation rays, decision, latency
    and position error once the robot has decided. Rows are sent in batches of
    `batch_frames` decided frames (one Rerun call per entity per batch), and at `flush`.
    `decides_on_arrival`: the `cloud` policy, which uses each cloud pose as it arrives."""

    CLOUD, ONBOARD = [230, 60, 60], [250, 160, 30]

    def __init__(
        self,
        viz,
        robot_id: str,
        recording: Recording,
        deadline_s,
        decides_on_arrival: bool,
        batch_frames: int = 20,
    ):
        self.viz = viz
        self.prefix = f"robots/{robot_id}"
        self.truth = recording.truth_poses
        self.frames = recording.frames
        self.deadline_s = deadline_s
        self.decides_on_arrival = decides_on_arrival
        self.batch_frames = batch_frames
        self.series = Series()
        self._decided = 0

    def arrived(self, seq: int, t_s: float, mean: np.ndarray, latency_s: float) -> None:
        miss = self.deadline_s is not None and latency_s > self.deadline_s
        add, p = self.series.add, self.prefix
        add(f"{p}/live/cloud_pose", "point", seq, t_s, mean[:2], self.CLOUD)
        add(f"{p}/metrics/cloud_latency_ms", "scalar", seq, t_s, 1e3 * latency_s)
        add(f"{p}/metrics/deadline_miss", "scalar", seq, t_s, float(miss))
        if self.decides_on_arrival:
            self.used(seq, t_s, mean, "cloud", latency_s)

    def used(self, seq: int, t_s: float, mean, source: str, used_latency_s: float) -> None:
        add, p = self.series.add, self.prefix
        if source == "onboard":
            add(f"{p}/live/onboard_pose", "point", seq, t_s, mean[:2], self.ONBOARD)
        add(f"{p}/pose", "point", seq, t_s, mean[:2], self.CLOUD)
        add(f"{p}/observations", "rays", seq, t_s, observation_rays(mean, self.frames[seq].z))
        add(
            f"{p}/decision", "text", seq, t_s, decision_for(source, used_latency_s, self.deadline_s)
        )
        add(f"{p}/metrics/latency_ms", "scalar", seq, t_s, 1e3 * used_latency_s)
        truth = self.truth[seq, :2] if seq < len(self.truth) else np.full(2, np.nan)
        if np.isfinite(truth).all():
            error = float(np.hypot(*(mean[:2] - truth)))
            add(f"{p}/metrics/position_error_m", "scalar", seq, t_s, error)
        self._decided += 1
        if self._decided % self.batch_frames == 0:
            self.flush()

    def flush(self) -> None:
        rows = self.series.take()
        if rows:
            self.viz.put(send_series, rows)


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
        self._up: list[tuple[float, int, bytes]] = []
        self._down: list[tuple[float, int, object]] = []
        self._held = 0
        self.inbox = Inbox() if inbox is None else inbox
        self.key = keys.pose(robot_id)
        self._sub = session.declare_subscriber(self.key, self.inbox.callback("pose"))
        self._pub = session.declare_publisher(
            keys.frame(robot_id), express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.t0 = time.monotonic()
        self.poses: dict[int, PoseRecord] = {}
        self.newest_pose = -1  # the highest frame whose cloud pose is back
        self.sent: dict[int, float] = {}
        self.resends: dict[int, int] = {}
        self.outstanding: dict[int, object] = {}  # frames sent whose pose is not back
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

    def now(self) -> float:
        return time.monotonic() - self.t0

    def send(self, frame) -> None:
        if frame.seq in self.sent:
            self.resends[frame.seq] = self.resends.get(frame.seq, 0) + 1
            self.counters.add("resent_frames")
            self.last_resend_s = self.now()
        else:
            self.sent[frame.seq] = self.now()
            self.outstanding[frame.seq] = frame
        self.last_sent[frame.seq] = self.now()
        data = wire.encode("frame", frame_fields(frame, self.now()))
        if self.net is None:
            self._pub.put(data)
            return
        due = self.net.up.send(len(data), self.now())
        if due is None:
            self.counters.add("lost_uplink")
            return
        self._held += 1
        heapq.heappush(self._up, (due, self._held, data))
        self._pump()

    def _pump(self) -> None:
        """Release what the emulated link has delivered by now."""
        now = self.now()
        while self._up and self._up[0][0] <= now:
            self._pub.put(heapq.heappop(self._up)[2])
        while self._down and self._down[0][0] <= now:
            self._take(heapq.heappop(self._down)[2])

    def _next_due(self) -> float:
        return min((h[0][0] for h in (self._up, self._down) if h), default=np.inf)

    def drain(self, timeout_s: float) -> None:
        """Take the poses that arrived, waiting up to `timeout_s` for the first."""
        until = self.now() + max(timeout_s, 0.0)
        while True:
            before = len(self.poses)
            self._pump()
            wait = min(until, self._next_due()) - self.now()
            item = self.inbox.get(max(wait, 0.0))
            while item is not None:
                self.arrive(item[1])
                item = self.inbox.get(0.0)
            self._pump()
            if len(self.poses) > before or self.now() >= until:
                return

    def arrive(self, sample) -> None:
        """A pose sample from the cloud: taken in now, or when the emulated downlink says."""
        if self.net is None:
            self._take(sample)
            return
        due = self.net.down.send(len(payload_bytes(sample)), self.now())
        if due is None:
            self.counters.add("lost_downlink")
            return
        self._held += 1
        heapq.heappush(self._down, (due, self._held, sample))

    def _take(self, sample) -> None:
        try:
            msg = wire.decode(payload_bytes(sample), "pose")
            if msg["robot"] != self.robot_id:
                raise wire.WireError(f"pose of robot {msg['robot']!r}")
        except wire.WireError as exc:
            reject(log, self.counters, self.key, str(exc))
            return
        seq = msg["seq"]
        if seq not in self.sent:
            return
        if seq in self.poses:  # sent again to a tracker that starts from an earlier frame
            self.outstanding.pop(seq, None)
            return
        received = self.now()
        if not self.resends.get(seq) and self.sent[seq] > self.last_resend_s:
            self._sample_round_trip(received - self.sent[seq])  # Karn, and no resend since
        if self.view is not None:  # the latency latency.csv gives this pose
            self.view.arrived(seq, msg["t_s"], msg["mean"], received - self.sent[seq])
        self.outstanding.pop(seq, None)
        self.newest_pose = max(self.newest_pose, seq)
        self.poses[seq] = PoseRecord(
            msg["mean"],
            msg["cov"],
            received,
            msg["tracker_s"],
            msg["workers_s"],
            msg["map_wait_s"],
            msg["map_seq"],
            msg["resampled"],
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


def hello_until_welcome(session, description: dict, resume: bool, stop: threading.Event):
    """Say hello with `description` (the hello's fields but `resume`) until the tracker
    welcomes the robot: (the welcome, or None if stopped; the Prober that later asks where
    the tracker has the session). Raises SessionRefused with the tracker's reason."""
    robot_id = description["robot"]
    hello = wire.encode("hello", {**description, "resume": resume})
    prober = Prober(session, robot_id, wire.encode("hello", {**description, "resume": True}))
    try:
        welcome = request_until(
            session, keys.session(robot_id), hello, "welcome", stop, what="the tracker"
        )
    except Refused as exc:
        raise SessionRefused(str(exc)) from None
    return welcome, prober


class Prober:
    """Asks the tracker, off the robot's thread, where it has the robot's session (a hello that
    resumes); the answer, a welcome, waits in `take`."""

    def __init__(self, session, robot_id: str, hello: bytes) -> None:
        self.session = session
        self.key = keys.session(robot_id)
        self.hello = hello
        self._answers: queue.Queue = queue.Queue()
        self._busy = threading.Event()

    def ask(self) -> None:
        if not self._busy.is_set():
            self._busy.set()
            threading.Thread(target=self._ask, daemon=True).start()

    def _ask(self) -> None:
        try:
            msg = request(self.session, self.key, self.hello, "welcome", PROBE_TIMEOUT_S)
            if msg is not None:
                self._answers.put(msg)
        except Refused as exc:
            log.warning("the tracker refused to resume the session: %s", exc)
        except Exception as exc:  # the session closing under it at the end of the run
            log.debug("session probe: %s", exc)
        finally:
            self._busy.clear()

    def take(self):
        try:
            return self._answers.get_nowait()
        except queue.Empty:
            return None


def run(
    recording: Recording,
    robot_id: str = "robot1",
    connect: str = "tcp/127.0.0.1:7447",
    realtime_factor: float = 1.0,
    out_dir: Path | None = None,
    stop: threading.Event | None = None,
    config_file=None,
    resend_s: float = 0.5,
    uplink: LinkConfig | None = None,
    downlink: LinkConfig | None = None,
    link_seed: int = 0,
    cpu_factor: float = 1.0,
    viz=None,
    deadline_s: float | None = None,
    fallback_cfg: FilterConfig | None = None,
    map_refresh_s: float = 2.0,
    prior_map: Path | None = None,
    resume: bool = False,
) -> RobotRun | None:
    """Drive one run through the cloud (the `cloud` policy); None if stopped before it ended.
    `uplink` and `downlink` model the robot's network link (default: ideal). The robot's CPU
    time (its process, Zenoh's threads included, times `cpu_factor`) is in the metrics.

    With `fallback_cfg` (the `deadline` policy) a frame whose pose is not back within
    `deadline_s` is answered by the onboard fallback (robot_agent.deadline); without it, a
    `deadline_s` only counts the misses.

    `prior_map`: the session starts from this map file; the hello names it by its file name
    and SHA-256, which the mapper finds in its maps directory. Raises SessionRefused if the
    cloud refuses the session (the reason in the message).

    `resume`: a robot started again after it was killed continues the session the cloud has:
    the poses of the frames the tracker already took come from it (`decision` "resumed" in
    latency.csv, no latency), and the robot sends from the frame the tracker takes next. If
    the cloud has no such session, the run starts from the beginning."""
    if realtime_factor < 0:
        raise ValueError(f"realtime factor must be >= 0, got {realtime_factor}")
    keys.check_name(robot_id)
    stop = stop or threading.Event()
    counters = Counters()
    if fallback_cfg is not None:
        warm_up()  # the fallback's kernels ready before the first frame goes out
    session = open_client(connect, config_file)
    refresh_stop = threading.Event()
    refresher = None
    try:
        net = NetLink.make(uplink or LinkConfig(), downlink or LinkConfig(), link_seed)
        view = None
        if viz is not None:
            view = LiveView(viz, robot_id, recording, deadline_s, fallback_cfg is None)
        link = CloudLink(session, robot_id, recording.frames, counters, net, view)
        prior = wire.prior_fields()
        if prior_map is not None:
            prior = wire.prior_fields(prior_map.name, read_prior_map(prior_map)[1])
        description = {
            "robot": robot_id,
            "frame_rate_hz": frame_rate_hz(recording, realtime_factor),
            **wire.robot_fields(recording.robot),
            **prior,
        }
        welcome, link.prober = hello_until_welcome(session, description, resume, stop)
        if welcome is None:
            return None
        cfg = wire.filter_from(welcome)
        start_at = welcome["next_seq"]
        if start_at and not resume:
            raise wire.WireError(f"welcome: a new session starting at frame {start_at}")
        if start_at > len(recording.frames):
            raise SessionRefused(
                f"the cloud's session is at frame {start_at}, this run has "
                f"{len(recording.frames)} frames: not the same run"
            )
        if start_at:
            if not _resume_from(session, link, robot_id, start_at, stop):
                return None
            log.info("robot %s: resumed, the cloud had frames 0-%d", robot_id, start_at - 1)
        log.info(
            "robot %s: welcomed (%d particles), %d frames to send",
            robot_id,
            cfg.particles,
            len(recording.frames),
        )
        decider = None
        refresher = None
        if fallback_cfg is not None:
            if deadline_s is None:
                raise ValueError("the deadline policy needs a deadline")
            fallback = Fallback(recording.robot, fallback_cfg, cpu_factor)
            decider = Decider(deadline_s, fallback)
            for seq in range(start_at):
                pr = link.poses[seq]
                decider.used[seq] = (pr.mean, pr.cov, "resumed", np.nan)
            refresher = threading.Thread(
                target=_refresh_map,
                args=(session, robot_id, fallback, link, map_refresh_s, refresh_stop),
                daemon=True,
            )
            refresher.start()
        start, cpu0 = time.perf_counter(), time.process_time()
        streamed = _stream(link, recording, realtime_factor, resend_s, stop, decider, start_at)
        if view is not None:
            view.flush()
        if not streamed:
            return None
        wall_s = time.perf_counter() - start
        counters.add("cpu_us", int(1e6 * cpu_factor * (time.process_time() - cpu0)))
        last_obs = max((f.seq for f in recording.frames if f.z.shape[0]), default=-1)
        landmarks = fetch_map(session, robot_id, last_obs, stop)
        if landmarks is None:
            return None
    finally:
        refresh_stop.set()
        if refresher is not None:
            refresher.join(timeout=5.0)
        session.close()
    return _finish(recording, cfg, link, landmarks, wall_s, out_dir, counters, deadline_s, decider)


def _resume_from(session, link: CloudLink, robot_id: str, next_seq: int, stop) -> bool:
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


def _refresh_map(session, robot_id, fallback: Fallback, link: CloudLink, every_s, stop) -> None:
    """Keep the fallback's copy of the cloud's map fresh while the link is up: the landmarks
    within FALLBACK_MAP_RADIUS_M of the newest cloud pose (all of a small map, the
    neighbourhood of a large one), page by page; a refresh that fails is skipped whole."""
    while not stop.wait(every_s):
        if link.net is not None and (link.net.up.cfg.out(link.now())):
            continue
        newest = link.poses.get(link.newest_pose)
        if newest is None:
            continue
        x, y = float(newest.mean[0]), float(newest.mean[1])
        got = map_pages(session, robot_id, f"near={x!r},{y!r}&radius={FALLBACK_MAP_RADIUS_M}", 2.0)
        if got is not None:
            fallback.set_map(got[1])


def map_pages(
    session, robot_id: str, parameters: str, timeout_s: float
) -> tuple[int, MapEstimate] | None:
    """(the record the map is after, its landmarks): every page of one map query (one try
    each), or None if any is not answered or the map changed between pages."""
    ids, means, covs = [], [], []
    start, total, seq = 0, None, None
    while total is None or start < total:
        try:
            page = request(
                session, keys.map_(robot_id), b"", "map", timeout_s, f"{parameters}&start={start}"
            )
        except Refused:
            return None
        if page is None or (seq is not None and page["map_seq"] != seq):
            return None
        total, seq = page["total"], page["map_seq"]
        if page["ids"].shape[0] == 0 and start < total:
            return None
        ids.append(page["ids"])
        means.append(page["mean"])
        covs.append(page["cov"])
        start += page["ids"].shape[0]
    return seq, MapEstimate(
        np.concatenate(ids),
        np.concatenate(means).reshape(-1, 2),
        np.concatenate(covs).reshape(-1, 2, 2),
    )


def frame_rate_hz(recording: Recording, realtime_factor: float) -> float:
    """The frames a second the robot sends (0: lock-step, or a run too short to say)."""
    frames = recording.frames
    span_s = frames[-1].t_s - frames[0].t_s if len(frames) > 1 else 0.0
    if realtime_factor <= 0 or span_s <= 0:
        return 0.0
    return (len(frames) - 1) / span_s * realtime_factor


class SessionRefused(RuntimeError):
    """The cloud refused the robot's session (its hello), with the reason."""


def run_onboard(
    recording: Recording,
    cfg: FilterConfig,
    realtime_factor: float = 0.0,
    cpu_factor: float = 1.0,
    out_dir: Path | None = None,
    stop: threading.Event | None = None,
    robot_id: str = "robot1",
    viz=None,
    prior: PriorMap | None = None,
    cloud_refused: str | None = None,
) -> RobotRun | None:
    """The `onboard` policy: the robot runs the filter itself (from the map `prior`, if given)
    and never touches the network. Frames are paced as for the cloud (0: each as soon as the
    previous pose is ready). `cloud_refused`: why the cloud refused the session (the
    `deadline` policy then runs onboard), kept in the metrics."""
    stop = stop or threading.Event()
    warm_up()
    view = None if viz is None else LiveView(viz, robot_id, recording, None, False)
    counters = Counters()
    onboard = OnboardFilter(recording.robot, cfg, cpu_factor, prior)
    frames = recording.frames
    t_first = frames[0].t_s if frames else 0.0
    origin = time.monotonic()
    poses = np.empty((len(frames), 3))
    covs = np.empty((len(frames), 3, 3))
    rows, resamples, cpu_s = [], 0, 0.0
    start = time.perf_counter()
    for i, frame in enumerate(frames):
        if stop.is_set():
            return None
        if realtime_factor > 0:
            stop.wait(max(origin + (frame.t_s - t_first) / realtime_factor - time.monotonic(), 0))
        sent = time.monotonic() - origin
        done = onboard.step(frame)
        poses[i], covs[i] = done.estimate.mean, done.estimate.cov
        resamples += done.resampled
        cpu_s += done.cpu_s
        if view is not None:
            view.used(frame.seq, frame.t_s, poses[i], "onboard", done.latency_s)
        rows.append(
            {
                "seq": frame.seq,
                "t_s": frame.t_s,
                "observations": frame.z.shape[0],
                "sent_s": sent,
                "received_s": time.monotonic() - origin,
                "latency_s": done.latency_s,
                "compute_s": done.latency_s,
                "workers_s": 0.0,
                "map_wait_s": 0.0,
                "transport_s": 0.0,
                "map_seq": -1,
                "map_lag": 0,
                "resends": 0,
                "decision": "onboard",
                "used_latency_s": done.latency_s,
                "deadline_miss": 0,
            }
        )
    wall_s = time.perf_counter() - start
    if view is not None:
        view.flush()
    t_s = np.array([f.t_s for f in frames])
    landmarks = state_map(onboard.state, cfg.association)
    result = RunResult(recording, cfg, t_s, poses, covs, landmarks, resamples, wall_s)
    extra = {
        "mode": "onboard",
        "robot_id": robot_id,
        "robot_cpu_factor": cpu_factor,
        "robot_cpu_s": cpu_s,
        **_latency_summary(rows),
        **({"cloud_refused": cloud_refused} if cloud_refused else {}),
    }
    metrics = extra
    if out_dir is not None:
        metrics = write_outputs(out_dir, result, extra)
        write_latency_csv(Path(out_dir) / "latency.csv", rows)
    return RobotRun(result, rows, metrics, counters.snapshot())


def _latency_summary(rows: list[dict]) -> dict:
    """Over the frames this process sent (not those of a resumed session's earlier run)."""
    rows = [r for r in rows if np.isfinite(r["latency_s"])]
    obs = np.array([r["latency_s"] for r in rows if r["observations"]]) * 1e3
    every = np.array([r["latency_s"] for r in rows]) * 1e3
    pct = lambda v, q: float(np.percentile(v, q)) if v.size else float("nan")  # noqa: E731
    return {
        "latency_p50_ms": pct(every, 50),
        "latency_p95_ms": pct(every, 95),
        "obs_latency_p50_ms": pct(obs, 50),
        "obs_latency_p95_ms": pct(obs, 95),
    }


class Decider:
    """Which estimate the robot uses for each frame (robot_agent.deadline explains the
    `deadline` policy); with the `cloud` policy, always the cloud's, however late."""

    def __init__(self, deadline_s: float | None, fallback: Fallback | None) -> None:
        self.deadline_s = deadline_s
        self.fallback = fallback
        self.used: dict[int, tuple[np.ndarray, np.ndarray, str, float]] = {}

    def decide(self, link: CloudLink, frames, i: int, stop: threading.Event) -> None:
        frame = frames[i]
        fb = self.fallback
        sent = link.sent[frame.seq]
        # Frames after this one are not sent yet, so the newest cloud pose is an earlier one's
        # (or this one's, which ends the wait at once).
        since = fb.at if fb.live else link.newest_pose
        # Start the fallback early enough to be ready by the deadline (1 ms to spare).
        todo = frames[since + 1 : i + 1]
        until = sent + self.deadline_s - fb.expected_s(todo) - 1e-3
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
        if not fb.live:
            newest = link.newest_pose  # below frame.seq: its own pose is not back
            if newest < 0:
                init = np.asarray(fb.robot.initial_pose, dtype=float)
                fb.seed(0, init, np.zeros((3, 3)))
                fb.at = -1
            else:
                fb.seed(newest, link.poses[newest].mean, link.poses[newest].cov)
        est = fb.catch_up(frames[fb.at + 1 : i + 1])
        now = link.now()
        self.used[frame.seq] = (est.mean, est.cov, "onboard", now)
        if link.view is not None:
            link.view.used(frame.seq, frame.t_s, est.mean, "onboard", now - sent)


def _stream(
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
        if factor > 0:
            due = origin + (frame.t_s - t_first) / factor
            while (wait := due - link.now()) > 0 and not stop.is_set():
                link.drain(wait)
        link.send(frame)
        if decider is not None:
            decider.decide(link, frames, i, stop)
        elif factor == 0:
            _await(link, frames[i : i + 1], resend_s, stop)
        link.drain(0.0)
        resend_overdue(link, resend_s)
    return _await(link, frames, resend_s, stop)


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


def _await(link: CloudLink, frames, resend_s: float, stop: threading.Event) -> bool:
    """Wait until every frame's pose is back, sending overdue ones again."""
    missing = [f for f in frames if f.seq not in link.poses]
    while missing and not stop.is_set():
        link.drain(0.05)
        resend_overdue(link, resend_s)
        missing = [f for f in missing if f.seq not in link.poses]
    return not missing


def fetch_map(session, robot_id: str, min_seq: int, stop: threading.Event) -> MapEstimate | None:
    """The mapper's map after record `min_seq`, page by page."""
    ids, means, covs = [], [], []
    start, total = 0, None
    while total is None or start < total:
        try:
            msg = request_until(
                session,
                keys.map_(robot_id),
                b"",
                "map",
                stop,
                what="the map",
                parameters=f"start={start}&min_seq={min_seq}",
            )
        except Refused as exc:  # e.g. not ready yet: ask again
            log.warning("map: %s", exc)
            stop.wait(0.2)
            continue
        if msg is None:
            return None
        total = msg["total"]
        ids.append(msg["ids"])
        means.append(msg["mean"])
        covs.append(msg["cov"])
        start += msg["ids"].shape[0]
        if msg["ids"].shape[0] == 0:
            break
    return MapEstimate(
        np.concatenate(ids),
        np.concatenate(means).reshape(-1, 2),
        np.concatenate(covs).reshape(-1, 2, 2),
    )


def _finish(
    recording,
    cfg: FilterConfig,
    link: CloudLink,
    landmarks,
    wall_s,
    out_dir,
    counters,
    deadline_s: float | None = None,
    decider: Decider | None = None,
):
    frames = recording.frames
    if decider is None:
        used = {
            f.seq: (
                link.poses[f.seq].mean,
                link.poses[f.seq].cov,
                "cloud" if f.seq in link.sent else "resumed",
                link.poses[f.seq].received_s,
            )
            for f in frames
        }
    else:
        used = decider.used
    poses = np.array([used[f.seq][0] for f in frames]).reshape(-1, 3)
    covs = np.array([used[f.seq][1] for f in frames]).reshape(-1, 3, 3)
    t_s = np.array([f.t_s for f in frames])
    resamples = sum(link.poses[f.seq].resampled for f in frames)
    result = RunResult(recording, cfg, t_s, poses, covs, landmarks, resamples, wall_s)
    rows = []
    records: list[int] = []  # frames with observations so far: the tracker's step records
    for f in frames:
        pr = link.poses[f.seq]
        # How many records before this frame its map did not include (0: the newest map).
        lag = sum(1 for s in records[-64:] if s > pr.map_seq) if f.z.shape[0] else 0
        if f.z.shape[0]:
            records.append(f.seq)
        sent = link.sent.get(f.seq, np.nan)  # none: resumed, taken before this process ran
        latency = pr.received_s - sent
        rows.append(
            {
                "seq": f.seq,
                "t_s": f.t_s,
                "observations": f.z.shape[0],
                "sent_s": sent,
                "received_s": pr.received_s,
                "latency_s": latency,
                "compute_s": pr.tracker_s,
                "workers_s": pr.workers_s,
                "map_wait_s": pr.map_wait_s,
                "transport_s": max(latency - pr.tracker_s, 0.0),
                "map_seq": pr.map_seq,
                "map_lag": lag,
                "decision": decision_for(used[f.seq][2], used[f.seq][3] - sent, deadline_s),
                "used_latency_s": used[f.seq][3] - sent,
                "deadline_miss": int(deadline_s is not None and latency > deadline_s),
                "resends": link.resends.get(f.seq, 0),
            }
        )
    extra = {
        "mode": "cloud",
        "robot_id": link.robot_id,
        "robot_cpu_s": counters.snapshot().get("cpu_us", 0) / 1e6,
        "policy": "cloud" if decider is None else "deadline",
        "deadline_ms": None if deadline_s is None else deadline_s * 1e3,
        "deadline_misses": sum(r["deadline_miss"] for r in rows),
        "onboard_frames": sum(r["decision"] == "onboard" for r in rows),
        **_latency_summary(rows),
        **{f"count_{k}": v for k, v in counters.snapshot().items()},
    }
    metrics = extra
    if out_dir is not None:
        metrics = write_outputs(out_dir, result, extra)
        write_latency_csv(Path(out_dir) / "latency.csv", rows)
    return RobotRun(result, rows, metrics, counters.snapshot())


def write_latency_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=LATENCY_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow(
                {k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in row.items()}
            )
