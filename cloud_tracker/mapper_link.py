"""The tracker's conversation with the mapper: opening a robot's maps, asking for the map
slices a frame needs, and the step records, delivered in order off the tracker's thread (a
mapper that lost a robot's maps gets them again from the journal)."""

from __future__ import annotations

import logging
import queue
import threading

import numpy as np

from cloud_tracker.journal import SessionJournal
from cloud_tracker.track import Track
from fastslam.core.frames import Frame
from fastslam.core.mapping import StepRecord
from fastslam.net import keys, wire
from fastslam.net.messages import record_fields, slices_from
from fastslam.net.transport import Counters, Refused, get_with_timeout, request_until

log = logging.getLogger("cloud_tracker")


def encode_record(item: tuple[StepRecord, int]) -> bytes:
    """A step record and the seq of the one before it, as the mapper takes them."""
    record, prev = item
    return wire.encode("record", record_fields(record, prev))


class MapperLink:
    """`tracks` and `journals`: the tracker's own dicts (robot -> Track, SessionJournal)."""

    def __init__(
        self,
        session,
        stop: threading.Event,
        counters: Counters,
        tracks: dict[str, Track],
        journals: dict[str, SessionJournal],
    ) -> None:
        self.session = session
        self.stop = stop
        self.counters = counters
        self.tracks = tracks
        self.journals = journals
        # To the mapper, in order: (robot, seq, record bytes), or (robot, -1, None): open the
        # robot's maps again and send the records the mapper lacks (from the journal).
        # (robot, seq, the record encoded or (record, prev seq); None: resynchronise)
        self.records: queue.SimpleQueue[tuple[str, int, object]] = queue.SimpleQueue()

    def start(
        self, robot, model, cfg, prior, resume: bool, site: tuple[str, int] = ("", -1)
    ) -> wire.Message | str:
        """Open the robot's maps on the mapper (from its prior map, if it names one, or from
        version `site[1]` of site `site[0]`: -1, the current one); `resume` keeps the maps it
        has of this session. The mapper's `started` (its newest record, the site version the
        maps start from), or why not."""
        start = wire.encode(
            "start",
            {
                "robot": robot,
                "resume": resume,
                **wire.robot_fields(model),
                **wire.filter_fields(cfg),
                **wire.prior_fields(*prior),
                "site": site[0],
                "site_version": site[1],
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
        if bool(site[0]) != (msg["site_version"] >= 0) or site[1] not in (-1, msg["site_version"]):
            return f"the mapper started site {site[0]!r} at version {msg['site_version']}"
        return msg

    def slices(self, tr: Track, frame: Frame, poses: np.ndarray, min_seq: int):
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
        started = self.start(robot, tr.model, tr.cfg, tr.prior, True, tr.site[:2])
        if isinstance(started, str):
            log.error("robot %s: maps not reopened: %s", robot, started)
            return
        last = started["last_seq"]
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
