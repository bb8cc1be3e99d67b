"""The tracker: owns each robot's step sequence (poses, log-weights, resampling ancestry).

A frame without observations costs it O(1): the estimate from the moments of the set as last
drawn (fastslam.core.coast); no particle moves. On frames with observations it asks the
mapper for the map slices of the landmarks in view, sends shards of particles to the workers
(with the frames since the last draw, which they predict their rows through; with unknown
association it predicts them itself, for the mapper's range search), gathers their weighted
proposals or draws, normalises and resamples over the whole set, publishes the pose, and
hands the mapper a step record. With staleness K it asks for the map after the K-th most
recent record instead of the newest, so it need not wait while the mapper applies the last K
records (K = 0 is exact FastSLAM 2.0, identical to onboard).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from cloud_tracker.admission import WINDOW_S, Load
from cloud_tracker.journal import SessionJournal, recover
from cloud_tracker.mapper_link import MapperLink
from cloud_tracker.poses import PoseBook
from cloud_tracker.steps import Stepper
from cloud_tracker.track import EARLY_FRAMES, Track
from cloud_tracker.view import TrackerView
from cloud_tracker.workers import WorkerPool
from fastslam.core.config import FilterConfig
from fastslam.core.warmup import warm_up
from fastslam.net import keys, wire
from fastslam.net.membership import Membership
from fastslam.net.messages import frame_from
from fastslam.net.transport import Counters, Inbox, open_service, payload_bytes, reject, reply

log = logging.getLogger("cloud_tracker")


@dataclass
class TrackerStats:
    frames: dict[str, int]
    counters: dict[str, int]


class Tracker:
    """The tracking service's sessions and main thread: hellos and admission, sessions taken
    over or let go, the frames' order. A frame's step is `steps` (cloud_tracker.steps), the
    mapper's side `mapper`, the poses `poses`, the Rerun view `view` (None without one)."""

    def __init__(
        self,
        session,
        cfg: FilterConfig,
        staleness: int,
        stop: threading.Event,
        job_timeout_s: float,
        viz=None,
        state_dir: Path | None = None,
        fsync: bool = False,
        max_load: float = 0.7,
        max_burst_s: float = 0.04,
        members: Membership | None = None,
    ) -> None:
        self.members = members  # None: this tracker serves every robot
        self.load = Load(max_load, max_burst_s)
        self.held: dict[str, object] = {}  # hellos awaiting admission, by key
        self.state_dir = state_dir  # None: no journals (a restart starts sessions again)
        self.fsync = fsync
        self.journals: dict[str, SessionJournal] = {}
        self.view = None if viz is None else TrackerView(viz)  # viz: a BackgroundLog
        self.cfg = cfg
        self.staleness = staleness
        self.stop = stop
        self.tracks: dict[str, Track] = {}
        self.counters = Counters()
        self.inbox = Inbox()
        self.mapper = MapperLink(session, stop, self.counters, self.tracks, self.journals)
        self.poses = PoseBook(session, stop, self.counters, members, self.tracks, self.journals)
        self.steps = Stepper(
            session,
            staleness,
            stop,
            job_timeout_s,
            self.counters,
            WorkerPool(session),
            self.mapper,
            self.poses,
            self.view,
            self.journals,
        )

    # main thread

    LOAD_LOG_S = 5.0

    def loop(self) -> None:
        said = time.monotonic()
        while not self.stop.is_set():
            active = self.load.active()
            if time.monotonic() - said >= self.LOAD_LOG_S and active:
                said = time.monotonic()
                log.info(
                    "load: busy %.0f %% of the last %.0f s, %.2f ms a frame, %.2f ms an "
                    "observation frame, queue wait p95 %.1f ms, journal %.2f ms a frame; "
                    "%d robots at %.0f frames/s",
                    100 * self.load.busy_fraction(),
                    WINDOW_S,
                    1e3 * (self.load.frame_cost_s() or 0.0),
                    1e3 * (self.load.observation_cost_s() or 0.0),
                    1e3 * self.load.waited_p95_s(),
                    1e3 * self.steps.journal_s / max(self.steps.journaled, 1),
                    len(active),
                    sum(active.values()),
                )
                self.steps.journal_s, self.steps.journaled = 0.0, 0
            self._held_hellos()
            item = self.inbox.get(0.05 if self.held else 0.2)
            if item is None:
                continue
            tag, obj = item
            key = str(obj.key_expr)
            try:
                robot = keys.robot_of(key)
            except ValueError as exc:
                reject(log, self.counters, key, str(exc))
                if tag == "hello":
                    reply(obj, wire.ack(False, str(exc)))
                continue
            if not self._mine(robot):  # another tracker's robot: it answers
                if tag == "hello":
                    obj.drop()
                continue
            if tag == "hello":
                self._answer_hello(obj)
                continue
            start = time.perf_counter()
            observed = False
            try:
                observed = self._frame(obj, key)
            except (wire.WireError, ValueError) as exc:
                reject(log, self.counters, key, str(exc))
            self.load.took(time.perf_counter() - start, observed, waited_s=self.inbox.waited_s)

    def _answer_hello(self, query) -> None:
        """Answer a hello, or hold it (admission waits for a measurement)."""
        key = str(query.key_expr)
        try:
            answer = self._hello(query, key)
        except (wire.WireError, ValueError) as exc:
            reject(log, self.counters, key, str(exc))
            answer = wire.ack(False, str(exc))
        except Exception as exc:  # a bug here must not take every other robot's tracking down
            log.exception("hello on %s", key)
            self.counters.add("hello_errors")
            answer = wire.ack(False, f"tracker error: {exc}")
        if answer is None:
            # A robot whose query timed out asks again: hold the newer query only.
            older = self.held.pop(key, None)
            if older is not None:
                older.drop()
            self.held[key] = query
        else:
            reply(query, answer)

    def _held_hellos(self) -> None:
        held, self.held = self.held, {}
        for query in held.values():
            self._answer_hello(query)

    def recover(self, robots=None) -> None:
        """Continue the sessions journalled in the state directory (of this tracker's robots,
        or of `robots`); the mapper gets the records it lacks first."""
        found = recover(self.state_dir, self.staleness, self.fsync, robots)
        for robot, (track, journal) in found.items():
            if robots is None and not self._mine(robot):
                journal.close()
                continue
            self.tracks[robot], self.journals[robot] = track, journal
            self.poses.declare(robot)
            self.mapper.records.put((robot, -1, None))

    def _mine(self, robot: str) -> bool:
        """Whether this tracker serves `robot`; if not, it lets go of a session it held (the
        robot moved to another tracker, which reads the journal)."""
        if self.members is None or self.members.mine(robot):
            return True
        if robot in self.tracks:
            journal = self.journals.pop(robot, None)
            if journal is not None:
                journal.close()
            self.tracks.pop(robot)
            self.poses.forget(robot)
            log.info("robot %s: now tracked by %s", robot, self.members.owner(robot))
        return False

    def _hello(self, query, key: str) -> bytes | None:
        """The reply to a hello; None: hold it (no measurement to admit it by yet)."""
        data = payload_bytes(query)
        robot = keys.robot_of(key)
        msg = wire.decode_on_key(data, "hello", "robot", robot)
        model = wire.robot_from(msg)
        prior = (msg["prior_map"], msg["prior_map_sha256"])
        if msg["site"] and prior[0]:
            raise wire.WireError("a session starts from a prior map or from a site, not both")
        tr = self.tracks.get(robot)
        if msg["resume"] and tr is None and self.state_dir is not None:
            self.recover({robot})  # taken over from another tracker: its journal, if any
            tr = self.tracks.get(robot)
        same = tr is not None and (tr.model, tr.prior, tr.site[0]) == (model, prior, msg["site"])
        if msg["resume"] and same:
            log.info("robot %s: session resumed at frame %d", robot, tr.next_seq)
            return self._welcome(tr)
        why_not = self.load.decide(robot, msg["frame_rate_hz"])
        if why_not == "wait":
            return None
        if why_not is not None:
            self.counters.add("sessions_refused")
            log.warning("robot %s: session refused: %s", robot, why_not)
            return wire.ack(False, why_not)
        started = self.mapper.start(robot, model, self.cfg, prior, False, (msg["site"], -1))
        if isinstance(started, str):
            log.warning("robot %s: session refused: %s", robot, started)
            return wire.ack(False, started)
        site = (msg["site"], started["site_version"], started["site_landmarks"])
        tr = self.tracks[robot] = Track.start(robot, model, self.cfg, prior, site)
        self.load.admit(robot, msg["frame_rate_hz"])
        self.poses.declare(robot)
        welcome = self._welcome(tr)
        if self.state_dir is not None:
            journal = self.journals.setdefault(
                robot, SessionJournal(self.state_dir, robot, self.fsync)
            )
            journal.begin(data, welcome)
        why = "a new run" if not msg["resume"] else "this tracker did not have the session"
        at = f"; site {site[0]} version {site[1]}, {site[2]} landmarks" if site[0] else ""
        log.info("robot %s: session started (%s motion; %s%s)", robot, model.motion.kind, why, at)
        return welcome

    def _welcome(self, tr: Track) -> bytes:
        fields = {
            "robot": tr.robot,
            "next_seq": tr.next_seq,
            **wire.filter_fields(tr.cfg),
            **wire.site_start_fields(tr.site),
        }
        return wire.encode("welcome", fields)

    def _frame(self, sample, key: str) -> bool:
        """Take a frame; whether it had observations."""
        robot = keys.robot_of(key)
        msg = wire.decode(payload_bytes(sample), "frame")
        frame = frame_from(msg)
        tr = self.tracks.get(robot)
        if tr is None and self.state_dir is not None:
            self.recover({robot})  # taken over from another tracker: its journal, if any
            tr = self.tracks.get(robot)
            if tr is not None:
                self.load.admit(robot, 0.0)
        if tr is None:
            raise wire.WireError(f"frame {frame.seq} from robot {robot!r} before its hello")
        self.load.heard(robot)
        if frame.seq < tr.next_seq:
            self.counters.add("repeated_frames")
            again = tr.recent_poses.get(frame.seq)
            if again is not None:
                self.poses.republish(robot, again)  # the robot may have missed it
            raise wire.WireError(f"frame {frame.seq} repeated (next is {tr.next_seq})")
        if frame.seq > tr.next_seq:
            # Frames from one publisher arrive in order; a gap means a lost frame, which the
            # robot sends again: the ones after it wait here for it (selective repeat).
            if frame.seq in tr.early:
                return False
            if frame.seq >= tr.next_seq + EARLY_FRAMES:  # beyond the receive window
                self.counters.add("out_of_order_frames")
                raise wire.WireError(f"frame {frame.seq} out of order (next is {tr.next_seq})")
            self.counters.add("early_frames")
            tr.early[frame.seq] = (frame, payload_bytes(sample), msg["quiet"])
            return False
        observed = frame.z.shape[0] > 0
        self.steps.process(tr, frame, payload_bytes(sample), msg["quiet"])
        while tr.next_seq in tr.early and self.tracks.get(robot) is tr:
            frame, data, quiet = tr.early.pop(tr.next_seq)
            observed |= frame.z.shape[0] > 0
            self.steps.process(tr, frame, data, quiet)
        for seq in [s for s in tr.early if s < tr.next_seq]:
            del tr.early[seq]
        return observed


