"""The counter-based generator: bit-exact Philox, sound distributions, layout independence."""

import numpy as np
import pytest
from scipy import stats

from fastslam.core.rng import Stream, normals, philox4x32, uniforms

# Random123's kat_vectors for philox4x32 with 10 rounds: counter[4], key[2] -> output[4].
KAT = [
    ([0, 0, 0, 0], [0, 0], [0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8]),
    ([0xFFFFFFFF] * 4, [0xFFFFFFFF] * 2, [0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD]),
    (
        [0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344],
        [0xA4093822, 0x299F31D0],
        [0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1],
    ),
]


@pytest.mark.parametrize(("counter", "key", "expected"), KAT)
def test_philox_known_answers(counter, key, expected):
    out = philox4x32(np.array(counter), np.array(key))
    assert [int(w) for w in out] == expected


def test_philox_vectorised_equals_one_by_one():
    ctr = np.random.default_rng(0).integers(0, 2**32, size=(50, 4), dtype=np.uint64)
    key = np.array([123, 456])
    batch = philox4x32(ctr, key)
    for row, out in zip(ctr, batch, strict=True):
        np.testing.assert_array_equal(philox4x32(row, key), out)


def _numpy_philox(ctr, key):
    """Philox4x32-10 written with whole-array numpy operations, as the project had it before
    the compiled kernel: an independent second implementation."""
    m0, m1, w0, w1 = (np.uint64(v) for v in (0xD2511F53, 0xCD9E8D57, 0x9E3779B9, 0xBB67AE85))
    mask, s32 = np.uint64(0xFFFFFFFF), np.uint64(32)
    c0, c1, c2, c3 = (ctr[..., i] & mask for i in range(4))
    k0, k1 = key[0] & mask, key[1] & mask
    for r in range(10):
        if r:
            k0, k1 = (k0 + w0) & mask, (k1 + w1) & mask
        p0, p1 = m0 * c0, m1 * c2
        c0, c1, c2, c3 = (p1 >> s32) ^ c1 ^ k0, p1 & mask, (p0 >> s32) ^ c3 ^ k1, p0 & mask
    return np.stack([c0, c1, c2, c3], axis=-1)


@pytest.mark.parametrize("n", [1, 2, 3, 6])
@pytest.mark.parametrize("seed", [0, 5, 2**40 + 3, 2**64 - 1])
def test_uniforms_equal_numpy_philox_and_res53(seed, n):
    """The compiled uniforms are the numpy formula's bit for bit: counter (index, step,
    stream, block), two words per double as genrand_res53."""
    index = np.array([0, 1, 7, 99, 2**22, 2**32 - 1], dtype=np.uint64)
    step, blocks = 2**31 + 5, (n + 1) // 2
    ctr = np.zeros((index.size, blocks, 4), dtype=np.uint64)
    ctr[..., 0] = index[:, None]
    ctr[..., 1] = step
    ctr[..., 2] = int(Stream.RESAMPLE)
    ctr[..., 3] = np.arange(blocks, dtype=np.uint64)
    words = _numpy_philox(ctr, np.array([seed & 0xFFFFFFFF, seed >> 32], dtype=np.uint64))
    hi = (words[..., 0::2] >> np.uint64(5)).astype(np.float64)
    lo = (words[..., 1::2] >> np.uint64(6)).astype(np.float64)
    want = ((hi * 67108864.0 + lo + 0.5) / 9007199254740992.0).reshape(index.size, -1)[:, :n]
    np.testing.assert_array_equal(uniforms(seed, Stream.RESAMPLE, step, index, n), want)
    np.testing.assert_array_equal(philox4x32(ctr, [seed & 0xFFFFFFFF, seed >> 32]), words)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_normals_are_box_muller_on_the_uniforms(n):
    """The compiled normals against Box-Muller written in numpy over `uniforms` (one ulp of
    libm's log, sin or cos apart at most; bit for bit on the project's machine)."""
    index = np.arange(5000)
    pairs = (n + 1) // 2
    u = uniforms(4, Stream.SIM_OBSERVATION, 17, index, 2 * pairs).reshape(-1, pairs, 2)
    radius = np.sqrt(-2.0 * np.log(u[..., 0]))
    angle = 2.0 * np.pi * u[..., 1]
    want = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    want = want.reshape(-1, 2 * pairs)[:, :n]
    np.testing.assert_allclose(
        normals(4, Stream.SIM_OBSERVATION, 17, index, n), want, rtol=1e-15, atol=1e-15
    )


def test_draws_do_not_depend_on_how_indices_are_split():
    """A shard of particles 300..599 draws exactly rows 300..599 of the whole set."""
    whole = normals(7, Stream.PROPOSAL, 42, np.arange(1000), 3)
    shard = normals(7, Stream.PROPOSAL, 42, np.arange(300, 600), 3)
    np.testing.assert_array_equal(whole[300:600], shard)
    shuffled = np.random.default_rng(1).permutation(1000)
    np.testing.assert_array_equal(normals(7, Stream.PROPOSAL, 42, shuffled, 3), whole[shuffled])


def test_streams_steps_and_seeds_are_distinct():
    idx = np.arange(100)
    a = uniforms(1, Stream.PROPOSAL, 5, idx, 2)
    for other in (
        uniforms(2, Stream.PROPOSAL, 5, idx, 2),
        uniforms(1, Stream.RESAMPLE, 5, idx, 2),
        uniforms(1, Stream.PROPOSAL, 6, idx, 2),
    ):
        assert not np.any(a == other)


def test_uniforms_are_uniform_and_open():
    u = uniforms(3, Stream.PROPOSAL, 0, np.arange(100_000), 2).ravel()
    assert u.min() > 0.0 and u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3


def test_normals_are_standard_normal_and_independent():
    z = normals(11, Stream.PROPOSAL, 9, np.arange(100_000), 3)
    for k in range(3):
        assert stats.kstest(z[:, k], "norm").pvalue > 1e-3
    corr = np.corrcoef(z.T)
    # Off-diagonal correlations of independent columns: |r| < 4/sqrt(N).
    assert np.max(np.abs(corr - np.eye(3))) < 4 / np.sqrt(len(z))


def test_bad_seed_or_step_is_rejected():
    with pytest.raises(ValueError, match="seed"):
        uniforms(-1, Stream.PROPOSAL, 0, np.arange(2), 1)
    for step in (2**32, -1, np.int64(-1), np.uint64(2**32), np.array([3, 2**32]), np.array([-1])):
        with pytest.raises(ValueError, match="step"):
            uniforms(0, Stream.PROPOSAL, step, np.arange(2 if np.ndim(step) == 0 else 1), 1)


def test_per_row_steps_equal_one_step_calls():
    for seed in (0, 7, 2**40 + 3, 2**64 - 1):
        for n in (1, 2, 3, 5):
            steps = np.array([0, 1, 17, 2**32 - 1, 5, 5])
            idx = np.array([0, 3, 2, 9, 0, 1])
            got = normals(seed, Stream.SIM_CONTROL, steps, idx, n)
            for i in range(len(steps)):
                want = normals(seed, Stream.SIM_CONTROL, int(steps[i]), [int(idx[i])], n)[0]
                assert got[i].tobytes() == want.tobytes()
                # A numpy integer step is one step too, and an array of one a step per row.
                for step in (steps[i], np.array([steps[i]])):
                    again = normals(seed, Stream.SIM_CONTROL, step, [int(idx[i])], n)[0]
                    assert again.tobytes() == want.tobytes()
