"""Range-bearing observation model, its Jacobians, visibility and inversion."""

from __future__ import annotations

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.config import SensorConfig

# A tiny matrix as a nested list of per-particle arrays (rows of entries broadcastable
# against each other, or the float 0.0 for a structural zero).
Mat = list[list]


def _join(m: Mat, shape: tuple[int, ...]) -> np.ndarray:
    """Nested list -> `(*shape, n, m)` array."""
    out = np.empty((*shape, len(m), len(m[0])))
    for i, row in enumerate(m):
        for j, v in enumerate(row):
            out[..., i, j] = v
    return out


def observe_components(x: list, mean: list) -> tuple[list, Mat, Mat]:
    """Predicted (range, bearing) and Jacobians Hv (2x3), Hf (2x2) as component arrays.

    x: [x, y, phi] arrays; mean: [mx, my] arrays (ALGORITHM.md, observation model).
    """
    dx = mean[0] - x[0]
    dy = mean[1] - x[1]
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    a, b = dx / d, dy / d
    c, e = -dy / d2, dx / d2
    z_hat = [d, wrap_angle(np.arctan2(dy, dx) - x[2])]
    return z_hat, [[-a, -b, 0.0], [-c, -e, -1.0]], [[a, b], [c, e]]


def observe(poses: np.ndarray, lm_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted observation and Jacobians (Bailey's `compute_jacobians`), as stacked arrays.

    poses `(..., 3)` broadcast against landmark positions `lm_xy (..., 2)`. Returns
    `z_hat (..., 2)` as (range, wrapped bearing), `Hv (..., 2, 3)` with respect to the pose and
    `Hf (..., 2, 2)` with respect to the landmark.
    """
    x = [poses[..., 0], poses[..., 1], poses[..., 2]]
    z_hat, hv, hf = observe_components(x, [lm_xy[..., 0], lm_xy[..., 1]])
    shape = np.broadcast_shapes(lm_xy[..., 0].shape, poses[..., 0].shape)
    # Each entry assigned into its place broadcasts as it goes (per-frame calls: numpy's
    # broadcasting wrappers cost more than the arithmetic).
    return _join([z_hat], shape)[..., 0, :], _join(hv, shape), _join(hf, shape)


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
