"""Landmark EKF update given a sampled pose (ALGORITHM.md, step 5: the mapping half)."""

from __future__ import annotations

import numpy as np

from fastslam.core import smallmat as sm
from fastslam.core.observation import observe_components


def ekf_update(
    poses: np.ndarray,
    z: np.ndarray,
    lm_mean: np.ndarray,
    lm_cov: np.ndarray,
    obs_cov: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """EKF update of landmarks observed from known poses, in Joseph form.

    poses `(N, 3)`, observations `z (N, 2)`, landmark means `(N, 2)` and covariances
    `(N, 2, 2)`. The Joseph form `Sigma' = (I - K Hf) Sigma (I - K Hf)^T + K R K^T` equals the
    textbook `Sigma - K S K^T` in exact arithmetic but stays symmetric positive semi-definite
    under round-off.
    """
    r = [[float(obs_cov[0, 0]), float(obs_cov[0, 1])], [float(obs_cov[1, 0]), float(obs_cov[1, 1])]]
    x = [poses[:, 0], poses[:, 1], poses[:, 2]]
    mean = [lm_mean[:, 0], lm_mean[:, 1]]
    sigma = sm.split(lm_cov)
    z_hat, _, hf = observe_components(x, mean)
    v = [z[:, 0] - z_hat[0], (z[:, 1] - z_hat[1] + np.pi) % (2.0 * np.pi) - np.pi]
    pht = sm.mm_t(sigma, hf)
    s = sm.add(sm.mm(hf, pht), r)
    s = [[s[0][0], 0.5 * (s[0][1] + s[1][0])], [0.5 * (s[0][1] + s[1][0]), s[1][1]]]
    s_inv, _ = sm.inv_sym2(s)
    gain = sm.mm(pht, s_inv)
    dm = sm.mv(gain, v)
    kh = sm.mm(gain, hf)
    a = [[1.0 - kh[0][0], -kh[0][1]], [-kh[1][0], 1.0 - kh[1][1]]]
    new_cov = sm.add(sm.sym_sandwich(a, sigma), sm.sym_sandwich(gain, r))
    new_mean = np.stack([mean[0] + dm[0], mean[1] + dm[1]], axis=-1)
    return new_mean, sm.join(new_cov, (poses.shape[0],))
