"""The map's inherited error, added to the published pose covariance as a consider term
(docs/ALGORITHM.md, "The pose covariance's consider term"; measured in docs/accuracy.md).

FastSLAM's pose covariance, the weighted particle mixture's, holds the map's error only as far
as the particles still differ in their maps. Resampling soon leaves every particle with one
ancestor's map, and the error that map took in while its landmarks were first placed is then in
no particle (Bailey, Nieto and Nebot, "Consistency of the FastSLAM algorithm", ICRA 2006). A
pose localised against those landmarks inherits it. The term keeps that error in the manner of
a Schmidt (consider) filter's states: carried, never updated by the data.

- **A landmark's inherited covariance** `A_i (3, 3)` is fixed at the frame whose observation
  creates it in the particles' maps: that frame's published covariance (the mixture's plus
  the term), plus the covariance of the measurement that placed it, `J R J^T` in the
  position block (J the Jacobian of the landmark's position in range and bearing; R the
  sensor's `map_*_std` where its errors are correlated in time, else its own). A prior
  map's landmarks are not placed by the run: every particle holds the same prior, with its
  covariance, and no resampling takes that away, so they add nothing.
- **What the particles still hold of it** is the trace `h_i` of the landmark's position
  covariance over the weighted particles as the frame reads it (their mixture: the mean of
  their own covariances plus the spread of their means), `held_moments` on any rows and
  `combine_held` over blocks of rows, so that the cloud's workers each send three numbers a
  landmark and the tracker adds them up.
- **A frame's term** is the mean over the known landmarks the frame sees of the share of
  `A_i` the particles no longer hold, `(1 - h_i / tr(A_i[:2, :2]))` clipped to [0, 1], times
  `A_i`; it is kept through the frames that see none. The map's errors are not averaged down
  over several landmarks: landmarks placed from one stretch of path share its error.
- **The published covariance** is the mixture's plus the term.

Known association only (FilterConfig.consider_map_error): the frame's identities say which
landmarks it sees. Shapes: K landmarks placed so far, Z observations of a frame, n rows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from fastslam.core.config import FilterConfig, SensorConfig
from fastslam.core.estimate import PoseEstimate
from fastslam.core.frames import Frame
from fastslam.core.kernels import held_moments_kernel


def placement_cov(pose: np.ndarray, z: np.ndarray, sensor: SensorConfig) -> np.ndarray:
    """`(Z, 2, 2)`: the covariance of the landmark positions that observations `z (Z, 2)`
    (range, bearing) from `pose (3,)` place, `J R J^T`, J = d(x, y)/d(range, bearing)."""
    rng, phi = z[:, 0], pose[2] + z[:, 1]
    c, s = np.cos(phi), np.sin(phi)
    jac = np.stack([np.stack([c, -rng * s], -1), np.stack([s, rng * c], -1)], -2)
    r = sensor.map_obs_covs(z)
    return jac @ r @ np.swapaxes(jac, -1, -2)


def held_moments(
    mean: np.ndarray, cov: np.ndarray, log_w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Over rows with log-weights `log_w (n,)` (any constant added), each observation's
    landmark as the rows read it, `mean (n, Z, 2)`, `cov (n, Z, 2, 2)`: the weighted mean
    position `(Z, 2)` and the weighted mean of `tr(cov) + |mean - that mean|^2` `(Z,)` (the
    trace of the rows' mixture covariance). Compiled
    (`fastslam.core.kernels.held_moments_kernel`): on a worker's critical path, as numpy's
    temporaries it took 0.2-1 ms at 5,000 rows."""
    w = np.exp(log_w - np.max(log_w))
    w /= np.sum(w)
    z = mean.shape[1]
    centre, spread = np.empty((z, 2)), np.empty(z)
    held_moments_kernel(
        np.ascontiguousarray(mean, dtype=np.float64), np.ascontiguousarray(cov, dtype=np.float64),
        w, centre, spread,
    )  # fmt: skip
    return centre, spread


def combine_held(parts: list[tuple[float, np.ndarray, np.ndarray]]) -> np.ndarray:
    """`(Z,)`: the trace of each landmark's mixture covariance over the whole set, from blocks
    of rows `(weight, centre (Z, 2), spread (Z,))`: each block's `held_moments` and its share
    of the set's weight (the parallel form of the variance, Chan, Golub and LeVeque 1983)."""
    total = sum(w for w, _, _ in parts)
    centre = sum(w * c for w, c, _ in parts) / total
    return sum(w * (s + np.sum((c - centre) ** 2, axis=-1)) for w, c, s in parts) / total


