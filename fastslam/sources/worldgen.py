"""Large simulated worlds (`fastslam scenario`): landmarks scattered uniformly over a square
of a given area, a closed route that stays inside it, and the world's true map as a prior map.

The paper's simulated world covers 5.6 km² (its Fig. 5); at 100,000 landmarks there, Bailey's
30 m half-disc sensor sees about 25 at a time. Everything is drawn from the counter-based
Philox streams (`Stream.WORLD`), so a world is a pure function of its parameters and seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fastslam.core.rng import Stream, normals, uniforms
from fastslam.core.state import PriorMap
from fastslam.sources.scenario import Scenario

# Counter steps of the WORLD stream, one per kind of draw.
_LANDMARKS, _ROUTE, _PRIOR = 0, 1, 2


@dataclass(frozen=True)
class WorldSpec:
    """A square world of `area_km2` with `landmarks` landmarks and a route of `waypoints`
    waypoints round a circle of radius `route_radius` (a fraction of half the side), each
    jittered radially by up to `jitter` of the radius, driven `loops` times."""

    area_km2: float = 5.6
    landmarks: int = 100_000
    seed: int = 0
    waypoints: int = 24
    route_radius: float = 0.8
    jitter: float = 0.1
    loops: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.area_km2) and self.area_km2 > 0):
            raise ValueError(f"area_km2 must be > 0, got {self.area_km2}")
        if not 1 <= self.landmarks <= 50_000_000:
            raise ValueError(f"landmarks must be in [1, 50,000,000], got {self.landmarks}")
        if self.waypoints < 3:
            raise ValueError(f"waypoints must be >= 3, got {self.waypoints}")
        if not 0 < self.route_radius * (1 + self.jitter) < 1:
            raise ValueError("the route must stay inside the square: route_radius (1 + jitter) < 1")
        if not 0 <= self.jitter < 1:
            raise ValueError(f"jitter must be in [0, 1), got {self.jitter}")
        if self.loops < 1:
            raise ValueError(f"loops must be >= 1, got {self.loops}")

    @property
    def side_m(self) -> float:
        return math.sqrt(self.area_km2) * 1000.0


def make_world(spec: WorldSpec, name: str = "world") -> Scenario:
    """The scenario: landmarks uniform over [0, side]², the square's centre the route's centre,
    Bailey's vehicle and sensor (scenario defaults), starting on the first leg's way."""
    side = spec.side_m
    idx = np.arange(spec.landmarks)
    landmarks = side * uniforms(spec.seed, Stream.WORLD, _LANDMARKS, idx, 2)
    k = np.arange(spec.waypoints)
    u = uniforms(spec.seed, Stream.WORLD, _ROUTE, k, 1)[:, 0]
    radius = 0.5 * side * spec.route_radius * (1.0 + spec.jitter * (2.0 * u - 1.0))
    angle = 2.0 * np.pi * k / spec.waypoints
    centre = 0.5 * side
    waypoints = np.stack([centre + radius * np.cos(angle), centre + radius * np.sin(angle)], 1)
    # Start halfway along the closing leg (last waypoint -> first), heading along it.
    start = 0.5 * (waypoints[-1] + waypoints[0])
    heading = math.atan2(*(waypoints[0] - waypoints[-1])[::-1])
    return Scenario(
        name=name,
        landmarks=landmarks,
        waypoints=waypoints,
        start_pose=np.array([start[0], start[1], heading]),
        loops=spec.loops,
        source=(
            f"fastslam scenario: {spec.landmarks} landmarks on {spec.area_km2} km², seed "
            f"{spec.seed}, {spec.waypoints} waypoints"
        ),
    )


def true_map(scenario: Scenario, std_m: float, seed: int) -> PriorMap:
    """The scenario's map as a prior: every landmark's true position plus an error of `std_m`
    (drawn, so that the prior is a consistent estimate), covariance std_m² I; ids are the
    landmarks' indices (the simulator's identities)."""
    if not (math.isfinite(std_m) and std_m > 0):
        raise ValueError(f"std_m must be > 0, got {std_m}")
    m = len(scenario.landmarks)
    idx = np.arange(m)
    means = scenario.landmarks + std_m * normals(seed, Stream.WORLD, _PRIOR, idx, 2)
    covs = np.broadcast_to(std_m**2 * np.eye(2), (m, 2, 2)).copy()
    return PriorMap(idx.astype(np.int64), means, covs)
