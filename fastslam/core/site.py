"""Site maps: one landmark map that the robots working at a place build together
(docs/ALGORITHM.md, "Merging a run into a site map").

A robot's run at a site starts from the site's map of some version v (a prior map, stored once
for all particles) and ends with a landmark posterior that already contains that prior. `merge`
folds the run's posterior into the site's current map without counting the prior twice:

- a landmark the run continued from version v: the run's own evidence is its posterior's
  information minus v's, `J_e = P_post^-1 - P_v^-1`, `h_e = P_post^-1 m_post - P_v^-1 m_v`
  (clamped to positive semi-definite), added to the site's current information. The site keeps
  every version a run may have started from, so v is known exactly even when other runs have
  merged since (the channel filter of decentralised data fusion: the common information is
  known, so it is subtracted rather than bounded);
- a landmark the run made itself: its posterior is its own evidence. Fused by information when
  the run started from nothing (it shares nothing with the site), by covariance intersection
  when it started from a non-empty map (its poses were localised against the site's other
  landmarks, so its estimate is correlated with the site by an amount nobody keeps).

Known association matches by identity. Unknown association matches the landmarks a run made
to the site's by a gated, mutually exclusive assignment (chi-square gate on the Mahalanobis
distance of the two estimates, `scipy.optimize.linear_sum_assignment`); the unmatched become
new site landmarks, and site landmarks that were in the run's view but neither continued with
evidence nor matched lose existence (log-odds) and go below `MergeConfig.remove_below`.

Shapes: M site landmarks, N landmarks of the run, T poses of its trajectory.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

from fastslam.core.angles import wrap_angle
from fastslam.core.state import PriorMap, spatial_order

Correlation = Literal["auto", "unknown"]


@dataclass(frozen=True, eq=False)
class SiteMap:
    """A site's map at one version: ids `(M,)` (the data's identities with known association,
    the site's own with unknown), means `(M, 2)`, covs `(M, 2, 2)`, existence `(M,)` (log-odds,
    unknown association), seen `(M,)` (how many runs observed each landmark), `version` (0:
    empty, one more per merge) and `next_id` (the id a new landmark of unknown association
    gets)."""

    ids: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    existence: np.ndarray
    seen: np.ndarray
    version: int = 0
    next_id: int = 0

    def __post_init__(self) -> None:
        m = self.ids.shape[0]
        if (
            self.ids.shape != (m,)
            or self.means.shape != (m, 2)
            or self.covs.shape != (m, 2, 2)
            or self.existence.shape != (m,)
            or self.seen.shape != (m,)
        ):
            raise ValueError(
                "SiteMap: expected ids (M,), means (M, 2), covs (M, 2, 2), existence (M,), "
                f"seen (M,); got {self.ids.shape}, {self.means.shape}, {self.covs.shape}, "
                f"{self.existence.shape}, {self.seen.shape}"
            )
        if np.unique(self.ids).shape[0] != m:
            raise ValueError("SiteMap: duplicate ids")
        if m and self.next_id <= int(self.ids.max()):
            raise ValueError(f"SiteMap: next_id {self.next_id} not above every id")

    @staticmethod
    def empty() -> SiteMap:
        return SiteMap(
            np.zeros(0, dtype=np.int64),
            np.zeros((0, 2)),
            np.zeros((0, 2, 2)),
            np.zeros(0),
            np.zeros(0, dtype=np.int64),
        )

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def prior(self) -> PriorMap:
        """This version as a run's prior map (`fastslam.core.state.initial_state`)."""
        return PriorMap(self.ids.copy(), self.means.copy(), self.covs.copy())


