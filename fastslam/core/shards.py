"""Logical shards of the particle set, and a resampling assignment that keeps children with
their parents' maps (docs/ARCHITECTURE.md, "Logical shards").

The set's rows are cut into a fixed number of contiguous logical shards, independent of how
many workers serve them: shard s holds rows `[bounds[s], bounds[s + 1])`. A worker that keeps
a shard's maps must bring in the map of every child whose ancestor lives in another shard, so
the children of one resampling are placed to move as few as possible. Which ancestors there
are is the resampler's (systematic or stratified, `fastslam.core.resampling`); only where
each copy goes is chosen here, by a rule that depends on nothing but the ancestors and the
shards: the same in one process and in the cloud, whatever the number of workers.

Since particles after resampling are exchangeable (equal weights, each drawing with its own
row's normals), placing the copies differently changes no distribution, only which row
holds which copy (Bolić, Djurić & Hong, "Resampling algorithms and architectures for
distributed particle filters", IEEE Trans. Signal Processing 53(7), 2005, keep resampled
particles local for the same reason).
"""

from __future__ import annotations

import itertools

import numpy as np


def shard_bounds(particles: int, shards: int) -> np.ndarray:
    """`(L + 1,)` row bounds of `shards` (L) contiguous logical shards of `particles` rows:
    shard s is rows `[s P // L, (s + 1) P // L)` (empty shards where L > P)."""
    if particles < 1 or shards < 1:
        raise ValueError(f"need particles >= 1 and shards >= 1, got {particles}, {shards}")
    return (np.arange(shards + 1, dtype=np.int64) * particles) // shards


def shard_of(rows: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """The logical shard of each row `rows (N,)`, for shard `bounds (L + 1,)`."""
    return np.searchsorted(bounds, rows, side="right") - 1


def local_ancestors(ancestors: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """The same multiset of ancestors `(P,)`, placed so that the fewest children leave their
    ancestor's shard.

    Shard s has room for `n_s` rows and `c_s` children whose ancestor is in s. Its first
    `min(c_s, n_s)` such children (in ancestor order) stay in s, in its first rows; the
    `c_s - n_s` left over from shards with too many children fill the rows left free in the
    others, in row order, so a parent's overflow stays together and goes to the nearest
    shard with room. No placement moves fewer: sum over s of max(0, c_s - n_s) children
    must move, and that is how many this moves (`moved_children`)."""
    parents = np.sort(np.asarray(ancestors, dtype=np.int64), kind="stable")
    p = parents.shape[0]
    if p != bounds[-1]:
        raise ValueError(f"{p} ancestors for {int(bounds[-1])} rows")
    home = shard_of(parents, bounds)  # non-decreasing, since the parents are sorted
    shards = bounds.shape[0] - 1
    children = np.bincount(home, minlength=shards)
    kept = np.minimum(children, np.diff(bounds))
    run_start = np.cumsum(children) - children
    rank = np.arange(p) - run_start[home]
    stays = rank < kept[home]
    out = np.empty(p, dtype=np.int64)
    rows = bounds[home[stays]] + rank[stays]
    out[rows] = parents[stays]
    free = np.ones(p, dtype=bool)
    free[rows] = False
    out[free] = parents[~stays]
    return out


def moved_children(ancestors: np.ndarray, bounds: np.ndarray) -> int:
    """How many rows of `ancestors (P,)` hold a copy of a particle from another shard."""
    rows = np.arange(ancestors.shape[0])
    return int(np.count_nonzero(shard_of(ancestors, bounds) != shard_of(rows, bounds)))


def worker_ranges(particles: int, shards: int, workers: int) -> list[tuple[int, int]]:
    """The rows of each of `workers` workers: worker k serves logical shards
    `[k L // W, (k + 1) L // W)`, contiguous rows; workers left without rows (W > L, or
    empty shards) get none and are not listed."""
    bounds = shard_bounds(particles, shards)
    w = max(1, min(workers, shards))
    cuts = [int(bounds[k * shards // w]) for k in range(w + 1)]
    return [(lo, hi) for lo, hi in itertools.pairwise(cuts) if hi > lo]
