"""The tracker's and n workers' parts of a step in one process, over the wire format, as
`cloud_tracker.steps` and `particle_workers.service.compute_held` run them when the workers
keep their rows' maps; the workers' fetches are answered from an onboard run's maps, as the
mapper would answer them, and the workers make their rows' next update between jobs
(`HeldMaps.update_idle`), as their answer loop does. For the benchmarks that measure a
worker's job or a step's bytes without a network (`benchmarks.scaling`,
`benchmarks.step_bytes`)."""

from __future__ import annotations

from dataclasses import dataclass

from cloud_tracker.held_jobs import held_jobs, tracked_of
from cloud_tracker.track import Track
from fastslam.core.coast import coast_moves
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.frames import Frame
from fastslam.core.map_pack import pack_maps
from fastslam.core.mapping import StepRecord
from fastslam.core.state import ParticleState
from fastslam.core.tracking import conclude, conclude_drawn
from fastslam.net import wire
from fastslam.net.messages import record_fields
from particle_workers.held import HeldMaps
from particle_workers.service import compute_held


@dataclass(frozen=True)
class StepBytes:
    """One observation step's messages: the jobs, the results, the record (bytes each)."""

    jobs: list[bytes]
    results: list[bytes]
    record: StepRecord
    record_bytes: int


class LocalCloud:
    """A tracker and `workers` workers that keep their rows' maps, from `state` (the maps
    after record `seq`, as an onboard run has them; no prior map)."""

    def __init__(
        self, robot: RobotModel, cfg: FilterConfig, state: ParticleState, seq: int, workers: int
    ) -> None:
        self.cfg = cfg
        self.history = {seq: state}
        self.tr = Track.start("robot1", robot, cfg, ("", ""))
        self.tr.poses, self.tr.pose_cov, self.tr.log_w = state.poses, state.pose_cov, state.log_w
        self.tr.coast, self.tr.drawn = state.coast, not state.pose_cov.any()
        if seq >= 0:
            self.tr.record_seqs.append(seq)
        self.workers = [HeldMaps(self.fetch) for _ in range(workers)]

    def fetch(self, robot, map_seq, rows, with_prior):
        maps = self.history[map_seq]
        ids = maps.ids.ids_of_slots() if maps.ids is not None else None
        return pack_maps(maps.landmarks, rows), ids, None, maps.poses[rows], maps.log_w[rows]

    def jobs(self, frame: Frame) -> list[bytes]:
        """The frame's jobs (one a worker), encoded."""
        tr = self.tr
        moves = coast_moves(tr.coast, frame.control, frame.dt_s)
        pose_cov = tr.pose_cov[:0] if tr.drawn else tr.pose_cov
        work = held_jobs(tr, frame, tr.poses, pose_cov, moves, len(self.workers))
        return [wire.encode("held_job", fields) for _, _, fields in work]

    def frame(self, frame: Frame, onboard_after: ParticleState) -> StepBytes | None:
        """Take one frame (the onboard state after it keeps the fetches answerable); an
        observation frame's messages."""
        tr = self.tr
        if frame.z.shape[0] == 0:
            tr.coast_frame(frame)
            return None
        jobs = self.jobs(frame)
        results = [
            compute_held(wire.decode(job, "held_job"), w)
            for job, w in zip(jobs, self.workers, strict=True)
        ]
        for w in self.workers:  # between jobs, as the workers' answer loop does
            while w.update_idle():
                pass
        parts = [wire.decode(r, "track_result") for r in results]
        tracked, assoc = tracked_of(parts, self.cfg.order)
        finish = conclude_drawn if self.cfg.order == "draw_first" else conclude
        done = finish(tr.log_w, tracked, assoc, frame.seq, frame.z, frame.z_ids, self.cfg)
        prev = tr.last_record
        tr.take_record(done.record)
        tr.tracked, tr.assoc = tracked, assoc
        tr.note_record(frame.seq, 0)
        self.history[frame.seq] = onboard_after
        record_bytes = len(wire.encode("record", record_fields(done.record, prev)))
        return StepBytes(jobs, results, done.record, record_bytes)