@dataclass(frozen=True)
class MergeConfig:
    """How runs merge into a site.

    `association`: "known" matches by identity; "unknown" by the gated assignment, with
    existence. `gate`: chi-square (2 dof) bound on the squared Mahalanobis distance between a
    run's landmark and a site landmark, covariance P_site + P_run (13.82: 0.999).
    `seen_info_m2`: a continued landmark counts as observed by the run when its evidence's
    largest information eigenvalue is at least this (1 m^-2: one sighting with a 1 m error; one
    MRCLAM sighting gives about 60 along the range). `existence_hit` / `existence_miss`: log-odds
    added per run that observes / leaves unobserved a landmark in its view; a new landmark
    starts at `existence_hit`; below `remove_below` it is removed. `correlation`: "auto" as in
    the module's docstring; "unknown" fuses every landmark the run did not continue from its
    prior by covariance intersection, even when the run started from nothing.

    `run_error_m`: the error a run's whole map carries beyond its landmarks' covariances, std
    per axis. FastSLAM's landmark covariances are conditioned on the path the surviving
    particles share (Bailey, Nieto and Nebot, ICRA 2006), so a run's map is off by that path's
    error, which they do not hold. Each run's evidence is taken as if measured with this much
    more noise: `J' = J (I + s^2 J)^-1`, `h' = (I + s^2 J)^-1 h` (a landmark the run made:
    `P + s^2 I`). 0: the runs' covariances as they are."""

    association: Literal["known", "unknown"] = "known"
    gate: float = 13.82
    seen_info_m2: float = 1.0
    existence_hit: float = 1.0
    existence_miss: float = 0.5
    remove_below: float = 0.0
    correlation: Correlation = "auto"
    run_error_m: float = 0.0

    def __post_init__(self) -> None:
        if self.association not in ("known", "unknown"):
            raise ValueError(f"association must be 'known' or 'unknown', got {self.association!r}")
        if self.correlation not in ("auto", "unknown"):
            raise ValueError(f"correlation must be 'auto' or 'unknown', got {self.correlation!r}")
        if not (np.isfinite(self.gate) and self.gate > 0):
            raise ValueError(f"gate must be finite and > 0, got {self.gate}")
        if not (np.isfinite(self.run_error_m) and self.run_error_m >= 0):
            raise ValueError(f"run_error_m must be finite and >= 0, got {self.run_error_m}")
        if not (self.existence_hit > 0 and self.existence_miss >= 0):
            raise ValueError("existence_hit must be > 0 and existence_miss >= 0")


@dataclass(frozen=True, eq=False)
class RunView:
    """Where a run could see: its trajectory `poses (T, 3)` in the site's frame and its
    sensor's `max_range_m` and `fov_rad` (full angle)."""

    poses: np.ndarray
    max_range_m: float
    fov_rad: float

    def sees(self, points: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """`(M,)`: which of `points (M, 2)` were within range and field of view of some pose."""
        seen = np.zeros(points.shape[0], dtype=bool)
        for lo in range(0, self.poses.shape[0], chunk):
            pose = self.poses[lo : lo + chunk]
            d = points[None, :, :] - pose[:, None, :2]
            r = np.hypot(d[..., 0], d[..., 1])
            b = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - pose[:, None, 2])
            seen |= ((r <= self.max_range_m) & (np.abs(b) <= 0.5 * self.fov_rad)).any(axis=0)
        return seen


@dataclass(frozen=True, eq=False)
class MergeReport:
    """What a merge did, in site ids: `continued` (evidence added to a landmark of the run's
    prior), `matched` (a landmark the run made, fused with a site landmark), `added`, `missed`
    (in view, unobserved), `removed`, and `clamped`: how many evidence matrices had a negative
    eigenvalue set to zero (the run's posterior less certain than its prior somewhere).
    `intersected`: landmarks fused by covariance intersection; `pairs`: (run id, site id) of
    the matched; `site_ids (N,)`: the site id each run landmark went into (-1: its origin
    had been removed and it was not observed), which is what a later merge of the same run
    (its map at this merge as the prior) takes as its origin."""

    continued: np.ndarray
    matched: np.ndarray
    added: np.ndarray
    missed: np.ndarray
    removed: np.ndarray
    clamped: int
    intersected: int = 0
    pairs: list[tuple[int, int]] = field(default_factory=list)
    site_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


# Gaussian algebra, vectorised over the leading axis.


