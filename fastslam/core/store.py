"""Copy-on-write landmark maps for a particle set: FastSLAM's landmark tree (Montemerlo et
al., AAAI 2002), made wide and shallow so that numpy can walk it for every particle at once.

Each particle's map is a tree of depth D. The particle's root is a node at level D; a node at
level l >= 1 holds F child ids of level l - 1; level 0 are the leaves, blocks of B landmarks
(a mean `(2,)`, a covariance `(2, 2)` and a `used` flag each). Slot s lives in leaf position
q = s // B, entry s % B, and the child taken at level l is (q // F^(l-1)) % F. The capacity
is B F^D slots; writing beyond it adds a root level, so D grows as log_F of the map.

Particles share every node and leaf until they write. Resampling copies P root ids. A write
copies the path of each leaf it touches, once per call, and changes nothing it did not
allocate itself (path copying): every version of the map stays valid, so one thread may read
a version while another builds the next. Node and leaf 0 of every level are the empty
subtree and are never written.

Storage is reclaimed by mark and sweep from the versions that are still alive (each version
is known to its pool by a weak reference), so nothing that a live version can reach is ever
reused. A sweep runs when a write needs more room than is free; a level doubles when the sweep
leaves it more than half full, so sweeps cost O(1) per allocation, amortised.

Leaves and nodes also hold a bounding box of the means beneath them: exact for a leaf,
conservative for a node (a copy widens its box by its new children, never shrinks it). A range
query (`near`) descends only into the subtrees that can reach it: unknown association's
candidate search does not look at landmarks out of range, however large the map.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import numpy as np

_MAX_KEY = 1 << 62  # (particle, slot) keys are int64
_FIELDS = 7  # per landmark: mean (2), cov (4), used (1)
_INITIAL_ROWS = 64


@dataclass(frozen=True)
class StoreLayout:
    """`leaf`: landmarks per leaf block (B); `fanout`: children per node (F)."""

    leaf: int = 16
    fanout: int = 64

    def __post_init__(self) -> None:
        if not 1 <= self.leaf <= 4096:
            raise ValueError(f"leaf must be in [1, 4096], got {self.leaf}")
        if not 2 <= self.fanout <= 4096:
            raise ValueError(f"fanout must be in [2, 4096], got {self.fanout}")


def _empty_boxes(n: int) -> np.ndarray:
    box = np.empty((n, 2, 2))
    box[:, 0], box[:, 1] = np.inf, -np.inf
    return box


def _segments(sorted_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For keys in ascending order: the index of each run's first element, and the run of each
    element (0, 1, ...)."""
    change = np.empty(sorted_keys.shape[0], dtype=bool)
    change[:1] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=change[1:])
    return np.flatnonzero(change), np.cumsum(change) - 1


