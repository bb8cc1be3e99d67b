"""The jobs of a frame when the workers keep their rows' maps (docs/ARCHITECTURE.md, "Maps
held by the workers"), and the whole set's tracking from the workers' results."""

from __future__ import annotations

import numpy as np

from cloud_tracker.track import Track
from fastslam.core.association import Association
from fastslam.core.frames import Frame
from fastslam.core.proposal import Proposal, Sample
from fastslam.core.sharded import foreign_parents, take_rows
from fastslam.core.shards import worker_ranges
from fastslam.net import wire
from fastslam.net.messages import HeldStep, held_job_fields


def held_jobs(
    tr: Track,
    frame: Frame,
    poses: np.ndarray,
    pose_cov: np.ndarray,
    moves: tuple[np.ndarray, np.ndarray],
    workers: int,
) -> list[tuple[int, int, dict]]:
    """(lo, hi, held_job fields) for each of `workers` workers, each a block of logical shards
    (so that a worker keeps the same rows from frame to frame), with what brings its maps up
    to the newest record: the resampling's parents of its rows and the tracking of those
    from other rows. The poses go along only if a long coast moved them (else the worker's
    own, as the record left them)."""
    jobs = []
    own = tr.drawn
    for lo, hi in worker_ranges(tr.cfg.particles, tr.cfg.shards, workers):
        step = None
        if tr.tracked is not None:
            anc = None if tr.record.ancestors is None else tr.record.ancestors[lo:hi]
            parents = foreign_parents(anc, lo, hi) if anc is not None else np.zeros(0, np.int64)
            step = HeldStep(
                tr.record_base, anc, take_rows(tr.tracked, parents),
                take_rows(tr.assoc, parents), parents,
            )  # fmt: skip
        fields = held_job_fields(
            tr.robot, tr.epoch, frame.seq, lo, hi, tr.model, tr.cfg, tr.has_prior,
            None if own else poses, pose_cov, moves, frame, tr.last_record, step,
        )  # fmt: skip
        jobs.append((lo, hi, fields))
    return jobs


def tracked_of(parts: list[wire.Message], order: str) -> tuple[Proposal | Sample, Association]:
    """The whole set's proposals or draws and association from the shards' track_results,
    in row order."""
    cat = lambda name: np.concatenate([m[name] for m in parts])  # noqa: E731
    if order == "draw_first":
        tracked = Sample(cat("sampled"), cat("log_weight"))
    else:
        tracked = Proposal(cat("mean"), cat("chol"), cat("log_weight"))
    return tracked, Association(cat("slots"), cat("associated"), cat("new"))