def information(means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`J = P^-1 (N, 2, 2)` and `h = J m (N, 2)` of Gaussians `means (N, 2)`, `covs (N, 2, 2)`."""
    j = _sym(np.linalg.inv(covs))
    return j, np.einsum("nij,nj->ni", j, means)


def moments(j: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean `(N, 2)` and covariance `(N, 2, 2)` of the information form `J (N, 2, 2)`,
    `h (N, 2)` (J positive definite)."""
    cov = _sym(np.linalg.inv(j))
    return np.einsum("nij,nj->ni", cov, h), cov


def evidence(
    post_means: np.ndarray, post_covs: np.ndarray, prior_means: np.ndarray, prior_covs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A run's own information about landmarks it started with: posterior minus prior,
    `J_e (N, 2, 2)`, `h_e (N, 2)`, and `clamped (N,)`: whether J_e had a negative eigenvalue.
    Where the posterior is less certain than the prior in a direction (a mixture over
    particles that disagree, rounding, a model that does not fit), that direction carries no
    evidence: J_e's negative eigenvalues are set to zero and h_e is projected onto the
    remaining eigenvectors, so J_e stays positive semi-definite and h_e in its range."""
    j_post, h_post = information(post_means, post_covs)
    j_prior, h_prior = information(prior_means, prior_covs)
    j_e = _sym(j_post - j_prior)
    h_e = h_post - h_prior
    lam, vec = np.linalg.eigh(j_e)
    # Relative to the posterior's scale, so rounding of an unchanged landmark counts as zero.
    tol = 1e-9 * np.abs(np.linalg.eigvalsh(j_post)).max(axis=1, keepdims=True)
    clamped = (lam < -tol).any(axis=1)
    keep = lam > tol
    lam = np.where(keep, lam, 0.0)
    j_e = _sym(np.einsum("nik,nk,njk->nij", vec, lam, vec))
    proj = np.einsum("nik,nk,njk->nij", vec, keep.astype(float), vec)
    return j_e, np.einsum("nij,nj->ni", proj, h_e), clamped


def intersect(
    means_a: np.ndarray, covs_a: np.ndarray, means_b: np.ndarray, covs_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covariance intersection (Julier and Uhlmann, ACC 1997) of pairs of Gaussians
    `(N, 2)`, `(N, 2, 2)`: `P^-1 = w P_a^-1 + (1 - w) P_b^-1`, `P^-1 m = w P_a^-1 m_a +
    (1 - w) P_b^-1 m_b`, with w in [0, 1] minimising det P, i.e. maximising
    det(J_b + w (J_a - J_b)), a quadratic in w for 2x2 matrices: the best of w = 0, 1 and its
    vertex. Consistent for any cross-correlation of a and b. Returns mean, cov, w `(N,)`."""
    j_a, h_a = information(means_a, covs_a)
    j_b, h_b = information(means_b, covs_b)
    d = j_a - j_b
    # det(B + w D) = det B + w (b00 d11 + b11 d00 - b01 d10 - b10 d01) + w^2 det D
    c0 = np.linalg.det(j_b)
    c1 = (
        j_b[:, 0, 0] * d[:, 1, 1]
        + j_b[:, 1, 1] * d[:, 0, 0]
        - j_b[:, 0, 1] * d[:, 1, 0]
        - j_b[:, 1, 0] * d[:, 0, 1]
    )
    c2 = np.linalg.det(d)
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(c2 < 0, -c1 / (2 * c2), 0.0)
    candidates = np.stack([np.zeros_like(c0), np.ones_like(c0), np.clip(vertex, 0.0, 1.0)], 1)
    value = c0[:, None] + c1[:, None] * candidates + c2[:, None] * candidates**2
    w = candidates[np.arange(len(c0)), np.argmax(value, axis=1)]
    j = _sym(w[:, None, None] * j_a + (1 - w)[:, None, None] * j_b)
    h = w[:, None] * h_a + (1 - w)[:, None] * h_b
    mean, cov = moments(j, h)
    return mean, cov, w


def soften(j: np.ndarray, h: np.ndarray, var_m2: float) -> tuple[np.ndarray, np.ndarray]:
    """Evidence `J (N, 2, 2)` (positive semi-definite), `h (N, 2)` as if its measurement had
    `var_m2` more noise per axis: `J (I + var J)^-1` and `(I + var J)^-1 h`, defined for a
    singular J too (one direction measured)."""
    if var_m2 == 0.0:
        return j, h
    inv = np.linalg.inv(np.eye(2) + var_m2 * j)
    return _sym(j @ inv), np.einsum("nij,nj->ni", inv, h)


def mahalanobis2(
    means_a: np.ndarray, covs_a: np.ndarray, means_b: np.ndarray, covs_b: np.ndarray
) -> np.ndarray:
    """`(N, M)`: squared Mahalanobis distance between every a `(N, 2)` and b `(M, 2)`, under
    the covariance of their difference were they independent, P_a + P_b."""
    diff = means_a[:, None, :] - means_b[None, :, :]
    s = covs_a[:, None] + covs_b[None, :]
    return np.einsum("nmi,nmij,nmj->nm", diff, np.linalg.inv(s), diff)


def assign(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """A mutually exclusive match of rows to columns of `cost (N, M)` (squared distances)
    minimising the total cost, where a row or column may stay unmatched at cost `gate` and no
    pair above `gate` is allowed: `linear_sum_assignment` on the matrix padded with a
    non-assignment column per row and row per column (Blackman and Popoli, 1999, 6.5).
    Returns matched rows and columns `(K,)`."""
    n, m = cost.shape
    if n == 0 or m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    big = gate * (n + m + 1) * 4.0 + 1.0
    padded = np.full((n + m, m + n), big)
    padded[:n, :m] = np.where(cost <= gate, cost, big)
    padded[np.arange(n), m + np.arange(n)] = gate
    padded[n + np.arange(m), np.arange(m)] = gate
    padded[n:, m:] = 0.0
    rows, cols = linear_sum_assignment(padded)
    keep = (rows < n) & (cols < m)
    rows, cols = rows[keep], cols[keep]
    real = cost[rows, cols] <= gate
    return rows[real].astype(np.int64), cols[real].astype(np.int64)


def prior_origin(slots: np.ndarray, prior: SiteMap) -> np.ndarray:
    """`(N,)` the site id each landmark of an unknown-association run from `prior` continues,
    -1 for one it made, from its slots `(N,)`: a run's first slots are its prior map's
    landmarks in `spatial_order` (fastslam.core.state)."""
    slots = np.asarray(slots, dtype=np.int64)
    if len(prior) == 0:
        return np.full(slots.shape[0], -1, dtype=np.int64)
    by_slot = prior.ids[spatial_order(prior.means)]
    return np.where(slots < len(prior), by_slot[np.minimum(slots, len(prior) - 1)], -1)


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


# The merge.


def merge(
    site: SiteMap,
    run_ids: np.ndarray,
    run_means: np.ndarray,
    run_covs: np.ndarray,
    prior: SiteMap | None,
    cfg: MergeConfig,
    origin: np.ndarray | None = None,
    view: RunView | None = None,
) -> tuple[SiteMap, MergeReport]:
    """The site after merging a run's final map (`run_ids (N,)`, `run_means (N, 2)`,
    `run_covs (N, 2, 2)`) that started from `prior`, the site version it was given (None or
    empty: it started from nothing). Version + 1.

    `origin (N,)`: the site id each run landmark continues from `prior`, -1 for one the run
    made. With known association it is derived (a run landmark continues its identity if the
    prior had it); with unknown association the caller says which landmarks came from the
    prior (e.g. the first slots of a run started from it); without it every run landmark is
    matched by the gate, and from a non-empty prior fused by covariance intersection (the
    correlation unknown). `view`: where the run could see (unknown association: existence;
    None: no misses)."""
    run_ids = np.asarray(run_ids, dtype=np.int64)
    run_means = np.asarray(run_means, dtype=np.float64).reshape(-1, 2)
    run_covs = _sym(np.asarray(run_covs, dtype=np.float64).reshape(-1, 2, 2))
    n = run_ids.shape[0]
    if run_means.shape[0] != n or run_covs.shape[0] != n:
        raise ValueError(
            f"merge: run map shapes differ: ids {run_ids.shape}, means {run_means.shape}, "
            f"covs {run_covs.shape}"
        )
    if not (np.isfinite(run_means).all() and np.isfinite(run_covs).all()):
        raise ValueError("merge: run map has non-finite means or covariances")
    if n and (np.linalg.eigvalsh(run_covs)[:, 0] <= 0).any():
        raise ValueError("merge: run map has a covariance that is not positive definite")
    prior = SiteMap.empty() if prior is None else prior
    known = cfg.association == "known"
    if known:
        origin = np.where(np.isin(run_ids, prior.ids), run_ids, -1)
    elif origin is None:
        origin = np.full(n, -1, dtype=np.int64)
    origin = np.asarray(origin, dtype=np.int64)
    if origin.shape != (n,):
        raise ValueError(f"merge: origin must be ({n},), got {origin.shape}")
    if not np.isin(origin[origin >= 0], prior.ids).all():
        raise ValueError("merge: origin names a landmark the prior does not have")

    # The site's landmarks in information form; updates go into j, h.
    j, h = information(site.means, site.covs)
    ids = site.ids.copy()
    existence = site.existence.copy()
    seen_count = site.seen.copy()
    hit = np.zeros(len(site), dtype=bool)  # observed by this run
    taken = np.zeros(len(site), dtype=bool)  # matched by a landmark of this run
    site_index = {int(i): k for k, i in enumerate(ids)}
    prior_index = {int(i): k for k, i in enumerate(prior.ids)}

    # 1. Landmarks the run continued from its prior: its own evidence, exactly.
    cont = np.flatnonzero(origin >= 0)
    in_site = np.array([int(origin[c]) in site_index for c in cont], dtype=bool)
    cont = cont[in_site]
    pk = np.array([prior_index[int(origin[c])] for c in cont], dtype=np.int64)
    j_e, h_e, clamped = evidence(run_means[cont], run_covs[cont], prior.means[pk], prior.covs[pk])
    observed = (
        np.linalg.eigvalsh(j_e)[:, -1] >= cfg.seen_info_m2 if cont.size else np.zeros(0, bool)
    )
    var = cfg.run_error_m**2
    j_e, h_e = soften(j_e, h_e, var)
    own_covs = run_covs + var * np.eye(2)
    sk = np.array([site_index[int(origin[c])] for c in cont], dtype=np.int64)
    j[sk] += j_e
    h[sk] += h_e
    hit[sk[observed]] = True
    # A landmark of its prior that the run never observed is free for one it made: after a gap
    # the run may have mapped it again, off by more than its filter's gate.
    taken[sk[observed]] = True
    # A continued landmark the site has since removed comes back only if the run saw it.
    orphans = np.flatnonzero(origin >= 0)[~in_site]

    # 2. Landmarks the run made (and orphans it observed): by identity or by the gate.
    own = np.flatnonzero(origin < 0)
    own = np.concatenate([own, orphans]).astype(np.int64)
    if known:
        pairs = [
            (int(r), site_index[int(run_ids[r])]) for r in own if int(run_ids[r]) in site_index
        ]
        rows = np.array([p[0] for p in pairs], dtype=np.int64)
        cols = np.array([p[1] for p in pairs], dtype=np.int64)
    else:
        free = np.flatnonzero(~taken)
        cost = mahalanobis2(run_means[own], own_covs[own], site.means[free], site.covs[free])
        r, c = assign(cost, cfg.gate)
        rows, cols = own[r], free[c]
    # A run that started from nothing shares nothing with the site: its landmarks are
    # independent evidence. From a non-empty prior its poses (and so every landmark it made)
    # were localised against the site, by a correlation nobody keeps.
    fuse_ci = cfg.correlation == "unknown" or len(prior) > 0
    if rows.size:
        if fuse_ci:
            cur_m, cur_p = moments(j[cols], h[cols])
            mean, cov, _ = intersect(cur_m, cur_p, run_means[rows], own_covs[rows])
            j[cols], h[cols] = information(mean, cov)
        else:
            j_r, h_r = information(run_means[rows], own_covs[rows])
            j[cols] += j_r
            h[cols] += h_r
        hit[cols] = True
        taken[cols] = True
    matched_rows = set(rows.tolist())
    new = np.array([r for r in own if int(r) not in matched_rows], dtype=np.int64)

    means, covs = moments(j, h) if len(site) else (site.means.copy(), site.covs.copy())
    seen_count = seen_count + hit
    existence = existence + np.where(hit, cfg.existence_hit, 0.0)

    # 3. Existence: site landmarks in view that the run neither observed nor matched.
    missed = np.zeros(len(site), dtype=bool)
    removed = np.zeros(len(site), dtype=bool)
    if not known and view is not None and len(site):
        missed = view.sees(site.means) & ~hit
        existence = existence - np.where(missed, cfg.existence_miss, 0.0)
        removed = existence < cfg.remove_below
    keep = ~removed

    if known:
        new_ids = run_ids[new]
        next_id = max(site.next_id, int(new_ids.max()) + 1 if new.size else 0)
    else:
        new_ids = site.next_id + np.arange(new.size, dtype=np.int64)
        next_id = site.next_id + new.size
    out = SiteMap(
        np.concatenate([ids[keep], new_ids]),
        np.concatenate([means[keep], run_means[new]]),
        np.concatenate([covs[keep], own_covs[new]]),
        np.concatenate([existence[keep], np.full(new.size, cfg.existence_hit)]),
        np.concatenate([seen_count[keep], np.ones(new.size, dtype=np.int64)]),
        site.version + 1,
        next_id,
    )
    order = np.argsort(out.ids, kind="stable")
    out = SiteMap(
        out.ids[order], out.means[order], out.covs[order], out.existence[order],
        out.seen[order], out.version, out.next_id,
    )  # fmt: skip
    site_ids = np.where(origin >= 0, origin, -1)
    site_ids[np.flatnonzero(origin >= 0)[~in_site]] = -1
    site_ids[rows] = site.ids[cols]
    site_ids[new] = new_ids
    site_ids[np.isin(site_ids, site.ids[removed])] = -1
    report = MergeReport(
        continued=site.ids[sk[observed]],
        matched=site.ids[cols],
        added=new_ids,
        missed=site.ids[missed],
        removed=site.ids[removed],
        clamped=int(clamped.sum()),
        intersected=int(rows.size) if fuse_ci else 0,
        pairs=[(int(run_ids[r]), int(site.ids[c])) for r, c in zip(rows, cols, strict=True)],
        site_ids=site_ids,
    )
    return out, report
