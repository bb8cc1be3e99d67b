"""The pose covariance with the map's inherited error added as a consider term, computed
from a run's published covariances after the fact (docs/accuracy.md, "The map's inherited
error").

FastSLAM's published covariance, the weighted particle mixture's, holds the map's error only
as far as the particles still differ in their maps. Resampling soon leaves every particle
with one ancestor's map, and the error that map took in while its landmarks were first seen
is then in no particle (Bailey, Nieto and Nebot, ICRA 2006). A pose localised against those
landmarks inherits it. The consider term keeps it, in the manner of a Schmidt (consider)
filter's: it is carried and never updated by the data.

- **A landmark's inherited covariance.** It is fixed at the frame where the landmark is
  first seen: that frame's published covariance (the mixture's plus the term then), plus the
  covariance of the measurement that placed it, `J R J^T` in the position block (J the
  Jacobian of the landmark's position in range and bearing).
- **A frame's term.** It is the mean of the inherited covariances of the known landmarks
  the frame sees, and it is kept through the frames that see none.
- **The lost share** (given each seen landmark's position covariance over the particles,
  their mixture's): each landmark adds only the share of its inherited covariance that the
  particles no longer hold, so that a map error they still carry is not counted twice.
- **The covariance with the term.** The mixture's covariance plus the term (computed
  after the run: the `pose` message carries the mixture's alone).

The map's errors are not averaged down over several landmarks: landmarks placed from the same
stretch of path share its error. Known association only: the frame's landmark identities
say which landmarks are seen.
"""

from __future__ import annotations

import numpy as np

from fastslam.core.config import SensorConfig


def measurement_cov(pose: np.ndarray, z: np.ndarray, sensor: SensorConfig) -> np.ndarray:
    """`(Z, 2, 2)`: the covariance of each landmark position that the observations `z (Z, 2)`
    (range, bearing) from `pose (3,)` place, J R J^T with R = diag(range_std^2,
    bearing_std^2) and J = d(x, y)/d(range, bearing)."""
    rng, phi = z[:, 0], pose[2] + z[:, 1]
    c, s = np.cos(phi), np.sin(phi)
    jac = np.stack([np.stack([c, -rng * s], -1), np.stack([s, rng * c], -1)], -2)
    r = np.diag([sensor.range_std_m**2, sensor.bearing_std_rad**2])
    return jac @ r @ np.swapaxes(jac, -1, -2)


def inherited_covs(
    poses: np.ndarray, covs: np.ndarray, frames, sensor: SensorConfig, held=None
) -> np.ndarray:
    """`(T, 3, 3)`: the covariances `covs (T, 3, 3)` published with the estimates `poses
    (T, 3)` over `frames` (T, each with `z` and its known `z_ids`), with the consider term
    added (module docstring). `held`: per frame, the trace of each seen landmark's position
    covariance over the particles (their mixture: what they still hold of its error), as
    `(Z,)` beside `z_ids`, or None; a landmark then adds only the share of its inherited
    covariance that the particles no longer hold, 1 - held / trace(inherited position
    block), clipped to [0, 1]. A loop over the frames, each depending on the one before."""
    inherited: dict[int, np.ndarray] = {}
    term = np.zeros((3, 3))
    out = np.empty_like(np.asarray(covs, dtype=np.float64))
    for k, frame in enumerate(frames):
        ids = [int(i) for i in frame.z_ids]
        seen = [j for j, i in enumerate(ids) if i in inherited]
        if seen:
            lost = np.ones(len(seen))
            if held is not None:
                a = np.array([np.trace(inherited[ids[j]][:2, :2]) for j in seen])
                lost = np.clip(1.0 - np.asarray(held[k])[seen] / a, 0.0, 1.0)
            parts = [f * inherited[ids[j]] for f, j in zip(lost, seen, strict=True)]
            term = np.mean(parts, axis=0)
        out[k] = covs[k] + term
        new = [j for j, i in enumerate(ids) if i not in inherited]
        if new:
            placed = measurement_cov(poses[k], np.asarray(frame.z)[new], sensor)
            for j, cov_xy in zip(new, placed, strict=True):
                a = out[k].copy()
                a[:2, :2] += cov_xy
                inherited.setdefault(ids[j], a)  # a landmark seen twice in one frame: once
    return out
