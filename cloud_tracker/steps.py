"""One frame's step on the tracker: coasting through a frame without observations, or the
map slices, the workers' shards, the conclusion over the whole set (fastslam.core.tracking);
then the journal, the pose and the step record, in that order."""

from __future__ import annotations

import threading
import time

import numpy as np

from cloud_tracker.held_jobs import held_jobs, tracked_of
from cloud_tracker.journal import SessionJournal
from cloud_tracker.mapper_link import MapperLink, encode_record
from cloud_tracker.poses import PoseBook
from cloud_tracker.track import Track
from cloud_tracker.view import TrackerView
from cloud_tracker.workers import Shard, WorkerPool, run_shards, shard_bounds
from fastslam.core.coast import catch_up, coast_moves
from fastslam.core.consider import applies, combine_held, published
from fastslam.core.filter import held_of
from fastslam.core.frames import Frame
from fastslam.core.mapping import StepRecord
from fastslam.core.proposal import Sample
from fastslam.core.tracking import conclude, conclude_drawn
from fastslam.net import wire
from fastslam.net.messages import job_fields
from fastslam.net.transport import Counters

RESYNC_EVERY_S = 1.0


class Stepper:
    """`journals`: the tracker's own dict (robot -> SessionJournal)."""

    def __init__(
        self,
        session,
        staleness: int,
        stop: threading.Event,
        job_timeout_s: float,
        counters: Counters,
        pool: WorkerPool,
        mapper: MapperLink,
        poses: PoseBook,
        view: TrackerView | None,
        journals: dict[str, SessionJournal],
    ) -> None:
        self.session = session
        self.staleness = staleness
        self.stop = stop
        self.job_timeout_s = job_timeout_s
        self.counters = counters
        self.pool = pool
        self.mapper = mapper
        self.poses = poses
        self.view = view
        self.journals = journals
        self.journal_s, self.journaled = 0.0, 0  # journal writes since the last load line
        # Staleness 0: the workers keep their rows' maps
        # (docs/ARCHITECTURE.md, "Maps held by the workers"); else they are sent slices of
        # the mapper's older maps.
        self.held = staleness == 0
        self.resynced: dict[str, float] = {}  # robot: when its maps were last sent again

    def process(self, tr: Track, frame: Frame, frame_data: bytes, quiet: bool = False) -> None:
        """Take `frame` (its wire bytes `frame_data`; `quiet`: its pose may wait, the wire's
        `frame`)."""
        start = time.perf_counter()
        if frame.z.shape[0] == 0:
            # O(1): the estimate from the moments of the set as last drawn; the particles
            # move at the next frame with observations (fastslam.core.coast).
            est = tr.coast_frame(frame)
            if self.view is not None:
                self.view.coasted(tr, frame, est.mean)
            tr.error, cov = published(tr.error, tr.cfg, tr.model.sensor, est, frame, None)
            pose = self._pose(
                tr, frame, est.mean, cov, tr.error, tr.last_record, False, start, 0, 0
            )
            self._conclude(tr, frame, frame_data, pose, None, quiet)
            return
        controls, dt_s = coast_moves(tr.coast, frame.control, frame.dt_s)
        if self.held:  # the workers keep the maps and predict their own rows
            poses, pose_cov = tr.poses, tr.pose_cov[:0] if tr.drawn else tr.pose_cov
            map_seq, map_wait_s = tr.last_record, 0.0
            shards = self._held_jobs(tr, frame, poses, pose_cov, (controls, dt_s))
        else:
            if tr.cfg.association == "unknown":
                # The mapper's range search needs the predicted poses: predicted here.
                poses, pose_cov = catch_up(tr.poses, tr.pose_cov, controls, dt_s, tr.model.motion)
                controls, dt_s = controls[:0], dt_s[:0]
            else:  # the workers predict their own rows
                poses, pose_cov = tr.poses, tr.pose_cov[:0] if tr.drawn else tr.pose_cov
            k = self.staleness
            min_seq = tr.record_seqs[-1 - k] if len(tr.record_seqs) > k else -1
            asked = time.perf_counter()
            got = self.mapper.slices(tr, frame, poses, min_seq)
            if got is None:
                return
            map_wait_s = time.perf_counter() - asked
            slices_msg, slices = got
            map_seq = slices_msg["map_seq"]
            shards = self._slice_jobs(
                tr, frame, poses, pose_cov, (controls, dt_s), slices_msg, slices
            )
        results = self._track(tr, frame, shards)
        if results is None:
            return
        tracked, assoc, shard_s, parts = results
        workers_s = max(t for _, t in shard_s)
        if isinstance(tracked, Sample):
            done = conclude_drawn(tr.log_w, tracked, assoc, frame.seq, frame.z, frame.z_ids, tr.cfg)
            shown = tracked.poses
        else:
            done = conclude(tr.log_w, tracked, assoc, frame.seq, frame.z, frame.z_ids, tr.cfg)
            shown = tracked.mean
        if self.view is not None:  # the proposals or draws, coloured by their weights
            self.view.frame(tr, frame, shown, done.weights, done.estimate.mean, shard_s)
        held = None
        if applies(tr.cfg):
            if not self.held:  # the slices the workers tracked on, here
                held = held_of(tr.log_w, tracked.log_weight, slices.mean, slices.cov)
            elif all(m["held_centre"].shape[0] == frame.z.shape[0] for m in parts):
                # The workers' rows, weighed by their share of the set's weight.
                held = combine_held([
                    (done.weights[m["lo"] : m["hi"]].sum(), m["held_centre"], m["held_spread"])
                    for m in parts
                ])  # fmt: skip
            else:  # (a worker that kept no maps): the term of the frame before is kept
                self.counters.add("held_moments_missing")
        tr.error, cov = published(
            tr.error, tr.cfg, tr.model.sensor, done.estimate, frame, held, done.record
        )
        record = done.record
        prev = tr.last_record
        tr.take_record(record)
        tr.tracked, tr.assoc = tracked, assoc
        tr.note_record(frame.seq, self.staleness)
        pose = self._pose(
            tr,
            frame,
            done.estimate.mean,
            cov,
            tr.error,
            map_seq,
            record.ancestors is not None,
            start,
            workers_s,
            map_wait_s,
        )
        self._conclude(tr, frame, frame_data, pose, (record, prev), quiet)

    def _conclude(
        self,
        tr: Track,
        frame: Frame,
        frame_data: bytes,
        pose: bytes,
        record: tuple[StepRecord, int] | None,
        quiet: bool = False,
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
        self.poses.publish(tr, frame.seq, pose, quiet)
        if record is not None:
            # Off this thread: the next frame need not wait for the acknowledgement (the
            # mapper orders records by prev_seq, and the next slice request waits for the map
            # it needs), nor, with no journal, for the record's encode (a few hundred
            # microseconds at P = 10,000, on the robot's round trip when done here).
            self.mapper.records.put((tr.robot, frame.seq, record))

    def _slice_jobs(self, tr, frame, poses, pose_cov, moves, slices_msg, slices) -> list[Shard]:
        shards = []
        for lo, hi in shard_bounds(tr.cfg.particles, max(1, len(self.pool.live()))):
            fields = job_fields(
                tr.robot, frame.seq, lo, hi, tr.model, tr.cfg, poses, pose_cov, moves, frame.z,
                slices, slices_msg["map_seq"],
            )  # fmt: skip
            shards.append(Shard(lo, hi, wire.encode("track_job", fields)))
        return shards

    def _held_jobs(self, tr, frame, poses, pose_cov, moves) -> list[Shard]:
        workers = max(1, len(self.pool.live()))
        return [
            Shard(lo, hi, wire.encode("held_job", fields))
            for lo, hi, fields in held_jobs(tr, frame, poses, pose_cov, moves, workers)
        ]

    def _track(self, tr, frame, shards: list[Shard]):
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
            lambda detail: self._refused(tr, detail),
        )
        if done is None:
            return None
        parts = [done[lo] for lo in sorted(done)]
        tracked, assoc = tracked_of(parts, tr.cfg.order)
        return tracked, assoc, [(m["lo"], m["compute_s"]) for m in parts], parts

    def _refused(self, tr: Track, detail: str) -> None:
        """A worker could not get maps from the mapper because it lacks the robot's (it
        restarted): the mapper gets them again from the journal, as when it refuses slices."""
        if (wire.NO_SESSION in detail or wire.RECORDS_MISSING in detail) and (
            tr.robot in self.journals
        ):
            now = time.monotonic()
            if now - self.resynced.get(tr.robot, -RESYNC_EVERY_S) >= RESYNC_EVERY_S:
                self.resynced[tr.robot] = now  # once a while: retries come every 10 ms
                self.mapper.records.put((tr.robot, -1, None))

    def _pose(self, tr, frame, mean, cov, error, map_seq, resampled, start, workers_s, map_wait_s):
        return wire.encode(
            "pose",
            {
                "robot": tr.robot,
                "seq": frame.seq,
                "t_s": frame.t_s,
                "mean": mean,
                "cov": cov,
                "map_term": error.term if applies(tr.cfg) else np.zeros((3, 3)),
                "particles": tr.cfg.particles,
                "map_seq": map_seq,
                "resampled": resampled,
                "tracker_s": time.perf_counter() - start,
                "workers_s": workers_s,
                "map_wait_s": map_wait_s,
            },
        )