def lost_share(held: np.ndarray, inherited: np.ndarray) -> np.ndarray:
    """`(N,)`: the share of each landmark's inherited covariance (its trace `inherited (N,)`)
    that the particles no longer hold (their mixture's trace `held (N,)`), in [0, 1]."""
    return np.clip(1.0 - held / inherited, 0.0, 1.0)


@dataclass(frozen=True, eq=False)
class MapError:
    """The term's state: the landmarks placed so far, `ids (K,)` (sorted), their inherited
    covariances `inherited (K, 3, 3)`, and the term of the last frame that saw one `(3, 3)`."""

    ids: np.ndarray
    inherited: np.ndarray
    term: np.ndarray

    @staticmethod
    def empty() -> MapError:
        return MapError(np.zeros(0, np.int64), np.zeros((0, 3, 3)), np.zeros((3, 3)))

    def lookup(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For landmarks `ids (N,)`: their rows in `ids`/`inherited` `(N,)` and which of them
        are placed already `(N,)` (the rows of the others are not theirs)."""
        if self.ids.shape[0] == 0:
            return np.zeros(ids.shape[0], dtype=np.int64), np.zeros(ids.shape[0], dtype=bool)
        at = np.minimum(np.searchsorted(self.ids, ids), self.ids.shape[0] - 1)
        return at, self.ids[at] == ids

    def frame_term(self, z_ids: np.ndarray, held: np.ndarray | None) -> np.ndarray:
        """`(3, 3)`: the term of a frame seeing `z_ids (Z,)`, whose landmarks the particles hold
        by `held (Z,)` (None: no observations; the term is kept)."""
        if held is None or self.ids.shape[0] == 0 or z_ids.shape[0] == 0:
            return self.term
        at, seen = self.lookup(z_ids)
        if not seen.any():
            return self.term
        a = self.inherited[at[seen]]
        return np.mean(lost_share(held[seen], a[:, 0, 0] + a[:, 1, 1])[:, None, None] * a, axis=0)

    def placed(
        self,
        term: np.ndarray,
        pose: np.ndarray,
        cov: np.ndarray,
        z: np.ndarray,
        z_ids: np.ndarray,
        created: np.ndarray | None,
        sensor: SensorConfig,
    ) -> MapError:
        """After a frame whose term is `term` and published estimate `pose (3,)`, `cov (3, 3)`
        (the term included): the landmarks its observations `created (Z,)` in the particles'
        maps (None: none) take `cov` plus their placement."""
        if created is None or not created.any():  # most frames: nothing placed
            return self if term is self.term else MapError(self.ids, self.inherited, term)
        new = created & ~self.lookup(z_ids)[1]
        if not new.any():
            return MapError(self.ids, self.inherited, term)
        a = np.repeat(cov[None], int(new.sum()), axis=0)
        a[:, :2, :2] += placement_cov(pose, z[new], sensor)
        ids = np.concatenate([self.ids, z_ids[new]])
        order = np.argsort(ids, kind="stable")
        return MapError(ids[order], np.concatenate([self.inherited, a])[order], term)


def publish(
    error: MapError,
    mean: np.ndarray,
    cov: np.ndarray,
    z: np.ndarray,
    z_ids: np.ndarray,
    held: np.ndarray | None,
    created: np.ndarray | None,
    sensor: SensorConfig,
) -> tuple[MapError, np.ndarray]:
    """The term's state after a frame and the frame's published covariance `(3, 3)`: the
    mixture's `cov` plus the term, from the estimate `mean (3,)`, the frame's observations `z
    (Z, 2)` of `z_ids (Z,)`, what the particles hold of them, `held (Z,)`, and which of them
    created a landmark, `created (Z,)` (both None for a frame without observations)."""
    term = error.frame_term(z_ids, held)
    published = cov + term
    return error.placed(term, mean, published, z, z_ids, created, sensor), published


def created_by(record) -> np.ndarray | None:
    """`(Z,)`: which observations of a step record (`fastslam.core.mapping.StepRecord`; None
    for a frame without observations) created a landmark (known association: in every
    particle's map alike)."""
    return None if record is None else record.new.any(axis=0)


def applies(cfg: FilterConfig) -> bool:
    """Whether a run of `cfg` publishes the term (known association, and asked for)."""
    return cfg.consider_map_error and cfg.association == "known"


def published(
    error: MapError,
    cfg: FilterConfig,
    sensor: SensorConfig,
    estimate: PoseEstimate,
    frame: Frame,
    held: np.ndarray | None,
    record=None,
) -> tuple[MapError, np.ndarray]:
    """`publish` for a frame of a run of `cfg` with its step record (None for a frame without
    observations): its mixture's covariance alone where the term does not apply."""
    if not applies(cfg):
        return error, estimate.cov
    return publish(
        error, estimate.mean, estimate.cov, frame.z, frame.z_ids, held, created_by(record),
        sensor,
    )  # fmt: skip


def sighted_by(
    sighted: MapError,
    term: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
    frame: Frame,
    sensor: SensorConfig,
) -> MapError:
    """`sighted` after a frame with the published estimate `mean (3,)`, `cov (3, 3)` and term
    `term (3, 3)`: every landmark the frame observes for the first time in the run, a prior
    map's too, takes `cov` plus its placement, as `MapError.placed` does for the landmarks the
    run creates. Not part of the published covariance (a prior's landmarks add nothing to it);
    a site merge reads it (`site_covs`)."""
    if frame.z.shape[0] == 0:
        return sighted
    every = np.ones(frame.z.shape[0], dtype=bool)
    return sighted.placed(term, mean, cov, frame.z, frame.z_ids, every, sensor)


SiteShare = Literal["lost", "whole", "max"]


def site_covs(
    ids: np.ndarray, covs: np.ndarray, error: MapError, share: SiteShare = "lost"
) -> np.ndarray:
    """`(N, 2, 2)`: a run's final landmark covariances `covs (N, 2, 2)` (the particles'
    mixture, per identity `ids (N,)`) with the map's inherited error that the particles no
    longer hold, as the run hands its map to a site (docs/ALGORITHM.md, "Merging a run into a
    site map"). For a landmark of `error` (`MapError.ids`, inherited position covariance
    `A = inherited[:, :2, :2]`), with `C` its mixture covariance:

    - "lost": `C + clip(1 - tr C / tr A, 0, 1) A`, the share the pose term adds per frame
      (`MapError.frame_term`): where the particles still hold as much as A, nothing is added;
    - "whole": `C + A`;
    - "max": the least upper bound of C and A in the basis that whitens C,
      `L V max(D, I) V^T L^T` with `C = L L^T` and `L^-1 A L^-T = V D V^T`: at least C and
      at least A in every direction (in the Loewner order).

    Landmarks not in `error` (a prior's, with `MapError` of the landmarks the run placed)
    keep C."""
    ids = np.asarray(ids, dtype=np.int64)
    covs = np.asarray(covs, dtype=np.float64)
    out = covs.copy()
    if error.ids.shape[0] == 0 or ids.shape[0] == 0:
        return out
    at, has = error.lookup(ids)
    c, a = covs[has], error.inherited[at[has], :2, :2]
    if share == "lost":
        lost = lost_share(np.trace(c, axis1=1, axis2=2), np.trace(a, axis1=1, axis2=2))
        out[has] = c + lost[:, None, None] * a
    elif share == "whole":
        out[has] = c + a
    elif share == "max":
        low = np.linalg.cholesky(c)
        inv = np.linalg.inv(low)
        lam, vec = np.linalg.eigh(inv @ a @ np.swapaxes(inv, -1, -2))
        root = low @ vec
        up = np.einsum("nik,nk,njk->nij", root, np.maximum(lam, 1.0), root)
        out[has] = 0.5 * (up + np.swapaxes(up, -1, -2))
    else:
        raise ValueError(f"share must be 'lost', 'whole' or 'max', got {share!r}")
    return out


def placed_error(ids: np.ndarray, position_covs: np.ndarray, prior_ids: np.ndarray) -> MapError:
    """The landmarks a run placed and their inherited position covariances, from every
    landmark it observed, `ids (K,)`, with the inherited position covariance of its first
    sighting in the run, `position_covs (K, 2, 2)` (`RunResult.sighted`, or what a robot
    sends with its site merge), less those of its prior map, `prior_ids`: a prior's landmark
    is not placed by the run. For `site_covs` (its heading rows are left 0: it reads the
    position block only)."""
    ids = np.asarray(ids, dtype=np.int64)
    keep = ~np.isin(ids, np.asarray(prior_ids, dtype=np.int64))
    order = np.argsort(ids[keep], kind="stable")
    a = np.zeros((int(keep.sum()), 3, 3))
    a[:, :2, :2] = np.asarray(position_covs, dtype=np.float64)[keep][order]
    return MapError(ids[keep][order], a, np.zeros((3, 3)))
