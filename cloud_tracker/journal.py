"""The tracker's durable state: one journal per robot session under `--state-dir`.

A session's journal holds the robot's hello and the tracker's welcome, then one entry per frame
the tracker took, written before the frame's pose is published and its step record sent:

    {"hello": <hello bytes>, "welcome": <welcome bytes>}
    {"seq": n, "frame": <frame bytes>, "pose": <pose bytes>, "record": <record bytes> | None}

Every message is kept as the bytes that travelled (no second encoding). The tracker's state
after a frame is a function of these: after an observation frame it is the record's poses and
log-weights (resampled when the record resamples after its draw; the prediction covariance
zero); after a frame without observations it is the state before with one more frame in its
coast (`Track.coast_frame`, the same code, so the same bits). A tracker
started again on the same directory therefore continues every session exactly where the
killed one stopped, and the journal's records are what the mapper may lack: a mapper that
restarted, or missed records while the tracker was down, gets them again (`records_after`).
Several trackers may share one directory (on shared storage): each writes the journals of
the robots it serves, and a tracker that takes a robot over reads its journal.
Nothing the robot or the mapper was told is missing from the journal: what is not in it was
never published, and the robot sends that frame again.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

from cloud_tracker.track import Track
from fastslam.core.consider import applies, created_by
from fastslam.net import keys, wire
from fastslam.net.journal import Journal, JournalError, read
from fastslam.net.messages import frame_from, record_from

log = logging.getLogger("cloud_tracker")

SUFFIX = ".journal"


class SessionJournal:
    """The journal of one robot's session."""

    def __init__(self, state_dir: Path, robot: str, fsync: bool = False) -> None:
        self.path = state_dir / f"{keys.check_name(robot)}{SUFFIX}"
        self.fsync = fsync
        self._journal: Journal | None = None

    def begin(self, hello: bytes, welcome: bytes) -> None:
        """A new session: the journal starts again with its hello and welcome."""
        self.close()
        self._journal = Journal(self.path, self.fsync, fresh=True)
        self._journal.append({"hello": hello, "welcome": welcome})

    def reopen(self) -> None:
        """Go on appending to the session read back by `recover`."""
        self.close()
        self._journal = Journal(self.path, self.fsync)

    def frame(self, seq: int, frame: bytes, pose: bytes, record: bytes | None) -> None:
        assert self._journal is not None, "begin or reopen first"
        self._journal.append({"seq": seq, "frame": frame, "pose": pose, "record": record})

    def records_after(self, last_seq: int) -> Iterator[tuple[int, bytes]]:
        """The session's step records after record `last_seq`, in order (read from disk)."""
        for entry in read(self.path)[1:]:
            if entry["record"] is not None and entry["seq"] > last_seq:
                yield entry["seq"], entry["record"]

    def poses(self, lo: int, hi: int) -> list[bytes]:
        """The published poses of frames lo .. hi - 1 that the journal has (read from disk,
        beside the writer)."""
        return [e["pose"] for e in read(self.path, repair=False)[1:] if lo <= e["seq"] < hi]

    def close(self) -> None:
        if self._journal is not None:
            self._journal.close()
            self._journal = None


def recover(state_dir: Path, staleness: int, fsync: bool = False, robots=None):
    """Every session journalled in `state_dir` (or those of `robots`): (Track, SessionJournal)
    by robot id, each Track as it was after the last frame journalled. A journal that does
    not read back is skipped (and said): its robot starts a new session when it says hello."""
    sessions = {}
    for path in sorted(state_dir.glob(f"*{SUFFIX}")):
        robot = path.name[: -len(SUFFIX)]
        if robots is not None and robot not in robots:
            continue
        try:
            journal = SessionJournal(state_dir, robot, fsync)
            # Taking a robot over from another tracker: it may be finishing its last write.
            track = _replay(read(path, settle_s=0.0 if robots is None else 0.05), robot, staleness)
        except (JournalError, wire.WireError, ValueError, KeyError, TypeError) as exc:
            log.error("robot %s: journal %s not recovered: %s", robot, path, exc)
            continue
        if track is None:
            continue
        journal.reopen()
        sessions[robot] = (track, journal)
        log.info("robot %s: session recovered at frame %d", robot, track.next_seq)
    return sessions


def _replay(entries: list[dict], robot: str, staleness: int) -> Track | None:
    if not entries:
        return None
    hello = wire.decode(entries[0]["hello"], "hello")
    welcome = wire.decode(entries[0]["welcome"], "welcome")
    if hello["robot"] != robot or welcome["robot"] != robot:
        raise ValueError(f"journal of {robot!r} holds the session of another robot")
    track = Track.start(
        robot,
        wire.robot_from(hello),
        wire.filter_from(welcome),
        (hello["prior_map"], hello["prior_map_sha256"]),
        wire.site_start_from(welcome),
    )
    for entry in entries[1:]:
        seq = entry["seq"]
        if seq < track.next_seq:
            continue  # written twice: two trackers served the robot for a moment (a handover)
        if seq != track.next_seq:
            raise ValueError(f"entry for frame {seq} where frame {track.next_seq} was next")
        frame = frame_from(wire.decode(entry["frame"], "frame"))
        record = None
        if entry["record"] is None:
            track.coast_frame(frame)
        else:
            record = record_from(wire.decode(entry["record"], "record"))
            track.take_record(record)
            track.note_record(seq, staleness)
        track.remember_pose(seq, entry["pose"])
        if applies(track.cfg):  # the consider term as the frame left it, from its pose
            pose = wire.decode(entry["pose"], "pose")
            track.error = track.error.placed(
                pose["map_term"], pose["mean"], pose["cov"], frame.z, frame.z_ids,
                created_by(record), track.model.sensor,
            )  # fmt: skip
        track.next_seq = seq + 1
    return track
