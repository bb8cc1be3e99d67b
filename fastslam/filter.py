"""One FastSLAM 2.0 step over the whole particle set (ALGORITHM.md), vectorised.

The step is composed of the tracking half (predict, associate, proposal and weight,
resampling) and the mapping half (landmark updates and new landmarks); the cloud services
call the same pieces on shards and slices, so this function is the onboard reference that the
distributed runs must reproduce.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from fastslam.association import Association, associate_known, associate_unknown
from fastslam.config import FilterConfig, RobotModel
from fastslam.estimate import PoseEstimate, pose_estimate
from fastslam.frames import Frame
from fastslam.landmarks import ekf_update
from fastslam.motion import predict
from fastslam.observation import landmark_from_observation
from fastslam.proposal import draw, proposal
from fastslam.resampling import draw_ancestors
from fastslam.rng import Stream, normals
from fastslam.state import ParticleState, gather, with_capacity


@dataclass(frozen=True, eq=False)
class StepInfo:
    """What one step did: the estimate and normalised weights `(P,)` before resampling, the
    resampling ancestors `(P,)` (None if it did not resample), and the association."""

    estimate: PoseEstimate
    weights: np.ndarray
    ancestors: np.ndarray | None
    association: Association | None


def log_new_landmark_density(robot: RobotModel, cfg: FilterConfig) -> float:
    """log p0: the density of an observation on the new-landmark gate (unknown association)."""
    _, logdet = np.linalg.slogdet(robot.sensor.obs_cov)
    return -0.5 * cfg.gate_new - np.log(2.0 * np.pi) - 0.5 * logdet


def normalise_log_weights(log_w: np.ndarray) -> np.ndarray:
    """log_w - logsumexp(log_w), `(P,)`."""
    top = np.max(log_w)
    return log_w - (top + np.log(np.sum(np.exp(log_w - top))))


def associate(
    state: ParticleState,
    poses: np.ndarray,
    pose_cov: np.ndarray,
    frame: Frame,
    robot: RobotModel,
    cfg: FilterConfig,
) -> Association:
    """Step 2 for the predicted particles `poses (P, 3)`, `pose_cov (P, 3, 3)`."""
    if cfg.association == "known":
        return associate_known(frame.z_ids, state.lm_ids, int(state.lm_count[0]), state.particles)
    return associate_unknown(
        poses, pose_cov, frame.z, state.lm_mean, state.lm_cov, state.lm_count, robot.sensor, cfg
    )


def update_map(
    state: ParticleState,
    sampled: np.ndarray,
    frame: Frame,
    assoc: Association,
    sel_mean: np.ndarray,
    sel_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> ParticleState:
    """Step 5, the mapping half: EKF updates and new landmarks given the sampled poses
    `(P, 3)`; sel_mean `(P, Z, 2)`, sel_cov `(P, Z, 2, 2)` are the associated slices."""
    n_new = assoc.new.sum(axis=1)
    state = with_capacity(state, int((state.lm_count + n_new).max()))
    lm_mean, lm_cov = state.lm_mean.copy(), state.lm_cov.copy()
    poses_pz = sampled[:, None, :]
    z_pz = frame.z[None, :, :]
    if assoc.associated.any():
        p_idx, j_idx = np.nonzero(assoc.associated)
        mean, cov = ekf_update(
            poses_pz[p_idx, 0],
            z_pz[0, j_idx],
            sel_mean[p_idx, j_idx],
            sel_cov[p_idx, j_idx],
            obs_cov,
        )
        lm_mean[p_idx, assoc.slots[p_idx, j_idx]] = mean
        lm_cov[p_idx, assoc.slots[p_idx, j_idx]] = cov
    lm_ids = state.lm_ids
    if assoc.any_new:
        p_idx, j_idx = np.nonzero(assoc.new)
        mean, cov = landmark_from_observation(poses_pz[p_idx, 0], z_pz[0, j_idx], obs_cov)
        lm_mean[p_idx, assoc.slots[p_idx, j_idx]] = mean
        lm_cov[p_idx, assoc.slots[p_idx, j_idx]] = cov
        new_cols = np.nonzero(assoc.new_ids >= 0)[0]
        if new_cols.size:
            lm_ids = lm_ids.copy()
            lm_ids[assoc.slots[0, new_cols]] = assoc.new_ids[new_cols]
    return replace(
        state, lm_mean=lm_mean, lm_cov=lm_cov, lm_count=state.lm_count + n_new, lm_ids=lm_ids
    )


def step(
    state: ParticleState, frame: Frame, robot: RobotModel, cfg: FilterConfig
) -> tuple[ParticleState, StepInfo]:
    """Advance the particle set by one frame; a pure function of its inputs and `cfg.seed`."""
    poses, pose_cov = predict(state.poses, state.pose_cov, frame.control, frame.dt_s, robot.motion)
    if frame.z.shape[0] == 0:
        state = replace(state, poses=poses, pose_cov=pose_cov)
        weights = state.weights()
        return state, StepInfo(pose_estimate(poses, pose_cov, weights), weights, None, None)

    p = state.particles
    obs_cov = robot.sensor.obs_cov
    assoc = associate(state, poses, pose_cov, frame, robot, cfg)
    sel_mean, sel_cov = gather(
        state.lm_mean, state.lm_cov, np.where(assoc.associated, assoc.slots, -1)
    )
    prop = proposal(poses, pose_cov, frame.z, assoc.associated, sel_mean, sel_cov, obs_cov)
    log_w = state.log_w + prop.log_weight
    if cfg.association == "unknown":
        unmatched = frame.z.shape[0] - assoc.associated.sum(axis=1)
        log_w = log_w + unmatched * log_new_landmark_density(robot, cfg)
    log_w = normalise_log_weights(log_w)
    weights = np.exp(log_w)
    prop_cov = prop.chol @ np.swapaxes(prop.chol, 1, 2)
    estimate = pose_estimate(prop.mean, prop_cov, weights)

    # The weight does not depend on the draw, so resampling comes first and the copies of a
    # particle then draw different poses (Bailey's fastslam2_sim: "resampling *before*
    # computing proposal permits better particle diversity").
    ancestors = draw_ancestors(weights, frame.seq, cfg)
    mean, chol = prop.mean, prop.chol
    if ancestors is not None:
        state = state.select(ancestors)
        assoc = assoc.select(ancestors)
        mean, chol = mean[ancestors], chol[ancestors]
        sel_mean, sel_cov = sel_mean[ancestors], sel_cov[ancestors]
        log_w = state.log_w
    draws = normals(cfg.seed, Stream.PROPOSAL, frame.seq, np.arange(p), 3)
    sampled = draw(mean, chol, draws)
    state = update_map(state, sampled, frame, assoc, sel_mean, sel_cov, obs_cov)
    state = replace(state, poses=sampled, pose_cov=np.zeros_like(pose_cov), log_w=log_w)
    return state, StepInfo(estimate, weights, ancestors, assoc)
