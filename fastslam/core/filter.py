"""One FastSLAM 2.0 step over the whole particle set (ALGORITHM.md), vectorised.

The step is the composition of the pieces the cloud services run apart: the mapper's map
slices (`fastslam.core.mapping`), a worker's association, proposal and weight and the tracker's
resampling and draw (`fastslam.core.tracking`), then the mapper's landmark updates. This
function is the onboard reference that the distributed runs must reproduce (onboard, the
landmarks that tracking read are handed to the map update instead of read again).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fastslam.core.association import Association
from fastslam.core.coast import catch_up, coast_estimate, coast_moves, next_coast
from fastslam.core.config import FilterConfig, MotionConfig, RobotModel
from fastslam.core.consider import combine_held, held_moments
from fastslam.core.estimate import PoseEstimate
from fastslam.core.frames import Frame
from fastslam.core.mapping import StepRecord, apply_record, map_slices
from fastslam.core.rng import Stream, normals
from fastslam.core.state import ParticleState
from fastslam.core.tracking import associate, conclude, conclude_drawn, sample_and_weigh, weigh


@dataclass(frozen=True, eq=False)
class StepInfo:
    """What one step did: the estimate and normalised weights `(P,)` before resampling, the
    resampling ancestors `(P,)` (None if it did not resample), the association, and the step
    record the mapper applies (`fastslam.core.mapping.StepRecord`; None without
    observations). With observations, also what the step weighed: the particles predicted
    through the frame, `predicted` (poses `(P, 3)`, covariances `(P, 3, 3)`), and the
    landmarks associated, `seen` (mean `(P, Z, 2)`, cov `(P, Z, 2, 2)`, zeros elsewhere),
    so that the offline run takes the innovations (`fastslam.evaluation.innovations`) without
    predicting and reading the map again. `held` `(Z,)` (known association, with
    observations): what the particles hold of each observation's landmark, for the pose
    covariance's consider term (fastslam.core.consider)."""

    estimate: PoseEstimate
    weights: np.ndarray
    ancestors: np.ndarray | None
    association: Association | None
    record: StepRecord | None = None
    predicted: tuple[np.ndarray, np.ndarray] | None = None
    seen: tuple[np.ndarray, np.ndarray] | None = None
    held: np.ndarray | None = None


def held_of(
    log_w: np.ndarray, frame_log_w: np.ndarray, seen_mean: np.ndarray, seen_cov: np.ndarray
) -> np.ndarray:
    """`(Z,)`: what the whole set holds of each landmark seen (`fastslam.core.consider`),
    weighed as `fastslam.core.tracking.conclude` weighs: the log-weights before the frame
    `log_w (P,)` plus the frame's `frame_log_w (P,)`; as one block of rows, as the tracker
    adds up the workers'."""
    return combine_held([(1.0, *held_moments(seen_mean, seen_cov, log_w + frame_log_w))])


def step(
    state: ParticleState, frame: Frame, robot: RobotModel, cfg: FilterConfig
) -> tuple[ParticleState, StepInfo]:
    """Advance the particle set by one frame; a pure function of its inputs and `cfg.seed`.

    A frame without observations only extends the set's coast (`fastslam.core.coast`): its
    estimate comes from the moments of the set as last drawn, in O(1); the particles move at
    the next frame with observations (or when the coast reaches COAST_FRAMES), through all
    those frames in one pass."""
    if frame.z.shape[0] == 0:
        poses, pose_cov, coast = next_coast(
            state.poses, state.pose_cov, state.weights, state.coast, frame.control, frame.dt_s,
            robot.motion,
        )  # fmt: skip
        return replace(state, poses=poses, pose_cov=pose_cov, coast=coast), StepInfo(
            coast_estimate(coast), coast.anchor.weights, None, None
        )
    # One pass through the coast's frames and this one, as the workers and the tracker make.
    moves = coast_moves(state.coast, frame.control, frame.dt_s)
    poses, pose_cov = catch_up(state.poses, state.pose_cov, *moves, robot.motion)

    sensor = robot.sensor
    slices = map_slices(state, poses, frame.z_ids, sensor, cfg.association, cfg.candidate_margin_m)
    assoc, seen_mean, seen_cov = associate(poses, pose_cov, frame.z, slices, sensor, cfg)
    if cfg.order == "draw_first":
        draws = normals(cfg.seed, Stream.PROPOSAL, frame.seq, np.arange(state.particles), 3)
        sample = sample_and_weigh(
            poses, pose_cov, frame.z, assoc, seen_mean, seen_cov, sensor, cfg, draws
        )
        done = conclude_drawn(state.log_w, sample, assoc, frame.seq, frame.z, frame.z_ids, cfg)
        held = None
        if cfg.association == "known":
            held = held_of(state.log_w, sample.log_weight, seen_mean, seen_cov)
        state = apply_record(state, done.record, sensor, cfg, (seen_mean, seen_cov))
        return state, StepInfo(
            done.estimate, done.weights, done.record.ancestors, assoc, done.record,
            (poses, pose_cov), (seen_mean, seen_cov), held,
        )  # fmt: skip
    prop = weigh(poses, pose_cov, frame.z, assoc, seen_mean, seen_cov, sensor, cfg)
    done = conclude(state.log_w, prop, assoc, frame.seq, frame.z, frame.z_ids, cfg)
    held = None
    if cfg.association == "known":
        held = held_of(state.log_w, prop.log_weight, seen_mean, seen_cov)
    # The map is the one tracking read: the landmarks seen need not be read again.
    rows = done.record.ancestors
    seen = (seen_mean, seen_cov) if rows is None else (seen_mean[rows], seen_cov[rows])
    state = apply_record(state, done.record, sensor, cfg, seen)
    return state, StepInfo(
        done.estimate, done.weights, done.record.ancestors, assoc, done.record,
        (poses, pose_cov), (seen_mean, seen_cov), held,
    )  # fmt: skip


def caught_up(state: ParticleState, motion: MotionConfig) -> ParticleState:
    """The set as of its last frame: the particles moved through its coast's frames."""
    if state.coast is None:
        return state
    poses, pose_cov = catch_up(state.poses, state.pose_cov, *state.coast.controls(), motion)
    return replace(state, poses=poses, pose_cov=pose_cov, coast=None)
