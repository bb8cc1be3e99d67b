"""Unknown association's gates for a simulated world, from how far apart its landmarks stand.

A particle set in FastSLAM forgets the uncertainty of its past poses (Bailey, Nieto and
Nebot, "Consistency of the FastSLAM algorithm", ICRA 2006): when the robot comes back round a
loop, every particle is metres off its own first-loop map, many standard deviations of a
0.1 m, 1 deg sensor. A gate from the sensor's noise (chi-square, NIS 4 to 14) then makes the
old landmarks anew instead of closing the loop. What tells a loop from a new place is the
world's spacing: where the nearest two landmarks are d apart, a sighting of one of them is at
NIS (d / (max_range_m * bearing_std_rad))^2 or more from the other, under the sensor's noise,
at worst seen across the bearing at the sensor's range. Gates at fixed fractions of that NIS
accept a drift of metres and still keep neighbours apart (docs/accuracy.md, "Unknown
association": on example_webmap, whose landmarks stand 19.5 m or more apart, the gates close
the loop on 29 of 30 seeds and give the ATE of known association).

Measured, not derived: the fractions were chosen on example_webmap's seeds 0-9 and checked on
seeds 10-29. Where the world is dense the gates are never narrower than the filter's defaults.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from fastslam.core.config import FilterConfig
from fastslam.sources.scenario import Scenario

# The accept gate and the new-landmark gate as fractions of the spacing NIS. Between them an
# observation is ambiguous and ignored; a dead band twice as wide (0.72 / 2.9) ignored the
# observations of a loop's drifting landmarks for long enough to lose one run.
ACCEPT_OF_SPACING = 0.72
NEW_OF_SPACING = 1.44


def nearest_spacing_m(landmarks: np.ndarray) -> float:
    """The distance between the two nearest of `landmarks (L, 2)` (inf for fewer than two)."""
    if landmarks.shape[0] < 2:
        return float("inf")
    distances, _ = cKDTree(landmarks).query(landmarks, k=2)
    return float(distances[:, 1].min())


def spacing_nis(scenario: Scenario) -> float:
    """The NIS, under the sensor's noise alone, between the world's two nearest landmarks seen
    across the bearing at the sensor's range: `(d / (max_range_m * bearing_std_rad))^2`."""
    sensor = scenario.sensor
    spread_m = sensor.max_range_m * sensor.bearing_std_rad
    return (nearest_spacing_m(scenario.landmarks) / spread_m) ** 2


def spacing_gates(scenario: Scenario) -> dict[str, float]:
    """FilterConfig's `gate_accept` and `gate_new` for unknown association in this world:
    fractions of `spacing_nis`, and no narrower than the defaults (a world of one landmark
    keeps the defaults)."""
    nis = spacing_nis(scenario)
    defaults = FilterConfig()
    if not np.isfinite(nis):
        return {"gate_accept": defaults.gate_accept, "gate_new": defaults.gate_new}
    return {
        "gate_accept": max(defaults.gate_accept, ACCEPT_OF_SPACING * nis),
        "gate_new": max(defaults.gate_new, NEW_OF_SPACING * nis),
    }
