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
    with pytest.raises(ValueError, match="step"):
        uniforms(0, Stream.PROPOSAL, 2**32, np.arange(2), 1)


def test_per_row_steps_equal_one_step_calls():
    for seed in (0, 7, 2**40 + 3, 2**64 - 1):
        for n in (1, 2, 3, 5):
            steps = np.array([0, 1, 17, 2**32 - 1, 5, 5])
            idx = np.array([0, 3, 2, 9, 0, 1])
            got = normals(seed, Stream.SIM_CONTROL, steps, idx, n)
            for i in range(len(steps)):
                want = normals(seed, Stream.SIM_CONTROL, int(steps[i]), [int(idx[i])], n)[0]
                assert got[i].tobytes() == want.tobytes()
