"""The link model's statistics over many messages, and its determinism for a seed."""

import numpy as np
import pytest

from fastslam.core.rng import Stream
from fastslam.net.link import GilbertElliott, Link, LinkConfig, load_trace, message_fates

N = 40_000


def fates(cfg, seed=1, n=N):
    return message_fates(cfg, seed, Stream.LINK_UP, 0, n)


def test_normal_jitter_mean_and_std():
    lost, delay_s, _ = fates(LinkConfig(delay_ms=50.0, jitter_ms=10.0))
    ms = delay_s * 1e3
    assert not lost.any()
    assert abs(ms.mean() - 50.0) < 4 * 10.0 / np.sqrt(N)
    assert abs(ms.std() - 10.0) < 0.03 * 10.0


def test_pareto_jitter_keeps_the_mean_and_has_a_heavy_right_tail():
    cfg = LinkConfig(delay_ms=100.0, jitter_ms=20.0, jitter="pareto")
    _, delay_s, _ = fates(cfg, n=200_000)
    ms = delay_s * 1e3
    assert abs(ms.mean() - 100.0) < 0.5
    # delay + X - E[X] with X ~ Pareto(3, x_m), std(X) = 20 ms: X >= x_m, E[X] = 1.5 x_m,
    # median(X) = x_m 2^(1/3).
    scale = 20.0 / np.sqrt(3.0 / 4.0)
    assert abs(ms.min() - (100.0 - 0.5 * scale)) < 0.1
    assert abs(np.median(ms) - (100.0 + scale * (2 ** (1 / 3) - 1.5))) < 0.3
    assert np.percentile(ms, 99.9) - 100.0 > 3 * (100.0 - np.percentile(ms, 0.1))


def test_delay_never_negative():
    _, delay_s, _ = fates(LinkConfig(delay_ms=1.0, jitter_ms=5.0))
    assert delay_s.min() >= 0.0 and (delay_s == 0).any()


def test_independent_loss_rate():
    lost, _, _ = fates(LinkConfig(loss=0.05))
    assert abs(lost.mean() - 0.05) < 4 * np.sqrt(0.05 * 0.95 / N)
    # Independent: a loss does not make the next one likelier.
    after = lost[1:][lost[:-1]]
    assert abs(after.mean() - 0.05) < 4 * np.sqrt(0.05 * 0.95 / after.size)


def test_gilbert_elliott_loss_rate_and_burst_length():
    ge = GilbertElliott(p_good_bad=0.01, p_bad_good=0.25)
    lost, _, _ = fates(LinkConfig(burst=ge), n=200_000)
    assert abs(lost.mean() - ge.bad_fraction) < 0.1 * ge.bad_fraction
    edges = np.diff(np.concatenate([[0], lost.astype(int), [0]]))
    bursts = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    assert abs(bursts.mean() - 1 / ge.p_bad_good) < 0.1 / ge.p_bad_good
    assert bursts.max() > 10  # bursty, unlike independent loss at the same rate


def test_bandwidth_spaces_back_to_back_messages():
    link = Link(LinkConfig(delay_ms=10.0, bandwidth_kbps=800.0), 1, Stream.LINK_UP)
    arrivals = [link.send(1000, 0.0) for _ in range(5)]  # 10 ms each at 800 kbit/s
    np.testing.assert_allclose(np.diff(arrivals), 0.01)
    assert arrivals[0] == pytest.approx(0.02)


def test_messages_keep_their_order_unless_reordering_is_allowed():
    cfg = LinkConfig(delay_ms=20.0, jitter_ms=10.0)
    in_order = Link(cfg, 3, Stream.LINK_DOWN)
    arrivals = np.array([in_order.send(100, 0.001 * i) for i in range(2000)])
    assert (np.diff(arrivals) >= 0).all()
    loose = Link(LinkConfig(delay_ms=20.0, jitter_ms=10.0, reorder=True), 3, Stream.LINK_DOWN)
    arrivals = np.array([loose.send(100, 0.001 * i) for i in range(2000)])
    assert (np.diff(arrivals) < 0).any()


def test_trace_replay_cycles_the_trace(tmp_path):
    path = tmp_path / "trace.txt"
    path.write_text("# one-way delay, ms\n5\n\n12.5\n40\n")
    cfg = LinkConfig(trace_ms=load_trace(path), reorder=True)
    _, delay_s, _ = fates(cfg, n=7)
    np.testing.assert_allclose(delay_s * 1e3, [5, 12.5, 40, 5, 12.5, 40, 5])
    (tmp_path / "bad.txt").write_text("5\nfast\n")
    with pytest.raises(ValueError, match=r"bad\.txt:2"):
        load_trace(tmp_path / "bad.txt")


def test_same_seed_same_fates_whatever_the_blocks():
    cfg = LinkConfig(
        delay_ms=30.0,
        jitter_ms=5.0,
        loss=0.02,
        burst=GilbertElliott(p_good_bad=0.02, p_bad_good=0.3),
    )
    lost, delay_s, _ = fates(cfg, seed=9, n=3000)
    link = Link(cfg, 9, Stream.LINK_UP)
    got = [link.send(10, 0.0) for _ in range(3000)]  # crosses block boundaries
    np.testing.assert_array_equal([g is None for g in got], lost)
    kept = np.array([g for g in got if g is not None])
    np.testing.assert_allclose(kept, np.maximum.accumulate(delay_s[~lost]))
    other, _, _ = fates(cfg, seed=10, n=3000)
    assert (other != lost).any()
    up, _, _ = message_fates(cfg, 9, Stream.LINK_DOWN, 0, 3000)
    assert (up != lost).any()  # the two directions are independent streams


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError):
        LinkConfig(loss=1.5)
    with pytest.raises(ValueError):
        LinkConfig(jitter="uniform")
    with pytest.raises(ValueError):
        GilbertElliott(p_good_bad=-0.1, p_bad_good=0.5)
