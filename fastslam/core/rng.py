"""Counter-based random numbers: Philox4x32-10 (Salmon et al., SC'11), vectorised in numpy.

Every random number of a run is a pure function of (seed, stream, step, index, draw), where
`index` is the global particle index (or the observation index in the simulator). A filter
split over any number of workers, in any shard layout, therefore draws exactly the numbers the
onboard filter draws. numpy's own `Philox` bit generator is sequential (one counter per
generator object), and making one object per particle would put a Python loop on the hot path;
the block function below is the same published algorithm, checked bit for bit against the
Random123 known-answer vectors in the tests.

Counter words: (index, step, stream, block); key words: the seed's low and high 32 bits.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_MASK32 = np.uint64(0xFFFFFFFF)
_SHIFT32 = np.uint64(32)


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

    counter: `(..., 4)` unsigned integers below 2**32; key: `(2,)` or `(..., 2)`.
    Returns `(..., 4)` uint64 arrays holding 32-bit words.
    """
    ctr = np.asarray(counter, dtype=np.uint64) & _MASK32
    k = np.asarray(key, dtype=np.uint64) & _MASK32
    c0, c1, c2, c3 = ctr[..., 0], ctr[..., 1], ctr[..., 2], ctr[..., 3]
    k0, k1 = k[..., 0], k[..., 1]
    for r in range(rounds):
        if r:
            k0 = (k0 + _W0) & _MASK32
            k1 = (k1 + _W1) & _MASK32
        p0 = _M0 * c0
        p1 = _M1 * c2
        c0, c1, c2, c3 = (
            (p1 >> _SHIFT32) ^ c1 ^ k0,
            p1 & _MASK32,
            (p0 >> _SHIFT32) ^ c3 ^ k1,
            p0 & _MASK32,
        )
    return np.stack(np.broadcast_arrays(c0, c1, c2, c3), axis=-1)


def _key(seed: int) -> np.ndarray:
    if not 0 <= seed < 2**64:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return np.array([seed & 0xFFFFFFFF, seed >> 32], dtype=np.uint64)


def uniforms(
    seed: int, stream: Stream, step: int | np.ndarray, index: np.ndarray, n: int
) -> np.ndarray:
    """`(N, n)` uniforms in the open interval (0, 1), 53-bit resolution, one row per index.

    `step` is one step for every row, or `(N,)` steps, one per row (the simulator draws a
    whole run's noise in one call).
    """
    index = np.asarray(index, dtype=np.uint64).reshape(-1)
    step_arr = np.asarray(step, dtype=np.int64)
    if step_arr.size and not (step_arr.min() >= 0 and step_arr.max() < 2**32):
        raise ValueError(f"step must be in [0, 2**32), got {step}")
    rows = np.broadcast_to(step_arr.astype(np.uint64).reshape(-1), index.shape)
    blocks = (n + 1) // 2
    ctr = np.zeros((index.size, blocks, 4), dtype=np.uint64)
    ctr[..., 0] = index[:, None]
    ctr[..., 1] = rows[:, None]
    ctr[..., 2] = int(stream)
    ctr[..., 3] = np.arange(blocks, dtype=np.uint64)[None, :]
    words = philox4x32(ctr, _key(seed))
    # Two 32-bit words make one double as in genrand_res53; +0.5 keeps it off 0 and 1.
    hi = (words[..., 0::2] >> np.uint64(5)).astype(np.float64)
    lo = (words[..., 1::2] >> np.uint64(6)).astype(np.float64)
    u = (hi * 67108864.0 + lo + 0.5) / 9007199254740992.0
    return u.reshape(index.size, 2 * blocks)[:, :n]


def normals(
    seed: int, stream: Stream, step: int | np.ndarray, index: np.ndarray, n: int
) -> np.ndarray:
    """`(N, n)` standard normal draws (Box-Muller on pairs of uniforms)."""
    pairs = (n + 1) // 2
    u = uniforms(seed, stream, step, index, 2 * pairs).reshape(-1, pairs, 2)
    radius = np.sqrt(-2.0 * np.log(u[..., 0]))
    angle = 2.0 * np.pi * u[..., 1]
    z = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    return z.reshape(-1, 2 * pairs)[:, :n]
