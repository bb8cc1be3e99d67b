"""Tiny matrices as nested lists of per-particle arrays ("structure of arrays").

numpy's stacked `matmul` on `(P, 2, 3)` blocks runs a small generic kernel per matrix and is
several times slower than elementwise arithmetic on contiguous `(P,)` arrays. Here a matrix is
a list of rows whose entries are arrays broadcastable against each other, or the Python float
0.0 for a structural zero, which the products skip. All functions are pure.
"""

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


def _is_zero(x) -> bool:
    return isinstance(x, float) and x == 0.0


def _dot(terms):
    """sum of a * b over the pairs, skipping structural zeros."""
    total = 0.0
    for a, b in terms:
        if _is_zero(a) or _is_zero(b):
            continue
        total = a * b if _is_zero(total) else total + a * b
    return total


def mm(a: Mat, b: Mat) -> Mat:
    """Matrix product."""
    inner = len(b)
    return [
        [_dot((a[i][k], b[k][j]) for k in range(inner)) for j in range(len(b[0]))]
        for i in range(len(a))
    ]


def mm_t(a: Mat, b: Mat) -> Mat:
    """a @ b^T."""
    return [[_dot(zip(a[i], b[j], strict=True)) for j in range(len(b))] for i in range(len(a))]


def t_mm(a: Mat, b: Mat) -> Mat:
    """a^T @ b."""
    inner = len(a)
    return [
        [_dot((a[k][i], b[k][j]) for k in range(inner)) for j in range(len(b[0]))]
        for i in range(len(a[0]))
    ]


def sym_sandwich(a: Mat, s: Mat) -> Mat:
    """a s a^T for symmetric s, computing the upper triangle once."""
    t = mm(a, s)
    n = len(a)
    out = [[0.0] * n for _ in range(n)]
    for i in range(n):
        for j in range(i, n):
            out[i][j] = out[j][i] = _dot(zip(t[i], a[j], strict=True))
    return out


def add(a: Mat, b: Mat) -> Mat:
    return [[x + y for x, y in zip(ra, rb, strict=True)] for ra, rb in zip(a, b, strict=True)]


def sub(a: Mat, b: Mat) -> Mat:
    return [[x - y for x, y in zip(ra, rb, strict=True)] for ra, rb in zip(a, b, strict=True)]


def mv(a: Mat, v: list) -> list:
    """Matrix-vector product."""
    return [_dot(zip(row, v, strict=True)) for row in a]


def inv_sym2(s: Mat) -> tuple[Mat, np.ndarray]:
    """Inverse and determinant of a symmetric 2x2."""
    det = s[0][0] * s[1][1] - s[0][1] * s[0][1]
    r = 1.0 / det
    off = -s[0][1] * r
    return [[s[1][1] * r, off], [off, s[0][0] * r]], det


def quad_sym2(v: list, s_inv: Mat) -> np.ndarray:
    """v^T S^-1 v for a symmetric 2x2 inverse."""
    return v[0] * v[0] * s_inv[0][0] + 2.0 * v[0] * v[1] * s_inv[0][1] + v[1] * v[1] * s_inv[1][1]


def chol3(a: Mat) -> Mat:
    """Lower Cholesky factor of a symmetric PSD 3x3.

    Pivots that round-off drives to zero or below are clamped to zero and their column is
    zeroed, so a rank-deficient covariance (the pose prediction after a single motion step has
    rank 2) gets a valid factor L with L L^T = A; for positive definite input it is the
    unique Cholesky factor.
    """
    tiny = 1e-300

    def recip(x):
        return np.where(x > tiny, 1.0 / np.maximum(x, tiny), 0.0)

    l00 = np.sqrt(np.maximum(a[0][0], 0.0))
    r00 = recip(l00)
    l10 = a[1][0] * r00
    l20 = a[2][0] * r00
    l11 = np.sqrt(np.maximum(a[1][1] - l10 * l10, 0.0))
    l21 = (a[2][1] - l20 * l10) * recip(l11)
    l22 = np.sqrt(np.maximum(a[2][2] - l20 * l20 - l21 * l21, 0.0))
    return [[l00, 0.0, 0.0], [l10, l11, 0.0], [l20, l21, l22]]
