"""Counter-based random numbers: Philox4x32-10 (Salmon et al., SC'11), compiled (numba).

Every random number of a run is a pure function of (seed, stream, step, index, draw), where
`index` is the global particle index (or the observation index in the simulator). A filter
split over any number of workers, in any shard layout, therefore draws exactly the numbers the
onboard filter draws. numpy's own `Philox` bit generator is sequential (one counter per
generator object), and making one object per particle would put a Python loop on the hot path;
the block function (`fastslam.core.kernels`) is the same published algorithm, checked bit for
bit against the Random123 known-answer vectors in the tests. Two 32-bit words make one double
as in genrand_res53.

Counter words: (index, step, stream, block); key words: the seed's low and high 32 bits.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from fastslam.core.kernels import normals_kernel, philox_kernel, uniforms_kernel


class Stream(IntEnum):
    """Independent random streams; the value is the counter's third word."""

    PROPOSAL = 1
    RESAMPLE = 2
    SIM_CONTROL = 3
    SIM_OBSERVATION = 4
    LINK_UP = 5
    LINK_DOWN = 6
    FALLBACK = 7
    WORLD = 8


def philox4x32(counter: np.ndarray, key: np.ndarray, rounds: int = 10) -> np.ndarray:
    """Philox4x32 block function.

    counter: `(..., 4)` unsigned integers below 2**32 (higher bits are ignored); key: `(2,)`
    or `(..., 2)`. Returns `(..., 4)` uint64 arrays holding 32-bit words. Compiled:
    `fastslam.core.kernels.philox_kernel`.
    """
    ctr = np.asarray(counter, dtype=np.uint64)
    k = np.asarray(key, dtype=np.uint64)
    shape = np.broadcast_shapes(ctr.shape[:-1], k.shape[:-1])
    ctr = np.ascontiguousarray(np.broadcast_to(ctr, (*shape, 4)).reshape(-1, 4))
    k = np.ascontiguousarray(np.broadcast_to(k, (*shape, 2)).reshape(-1, 2))
    out = np.empty_like(ctr)
    philox_kernel(ctr, k, rounds, out)
    return out.reshape(*shape, 4)


def _key(seed: int) -> np.ndarray:
    if not 0 <= seed < 2**64:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return np.array([seed & 0xFFFFFFFF, seed >> 32], dtype=np.uint64)


def counter_words(seed: int, stream: Stream, step: int) -> tuple[np.uint64, ...]:
    """The key words of `seed` and the stream and step words of a counter, for kernels that
    draw their numbers inline (`fastslam.core.kernels.draw_kernel`): the numbers are those of
    `normals` for the same (seed, stream, step, index)."""
    if not 0 <= step < 2**32:
        raise ValueError(f"step must be in [0, 2**32), got {step}")
    key = _key(seed)
    return key[0], key[1], np.uint64(int(stream)), np.uint64(step)


def uniforms(
    seed: int, stream: Stream, step: int | np.ndarray, index: np.ndarray, n: int
) -> np.ndarray:
    """`(N, n)` uniforms in the open interval (0, 1), 53-bit resolution, one row per index.

    `step` is one step for every row, or `(N,)` steps, one per row (the simulator draws a
    whole run's noise in one call).
    """
    return _draw(uniforms_kernel, seed, stream, step, index, n)


def normals(
    seed: int, stream: Stream, step: int | np.ndarray, index: np.ndarray, n: int
) -> np.ndarray:
    """`(N, n)` standard normal draws: Box-Muller on pairs of uniforms, `(u0, u1)` giving
    `sqrt(-2 log u0) (cos, sin)(2 pi u1)` (compiled with the uniforms in one loop)."""
    return _draw(normals_kernel, seed, stream, step, index, n)


def _draw(kernel, seed, stream, step, index, n) -> np.ndarray:
    index = np.asarray(index, dtype=np.uint64).reshape(-1)
    if isinstance(step, int | np.integer):  # one step for every row: the filter's case
        if not 0 <= step < 2**32:
            raise ValueError(f"step must be in [0, 2**32), got {step}")
        rows = np.full(index.shape, step, dtype=np.uint64)
    else:
        step_arr = np.asarray(step, dtype=np.int64)
        if step_arr.size and not (step_arr.min() >= 0 and step_arr.max() < 2**32):
            raise ValueError(f"step must be in [0, 2**32), got {step}")
        rows = np.ascontiguousarray(
            np.broadcast_to(step_arr.astype(np.uint64).reshape(-1), index.shape)
        )
    key = _key(seed)
    out = np.empty((index.size, n))
    # Counter (index, step, stream, block); block b gives columns 2b, 2b + 1.
    kernel(key[0], key[1], np.uint64(int(stream)), rows, np.ascontiguousarray(index), out)
    return out
