"""Range-bearing observation model, its Jacobians, visibility and inversion."""

from __future__ import annotations

import numpy as np

from fastslam.angles import wrap_angle
from fastslam.config import SensorConfig


def observe(poses: np.ndarray, lm_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted observation and Jacobians (Bailey's `compute_jacobians`).

    poses `(..., 3)` broadcast against landmark positions `lm_xy (..., 2)`. Returns
    `z_hat (..., 2)` as (range, wrapped bearing), `Hv (..., 2, 3)` with respect to the pose and
    `Hf (..., 2, 2)` with respect to the landmark.
    """
    dx = lm_xy[..., 0] - poses[..., 0]
    dy = lm_xy[..., 1] - poses[..., 1]
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    shape = np.broadcast_shapes(dx.shape, poses[..., 2].shape)
    z_hat = np.empty((*shape, 2))
    z_hat[..., 0] = d
    z_hat[..., 1] = wrap_angle(np.arctan2(dy, dx) - poses[..., 2])
    hf = np.empty((*shape, 2, 2))
    hf[..., 0, 0] = dx / d
    hf[..., 0, 1] = dy / d
    hf[..., 1, 0] = -dy / d2
    hf[..., 1, 1] = dx / d2
    hv = np.empty((*shape, 2, 3))
    hv[..., :, :2] = -hf
    hv[..., 0, 2] = 0.0
    hv[..., 1, 2] = -1.0
    return z_hat, hv, hf


def innovation(z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
    """z - z_hat with the bearing wrapped; shapes `(..., 2)`."""
    v = z - z_hat
    v[..., 1] = wrap_angle(v[..., 1])
    return v


def visible(pose: np.ndarray, lm_xy: np.ndarray, sensor: SensorConfig) -> np.ndarray:
    """Which landmarks `(L, 2)` the sensor sees from `pose (3,)`: in range and field of view."""
    dx = lm_xy[:, 0] - pose[0]
    dy = lm_xy[:, 1] - pose[1]
    bearing = wrap_angle(np.arctan2(dy, dx) - pose[2])
    return (np.hypot(dx, dy) <= sensor.max_range_m) & (np.abs(bearing) <= 0.5 * sensor.fov_rad)


def landmark_from_observation(
    poses: np.ndarray, z: np.ndarray, obs_cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Initial landmark mean `(..., 2)` and covariance `(..., 2, 2)` (Bailey's `add_feature`).

    poses `(..., 3)` broadcast against observations `z (..., 2)`; `Sigma = Gz R Gz^T` with
    Gz the Jacobian of the inverse observation with respect to (range, bearing).
    """
    r, b = z[..., 0], z[..., 1]
    angle = poses[..., 2] + b
    c, s = np.cos(angle), np.sin(angle)
    shape = np.broadcast_shapes(r.shape, poses[..., 0].shape)
    mean = np.empty((*shape, 2))
    mean[..., 0] = poses[..., 0] + r * c
    mean[..., 1] = poses[..., 1] + r * s
    gz = np.empty((*shape, 2, 2))
    gz[..., 0, 0] = c
    gz[..., 0, 1] = -r * s
    gz[..., 1, 0] = s
    gz[..., 1, 1] = r * c
    cov = gz @ obs_cov @ np.swapaxes(gz, -1, -2)
    return mean, 0.5 * (cov + np.swapaxes(cov, -1, -2))
