"""Closed-form batched linear algebra for the tiny matrices of FastSLAM.

numpy's stacked `linalg` routines pay a per-call overhead that dominates for 2x2 and 3x3
blocks; these closed forms are exact and vectorise over any leading shape.
"""

from __future__ import annotations

import numpy as np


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
