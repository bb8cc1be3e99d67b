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
import queue
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs

import numpy as np
import zenoh

from cloud_tracker.admission import WINDOW_S, Load
from cloud_tracker.journal import SessionJournal, recover
from cloud_tracker.track import EARLY_FRAMES, RECENT_POSES, Track
from cloud_tracker.workers import Shard, WorkerPool, run_shards, shard_bounds
from fastslam.apps.viz import Series, send_series
from fastslam.core.association import Association
from fastslam.core.coast import catch_up, coast_moves, shown_poses
from fastslam.core.config import FilterConfig
from fastslam.core.frames import Frame
from fastslam.core.mapping import StepRecord
from fastslam.core.proposal import Proposal, Sample
from fastslam.core.tracking import conclude, conclude_drawn
from fastslam.core.warmup import warm_up
from fastslam.net import keys, wire
from fastslam.net.membership import Membership
from fastslam.net.messages import frame_from, job_fields, record_fields, slices_from
from fastslam.net.transport import (
    Counters,
    Inbox,
    Refused,
    get_with_timeout,
    open_service,
    payload_bytes,
    reject,
    reply,
    request_until,
)

log = logging.getLogger("cloud_tracker")


def encode_record(item: tuple[StepRecord, int]) -> bytes:
    """A step record and the seq of the one before it, as the mapper takes them."""
    record, prev = item
    return wire.encode("record", record_fields(record, prev))


@dataclass
class TrackerStats:
    frames: dict[str, int]
    counters: dict[str, int]


