"""Tiny matrices as nested lists of per-particle arrays ("structure of arrays"): a matrix is
a list of rows whose entries are arrays broadcastable against each other, or the Python float
0.0 for a structural zero. The observation model builds its Jacobians so (the hot loops that
used this algebra are compiled now: fastslam.core.kernels)."""

from __future__ import annotations

import numpy as np

Mat = list[list]


def split(a: np.ndarray) -> Mat:
    """`(..., n, m)` array -> n x m nested list of contiguous `(...)` arrays."""
    return [
        [np.ascontiguousarray(a[..., i, j]) for j in range(a.shape[-1])] for i in range(a.shape[-2])
    ]


def join(m: Mat, shape: tuple[int, ...]) -> np.ndarray:
    """Nested list -> `(*shape, n, m)` array."""
    out = np.empty((*shape, len(m), len(m[0])))
    for i, row in enumerate(m):
        for j, v in enumerate(row):
            out[..., i, j] = v
    return out
