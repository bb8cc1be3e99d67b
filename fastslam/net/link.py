"""A seeded model of the robot's network link: delay, jitter, loss, bursts, bandwidth, traces.

One `Link` per direction (uplink: robot to cloud; downlink: cloud to robot). Each message
gets its fate from counter-based uniforms keyed by (seed, stream, message index), so a run's
network is a pure function of its seed, like the filter's randomness:
- delay: `delay_ms` plus jitter of standard deviation `jitter_ms`, normal, or Pareto
  (shape 3, heavy-tailed, shifted so the mean stays `delay_ms`), never below zero; or a
  replayed trace (one delay in ms per line, cycled) instead of delay and jitter;
- loss: independent with probability `loss`, and/or bursty with a Gilbert-Elliott chain
  (good -> bad with `p_good_bad` per message, bad -> good with `p_bad_good`; loss probability
  `loss_good` / `loss_bad` in each state);
- bandwidth: a message of b bytes occupies the link for 8 b / bandwidth, after the messages
  before it (a FIFO queue);
- order: Zenoh runs over TCP, so messages arrive in the order sent (a delayed message holds
  back the ones behind it) unless `reorder` is set;
- outages: every message sent within an `outages_s` window is lost (the cloud cut off).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from fastslam.core.rng import Stream, uniforms

JitterKind = Literal["normal", "pareto"]
_PARETO_SHAPE = 3.0
# A Pareto(shape 3, scale x_m) sample has mean 1.5 x_m and std sqrt(3) / 2 x_m.
_PARETO_STD_PER_SCALE = np.sqrt(_PARETO_SHAPE / ((_PARETO_SHAPE - 1) ** 2 * (_PARETO_SHAPE - 2)))
_PARETO_MEAN_PER_SCALE = _PARETO_SHAPE / (_PARETO_SHAPE - 1)


@dataclass(frozen=True)
class GilbertElliott:
    """Bursty loss: a two-state Markov chain stepped once per message."""

    p_good_bad: float
    p_bad_good: float
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("p_good_bad", "p_bad_good", "loss_good", "loss_bad"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")

    @property
    def bad_fraction(self) -> float:
        """Long-run fraction of messages sent in the bad state."""
        total = self.p_good_bad + self.p_bad_good
        return self.p_good_bad / total if total else 0.0


@dataclass(frozen=True)
class LinkConfig:
    """One direction of the link (see the module docstring)."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    jitter: JitterKind = "normal"
    loss: float = 0.0
    burst: GilbertElliott | None = None
    bandwidth_kbps: float = 0.0  # 0: unlimited
    trace_ms: tuple[float, ...] = field(default=())
    reorder: bool = False
    outages_s: tuple[tuple[float, float], ...] = field(default=())  # [start, end) on the clock

    def __post_init__(self) -> None:
        if not (self.delay_ms >= 0 and self.jitter_ms >= 0 and self.bandwidth_kbps >= 0):
            raise ValueError("delay_ms, jitter_ms and bandwidth_kbps must be >= 0")
        if self.jitter not in ("normal", "pareto"):
            raise ValueError(f"jitter must be 'normal' or 'pareto', got {self.jitter!r}")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be in [0, 1], got {self.loss}")
        if any(not (d >= 0 and np.isfinite(d)) for d in self.trace_ms):
            raise ValueError("trace delays must be finite and >= 0")
        if any(not (0 <= a < b) for a, b in self.outages_s):
            raise ValueError("outages must be (start_s, end_s) with 0 <= start < end")

    def out(self, now_s: float) -> bool:
        """Whether the link is cut off at `now_s` (every message sent then is lost)."""
        return any(a <= now_s < b for a, b in self.outages_s)

    @property
    def ideal(self) -> bool:
        return self == LinkConfig()


def load_trace(path: str | Path) -> tuple[float, ...]:
    """Delays in ms, one per line (blank lines and lines starting with '#' skipped)."""
    delays = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        try:
            value = float(line)
        except ValueError:
            raise ValueError(f"{path}:{lineno}: not a delay in ms: {line!r}") from None
        if not (value >= 0 and np.isfinite(value)):
            raise ValueError(f"{path}:{lineno}: delay must be finite and >= 0")
        delays.append(value)
    if not delays:
        raise ValueError(f"{path}: no delays")
    return tuple(delays)


def _jitter_ms(cfg: LinkConfig, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    if cfg.jitter_ms == 0:
        return np.zeros_like(u1)
    if cfg.jitter == "normal":
        return cfg.jitter_ms * np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)
    scale = cfg.jitter_ms / _PARETO_STD_PER_SCALE
    pareto = scale * u1 ** (-1.0 / _PARETO_SHAPE)
    return pareto - scale * _PARETO_MEAN_PER_SCALE


def message_fates(
    cfg: LinkConfig, seed: int, stream: Stream, first: int, n: int, bad_before: bool = False
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Fates of messages `first .. first + n - 1`: `lost (n,)`, `delay_s (n,)` (propagation
    only: no bandwidth or ordering), and whether the Gilbert-Elliott chain ends in the bad
    state. `bad_before`: the chain's state before message `first` (good at message 0).

    Each message draws six uniforms: independent loss, two for the jitter, the chain's
    transition, the loss in its state (one unused)."""
    index = np.arange(first, first + n)
    u = uniforms(seed, stream, index, np.zeros(n), 6)
    lost = u[:, 0] < cfg.loss
    bad_last = bad_before
    if cfg.burst is not None:
        ge = cfg.burst
        bad = np.empty(n, dtype=bool)
        for i in range(n):  # a Markov chain is sequential (cheap: per message, not particle)
            bad_last = u[i, 3] >= ge.p_bad_good if bad_last else u[i, 3] < ge.p_good_bad
            bad[i] = bad_last
        lost |= u[:, 4] < np.where(bad, ge.loss_bad, ge.loss_good)
    if cfg.trace_ms:
        delay_ms = np.asarray(cfg.trace_ms)[index % len(cfg.trace_ms)]
    else:
        delay_ms = np.maximum(cfg.delay_ms + _jitter_ms(cfg, u[:, 1], u[:, 2]), 0.0)
    return lost, delay_ms / 1e3, bad_last


class Link:
    """One direction of the link, message by message: `send` says when a message sent now
    arrives, or None if it is lost. Fates are drawn in blocks with `message_fates`, so the
    k-th message's fate is the same however the messages are timed."""

    BLOCK = 1024

    def __init__(self, cfg: LinkConfig, seed: int, stream: Stream) -> None:
        self.cfg = cfg
        self.seed = seed
        self.stream = stream
        self.sent = 0
        self._busy_until_s = -np.inf
        self._last_arrival_s = -np.inf
        self._bad = False
        self._lost = np.zeros(0, dtype=bool)
        self._delay_s = np.zeros(0)

    def send(self, size_bytes: int, now_s: float) -> float | None:
        i = self.sent % self.BLOCK
        if i == 0:
            self._lost, self._delay_s, self._bad = message_fates(
                self.cfg, self.seed, self.stream, self.sent, self.BLOCK, self._bad
            )
        self.sent += 1
        start = now_s
        if self.cfg.bandwidth_kbps > 0:
            start = max(now_s, self._busy_until_s) + size_bytes * 8 / (
                self.cfg.bandwidth_kbps * 1e3
            )
            self._busy_until_s = start
        if self._lost[i] or self.cfg.out(now_s):
            return None
        arrival = start + float(self._delay_s[i])
        if not self.cfg.reorder:
            arrival = max(arrival, self._last_arrival_s)
            self._last_arrival_s = arrival
        return arrival