class _Pool:
    """The arrays behind every version of one lineage of maps; level 0 are the leaves."""

    def __init__(self, layout: StoreLayout) -> None:
        self.layout = layout
        self.lock = threading.Lock()
        self.versions: weakref.WeakSet[Landmarks] = weakref.WeakSet()
        # Leaf entries as one record each, copied and gathered in one go:
        # (mean x, mean y, cov xx, cov xy, cov yx, cov yy, used 1.0 / 0.0).
        self.leaf = np.zeros((_INITIAL_ROWS, layout.leaf, _FIELDS))
        self.box: list[np.ndarray] = [_empty_boxes(_INITIAL_ROWS)]  # per level
        self.nodes: list[np.ndarray | None] = [None]  # per level >= 1: (N, F) child ids
        self.free: list[np.ndarray] = [np.arange(_INITIAL_ROWS - 1, 0, -1, dtype=np.int32)]
        self.sweeps = 0

    def rows(self, level: int) -> int:
        return self.box[level].shape[0]

    def ensure_level(self, level: int) -> None:
        while len(self.nodes) <= level:
            f = self.layout.fanout
            self.nodes.append(np.zeros((_INITIAL_ROWS, f), dtype=np.int32))
            self.box.append(_empty_boxes(_INITIAL_ROWS))
            self.free.append(np.arange(_INITIAL_ROWS - 1, 0, -1, dtype=np.int32))

    # allocation (callers hold the lock)

    def allocate(self, needs: list[int]) -> list[np.ndarray]:
        """Fresh ids, `needs[l]` of level l, never reachable from a live version."""
        if any(len(self.free[lvl]) < n for lvl, n in enumerate(needs)):
            self._sweep()
            for lvl, n in enumerate(needs):
                rows, free = self.rows(lvl), len(self.free[lvl])
                live = rows - free
                if 3 * (live + n) > rows:  # keep two thirds free: sweeps stay rare
                    self._grow(lvl, max(2 * rows, 3 * (live + n)))
        out = []
        for lvl, n in enumerate(needs):
            free = self.free[lvl]
            out.append(free[len(free) - n :][::-1].copy())
            self.free[lvl] = free[: len(free) - n]
        return out

    def _grow(self, level: int, rows: int) -> None:
        old = self.rows(level)

        def bigger(a: np.ndarray) -> np.ndarray:
            out = np.zeros((rows, *a.shape[1:]), dtype=a.dtype)
            out[:old] = a
            return out

        # Readers may hold the old arrays: they keep every entry they can reach.
        if level == 0:
            self.leaf = bigger(self.leaf)
        else:
            self.nodes[level] = bigger(self.nodes[level])
        box = _empty_boxes(rows)
        box[:old] = self.box[level]
        self.box[level] = box
        added = np.arange(rows - 1, old - 1, -1, dtype=np.int32)
        self.free[level] = np.concatenate([added, self.free[level]])

    def _sweep(self) -> None:
        """Free every id that no live version reaches (mark from the roots down)."""
        self.sweeps += 1
        marks = [np.zeros(self.rows(lvl), dtype=bool) for lvl in range(len(self.box))]
        for version in list(self.versions):
            marks[version.depth][version.root] = True
        for lvl in range(len(self.nodes) - 1, 0, -1):
            live = np.flatnonzero(marks[lvl])
            marks[lvl - 1][self.nodes[lvl][live].ravel()] = True
        for lvl, mark in enumerate(marks):
            mark[0] = True
            self.free[lvl] = np.flatnonzero(~mark)[::-1].astype(np.int32)

    def register(self, version: Landmarks) -> None:
        with self.lock:
            self.versions.add(version)


