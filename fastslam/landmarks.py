"""Landmark EKF update given a sampled pose (ALGORITHM.md, step 5: the mapping half)."""

from __future__ import annotations

import numpy as np

from fastslam.linalg import inv2, sym
from fastslam.observation import innovation, observe


def ekf_update(
    poses: np.ndarray,
    z: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """EKF update of landmarks observed from known poses, in Joseph form.

    poses `(..., 3)`, observations `z (..., 2)`, landmark means `(..., 2)` and covariances
    `(..., 2, 2)` broadcast together. The Joseph form
    `Sigma' = (I - K Hf) Sigma (I - K Hf)^T + K R K^T` equals the textbook `Sigma - K S K^T`
    in exact arithmetic but stays symmetric positive semi-definite under round-off.
    """
    z_hat, _, hf = observe(poses, lm_mean)
    v = innovation(z, z_hat)
    hf_t = np.swapaxes(hf, -1, -2)
    pht = lm_cov @ hf_t
    s = hf @ pht + obs_cov
    s_inv, _ = inv2(sym(s))
    gain = pht @ s_inv
    new_mean = lm_mean + np.einsum("...ij,...j->...i", gain, v)
    a = np.eye(2) - gain @ hf
    new_cov = a @ lm_cov @ np.swapaxes(a, -1, -2) + gain @ obs_cov @ np.swapaxes(gain, -1, -2)
    return new_mean, sym(new_cov)