class Tracker:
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
        self.session = session
        self.members = members  # None: this tracker serves every robot
        self.load = Load(max_load, max_burst_s)
        self.held: dict[str, object] = {}  # hellos awaiting admission, by key
        self.state_dir = state_dir  # None: no journals (a restart starts sessions again)
        self.fsync = fsync
        self.journals: dict[str, SessionJournal] = {}
        self.journal_s, self.journaled = 0.0, 0  # journal writes since the last load line
        self.viz = viz  # fastslam.apps.viz.BackgroundLog, or None
        self._series: dict[str, Series] = {}  # per robot, what is not yet sent to Rerun
        # Per robot, the particles last shown in Rerun: on frames without observations the
        # tracker does not move them (fastslam.core.coast), so the view moves its own copy.
        self._shown: dict[str, np.ndarray] = {}
        self.cfg = cfg
        self.staleness = staleness
        self.stop = stop
        self.job_timeout_s = job_timeout_s
        self.tracks: dict[str, Track] = {}
        self.counters = Counters()
        self.inbox = Inbox()
        self.pose_queries = Inbox()
        # To the mapper, in order: (robot, seq, record bytes), or (robot, -1, None): open the
        # robot's maps again and send the records the mapper lacks (from the journal).
        # (robot, seq, the record encoded or (record, prev seq); None: resynchronise)
        self.records: queue.SimpleQueue[tuple[str, int, object]] = queue.SimpleQueue()
        self.pool = WorkerPool(session)
        self._poses_lock = threading.Lock()
        self._latest: dict[str, bytes] = {}
        self._publishers: dict[str, object] = {}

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
                    1e3 * self.journal_s / max(self.journaled, 1),
                    len(active),
                    sum(active.values()),
                )
                self.journal_s, self.journaled = 0.0, 0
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
            self._declare_publisher(robot)
            self.records.put((robot, -1, None))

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
            self._publishers.pop(robot, None)
            log.info("robot %s: now tracked by %s", robot, self.members.owner(robot))
        return False

    def _declare_publisher(self, robot: str) -> None:
        # Block rather than drop under congestion: a dropped pose costs the robot a resend.
        self._publishers[robot] = self.session.declare_publisher(
            keys.pose(robot), express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )

    def _hello(self, query, key: str) -> bytes | None:
        """The reply to a hello; None: hold it (no measurement to admit it by yet)."""
        data = payload_bytes(query)
        msg = wire.decode(data, "hello")
        robot = keys.robot_of(key)
        if msg["robot"] != robot:
            raise wire.WireError(f"hello.robot {msg['robot']!r} on the key of {robot!r}")
        model = wire.robot_from(msg)
        prior = (msg["prior_map"], msg["prior_map_sha256"])
        tr = self.tracks.get(robot)
        if msg["resume"] and tr is None and self.state_dir is not None:
            self.recover({robot})  # taken over from another tracker: its journal, if any
            tr = self.tracks.get(robot)
        if msg["resume"] and tr is not None and (tr.model, tr.prior) == (model, prior):
            log.info("robot %s: session resumed at frame %d", robot, tr.next_seq)
            return self._welcome(tr)
        why_not = self.load.decide(robot, msg["frame_rate_hz"])
        if why_not == "wait":
            return None
        if why_not is not None:
            self.counters.add("sessions_refused")
            log.warning("robot %s: session refused: %s", robot, why_not)
            return wire.ack(False, why_not)
        refused = self._start_mapper(robot, model, self.cfg, prior, False)
        if isinstance(refused, str):
            log.warning("robot %s: session refused: %s", robot, refused)
            return wire.ack(False, refused)
        tr = self.tracks[robot] = Track.start(robot, model, self.cfg, prior)
        self.load.admit(robot, msg["frame_rate_hz"])
        self._declare_publisher(robot)
        welcome = self._welcome(tr)
        if self.state_dir is not None:
            journal = self.journals.setdefault(
                robot, SessionJournal(self.state_dir, robot, self.fsync)
            )
            journal.begin(data, welcome)
        why = "a new run" if not msg["resume"] else "this tracker did not have the session"
        log.info("robot %s: session started (%s motion; %s)", robot, model.motion.kind, why)
        return welcome

    def _welcome(self, tr: Track) -> bytes:
        fields = {"robot": tr.robot, "next_seq": tr.next_seq, **wire.filter_fields(tr.cfg)}
        return wire.encode("welcome", fields)

    def _start_mapper(self, robot, model, cfg, prior, resume: bool) -> int | str:
        """Open the robot's maps on the mapper (from its prior map, if it names one); `resume`
        keeps the maps it has of this session. The mapper's newest record, or why not."""
        start = wire.encode(
            "start",
            {
                "robot": robot,
                "resume": resume,
                **wire.robot_fields(model),
                **wire.filter_fields(cfg),
                **wire.prior_fields(*prior),
            },
        )
        try:
            msg = request_until(
                self.session,
                keys.mapper_start(robot),
                start,
                "started",
                self.stop,
                what="the mapper",
            )
        except Refused as exc:
            return f"the mapper refused the session: {exc}"
        if msg is None:
            return "tracker stopping"
        return msg["last_seq"]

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
                self._publishers[robot].put(again)  # the robot may have missed it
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
            tr.early[frame.seq] = (frame, payload_bytes(sample))
            return False
        observed = frame.z.shape[0] > 0
        self._process(tr, frame, payload_bytes(sample))
        while tr.next_seq in tr.early and self.tracks.get(robot) is tr:
            frame, data = tr.early.pop(tr.next_seq)
            observed |= frame.z.shape[0] > 0
            self._process(tr, frame, data)
        for seq in [s for s in tr.early if s < tr.next_seq]:
            del tr.early[seq]
        return observed

    VIEW_BATCH_FRAMES = 20

    def _view(self, tr: Track, frame: Frame, poses, weights, mean, shard_s) -> None:
        """Keep a frame's particles, mean pose and shard timings for Rerun; send them every
        VIEW_BATCH_FRAMES frames as columns (fastslam.apps.viz.Series), off this thread."""
        series = self._series.setdefault(tr.robot, Series())
        at, p = (frame.seq, frame.t_s), f"robots/{tr.robot}"
        series.add(f"{p}/particles", "cloud", *at, (poses[:, :2].copy(), weights.copy()))
        series.add(f"{p}/estimate/pose", "point", *at, mean[:2].copy(), [230, 60, 60])
        for lo, seconds in shard_s:
            series.add(f"{p}/timing/shard_{lo}_ms", "scalar", *at, 1e3 * seconds)
        if frame.seq % self.VIEW_BATCH_FRAMES == self.VIEW_BATCH_FRAMES - 1:
            self.flush_view()

    def flush_view(self) -> None:
        """Send what the Rerun view holds for every robot."""
        for series in self._series.values():
            rows = series.take()
            if rows:
                self.viz.put(send_series, rows)

    def _process(self, tr: Track, frame: Frame, frame_data: bytes) -> None:
        start = time.perf_counter()
        if frame.z.shape[0] == 0:
            # O(1): the estimate from the moments of the set as last drawn; the particles
            # move at the next frame with observations (fastslam.core.coast).
            est = tr.coast_frame(frame)
            if self.viz is not None:
                shown = self._shown[tr.robot] = shown_poses(
                    self._shown.get(tr.robot), tr.poses, tr.pose_cov, tr.coast, frame.control,
                    frame.dt_s, tr.model.motion,
                )  # fmt: skip
                self._view(tr, frame, shown, tr.weights(), est.mean, [])
            pose = self._pose(tr, frame, est.mean, est.cov, tr.last_record, False, start, 0, 0)
            self._conclude(tr, frame, frame_data, pose, None)
            return
        controls, dt_s = coast_moves(tr.coast, frame.control, frame.dt_s)
        if tr.cfg.association == "unknown":
            # The mapper's range search needs the predicted poses: predicted here.
            poses, pose_cov = catch_up(tr.poses, tr.pose_cov, controls, dt_s, tr.model.motion)
            controls, dt_s = controls[:0], dt_s[:0]
        else:  # the workers predict their own rows
            poses, pose_cov = tr.poses, tr.pose_cov[:0] if tr.drawn else tr.pose_cov
        k = self.staleness
        min_seq = tr.record_seqs[-1 - k] if len(tr.record_seqs) > k else -1
        asked = time.perf_counter()
        got = self._slices(tr, frame, poses, min_seq)
        if got is None:
            return
        map_wait_s = time.perf_counter() - asked
        slices_msg, slices = got
        results = self._track(tr, frame, poses, pose_cov, (controls, dt_s), slices_msg, slices)
        if results is None:
            return
        tracked, assoc, shard_s = results
        workers_s = max(t for _, t in shard_s)
        if isinstance(tracked, Sample):
            done = conclude_drawn(tr.log_w, tracked, assoc, frame.seq, frame.z, frame.z_ids, tr.cfg)
            shown = tracked.poses
        else:
            done = conclude(tr.log_w, tracked, assoc, frame.seq, frame.z, frame.z_ids, tr.cfg)
            shown = tracked.mean
        if self.viz is not None:  # the proposals or draws, coloured by their weights
            self._view(tr, frame, shown, done.weights, done.estimate.mean, shard_s)
        record = done.record
        prev = tr.last_record
        tr.take_record(record)
        tr.note_record(frame.seq, k)
        pose = self._pose(
            tr,
            frame,
            done.estimate.mean,
            done.estimate.cov,
            slices_msg["map_seq"],
            record.ancestors is not None,
            start,
            workers_s,
            map_wait_s,
        )
        self._conclude(tr, frame, frame_data, pose, (record, prev))

    def _conclude(
        self,
        tr: Track,
        frame: Frame,
        frame_data: bytes,
        pose: bytes,
        record: tuple[StepRecord, int] | None,
    ) -> None:
        """Journal the frame, then publish its pose and send its record (with the seq of the
        record before it): what the robot or the mapper hears of is always in the journal."""
        journal = self.journals.get(tr.robot)
        if journal is not None:
            began = time.perf_counter()
            if record is not None:
                record = encode_record(record)
            journal.frame(frame.seq, frame_data, pose, record)
            self.journal_s += time.perf_counter() - began
            self.journaled += 1
        tr.next_seq = frame.seq + 1
        with self._poses_lock:  # the pose query thread reads both
            tr.remember_pose(frame.seq, pose)
            self._latest[tr.robot] = pose
        self._publishers[tr.robot].put(pose)
        if record is not None:
            # Off this thread: the next frame need not wait for the acknowledgement (the
            # mapper orders records by prev_seq, and the next slice request waits for the map
            # it needs), nor, with no journal, for the record's encode (a few hundred
            # microseconds at P = 10,000, on the robot's round trip when done here).
            self.records.put((tr.robot, frame.seq, record))

    # record sender thread

    def send_records(self) -> None:
        """Deliver step records to the mapper in order, each until acknowledged; a mapper
        that lost the robot's maps (it restarted) gets them again from the journal."""
        while not self.stop.is_set():
            try:
                robot, seq, data = get_with_timeout(self.records, 0.2)
            except queue.Empty:
                continue
            if data is None:
                self._resync(robot)
                continue
            if not isinstance(data, bytes):
                data = encode_record(data)
            ack = request_until(
                self.session, keys.mapper_record(robot), data, "ack", self.stop, what="the mapper"
            )
            if ack is not None and not ack["ok"]:
                if ack["detail"].startswith(wire.NO_SESSION) and robot in self.journals:
                    self._resync(robot)  # sends this record too
                    continue
                self.counters.add("records_refused")
                log.error("robot %s: mapper refused record %d: %s", robot, seq, ack["detail"])

    def _resync(self, robot: str) -> None:
        """Open the robot's maps on the mapper again (keeping what it has of this session) and
        send it the journalled records after its newest."""
        tr, journal = self.tracks.get(robot), self.journals.get(robot)
        if tr is None or journal is None:
            return
        last = self._start_mapper(robot, tr.model, tr.cfg, tr.prior, True)
        if isinstance(last, str):
            log.error("robot %s: maps not reopened: %s", robot, last)
            return
        sent = 0
        for seq, data in journal.records_after(last):
            ack = request_until(
                self.session, keys.mapper_record(robot), data, "ack", self.stop, what="the mapper"
            )
            if ack is None:
                return
            if not ack["ok"]:
                log.error("robot %s: mapper refused record %d: %s", robot, seq, ack["detail"])
                return
            sent += 1
        log.info("robot %s: mapper had records up to %d; sent it %d more", robot, last, sent)

    def _slices(self, tr: Track, frame: Frame, poses: np.ndarray, min_seq: int):
        request = wire.encode(
            "slice_request",
            {
                "seq": frame.seq,
                "min_seq": min_seq,
                "last_record": tr.last_record,
                "particles": poses.shape[0],
                # Known association looks landmarks up by identity: no range test, no poses.
                "poses": poses if tr.cfg.association == "unknown" else poses[:0],
                "z_ids": frame.z_ids,
            },
        )
        expected = "known_slices" if tr.cfg.association == "known" else "candidates"
        while not self.stop.is_set():
            try:
                msg = request_until(
                    self.session,
                    keys.mapper_slices(tr.robot),
                    request,
                    expected,
                    self.stop,
                    what="the mapper's slices",
                )
            except Refused as exc:
                log.warning("robot %s, frame %d: %s", tr.robot, frame.seq, exc)
                if exc.detail.startswith((wire.NO_SESSION, wire.RECORDS_MISSING)):
                    if tr.robot not in self.journals:
                        # Its maps are gone and nothing here can restore them: the session
                        # ends, the robot finds out (frames refused) and starts it again.
                        log.error("robot %s: the mapper lost its maps; session dropped", tr.robot)
                        self.tracks.pop(tr.robot, None)
                        return None
                    self.records.put((tr.robot, -1, None))
                self.stop.wait(0.1)
                continue
            if msg is None:
                return None
            if msg["mean"].shape[0] != tr.cfg.particles:
                log.error("mapper sent slices for %d particles", msg["mean"].shape[0])
                continue
            return msg, slices_from(msg)
        return None

    def _track(self, tr, frame, poses, pose_cov, moves, slices_msg, slices):
        shards = []
        for lo, hi in shard_bounds(tr.cfg.particles, max(1, len(self.pool.live()))):
            fields = job_fields(
                tr.robot, frame.seq, lo, hi, tr.model, tr.cfg, poses, pose_cov, moves, frame.z,
                slices, slices_msg["map_seq"],
            )  # fmt: skip
            shards.append(Shard(lo, hi, wire.encode("track_job", fields)))
        done = run_shards(
            self.session,
            self.pool,
            shards,
            tr.robot,
            frame.seq,
            self.stop,
            self.counters,
            self.job_timeout_s,
            tr.cfg.order,
        )
        if done is None:
            return None
        parts = [done[lo] for lo in sorted(done)]
        cat = lambda name: np.concatenate([m[name] for m in parts])  # noqa: E731
        if tr.cfg.order == "draw_first":
            tracked = Sample(cat("sampled"), cat("log_weight"))
        else:
            tracked = Proposal(cat("mean"), cat("chol"), cat("log_weight"))
        assoc = Association(cat("slots"), cat("associated"), cat("new"))
        return tracked, assoc, [(m["lo"], m["compute_s"]) for m in parts]

    def _pose(self, tr, frame, mean, cov, map_seq, resampled, start, workers_s, map_wait_s):
        return wire.encode(
            "pose",
            {
                "robot": tr.robot,
                "seq": frame.seq,
                "t_s": frame.t_s,
                "mean": mean,
                "cov": cov,
                "particles": tr.cfg.particles,
                "map_seq": map_seq,
                "resampled": resampled,
                "tracker_s": time.perf_counter() - start,
                "workers_s": workers_s,
                "map_wait_s": map_wait_s,
            },
        )

    # pose query thread

    def answer_pose_queries(self) -> None:
        while not self.stop.is_set():
            item = self.pose_queries.get(0.2)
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
                "map_seq": col("map_seq", np.int64),
                "resampled": col("resampled", bool),
                "tracker_s": col("tracker_s"),
                "workers_s": col("workers_s"),
                "map_wait_s": col("map_wait_s"),
            },
        )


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
    session = open_service(connect, config_file, direct)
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
        threading.Thread(target=tracker.answer_pose_queries, daemon=True),
        threading.Thread(target=tracker.send_records, daemon=True),
    ]
    held: list = []
    try:
        # Declared entities live as long as their Python objects: hold them.
        held += [
            session.declare_queryable(keys.ALL_SESSIONS, tracker.inbox.callback("hello")),
            session.declare_subscriber(
                keys.ALL_FRAMES, tracker.inbox.callback("frame", bounded=True)
            ),
            session.declare_queryable(keys.ALL_POSES, tracker.pose_queries.callback("pose")),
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
        if viz is not None:
            tracker.flush_view()
        held.clear()
        for journal in tracker.journals.values():
            journal.close()
        session.close()
    if tracker.inbox.dropped:
        tracker.counters.add("frames_dropped_behind", tracker.inbox.dropped)
    return TrackerStats(
        {r: t.next_seq for r, t in tracker.tracks.items()}, tracker.counters.snapshot()
    )