def run(
    connect: str = "tcp/127.0.0.1:7447",
    cfg: FilterConfig | None = None,
    staleness: int = 0,
    stop: threading.Event | None = None,
    config_file=None,
    job_timeout_s: float = 30.0,
    service_id: str | None = None,
    viz=None,
    state_dir: Path | None = None,
    fsync: bool = False,
    max_load: float = 0.7,
    max_burst_s: float = 0.04,
    direct: bool = True,
) -> TrackerStats:
    """Track every robot that says hello, until `stop` is set. `viz`: a
    fastslam.apps.viz.BackgroundLog to show the particles in Rerun. `state_dir`: journal every
    session there and continue the sessions found there (cloud_tracker.journal); `fsync`:
    flush each entry to disk (survives the machine's power loss, not only the process's).
    `max_load`, `max_burst_s`: admit robots while their frames take at most this fraction of
    the tracker's main thread and one observation frame from each waits at most this long
    (cloud_tracker.admission)."""
    if staleness < 0:
        raise ValueError(f"staleness must be >= 0, got {staleness}")
    cfg = cfg or FilterConfig()
    stop = stop or threading.Event()
    warm_up()  # compiled kernels ready before this service says it is
    session = open_service(connect, config_file, direct, stop)
    service_id = service_id or f"t{uuid.uuid4().hex[:8]}"
    members = Membership(session, "tracker", service_id)
    tracker = Tracker(
        session,
        cfg,
        staleness,
        stop,
        job_timeout_s,
        viz,
        state_dir,
        fsync,
        max_load,
        max_burst_s,
        members,
    )
    if state_dir is not None:
        state_dir.mkdir(parents=True, exist_ok=True)
        tracker.recover()
    threads = [
        threading.Thread(target=tracker.poses.answer_queries, daemon=True),
        threading.Thread(target=tracker.mapper.send_records, daemon=True),
    ]
    held: list = []
    try:
        # Declared entities live as long as their Python objects: hold them.
        held += [
            session.declare_queryable(keys.ALL_SESSIONS, tracker.inbox.callback("hello")),
            session.declare_subscriber(
                keys.ALL_FRAMES, tracker.inbox.callback("frame", bounded=True)
            ),
            session.declare_queryable(keys.ALL_POSES, tracker.poses.queries.callback("pose")),
            session.liveliness().declare_token(keys.service_token("tracker", service_id)),
        ]
        for t in threads:
            t.start()
        log.info(
            "tracker ready: %d particles, seed %d, %s association, staleness %d",
            cfg.particles,
            cfg.seed,
            cfg.association,
            staleness,
        )
        tracker.loop()
    finally:
        for t in threads:
            t.join(timeout=2.0)
        if tracker.view is not None:
            tracker.view.flush()
        held.clear()
        for journal in tracker.journals.values():
            journal.close()
        session.close()
    if tracker.inbox.dropped:
        tracker.counters.add("frames_dropped_behind", tracker.inbox.dropped)
    return TrackerStats(
        {r: t.next_seq for r, t in tracker.tracks.items()}, tracker.counters.snapshot()
    )
