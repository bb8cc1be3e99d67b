"""Online estimates the `energy` policy decides from (robot_agent.energy_policy): the mean of
a kind of frame's recent costs, and the share of recent round trips back within a wait."""

from __future__ import annotations

import bisect
import math
from collections import deque


class RecentMean:
    """The mean of the last `window` values added (None before any), kept as a running sum
    (asked every frame), summed afresh every `window` additions so that rounding cannot
    build up."""

    def __init__(self, window: int) -> None:
        self.values: deque[float] = deque(maxlen=window)
        self._sum = 0.0
        self._added = 0

    def add(self, value: float) -> None:
        if len(self.values) == self.values.maxlen:
            self._sum -= self.values[0]
        self.values.append(value)
        self._sum += value
        self._added += 1
        if self._added % self.values.maxlen == 0:
            self._sum = math.fsum(self.values)

    def mean(self) -> float | None:
        return self._sum / len(self.values) if self.values else None

    def __len__(self) -> int:
        return len(self.values)


class RoundTrips:
    """The robot's recent round trips (seconds; inf for a frame whose pose never came), for
    p = P(round trip <= wait): the last `window`, in order and sorted (p by bisection)."""

    def __init__(self, window: int) -> None:
        self.samples: deque[float] = deque()
        self.window = window
        self._sorted: list[float] = []

    def add(self, round_trip_s: float) -> None:
        if len(self.samples) == self.window:
            del self._sorted[bisect.bisect_left(self._sorted, self.samples.popleft())]
        self.samples.append(round_trip_s)
        bisect.insort(self._sorted, round_trip_s)

    def p_within(self, wait_s: float, pending_ages_s=()) -> float:
        """The share of the recent round trips within `wait_s`, counting the frames still
        outstanding for longer than `wait_s` (their ages in `pending_ages_s`) as late ones;
        1 before any is known (nothing yet says the cloud is late)."""
        late_pending = sum(1 for age in pending_ages_s if age > wait_s)
        n = len(self._sorted) + late_pending
        if n == 0:
            return 1.0
        return bisect.bisect_right(self._sorted, wait_s) / n