class Landmarks:
    """One version of the landmark maps of P particles (immutable; see the module docstring).

    root `(P,)`: each particle's root node (level `depth`); count `(P,)`: the slots each
    particle has used so far (its next new landmark's slot with unknown association).
    """

    __slots__ = ("__weakref__", "_pool", "count", "depth", "root")

    def __init__(self, pool: _Pool, depth: int, root: np.ndarray, count: np.ndarray) -> None:
        self._pool = pool
        self.depth = depth
        self.root = root
        self.count = count
        root.setflags(write=False)
        count.setflags(write=False)
        pool.register(self)

    # construction

    @staticmethod
    def empty(particles: int, layout: StoreLayout | None = None) -> Landmarks:
        """P particles with no landmarks."""
        if particles < 1:
            raise ValueError(f"particles must be >= 1, got {particles}")
        pool = _Pool(layout or StoreLayout())
        pool.ensure_level(1)
        return Landmarks(
            pool, 1, np.zeros(particles, dtype=np.int32), np.zeros(particles, dtype=np.int64)
        )

    @staticmethod
    def shared(
        particles: int,
        mean: np.ndarray,
        cov: np.ndarray,
        slots: np.ndarray | None = None,
        layout: StoreLayout | None = None,
    ) -> Landmarks:
        """P particles that all hold the same landmarks, stored once: `mean (M, 2)`,
        `cov (M, 2, 2)` in `slots (M,)` (default 0 .. M-1)."""
        slots = np.arange(len(mean)) if slots is None else np.asarray(slots, dtype=np.int64)
        one = Landmarks.empty(1, layout).write(
            np.zeros(len(slots), dtype=np.int64), slots, mean, cov
        )
        return one.select(np.zeros(particles, dtype=np.int64))

    # shape

    @property
    def particles(self) -> int:
        return self.root.shape[0]

    @property
    def layout(self) -> StoreLayout:
        return self._pool.layout

    @property
    def capacity(self) -> int:
        """Slots addressable without a deeper tree: B F^depth."""
        return self.layout.leaf * self.layout.fanout**self.depth

    # reading

    def _descend(self, p_idx: np.ndarray, q: np.ndarray) -> list[np.ndarray]:
        """Node ids on the path to leaf position `q (N,)` of particles `p_idx (N,)`: element l is
        the id at level l (0: the leaf), int64."""
        f = self.layout.fanout
        path: list[np.ndarray] = [np.empty(0)] * (self.depth + 1)
        node = self.root[p_idx].astype(np.int64)
        path[self.depth] = node
        for lvl in range(self.depth, 0, -1):
            flat = self._pool.nodes[lvl].reshape(-1)  # one flat take per level: fastest
            node = flat[node * f + (q // f ** (lvl - 1)) % f].astype(np.int64)
            path[lvl - 1] = node
        return path

    def _records(self, p_idx: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """`(N, 7)` leaf records of `slots (N,)` of `p_idx (N,)` (zeros outside the tree)."""
        p_idx = np.asarray(p_idx, dtype=np.int64)
        slots = np.asarray(slots, dtype=np.int64)
        b = self.layout.leaf
        inside = (slots >= 0) & (slots < self.capacity)
        s = np.where(inside, slots, 0)
        leaf = np.where(inside, self._descend(p_idx, s // b)[0], 0)
        return self._pool.leaf.reshape(-1, _FIELDS)[leaf * b + s % b]

    def get(
        self, p_idx: np.ndarray, slots: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Landmarks at `slots (N,)` of particles `p_idx (N,)`: mean `(N, 2)`, cov `(N, 2, 2)`,
        used `(N,)` (False, with zeros, where the particle has no landmark in that slot)."""
        rec = self._records(p_idx, slots)
        return rec[:, :2], rec[:, 2:6].reshape(-1, 2, 2), rec[:, 6] > 0.0

    def dense(self, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every slot below `count.max()` of particles `rows (R,)` (default all): mean
        `(R, S, 2)`, cov `(R, S, 2, 2)`, used `(R, S)`. O(R S): for tests and small maps."""
        rows = np.arange(self.particles) if rows is None else np.asarray(rows, dtype=np.int64)
        s = int(self.count[rows].max()) if rows.size else 0
        p_idx = np.repeat(rows, s)
        slots = np.tile(np.arange(s), rows.size)
        mean, cov, used = self.get(p_idx, slots)
        r = rows.size
        return mean.reshape(r, s, 2), cov.reshape(r, s, 2, 2), used.reshape(r, s)

    def particle(self, p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Particle p's landmarks: slots `(K,)` in order, mean `(K, 2)`, cov `(K, 2, 2)`."""
        mean, cov, used = self.dense(np.array([p]))
        keep = used[0]
        return np.flatnonzero(keep), mean[0, keep], cov[0, keep]

    # new versions

    def select(self, ancestors: np.ndarray) -> Landmarks:
        """The maps of particles `ancestors (P',)`, shared with this version."""
        ancestors = np.asarray(ancestors, dtype=np.int64)
        if ancestors.ndim != 1 or ancestors.size == 0:
            raise ValueError("ancestors must be a non-empty 1-d array")
        if ancestors.min() < 0 or ancestors.max() >= self.particles:
            raise ValueError(f"ancestors must be in [0, {self.particles})")
        return Landmarks(self._pool, self.depth, self.root[ancestors], self.count[ancestors])

    def _deepen(self) -> Landmarks:
        """The same maps in a tree one level deeper (capacity times F)."""
        depth = self.depth + 1
        pool = self._pool
        if self.layout.leaf * self.layout.fanout**depth * self.particles >= _MAX_KEY:
            raise ValueError(f"slots beyond {self.capacity} do not fit this store's keys")
        tops, inverse = np.unique(self.root, return_inverse=True)
        with pool.lock:
            pool.ensure_level(depth)
            occupied = tops != 0  # the empty subtree stays the empty node of the new level
            new = np.zeros(tops.shape[0], dtype=np.int32)
            new[occupied] = pool.allocate([0] * depth + [int(occupied.sum())])[depth]
            pool.nodes[depth][new[occupied]] = 0
            pool.nodes[depth][new[occupied], 0] = tops[occupied]
            pool.box[depth][new[occupied]] = pool.box[depth - 1][tops[occupied]]
        return Landmarks(pool, depth, new[inverse], self.count.copy())

    def write(
        self,
        p_idx: np.ndarray,
        slots: np.ndarray,
        mean: np.ndarray,
        cov: np.ndarray,
        used: np.ndarray | None = None,
    ) -> Landmarks:
        """A new version with landmark `slots[i]` of particle `p_idx[i]` set to `mean[i] (2,)`,
        `cov[i] (2, 2)`, and marked used (or, where `used[i]` is False, removed: the slot is then
        empty in that particle). Each (particle, slot) at most once per call."""
        p_idx = np.asarray(p_idx, dtype=np.int64).reshape(-1)
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        n = p_idx.shape[0]
        mean = np.asarray(mean, dtype=np.float64).reshape(n, 2)
        cov = np.asarray(cov, dtype=np.float64).reshape(n, 2, 2)
        used = np.ones(n, dtype=bool) if used is None else np.asarray(used, dtype=bool).reshape(n)
        if slots.shape[0] != n:
            raise ValueError("p_idx and slots must have the same length")
        if n == 0:
            return self
        if p_idx.min() < 0 or p_idx.max() >= self.particles:
            raise ValueError(f"particle indices must be in [0, {self.particles})")
        if slots.min() < 0:
            raise ValueError("slots must be >= 0")
        version = self
        while int(slots.max()) >= version.capacity:
            version = version._deepen()
        return version._write(p_idx, slots, mean, cov, used)

    def _write(self, p_idx, slots, mean, cov, used) -> Landmarks:
        b, f = self.layout.leaf, self.layout.fanout
        depth, pool = self.depth, self._pool
        positions = f**depth  # leaf positions per particle
        order = np.lexsort((slots, p_idx))
        p_idx, slots, used = p_idx[order], slots[order], used[order]
        mean, cov = mean[order], cov[order]
        entry_key = p_idx * (positions * b) + slots
        if np.any(entry_key[1:] == entry_key[:-1]):
            raise ValueError("a (particle, slot) pair is written twice in one call")
        q = slots // b
        # The leaves to copy, then the nodes of each level above them: the keys ascend, so each
        # unique leaf or node is a run. reps[l]: the first unique leaf under each node of level
        # l (level 0: every unique leaf); parent_of[l - 1]: unique leaf -> node of level l.
        leaf_first, leaf_of = _segments(p_idx * positions + q)
        up, uq = p_idx[leaf_first], q[leaf_first]
        path = self._descend(up, uq)
        reps = [np.arange(leaf_first.shape[0])]
        parent_of = []
        for lvl in range(1, depth + 1):
            first, of = _segments(up * f ** (depth - lvl) + uq // f**lvl)
            reps.append(first)
            parent_of.append(of)
        with pool.lock:
            new = pool.allocate([len(r) for r in reps])
            # Leaves: copy, write the entries, widen the box by the new means. A leaf's box holds
            # its means and perhaps where they were before: conservative, never tight-checked.
            leaf_new, leaf_old = new[0], path[0]
            pool.leaf[leaf_new] = pool.leaf[leaf_old]
            rec = np.empty((p_idx.shape[0], _FIELDS))
            rec[:, :2] = np.where(used[:, None], mean, 0.0)
            rec[:, 2:6] = np.where(used[:, None], cov.reshape(-1, 4), 0.0)
            rec[:, 6] = used
            pool.leaf.reshape(-1, _FIELDS)[leaf_new[leaf_of] * b + slots % b] = rec
            leaf_box = pool.box[0]
            lo = np.minimum.reduceat(np.where(used[:, None], mean, np.inf), leaf_first, axis=0)
            hi = np.maximum.reduceat(np.where(used[:, None], mean, -np.inf), leaf_first, axis=0)
            leaf_box[leaf_new, 0] = np.minimum(leaf_box[leaf_old, 0], lo)
            leaf_box[leaf_new, 1] = np.maximum(leaf_box[leaf_old, 1], hi)
            # Nodes, bottom up: copy, point at the new children, widen the box by theirs.
            for lvl in range(1, depth + 1):
                node_new, child_new = new[lvl], new[lvl - 1]
                old = path[lvl][reps[lvl]]
                nodes = pool.nodes[lvl]
                nodes[node_new] = nodes[old]
                child_rep = reps[lvl - 1]
                parent = node_new[parent_of[lvl - 1][child_rep]]
                nodes[parent, (uq[child_rep] // f ** (lvl - 1)) % f] = child_new
                box = pool.box[lvl]
                child_box = pool.box[lvl - 1][child_new]
                starts, _ = _segments(parent)  # children come grouped by parent
                box[node_new, 0] = np.minimum(
                    box[old, 0], np.minimum.reduceat(child_box[:, 0], starts, axis=0)
                )
                box[node_new, 1] = np.maximum(
                    box[old, 1], np.maximum.reduceat(child_box[:, 1], starts, axis=0)
                )
            root = self.root.copy()
            root[up[reps[depth]]] = new[depth]
        count = self.count.copy()
        np.maximum.at(count, p_idx[used], slots[used] + 1)
        return Landmarks(pool, depth, root, count)

    # queries over the whole set

    def near(self, centres: np.ndarray, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Every used landmark within `reach_m` of its particle's centre `centres (P, 2)`:
        particle indices `(K,)` and slots `(K,)`, ordered by particle, then slot.

        Descends the trees from the roots, testing the children of each distinct node once
        against the box of the centres of the particles that reach it, so the work grows with
        the landmarks in range, not with the map (Montemerlo's tree search, vectorised)."""
        b, f = self.layout.leaf, self.layout.fanout
        pool = self._pool
        centres = np.asarray(centres, dtype=np.float64)
        p = np.arange(self.particles)
        node = self.root.astype(np.int64)
        base = np.zeros(self.particles, dtype=np.int64)  # node position within its level
        for lvl in range(self.depth, 0, -1):
            order = np.argsort(node, kind="stable")
            p, node, base = p[order], node[order], base[order]
            starts, group = _segments(node)
            c = centres[p]
            lo = np.minimum.reduceat(c, starts, axis=0) - reach_m
            hi = np.maximum.reduceat(c, starts, axis=0) + reach_m
            children = pool.nodes[lvl][node[starts]]  # (U, F)
            box = pool.box[lvl - 1][children]  # (U, F, 2, 2)
            hit = (
                (children != 0)
                & np.all(box[:, :, 0] <= hi[:, None], axis=-1)
                & np.all(box[:, :, 1] >= lo[:, None], axis=-1)
            )
            hit_row, hit_col = np.nonzero(hit)  # grouped by distinct node, in child order
            per_node = hit.sum(axis=1)
            offset = np.cumsum(per_node) - per_node
            n_pairs = per_node[group]
            pair = np.repeat(np.arange(p.shape[0]), n_pairs)
            k = np.repeat(offset[group] - (np.cumsum(n_pairs) - n_pairs), n_pairs)
            k += np.arange(pair.shape[0])
            p = p[pair]
            node = children[hit_row[k], hit_col[k]].astype(np.int64)
            base = base[pair] * f + hit_col[k]
        # Leaves: each pair's own box first, then each landmark exactly.
        c = centres[p]
        box = pool.box[0][node]
        keep = np.all(box[:, 0] <= c + reach_m, axis=-1) & np.all(box[:, 1] >= c - reach_m, axis=-1)
        p, node, base, c = p[keep], node[keep], base[keep], c[keep]
        rec = pool.leaf[node]
        d = rec[..., :2] - c[:, None]
        close = (rec[..., 6] > 0.0) & (np.einsum("kbi,kbi->kb", d, d) <= reach_m * reach_m)
        row, entry = np.nonzero(close)
        p_out, slots = p[row], base[row] * b + entry
        order = np.lexsort((slots, p_out))
        return p_out[order], slots[order]

    def _reachable(self, weights: np.ndarray | None = None):
        """The distinct non-empty leaves under the roots: ids, positions, the summed weight of
        the particles that hold each, and the lowest such particle (a canonical order)."""
        f = self.layout.fanout
        w = np.ones(self.particles) if weights is None else np.asarray(weights, dtype=np.float64)
        ids, first, inverse = np.unique(self.root, return_index=True, return_inverse=True)
        total = np.bincount(inverse.reshape(-1), weights=w, minlength=ids.shape[0])
        base = np.zeros(ids.shape[0], dtype=np.int64)
        nodes_seen = [ids.shape[0]]
        for lvl in range(self.depth, 0, -1):
            keep = ids != 0
            ids, first, total, base = ids[keep], first[keep], total[keep], base[keep]
            children = self._pool.nodes[lvl][ids].ravel()
            first = np.repeat(first, f)
            total = np.repeat(total, f)
            base = (base[:, None] * f + np.arange(f)).ravel()
            keep = children != 0
            children, first, total, base = children[keep], first[keep], total[keep], base[keep]
            order = np.lexsort((first, children))
            children, first, total, base = children[order], first[order], total[order], base[order]
            starts, _ = _segments(children)
            ids, first, base = children[starts], first[starts], base[starts]
            total = np.add.reduceat(total, starts) if starts.size else total[:0]
            nodes_seen.append(ids.shape[0])
        return ids, base, total, first, nodes_seen

    def mixture(self, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per slot that any particle uses, the weighted mixture over the particles that hold
        it (weights `(P,)`, renormalised over them): slots `(K,)`, mean `(K, 2)`,
        cov `(K, 2, 2)` = sum_p w_p (Sigma_p + d_p d_p^T) / sum_p w_p. O(distinct leaves), not
        O(P M); sums run in a canonical order (by slot, then lowest particle), so the result
        does not depend on how the pool happens to be laid out."""
        b = self.layout.leaf
        pool = self._pool
        ids, base, total, first, _ = self._reachable(weights)
        order = np.lexsort((first, base))
        ids, base, total = ids[order], base[order], total[order]
        slots = (base[:, None] * b + np.arange(b)).ravel()
        rec = pool.leaf[ids].reshape(-1, _FIELDS)
        wm = np.repeat(total, b) * rec[:, 6]
        size = int(slots.max()) + 1 if slots.size else 0
        mu = rec[:, :2]
        sig = rec[:, 2:6].reshape(-1, 2, 2)
        wsum = np.bincount(slots, weights=wm, minlength=size)
        have = wsum > 0
        safe = np.where(have, wsum, 1.0)
        mean = np.stack([np.bincount(slots, wm * mu[:, i], size) / safe for i in (0, 1)], axis=1)
        d = mu - mean[slots]
        second = sig + d[:, :, None] * d[:, None, :]
        cov = np.empty((size, 2, 2))
        for i in (0, 1):
            for j in (0, 1):
                cov[:, i, j] = np.bincount(slots, wm * second[:, i, j], size) / safe
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        return np.flatnonzero(have), mean[have], cov[have]

    def stats(self) -> StoreStats:
        """What this version reaches, and what its pool holds."""
        b, f = self.layout.leaf, self.layout.fanout
        ids, _, _, _, per_level = self._reachable()
        leaf_bytes = b * (2 + 4) * 8 + b + 32  # mean, cov, used, box
        node_bytes = f * 4 + 32
        nodes = sum(per_level[:-1])
        pool = self._pool
        pool_bytes = pool.rows(0) * leaf_bytes + sum(
            pool.rows(lvl) * node_bytes for lvl in range(1, len(pool.nodes))
        )
        return StoreStats(
            particles=self.particles,
            depth=self.depth,
            leaves=int(ids.shape[0]),
            nodes=int(nodes),
            bytes=int(ids.shape[0] * leaf_bytes + nodes * node_bytes + self.particles * 12),
            pool_bytes=int(pool_bytes),
            sweeps=pool.sweeps,
        )


@dataclass(frozen=True)
class StoreStats:
    """Distinct leaves and nodes a version reaches and their bytes (root ids and counts
    included), the bytes its pool has allocated, and how often the pool was swept."""

    particles: int
    depth: int
    leaves: int
    nodes: int
    bytes: int
    pool_bytes: int
    sweeps: int

    @property
    def bytes_per_particle(self) -> float:
        return self.bytes / self.particles
