"""A uniform grid over fixed points (compressed rows, sorted by cell), for range queries that
must not scan every point: the simulator's visibility test in worlds of 10^5-10^6 landmarks."""

from __future__ import annotations

import numpy as np


class PointGrid:
    """Points `(N, 2)` bucketed into square cells of `cell_m`; `within(centres, radius_m)` with
    radius at most `cell_m` looks at the 3 x 3 cells round each centre only."""

    def __init__(self, points: np.ndarray, cell_m: float) -> None:
        if not cell_m > 0:
            raise ValueError(f"cell_m must be > 0, got {cell_m}")
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        self.cell_m = float(cell_m)
        n = self.points.shape[0]
        self.origin = self.points.min(axis=0) if n else np.zeros(2)
        cells = self._cells(self.points)
        self.shape = (cells.max(axis=0) + 1) if n else np.ones(2, dtype=np.int64)
        keys = self._key(cells)
        self.order = np.argsort(keys, kind="stable")  # within a cell: index order
        self.sorted_keys = keys[self.order]

    def _cells(self, xy: np.ndarray) -> np.ndarray:
        return np.floor((xy - self.origin) / self.cell_m).astype(np.int64)

    def _key(self, cells: np.ndarray) -> np.ndarray:
        # One padding cell on each side, so that the neighbours of any clamped cell have keys.
        return (cells[:, 0] + 1) * (self.shape[1] + 2) + (cells[:, 1] + 1)

    def within(self, centres: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Every (centre, point) pair closer than or at `radius_m`: centre rows `(K,)` and point
        indices `(K,)`, ordered by centre, then point index."""
        if radius_m > self.cell_m:
            raise ValueError(f"radius {radius_m} exceeds the cell size {self.cell_m}")
        centres = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
        # Clamp far-away centres to the padding ring: their neighbours hold no points.
        cells = np.clip(self._cells(centres), -1, self.shape)
        offsets = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)])
        near = (cells[:, None, :] + offsets[None]).reshape(-1, 2)
        near = np.clip(near, -1, self.shape)
        keys = self._key(near)
        start = np.searchsorted(self.sorted_keys, keys, side="left")
        stop = np.searchsorted(self.sorted_keys, keys, side="right")
        counts = stop - start
        owner = np.repeat(np.arange(near.shape[0]) // 9, counts)
        at = np.repeat(start - (np.cumsum(counts) - counts), counts) + np.arange(counts.sum())
        point = self.order[at]
        d = self.points[point] - centres[owner]
        keep = np.einsum("ki,ki->k", d, d) <= radius_m * radius_m
        owner, point = owner[keep], point[keep]
        order = np.lexsort((point, owner))
        return owner[order], point[order]
