"""Landmark EKF update given a sampled pose (ALGORITHM.md, step 5: the mapping half)."""

from __future__ import annotations

import numpy as np

from fastslam.core.kernels import ekf_update_kernel


def ekf_update(
    poses: np.ndarray,
    z: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """EKF update of landmarks observed from known poses, in Joseph form.

    poses `(N, 3)`, observations `z (N, 2)`, landmark means `(N, 2)` and covariances
    `(N, 2, 2)`; obs_cov R `(N, 2, 2)`, or one `(2, 2)` for all. The Joseph form
    `Sigma' = (I - K Hf) Sigma (I - K Hf)^T + K R K^T` equals the
    textbook `Sigma - K S K^T` in exact arithmetic but stays symmetric positive semi-definite
    under round-off. Compiled: `fastslam.core.kernels.ekf_update_kernel`.
    """
    n = poses.shape[0]
    mean, cov = np.empty((n, 2)), np.empty((n, 2, 2))
    ekf_update_kernel(
        np.ascontiguousarray(poses, dtype=np.float64),
        np.ascontiguousarray(z, dtype=np.float64),
        np.ascontiguousarray(lm_mean, dtype=np.float64),
        np.ascontiguousarray(lm_cov, dtype=np.float64),
        np.ascontiguousarray(np.broadcast_to(obs_cov, (n, 2, 2)), dtype=np.float64),
        mean,
        cov,
    )
    return mean, cov
