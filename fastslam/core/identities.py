"""Known association's slot layout: the store slot of each landmark identity.

Slots are given in creation order (a prior map's landmarks first, in a spatial order), not by
identity: identities are the data's names (barcodes, indices in some file) and need not lie
near each other where the landmarks do, whereas landmarks created one after another do. So a
step's landmarks share few store blocks, and a step copies few.

The table is shared by every particle (all see the same identities) and persistent: extending
it returns a new table and leaves the old one as it was. Lookups are binary searches in a large
sorted base and a small sorted tail; an extension copies the tail only, and merges it into the
base when it grows past the square root of the base (amortised O(sqrt M) per new identity).
"""

from __future__ import annotations

import math

import numpy as np

from fastslam.core.kernels import known_slots_kernel

_MIN_TAIL = 1024


def _sorted(ids: np.ndarray, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(ids, kind="stable")
    return ids[order], slots[order]


class IdTable:
    """identity -> slot for `size` identities (slots 0 .. size-1)."""

    __slots__ = ("_base", "_tail", "size")

    def __init__(self, base, tail, size: int) -> None:
        self._base = base  # (ids sorted, their slots)
        self._tail = tail
        self.size = size

    @staticmethod
    def of(ids: np.ndarray) -> IdTable:
        """Identities `ids (M,)` (unique, >= 0) in slots 0 .. M-1, in that order."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        if np.unique(ids).size != ids.size or (ids.size and ids.min() < 0):
            raise ValueError("identities must be unique and >= 0")
        empty = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        return IdTable(_sorted(ids, np.arange(ids.size)), empty, ids.size)

    def lookup(self, ids: np.ndarray) -> np.ndarray:
        """`(N,)` slot of each of `ids (N,)`; -1 where the table does not hold it."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        out = np.full(ids.shape[0], -1, dtype=np.int64)
        for keys, slots in (self._base, self._tail):
            if keys.size:
                at = np.minimum(np.searchsorted(keys, ids), keys.size - 1)
                hit = keys[at] == ids
                out[hit] = slots[at[hit]]
        return out

    def assign(self, ids: np.ndarray, take: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The slot of each of `ids (N,)` where `take (N,)`, -1 elsewhere; an identity the
        table lacks gets the next free slot in order (the slot `extend` gives it). Also `(K,)`
        those new identities. One compiled pass (`known_slots_kernel`): a frame's few
        identities cost less there than in numpy's calls."""
        ids = np.ascontiguousarray(ids, dtype=np.int64).reshape(-1)
        out = np.empty(ids.shape[0], dtype=np.int64)
        (base_keys, base_slots), (tail_keys, tail_slots) = self._base, self._tail
        known_slots_kernel(
            base_keys, base_slots, tail_keys, tail_slots, self.size, ids,
            np.ascontiguousarray(take, dtype=np.bool_), out,
        )  # fmt: skip
        return out, ids[out >= self.size]

    def extend(self, new_ids: np.ndarray) -> IdTable:
        """The table with `new_ids (K,)` (unique, absent, >= 0) in slots size .. size+K-1."""
        new_ids = np.asarray(new_ids, dtype=np.int64).reshape(-1)
        if new_ids.size == 0:
            return self
        if (self.lookup(new_ids) >= 0).any() or np.unique(new_ids).size != new_ids.size:
            raise ValueError("identities to add must be new and unique")
        slots = self.size + np.arange(new_ids.size)
        tail = _sorted(
            np.concatenate([self._tail[0], new_ids]), np.concatenate([self._tail[1], slots])
        )
        size = self.size + new_ids.size
        if tail[0].size > max(_MIN_TAIL, 4 * int(math.sqrt(size))):
            base = _sorted(
                np.concatenate([self._base[0], tail[0]]), np.concatenate([self._base[1], tail[1]])
            )
            return IdTable(base, (tail[0][:0], tail[1][:0]), size)
        return IdTable(self._base, tail, size)

    def ids_of_slots(self) -> np.ndarray:
        """`(size,)`: the identity in each slot. O(M): for whole-map outputs."""
        out = np.empty(self.size, dtype=np.int64)
        for keys, slots in (self._base, self._tail):
            out[slots] = keys
        return out
