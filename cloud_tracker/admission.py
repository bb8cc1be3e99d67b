"""Admission: the tracker takes a robot only while it can keep every robot's frames on time.

The tracker's main thread takes every robot's frames one at a time, so two things bound how
many robots it serves, both measured from its own step times over a sliding window (the wait
for workers and mapper included: that is what a frame costs the thread, and it grows when the
machine is loaded):
- throughput: each admitted robot reserves its frame rate (from its hello) times the mean
  cost of a frame, and the reservations stay under `max_load` of the thread;
- latency: robots that observe at the same moments (simulated robots started together do)
  queue their observation frames behind each other, so the wait for the last of them is the
  sum of their costs; one more robot adds its observation frame to every such burst. The
  burst, at the measured cost of an observation frame, stays under `max_burst_s`.
Above either bound the hello is refused with the numbers. The costs are taken once the first
robot of a busy spell has run `SETTLE_S` and once they are steady: the medians of the
observation frames' costs in each of the last two seconds agree to within `STEADY`, and the
larger of them is the cost (a session's first frames, and a machine busy starting a cloud
and many robots at once, cost several times the steady cost). Until then the decision waits:
the hello is held, not answered (a robot whose query times out asks again, and the newer
query is the one held).

A robot without a rate (0: lock-step, it sends the next frame when the last pose is back) is
paced by the tracker itself and always admitted, with no reservation. A robot that has sent no
frame for `WINDOW_S` (its run ended) no longer holds a reservation.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

WINDOW_S = 5.0  # robots heard from within this long hold their reservations
MIN_FRAMES = 40  # frames measured before the cost of a frame is trusted
BLOCK_S = 1.0  # observation costs are compared over the last two blocks of this long
MIN_BLOCK_FRAMES = 3  # observation frames a block needs
STEADY = 0.25  # the two blocks' medians agree to within this fraction
SETTLE_S = 5.0  # decisions wait this long after the first robot of a busy spell
_NEVER = -1e18


@dataclass
class Load:
    max_load: float = 0.7
    max_burst_s: float = 0.04
    rates_hz: dict[str, float] = field(default_factory=dict)
    _active: dict[str, float] = field(default_factory=dict)  # robot: last admitted or heard
    _since: float = _NEVER  # when the first of the active robots was admitted
    # (at, busy s, observed, s waited in the queue)
    _frames: deque[tuple[float, float, bool, float]] = field(default_factory=deque)

    def took(
        self, busy_s: float, observed: bool, now: float | None = None, waited_s: float = 0.0
    ) -> None:
        """The main thread spent `busy_s` on one frame (`observed`: it had observations) that
        had waited `waited_s` in its queue."""
        now = time.monotonic() if now is None else now
        self._frames.append((now, busy_s, observed, waited_s))
        while self._frames and self._frames[0][0] < now - WINDOW_S:
            self._frames.popleft()

    def frame_cost_s(self) -> float | None:
        """Mean busy seconds per frame over the window; None before MIN_FRAMES."""
        if len(self._frames) < MIN_FRAMES:
            return None
        return sum(f[1] for f in self._frames) / len(self._frames)

    def observation_cost_s(self, now: float | None = None) -> float | None:
        """The steady busy seconds of an observation frame (see the module); None if not
        steady yet."""
        now = time.monotonic() if now is None else now
        blocks = []
        for k in (1, 2):
            lo, hi = now - k * BLOCK_S, now - (k - 1) * BLOCK_S
            costs = sorted(b for t, b, o, _ in self._frames if o and lo <= t < hi)
            if len(costs) < MIN_BLOCK_FRAMES:
                return None
            blocks.append(costs[len(costs) // 2])
        if abs(blocks[0] - blocks[1]) > STEADY * max(blocks):
            return None
        return max(blocks)

    def busy_fraction(self, now: float | None = None) -> float:
        """The fraction of the last WINDOW_S the thread spent on frames."""
        now = time.monotonic() if now is None else now
        return sum(b for t, b, _, _ in self._frames if t >= now - WINDOW_S) / WINDOW_S

    def waited_p95_s(self) -> float:
        """The 95th percentile of the frames' queue waits over the window (0 without
        frames)."""
        waits = sorted(f[3] for f in self._frames)
        return waits[int(0.95 * (len(waits) - 1))] if waits else 0.0

    def active(self, now: float | None = None, but: str | None = None) -> dict[str, float]:
        """The paced robots heard from within WINDOW_S, and their rates."""
        now = time.monotonic() if now is None else now
        return {
            r: v
            for r, v in self.rates_hz.items()
            if r != but and v > 0 and self._active.get(r, _NEVER) >= now - WINDOW_S
        }

    def heard(self, robot: str, now: float | None = None) -> None:
        self._active[robot] = time.monotonic() if now is None else now

    def decide(self, robot: str, rate_hz: float, now: float | None = None) -> str | None:
        """None: admit; "wait": no measurement yet; else why not (the hello's refusal)."""
        now = time.monotonic() if now is None else now
        others = self.active(now, but=robot)
        if rate_hz <= 0 or not others:
            return None  # unpaced, or the first paced robot: nothing to weigh it against
        cost, obs_cost = self.frame_cost_s(), self.observation_cost_s(now)
        if cost is None or obs_cost is None or now - self._since < SETTLE_S:
            return "wait"
        taken = cost * sum(others.values())
        after = taken + cost * rate_hz
        if after > self.max_load:
            return (
                f"tracker at capacity: its {len(others)} robots take {100 * taken:.0f} % of "
                f"its time ({1e3 * cost:.2f} ms a frame), {rate_hz:.0f} frames/s more would "
                f"take it to {100 * after:.0f} % (limit {100 * self.max_load:.0f} %)"
            )
        burst = obs_cost * (len(others) + 1)
        if burst > self.max_burst_s:
            return (
                f"tracker at capacity: {len(others) + 1} robots observing at once would wait "
                f"up to {1e3 * burst:.0f} ms ({1e3 * obs_cost:.1f} ms an observation frame; "
                f"limit {1e3 * self.max_burst_s:.0f} ms)"
            )
        return None

    def admit(self, robot: str, rate_hz: float, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if rate_hz > 0 and not self.active(now, but=robot):
            self._since = now
        self.rates_hz[robot] = max(rate_hz, 0.0)
        self.heard(robot, now)
