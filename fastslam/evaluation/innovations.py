"""The innovations of a frame's associated observations, for the NIS in metrics.json.

The filter's step (`fastslam.core.filter.step`) does not return its innovations (the cloud's
workers compute them apart and send only weights), so the offline run recomputes them from
the set before the step and the step's association: each particle's prediction through the
frame's controls (`fastslam.core.coast.catch_up`, the step's own), its landmark at the slot
it associated, and the linearised observation model of ALGORITHM.md.
"""

from __future__ import annotations

import numpy as np

from fastslam.core.association import Association
from fastslam.core.coast import catch_up, coast_moves
from fastslam.core.config import RobotModel
from fastslam.core.frames import Frame
from fastslam.core.observation import innovation, observe
from fastslam.core.state import ParticleState
from fastslam.evaluation.metrics import observation_nis


def frame_nis(
    state: ParticleState,
    frame: Frame,
    robot: RobotModel,
    assoc: Association | None,
    predicted: tuple[np.ndarray, np.ndarray] | None = None,
    seen: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """`(Z,)`: the NIS of each observation of `frame` (`metrics.observation_nis`) for the set
    `state` before the step and the step's association `assoc` (`StepInfo.association`, the
    particles before resampling; None or no observation associated: NaN). `predicted` and
    `seen` (`StepInfo.predicted`, `StepInfo.seen`): the step's own prediction and landmarks,
    the same numbers as predicting and reading the map again here, which they save."""
    nz = frame.z.shape[0]
    if assoc is None or nz == 0 or not assoc.associated.any():
        return np.full(nz, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):  # unassociated: a zero landmark
        return _nis(state, frame, robot, assoc, predicted, seen)


def _nis(state, frame, robot, assoc, predicted, seen) -> np.ndarray:
    if predicted is None:
        predicted = catch_up(
            state.poses, state.pose_cov, *coast_moves(state.coast, frame.control, frame.dt_s),
            robot.motion,
        )  # fmt: skip
    poses, pose_cov = predicted
    if seen is None:
        seen = state.landmarks.grid(np.where(assoc.associated, assoc.slots, -1))[:2]
    lm_mean, lm_cov = seen
    z_hat, hv, hf = observe(poses[:, None, :], lm_mean)  # (P, Z, 2), (P, Z, 2, 3), (P, Z, 2, 2)
    v = innovation(np.broadcast_to(frame.z, z_hat.shape).copy(), z_hat)
    s = (
        hv @ pose_cov[:, None] @ np.swapaxes(hv, -1, -2)
        + hf @ lm_cov @ np.swapaxes(hf, -1, -2)
        + robot.sensor.obs_covs(frame.z)[None]
    )
    return observation_nis(v, s, assoc.associated, state.weights())
