"""Closed-form batched linear algebra for the tiny matrices of FastSLAM.

numpy's stacked `linalg` routines pay a per-call overhead that dominates for 2x2 and 3x3
blocks; these closed forms are exact and vectorise over any leading shape.
"""

from __future__ import annotations

import numpy as np

from fastslam import smallmat


def sym(a: np.ndarray) -> np.ndarray:
    """Symmetric part of `(..., n, n)` matrices."""
    return 0.5 * (a + np.swapaxes(a, -1, -2))


def inv2(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and determinant of symmetric `(..., 2, 2)` matrices."""
    p, q, s = a[..., 0, 0], a[..., 0, 1], a[..., 1, 1]
    det = p * s - q * q
    inv = np.empty_like(a)
    inv[..., 0, 0] = s / det
    inv[..., 1, 1] = p / det
    inv[..., 0, 1] = inv[..., 1, 0] = -q / det
    return inv, det


def quad2(v: np.ndarray, a_inv: np.ndarray) -> np.ndarray:
    """v^T A^-1 v for `v (..., 2)` and `a_inv (..., 2, 2)`."""
    return np.einsum("...i,...ij,...j->...", v, a_inv, v)


def gauss_logpdf2(v: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(v; 0, cov) for innovations `v (..., 2)` and covariances `cov (..., 2, 2)`."""
    cov_inv, det = inv2(cov)
    return -0.5 * quad2(v, cov_inv) - np.log(2.0 * np.pi) - 0.5 * np.log(det)


def chol3_psd(a: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of symmetric positive semi-definite `(..., 3, 3)` matrices.

    Pivots that round-off drives to zero or below are clamped to zero and their column is
    zeroed, so a rank-deficient covariance (the pose prediction after a single motion step has
    rank 2) gets a valid factor L with L L^T = A instead of a failure. For positive definite
    input this is the unique Cholesky factor, equal to `numpy.linalg.cholesky`.
    """
    factor = smallmat.chol3(smallmat.split(a))
    return smallmat.join(factor, a.shape[:-2])
