"""Evaluation metrics for trajectories, maps and filter consistency.

Poses are `(x_m, y_m, heading_rad)` rows. Ground truth may have NaN rows (times with no
ground truth); the trajectory metrics skip those rows, so estimate and truth stay aligned by
index with no resampling. A non-finite *estimate* on a row with finite truth is not skipped:
it propagates into the result, because it means the filter diverged and hiding that would
flatter the run.
"""

from __future__ import annotations

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.grid import PointGrid

nan = float("nan")


def _check_poses(est: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    est = np.asarray(est, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if est.ndim != 2 or est.shape[1] != 3 or est.shape != truth.shape:
        raise ValueError(f"expected matching (T, 3) poses, got {est.shape} and {truth.shape}")
    return est, truth


def _finite_rows(truth: np.ndarray) -> np.ndarray:
    """Mask `(T,)` of rows whose every component is finite; ValueError if there are none."""
    mask = np.all(np.isfinite(truth), axis=1)
    if not mask.any():
        raise ValueError("ground truth has no finite rows")
    return mask


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def ate_rmse_m(est_poses: np.ndarray, truth_poses: np.ndarray) -> float:
    """Absolute trajectory error: RMSE of the position error, with no alignment.

    `est_poses (T, 3)`, `truth_poses (T, 3)`; rows with any non-finite truth are skipped.
    Raises ValueError if no row has finite truth.
    """
    est, truth = _check_poses(est_poses, truth_poses)
    mask = _finite_rows(truth)
    return _rms(np.linalg.norm(est[mask, :2] - truth[mask, :2], axis=1))


def heading_rmse_rad(est_poses: np.ndarray, truth_poses: np.ndarray) -> float:
    """RMSE of the heading error wrapped to [-pi, pi), over rows with finite truth.

    `est_poses (T, 3)`, `truth_poses (T, 3)`. Raises ValueError if no row has finite truth.
    """
    est, truth = _check_poses(est_poses, truth_poses)
    mask = _finite_rows(truth)
    return _rms(wrap_angle(est[mask, 2] - truth[mask, 2]))


def final_error_m(est_poses: np.ndarray, truth_poses: np.ndarray) -> float:
    """Position error at the last row whose truth is finite.

    `est_poses (T, 3)`, `truth_poses (T, 3)`. Raises ValueError if no row has finite truth.
    """
    est, truth = _check_poses(est_poses, truth_poses)
    last = np.flatnonzero(_finite_rows(truth))[-1]
    return float(np.linalg.norm(est[last, :2] - truth[last, :2]))


def align_rigid_2d(est_xy: np.ndarray, truth_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform (rotation and translation, no scale) from est to truth.

    `est_xy (T, 2)`, `truth_xy (T, 2)`, all finite, T >= 1. Returns `R (2, 2)` with det +1 and
    `t (2,)` minimising sum ||R est_i + t - truth_i||^2 (Umeyama 1991 / Kabsch). With fewer
    than two distinct points the rotation is not determined and the result is some rotation
    that attains the minimum.
    """
    est_xy = np.asarray(est_xy, dtype=np.float64)
    truth_xy = np.asarray(truth_xy, dtype=np.float64)
    if est_xy.ndim != 2 or est_xy.shape[1] != 2 or est_xy.shape != truth_xy.shape:
        raise ValueError(f"expected matching (T, 2) points, got {est_xy.shape}, {truth_xy.shape}")
    if len(est_xy) == 0:
        raise ValueError("need at least one point to align")
    if not (np.all(np.isfinite(est_xy)) and np.all(np.isfinite(truth_xy))):
        raise ValueError("points to align must be finite")
    mu_est = est_xy.mean(axis=0)
    mu_truth = truth_xy.mean(axis=0)
    # Cross-covariance H = sum (truth_i - mu_t)(est_i - mu_e)^T; the optimal R is U S V^T
    # from its SVD H = U D V^T.
    h = (truth_xy - mu_truth).T @ (est_xy - mu_est)
    u, _, vt = np.linalg.svd(h)
    # Reflection guard: if U V^T is a reflection, flip the axis of the smallest singular
    # value, which costs the least (Umeyama's S matrix).
    s = np.diag([1.0, 1.0 if np.linalg.det(u @ vt) >= 0.0 else -1.0])
    rot = u @ s @ vt
    return rot, mu_truth - rot @ mu_est


def ate_rmse_aligned_m(est_poses: np.ndarray, truth_poses: np.ndarray) -> float:
    """ATE after the best rigid alignment of the estimated positions onto the truth.

    `est_poses (T, 3)`, `truth_poses (T, 3)`; the alignment is fitted and evaluated on the rows
    with finite truth only. Raises ValueError if there are none, or if an estimate on such a
    row is not finite (the alignment is undefined then).
    """
    est, truth = _check_poses(est_poses, truth_poses)
    mask = _finite_rows(truth)
    est_xy, truth_xy = est[mask, :2], truth[mask, :2]
    rot, t = align_rigid_2d(est_xy, truth_xy)
    return _rms(np.linalg.norm(est_xy @ rot.T + t - truth_xy, axis=1))


def _check_points(xy: np.ndarray, name: str) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {xy.shape}")
    return xy


def landmark_rmse_known_m(
    est_ids: np.ndarray, est_xy: np.ndarray, truth_ids: np.ndarray, truth_xy: np.ndarray
) -> float:
    """RMSE of landmark position error, landmarks matched by identity.

    `est_ids (M,)`, `est_xy (M, 2)`, `truth_ids (L,)` (unique), `truth_xy (L, 2)`. Estimated
    landmarks whose id is not in the truth are ignored. Raises ValueError if none match.
    """
    est_ids = np.asarray(est_ids).reshape(-1)
    truth_ids = np.asarray(truth_ids).reshape(-1)
    est_xy = _check_points(est_xy, "est_xy")
    truth_xy = _check_points(truth_xy, "truth_xy")
    if len(est_ids) != len(est_xy) or len(truth_ids) != len(truth_xy):
        raise ValueError("ids and positions must have the same length")
    if len(np.unique(truth_ids)) != len(truth_ids):
        raise ValueError("truth_ids must be unique")
    if len(truth_ids) == 0:
        raise ValueError("no estimated landmark id is in the truth")
    order = np.argsort(truth_ids, kind="stable")
    sorted_ids = truth_ids[order]
    pos = np.minimum(np.searchsorted(sorted_ids, est_ids), len(sorted_ids) - 1)
    matched = sorted_ids[pos] == est_ids
    if not matched.any():
        raise ValueError("no estimated landmark id is in the truth")
    truth_rows = order[pos[matched]]
    return _rms(np.linalg.norm(est_xy[matched] - truth_xy[truth_rows], axis=1))


def landmark_rmse_assigned_m(
    est_xy: np.ndarray, truth_xy: np.ndarray, max_distance_m: float | None = None
) -> tuple[float, int]:
    """RMSE of landmark position error under an optimal one-to-one assignment.

    `est_xy (M, 2)`, `truth_xy (L, 2)`. Without a gate, min(M, L) pairs are assigned so as to
    minimise the total squared distance (Hungarian method). With `max_distance_m`, only pairs
    at most that far apart can be assigned (others are a spurious or an unmapped landmark):
    as many pairs as possible, and of those the least total squared distance; solved per
    connected group of landmarks within the gate of each other, so a map of 10^5 landmarks
    costs what its local ambiguities cost. Returns `(rmse_m, pairs_used)`; `(nan, 0)` when no
    pair is used.
    """
    est_xy = _check_points(est_xy, "est_xy")
    truth_xy = _check_points(truth_xy, "truth_xy")
    if len(est_xy) == 0 or len(truth_xy) == 0:
        return float("nan"), 0
    # SciPy is imported where it is used: it takes 0.6 s to import, and every service and
    # robot process imports this module (a robot's start-up then costs a loaded machine half).
    from scipy.optimize import linear_sum_assignment

    if max_distance_m is None:
        diff = est_xy[:, None, :] - truth_xy[None, :, :]
        cost = np.einsum("mlk,mlk->ml", diff, diff)
        rows, cols = linear_sum_assignment(cost)
        return float(np.sqrt(np.mean(cost[rows, cols]))), len(rows)
    d2 = _gated_assignment(est_xy, truth_xy, float(max_distance_m))
    if len(d2) == 0:
        return float("nan"), 0
    return float(np.sqrt(np.mean(d2))), len(d2)


def _gated_assignment(est: np.ndarray, truth: np.ndarray, gate_m: float) -> np.ndarray:
    """Squared distances of the assigned pairs (see landmark_rmse_assigned_m)."""
    if not gate_m > 0:
        return np.zeros(0)
    e_idx, t_idx = PointGrid(est, cell_m=gate_m).within(truth, gate_m)[::-1]
    if e_idx.size == 0:
        return np.zeros(0)
    d = est[e_idx] - truth[t_idx]
    d2 = np.einsum("ki,ki->k", d, d)
    from scipy.optimize import linear_sum_assignment
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(est)
    graph = coo_matrix((np.ones(e_idx.size), (e_idx, m + t_idx)), shape=(m + len(truth),) * 2)
    _, label = connected_components(graph, directed=False)
    group = label[e_idx]
    sizes = np.bincount(group)
    # A pair that is its own group (one landmark each side) is assigned as it is.
    single = sizes[group] == 1
    out = [d2[single]]
    order = np.argsort(group[~single], kind="stable")
    g, e, t, c = (
        group[~single][order],
        e_idx[~single][order],
        t_idx[~single][order],
        d2[~single][order],
    )
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    big = 1.0 + c.max(initial=0.0) * 1e3  # a pair used is worth more than any distance
    for lo, hi in zip(starts, [*starts[1:], len(g)], strict=True):
        rows, r_inv = np.unique(e[lo:hi], return_inverse=True)
        cols, c_inv = np.unique(t[lo:hi], return_inverse=True)
        cost = np.zeros((len(rows), len(cols)))
        cost[r_inv, c_inv] = c[lo:hi] - big
        dist = np.zeros_like(cost)
        dist[r_inv, c_inv] = c[lo:hi]
        r, k = linear_sum_assignment(cost)
        used = cost[r, k] < 0
        out.append(dist[r, k][used])
    return np.concatenate(out)


def pose_nees(est_poses: np.ndarray, cov: np.ndarray, truth_poses: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared e^T P^-1 e per row, heading error wrapped.

    `est_poses (T, 3)`, `cov (T, 3, 3)`, `truth_poses (T, 3)` -> `(T,)`. The covariance is
    symmetrised and inverted through its eigendecomposition, so round-off asymmetry does not
    matter. The result is NaN on rows where the truth is not finite, and where the covariance
    is not finite or not safely positive definite (smallest eigenvalue <= 1e-12 times the
    largest, or the largest not positive): there the NEES is undefined, and a huge number from
    a near-singular solve would swamp any average.
    """
    est, truth = _check_poses(est_poses, truth_poses)
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (len(est), 3, 3):
        raise ValueError(f"cov must have shape ({len(est)}, 3, 3), got {cov.shape}")
    err = truth - est
    err[:, 2] = wrap_angle(err[:, 2])
    return _nees(err, cov)


# The quantiles every run's metrics.json asks for (`nees_summary` at 3 and 2 dof), as
# `chi2_quantile` computes them (tests/test_metrics.py checks): a run then imports no SciPy.
_CHI2_QUANTILES = {(0.95, 3): 7.814727903251179, (0.95, 2): 5.991464547107979}


def chi2_quantile(p: float, dof: int) -> float:
    """The `p` quantile of the chi-square distribution with `dof` degrees of freedom:
    `scipy.stats.chi2.ppf(p, dof)` to the bit (its formula, 2 P^-1(dof / 2, p) with P the
    regularised lower incomplete gamma function). scipy.special, not scipy.stats: importing
    scipy.stats takes half a second, longer than a short run's filter."""
    known = _CHI2_QUANTILES.get((p, dof))
    if known is not None:
        return known
    from scipy.special import gammaincinv

    return float(2.0 * gammaincinv(dof / 2.0, p))


def nees_bounds(dof: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square acceptance interval for the NEES averaged over `runs` runs.

    For a consistent filter, runs * (average NEES) ~ chi2(dof * runs) (Bar-Shalom, Li and
    Kirubarajan 2001, sec. 5.4.2), so the interval is the `(1 -+ confidence) / 2` quantiles of
    that distribution divided by `runs`. Returns `(lo, hi)`.
    """
    if int(dof) < 1 or int(runs) < 1:
        raise ValueError("dof and runs must be positive")
    if not 0.0 < confidence < 1.0:
        raise ValueError("confidence must be in (0, 1)")
    k = int(dof) * int(runs)
    lo = chi2_quantile((1.0 - confidence) / 2.0, k) / runs
    hi = chi2_quantile((1.0 + confidence) / 2.0, k) / runs
    return float(lo), float(hi)


def fix_errors_m(
    t_s: np.ndarray, est_poses: np.ndarray, fixes: np.ndarray, match_s: float
) -> np.ndarray:
    """The position error at each fix that has an estimate within `match_s` of its time.

    `t_s (T,)` increasing, `est_poses (T, 3)`, `fixes (G, 3)` rows (t_s, x_m, y_m) -> `(K,)`,
    K <= G: for each fix, the distance from the estimate nearest in time, if that is within
    `match_s` (no alignment, no interpolation: Victoria Park's GPS scoring, PHD-SLAM 3.0).
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    est = np.asarray(est_poses, dtype=np.float64)
    fixes = np.asarray(fixes, dtype=np.float64).reshape(-1, 3)
    if est.shape != (t_s.shape[0], 3):
        raise ValueError(f"expected {t_s.shape[0]} estimates (T, 3), got {est.shape}")
    if t_s.size == 0 or fixes.shape[0] == 0:
        return np.zeros(0)
    nearest = _nearest_in_time(t_s, fixes[:, 0])
    ok = np.abs(t_s[nearest] - fixes[:, 0]) <= match_s
    return np.linalg.norm(est[nearest[ok], :2] - fixes[ok, 1:], axis=1)


def _nearest_in_time(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """`(N,)`: the index into `times (T,)` (increasing, T >= 1) nearest to each of `at (N,)`;
    a tie goes to the earlier."""
    right = np.clip(np.searchsorted(times, at), 1, times.size - 1) if times.size > 1 else 0
    left = np.maximum(right - 1, 0)
    return np.where(np.abs(times[right] - at) < np.abs(at - times[left]), right, left)


def scan_fix_errors_m(
    t_s: np.ndarray, est_poses: np.ndarray, fixes: np.ndarray, match_s: float, rows: np.ndarray
) -> np.ndarray:
    """The position error at each of the estimates `rows (K,)` (indices into `t_s (T,)`,
    `est_poses (T, 3)`) that has a fix within `match_s` of its time: the distance to the fix
    nearest in time -> `(K',)`, K' <= K. `fixes (G, 3)` rows (t_s, x_m, y_m), G >= 1, in time
    order.

    This is Victoria Park's scoring as PHD-SLAM 3.0's code computes it (Kaltiokallio's
    performance_summary.m): over the filter's laser scans, not over the fixes. With scans and
    fixes both at about 5 Hz a quarter of the fixes take part (`fix_errors_m` takes them all).
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    est = np.asarray(est_poses, dtype=np.float64)
    fixes = np.asarray(fixes, dtype=np.float64).reshape(-1, 3)
    rows = np.asarray(rows, dtype=np.int64).reshape(-1)
    if est.shape != (t_s.shape[0], 3):
        raise ValueError(f"expected {t_s.shape[0]} estimates (T, 3), got {est.shape}")
    if rows.size and (rows.min() < 0 or rows.max() >= t_s.shape[0]):
        raise ValueError("rows must index the estimates")
    if rows.size == 0 or fixes.shape[0] == 0:
        return np.zeros(0)
    at = t_s[rows]
    nearest = _nearest_in_time(fixes[:, 0], at)
    ok = np.abs(fixes[nearest, 0] - at) <= match_s
    return np.linalg.norm(est[rows[ok], :2] - fixes[nearest[ok], 1:], axis=1)


def band_horizon(t_s: np.ndarray, anees: np.ndarray, lo: float, hi: float) -> tuple[float, bool]:
    """The time `t_s` of the first frame from which the average NEES `anees (T,)` stays
    outside [lo, hi] to the end (NaN counts as outside), and whether it is censored: the last
    frame is inside, so the horizon is the last time, a lower bound."""
    with np.errstate(invalid="ignore"):
        inside = (anees >= lo) & (anees <= hi)
    if inside[-1]:
        return float(t_s[-1]), True
    last_in = np.flatnonzero(inside)
    first_out = 0 if last_in.size == 0 else int(last_in[-1]) + 1
    return float(t_s[first_out]), False


def consistency_horizon(
    t_s: np.ndarray, nees: np.ndarray, dof: int = 3, skip_s: float = 1.0
) -> tuple[float, bool]:
    """How long the average NEES of runs `nees (N, T)` (at times `t_s (T,)`) stays
    consistent: `band_horizon` of the average against its 95 % band for N runs
    (`nees_bounds`), in seconds from the start, leaving out the first `skip_s` (from a known
    start pose the covariance is near zero)."""
    t_s = np.asarray(t_s, dtype=np.float64) - float(t_s[0])
    keep = t_s >= skip_s
    nees = np.atleast_2d(np.asarray(nees, dtype=np.float64))[:, keep]
    return band_horizon(t_s[keep], np.mean(nees, axis=0), *nees_bounds(dof, nees.shape[0]))


def chi2_inside(nees: np.ndarray, dof: int, confidence: float = 0.95) -> np.ndarray:
    """`(T,)` bool: whether each of `nees (T,)` lies inside the `confidence` region of a
    `dof`-dimensional Gaussian, NEES <= chi2.ppf(confidence, dof) (NaN: False)."""
    nees = np.asarray(nees, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return nees <= chi2_quantile(confidence, int(dof))


def nees_summary(nees: np.ndarray, dof: int, confidence: float = 0.95) -> dict:
    """What a single run says of its covariance: the median NEES and the fraction of the rows
    with a defined NEES that lie inside the `confidence` region (`chi2_inside`) of
    `nees (T,)` (NaN rows skipped). A calibrated covariance gives a median near
    chi2.ppf(0.5, dof) (2.37 for 3 dof, 1.39 for 2) and a fraction near `confidence`; unlike
    the mean, neither is swamped by the few frames of a diverged stretch. Keys
    `median_pose_nees`, `pose_in_95`, `pose_nees_dof`, `pose_nees_frames` (NaN when no row
    has a NEES)."""
    nees = np.asarray(nees, dtype=np.float64)
    ok = np.isfinite(nees)
    if not ok.any():
        return {
            "median_pose_nees": nan,
            "pose_in_95": nan,
            "pose_nees_dof": int(dof),
            "pose_nees_frames": 0,
        }
    return {
        "median_pose_nees": float(np.median(nees[ok])),
        "pose_in_95": float(np.mean(chi2_inside(nees[ok], dof, confidence))),
        "pose_nees_dof": int(dof),
        "pose_nees_frames": int(ok.sum()),
    }


def position_nees_at_fixes(
    t_s: np.ndarray, est_poses: np.ndarray, cov: np.ndarray, fixes: np.ndarray, match_s: float
) -> np.ndarray:
    """2-dof position NEES against position fixes: for each fix with an estimate within
    `match_s` of its time (as `fix_errors_m`), e^T P_xy^-1 e with e the fix minus the
    estimate nearest in time and P_xy that estimate's position covariance. `t_s (T,)`
    increasing, `est_poses (T, 3)`, `cov (T, 3, 3)`, `fixes (G, 3)` rows (t_s, x_m, y_m) ->
    `(K,)`, NaN where P_xy is not safely positive definite. The fix's own error is not in
    P_xy, so a consumer reads the NEES as an upper bound on the filter's."""
    t_s = np.asarray(t_s, dtype=np.float64)
    est = np.asarray(est_poses, dtype=np.float64)
    cov = np.asarray(cov, dtype=np.float64)
    fixes = np.asarray(fixes, dtype=np.float64).reshape(-1, 3)
    if est.shape != (t_s.shape[0], 3) or cov.shape != (t_s.shape[0], 3, 3):
        raise ValueError(f"expected {t_s.shape[0]} estimates (T, 3) and covs (T, 3, 3)")
    if t_s.size == 0 or fixes.shape[0] == 0:
        return np.zeros(0)
    nearest = _nearest_in_time(t_s, fixes[:, 0])
    ok = np.abs(t_s[nearest] - fixes[:, 0]) <= match_s
    rows = nearest[ok]
    return _nees(fixes[ok, 1:] - est[rows, :2], cov[rows][:, :2, :2])


def _nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """e^T P^-1 e per row of `err (N, D)`, `cov (N, D, D)` (see `pose_nees`: NaN where P is
    not finite or not safely positive definite)."""
    out = np.full(err.shape[0], np.nan)
    ok = np.all(np.isfinite(err), axis=1) & np.all(np.isfinite(cov), axis=(1, 2))
    if not ok.any():
        return out
    p = 0.5 * (cov[ok] + np.swapaxes(cov[ok], 1, 2))
    w, v = np.linalg.eigh(p)
    pd = (w[:, -1] > 0.0) & (w[:, 0] > 1e-12 * w[:, -1])
    proj = np.einsum("tij,ti->tj", v, err[ok])
    with np.errstate(divide="ignore", invalid="ignore"):
        nees = np.sum(proj * proj / w, axis=1)
    out[np.flatnonzero(ok)[pd]] = nees[pd]
    return out


def observation_nis(
    innovation: np.ndarray, innovation_cov: np.ndarray, associated: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """The normalised innovation squared of each observation, averaged over the particles.

    `innovation (P, Z, 2)`, `innovation_cov (P, Z, 2, 2)` (S = Hv Pv Hv^T + Hf Sigma Hf^T + R:
    each particle's prediction of the observation, pose and landmark uncertainty included),
    `associated (P, Z)`, `weights (P,)` the particles' weights before the observation ->
    `(Z,)`: sum_p w_p v^T S^-1 v over the particles that associate observation j, their
    weights renormalised; NaN where none does. Under each particle's model v ~ N(0, S), so
    every term, and hence the weighted mean, has expectation 2 (range and bearing):
    Bar-Shalom, Li and Kirubarajan 2001, sec. 5.4.2."""
    innovation = np.asarray(innovation, dtype=np.float64)
    s = np.asarray(innovation_cov, dtype=np.float64)
    associated = np.asarray(associated, dtype=bool)
    a, b, d = s[..., 0, 0], s[..., 0, 1], s[..., 1, 1]
    det = a * d - b * b
    v0, v1 = innovation[..., 0], innovation[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        nis = (d * v0 * v0 - 2.0 * b * v0 * v1 + a * v1 * v1) / det
    w = np.where(associated, np.asarray(weights, dtype=np.float64)[:, None], 0.0)
    total = w.sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(associated, nis, 0.0) * w
        return np.where(total > 0.0, out.sum(axis=0) / total, np.nan)
