"""Motion models and the pose-prediction covariance (ALGORITHM.md, step 1)."""

from __future__ import annotations

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.config import MotionConfig
from fastslam.core.kernels import predict_kernel

MOTION_CODES = {"unicycle": 0, "bicycle": 1, "ackermann": 2}  # predict_kernel's `kind`


def motion_jacobians(
    poses: np.ndarray, control: np.ndarray, dt_s: float, motion: MotionConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted poses `(P, 3)` and the Jacobians `Gv (P, 3, 3)`, `Gu (P, 3, 2)`.

    bicycle (Bailey's `predict`): controls (V, G); unicycle: controls (v, w); ackermann
    (ACFR's car, `MotionConfig`): controls (v_e, alpha), one Euler step of

        v_c = v_e / (1 - tan(alpha) H / L),   w = v_c tan(alpha) / L
        x' = v_c cos(phi) - w (a sin(phi) + b cos(phi))
        y' = v_c sin(phi) + w (a cos(phi) - b sin(phi)),   phi' = w.

    Jacobians are taken at the pose before the motion.
    """
    n = poses.shape[0]
    speed, second = float(control[0]), float(control[1])
    phi = poses[:, 2]
    out = np.empty_like(poses)
    gv = np.zeros((n, 3, 3))
    gv[:, 0, 0] = gv[:, 1, 1] = gv[:, 2, 2] = 1.0
    gu = np.zeros((n, 3, 2))
    if motion.kind == "bicycle":
        steer = second
        c, s = np.cos(steer + phi), np.sin(steer + phi)
        dist = speed * dt_s
        out[:, 0] = poses[:, 0] + dist * c
        out[:, 1] = poses[:, 1] + dist * s
        out[:, 2] = wrap_angle(phi + dist * np.sin(steer) / motion.wheelbase_m)
        gv[:, 0, 2] = -dist * s
        gv[:, 1, 2] = dist * c
        gu[:, 0, 0] = dt_s * c
        gu[:, 0, 1] = -dist * s
        gu[:, 1, 0] = dt_s * s
        gu[:, 1, 1] = dist * c
        gu[:, 2, 0] = dt_s * np.sin(steer) / motion.wheelbase_m
        gu[:, 2, 1] = dist * np.cos(steer) / motion.wheelbase_m
    elif motion.kind == "ackermann":
        big_l, h = motion.wheelbase_m, motion.encoder_offset_m
        a, b = motion.sensor_ahead_m, motion.sensor_left_m
        tan, sec2 = np.tan(second), 1.0 / np.cos(second) ** 2
        k = 1.0 - tan * h / big_l
        v_c = speed / k
        w = v_c * tan / big_l
        c, s = np.cos(phi), np.sin(phi)
        lever_x, lever_y = a * s + b * c, a * c - b * s
        dx = dt_s * (v_c * c - w * lever_x)
        dy = dt_s * (v_c * s + w * lever_y)
        out[:, 0] = poses[:, 0] + dx
        out[:, 1] = poses[:, 1] + dy
        out[:, 2] = wrap_angle(phi + dt_s * w)
        gv[:, 0, 2] = -dy
        gv[:, 1, 2] = dx
        dvc = np.array([1.0 / k, speed * (h / big_l) * sec2 / k**2])  # d v_c / d (v_e, alpha)
        dw = np.array([dvc[0] * tan / big_l, (dvc[1] * tan + v_c * sec2) / big_l])
        for j in range(2):
            gu[:, 0, j] = dt_s * (dvc[j] * c - dw[j] * lever_x)
            gu[:, 1, j] = dt_s * (dvc[j] * s + dw[j] * lever_y)
            gu[:, 2, j] = dt_s * dw[j]
    else:
        yaw_rate = second
        c, s = np.cos(phi), np.sin(phi)
        dist = speed * dt_s
        out[:, 0] = poses[:, 0] + dist * c
        out[:, 1] = poses[:, 1] + dist * s
        out[:, 2] = wrap_angle(phi + yaw_rate * dt_s)
        gv[:, 0, 2] = -dist * s
        gv[:, 1, 2] = dist * c
        gu[:, 0, 0] = dt_s * c
        gu[:, 1, 0] = dt_s * s
        gu[:, 2, 1] = dt_s
    return out, gv, gu


def predict(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    control: np.ndarray,
    dt_s: float,
    motion: MotionConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Move every particle by the (noisy) control; grow its prediction covariance.

    poses `(P, 3)`, pose_cov `(P, 3, 3)`; returns new arrays of the same shapes with
    `Pv = Gv Pv Gv^T + Gu Q Gu^T`, Q from `MotionConfig.step_control_var` (Bailey's fastslam2
    `predict`: the pose is not sampled here; FastSLAM 2.0 samples it from the proposal once
    observations arrive). The Jacobians are `motion_jacobians`'; the loop over particles is
    compiled (`fastslam.core.kernels.predict_kernel`).
    """
    # A copy: the frames' arrays are read-only, and numba compiles apart for those.
    control = np.array(control, dtype=np.float64).reshape(1, 2)
    return predict_frames(poses, pose_cov, control, np.array([float(dt_s)]), motion)


def predict_frames(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    controls: np.ndarray,
    dt_s: np.ndarray,
    motion: MotionConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """`predict` through K frames, controls `(K, 2)` over dt_s `(K,)`, in one pass over the
    particles: K calls of `predict`, one frame after another, to rounding (1e-15; the kernel
    turns each heading's cosine and sine by the frames' angles instead of taking them)."""
    controls = np.ascontiguousarray(controls, dtype=np.float64).reshape(-1, 2)
    dt_s = np.ascontiguousarray(dt_s, dtype=np.float64).reshape(-1)
    if controls.shape[0] != dt_s.shape[0]:
        raise ValueError(f"{controls.shape[0]} controls for {dt_s.shape[0]} dt_s")
    p = poses.shape[0]
    out, out_cov = np.empty((p, 3)), np.empty((p, 3, 3))
    var = np.ascontiguousarray(motion.step_control_vars(dt_s))
    predict_kernel(
        np.ascontiguousarray(poses, dtype=np.float64),
        np.ascontiguousarray(pose_cov, dtype=np.float64),
        controls,
        dt_s,
        MOTION_CODES[motion.kind],
        float(motion.wheelbase_m),
        float(motion.encoder_offset_m),
        float(motion.sensor_ahead_m),
        float(motion.sensor_left_m),
        var,
        out,
        out_cov,
    )
    return out, out_cov
