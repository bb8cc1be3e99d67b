"""Frames without observations in O(1): the estimate from the moments of the set at its anchor.

Between two frames with observations every particle moves by the same controls and turns by
the same angle. After k such frames, with (c, s) the cosine and sine of a particle's heading
at the anchor (the set as last drawn, or last caught up):
- its position is its anchor position plus X . (c, s) and Y . (c, s), with coefficients X, Y
  that only the controls set, and its heading is its anchor heading plus the summed turn;
- its prediction covariance is Phi Pv0 Phi^T plus a quadratic form in (1, c, s), where
  Phi = I + U e_theta^T, U = (-Y . (c, s), X . (c, s), 0) (each frame's Gv is I plus a column
  in the heading's place, so their product is too), and the form's coefficients follow the
  frames' Gv and Gu (`fastslam.core.motion.motion_jacobians`), linear in (c, s) for all three
  motion models.

So the estimate after k frames (`fastslam.core.estimate.pose_estimate` of the moved set) is
fixed linear maps of the anchor's weighted moments (`anchor_moments`, one pass over the set),
and each frame updates the coefficients in O(1) (`coast_step`). The per-particle prediction
over those frames runs once, at the next frame with observations (`catch_up`, one pass
through them and that frame's own): the particles' states are those of predicting on every
frame to rounding (1e-15), and the estimates of the frames between are those of the moved
set to rounding (1e-13, tests/test_coast.py). Onboard and the cloud make the same passes,
so they agree bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from fastslam.core.config import MotionConfig
from fastslam.core.estimate import PoseEstimate
from fastslam.core.kernels import _wrap
from fastslam.core.motion import MOTION_CODES, predict_frames

# A coast this long is caught up before it goes on: the controls it keeps stay bounded, and
# so does the work that the next frame with observations inherits.
COAST_FRAMES = 256

# The polynomials in (c, s) of the anchor heading have the basis [1, c, s, cc, cs, ss]; the
# recursion never raises their degree past 2 (module docstring).
_BASIS = 6
_TURN, _X, _Y, _PV = 0, 1, 3, 5  # offsets in `Coast.sums`
_SUMS = _PV + 9 * _BASIS


@dataclass(frozen=True, eq=False)
class Anchor:
    """The weighted moments of a particle set `(P, 3)` with covariances `(P, 3, 3)`:
    `first` (E x, E y, E c, E s); `central (5, 5)`, the central moments of
    (x, y, c, s, e), e the heading's offset from the circular mean (wrapped); `raw (6,)`,
    E of the basis [1, c, s, cc, cs, ss]; `pv (3, 3)` E Pv0; `pv_c`, `pv_s (3,)`
    E c Pv0[2, :] and E s Pv0[2, :]; `pv_2 (3,)` E of (cc, cs, ss) Pv0[2, 2]; `best`: the
    heaviest particle (the first on ties)."""

    first: np.ndarray
    central: np.ndarray
    raw: np.ndarray
    pv: np.ndarray
    pv_c: np.ndarray
    pv_s: np.ndarray
    pv_2: np.ndarray
    best: int
    weights: np.ndarray


@dataclass(frozen=True, eq=False)
class Coast:
    """The frames without observations since the anchor: `frames`, their (control, dt_s) as
    a persistent list (`(earlier, control, dt_s)`, None before the first: appending is O(1)
    and shares the earlier frames), `count` of them, the anchor's moments and `sums` `(59,)`:
    the summed turn, X, Y and the covariance's polynomial coefficients (module docstring)."""

    frames: tuple | None
    count: int
    anchor: Anchor
    sums: np.ndarray

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        """The frames' controls `(k, 2)` and dt_s `(k,)`, oldest first."""
        controls, dts, link = [], [], self.frames
        while link is not None:
            link, control, dt_s = link
            controls.append(control)
            dts.append(dt_s)
        controls.reverse()
        dts.reverse()
        return np.array(controls, dtype=np.float64).reshape(-1, 2), np.array(dts, np.float64)


def anchor_moments(poses: np.ndarray, pose_cov: np.ndarray, weights: np.ndarray) -> Anchor:
    """The moments of poses `(P, 3)` with covariances `pose_cov (P, 3, 3)` and normalised
    weights `(P,)`: one compiled pass for the means, one for the rest."""
    first, central, raw = np.empty(4), np.empty((5, 5)), np.empty(6)
    pv, pv_c, pv_s, pv_2 = np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3)
    weights = np.ascontiguousarray(weights, dtype=np.float64)
    best = _anchor_kernel(
        np.ascontiguousarray(poses, dtype=np.float64),
        np.ascontiguousarray(pose_cov, dtype=np.float64),
        weights,
        first,
        central,
        raw,
        pv,
        pv_c,
        pv_s,
        pv_2,
    )
    return Anchor(first, central, raw, pv, pv_c, pv_s, pv_2, int(best), weights)


def start_coast(anchor: Anchor) -> Coast:
    """No frames yet: nothing moved."""
    return Coast(None, 0, anchor, np.zeros(_SUMS))


def coast_step(coast: Coast, control: np.ndarray, dt_s: float, motion: MotionConfig) -> Coast:
    """`coast` and one more frame without observations (control `(2,)` over `dt_s`)."""
    control = np.asarray(control, dtype=np.float64)
    var = motion.step_control_var(dt_s)
    sums = np.empty(_SUMS)
    _coast_kernel(
        coast.sums,
        float(control[0]),
        float(control[1]),
        float(dt_s),
        MOTION_CODES[motion.kind],
        float(motion.wheelbase_m),
        float(motion.encoder_offset_m),
        float(motion.sensor_ahead_m),
        float(motion.sensor_left_m),
        float(var[0]),
        float(var[1]),
        sums,
    )
    frames = (coast.frames, control.copy(), float(dt_s))
    return Coast(frames, coast.count + 1, coast.anchor, sums)


def next_coast(
    poses: np.ndarray,
    pose_cov: np.ndarray,
    weights: Callable[[], np.ndarray],
    coast: Coast | None,
    control: np.ndarray,
    dt_s: float,
    motion: MotionConfig,
) -> tuple[np.ndarray, np.ndarray, Coast]:
    """A set of poses `(P, 3)`, covariances `(P, 3, 3)` and `coast` (None: none) after one
    more frame without observations: the poses, covariances and coast it then holds. A coast
    of COAST_FRAMES is caught up first (the poses move; the new anchor has covariances); a
    new coast is anchored on the set with its normalised `weights()` (asked for only then).
    The one definition that onboard (`fastslam.core.filter.step`) and the tracker
    (`cloud_tracker.track.Track`) share, so that they anchor and catch up alike."""
    if coast is not None and coast.count >= COAST_FRAMES:
        poses, pose_cov = catch_up(poses, pose_cov, *coast.controls(), motion)
        coast = None
    if coast is None:
        coast = start_coast(anchor_moments(poses, pose_cov, weights()))
    return poses, pose_cov, coast_step(coast, control, dt_s, motion)


def coast_estimate(coast: Coast) -> PoseEstimate:
    """The estimate of the anchor set moved by the coast's frames (`pose_estimate` of the
    caught-up set, to rounding)."""
    a = coast.anchor
    mean, cov = np.empty(3), np.empty((3, 3))
    _estimate_kernel(coast.sums, a.first, a.central, a.raw, a.pv, a.pv_c, a.pv_s, a.pv_2, mean, cov)
    return PoseEstimate(mean, cov, a.best)


def coast_moves(
    coast: Coast | None, control: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """The controls `(K, 2)` and dt_s `(K,)` that take a set with `coast` (None: none) to
    the end of a frame with `control` over `dt_s`: the coast's frames, then the frame's."""
    controls, dts = (np.zeros((0, 2)), np.zeros(0)) if coast is None else coast.controls()
    return np.vstack([controls, np.reshape(control, (1, 2))]), np.append(dts, dt_s)


# The set predicted through a coast's frames (and a frame's own): `predict_frames`, each
# particle through every frame in one pass; equal to predicting on each frame as it came to
# rounding (the kernel turns the headings' cosine and sine), and the same bits for the same
# pass wherever it runs (onboard, a worker, the tracker).
catch_up = predict_frames


def shown_poses(
    previous: np.ndarray | None,
    poses: np.ndarray,
    pose_cov: np.ndarray,
    coast: Coast | None,
    control: np.ndarray,
    dt_s: float,
    motion: MotionConfig,
) -> np.ndarray:
    """For a live view, the set's poses `(P, 3)` after its coast's last frame (control, dt_s),
    from those shown after the frame before (`previous`): one frame's prediction, O(P) a
    frame, paid only while something watches. `poses`, `pose_cov`: the set's, as held."""
    if coast is None:
        return poses
    base = poses if coast.count == 1 or previous is None else previous
    control = np.array(control, dtype=np.float64).reshape(1, 2)  # a copy: frames are read-only
    return predict_frames(base, pose_cov, control, np.array([dt_s]), motion)[0]


@njit(cache=True)
def _anchor_kernel(poses, pose_cov, weights, first, central, raw, pv, pv_c, pv_s, pv_2):
    """`anchor_moments`."""
    n = poses.shape[0]
    trig = np.empty((n, 2))  # each heading's cosine and sine, for the second pass
    sx = sy = sc = ss = 0.0
    best = 0
    for p in range(n):
        w = weights[p]
        c, s = math.cos(poses[p, 2]), math.sin(poses[p, 2])
        trig[p, 0], trig[p, 1] = c, s
        sx += w * poses[p, 0]
        sy += w * poses[p, 1]
        sc += w * c
        ss += w * s
        if w > weights[best]:
            best = p
    first[0], first[1], first[2], first[3] = sx, sy, sc, ss
    mean_heading = math.atan2(ss, sc)
    central[:, :] = 0.0
    raw[:] = 0.0
    pv[:, :] = 0.0
    pv_c[:] = 0.0
    pv_s[:] = 0.0
    pv_2[:] = 0.0
    u = np.empty(5)
    for p in range(n):
        w = weights[p]
        c, s = trig[p, 0], trig[p, 1]
        u[0], u[1], u[2], u[3] = poses[p, 0] - sx, poses[p, 1] - sy, c - sc, s - ss
        u[4] = _wrap(poses[p, 2] - mean_heading)
        for i in range(5):
            wu = w * u[i]
            for k in range(i, 5):
                central[i, k] += wu * u[k]
        raw[3] += w * c * c
        raw[4] += w * c * s
        raw[5] += w * s * s
        for i in range(3):
            for k in range(3):
                pv[i, k] += w * pose_cov[p, i, k]
            pv_c[i] += w * c * pose_cov[p, 2, i]
            pv_s[i] += w * s * pose_cov[p, 2, i]
        pv_2[0] += w * c * c * pose_cov[p, 2, 2]
        pv_2[1] += w * c * s * pose_cov[p, 2, 2]
        pv_2[2] += w * s * s * pose_cov[p, 2, 2]
    for i in range(5):
        for k in range(i):
            central[i, k] = central[k, i]
    raw[0], raw[1], raw[2] = 1.0, sc, ss
    return best


@njit(cache=True, inline="always")
def _lin(out, c, s, const):
    out[:] = 0.0
    out[0], out[1], out[2] = const, c, s


@njit(cache=True, inline="always")
def _mul_add(out, p, q, scale):
    """out += scale p q, for p q of degree at most 2 (the recursion's, module docstring)."""
    out[0] += scale * (p[0] * q[0])
    out[1] += scale * (p[0] * q[1] + p[1] * q[0])
    out[2] += scale * (p[0] * q[2] + p[2] * q[0])
    out[3] += scale * (p[0] * q[3] + p[3] * q[0] + p[1] * q[1])
    out[4] += scale * (p[0] * q[4] + p[4] * q[0] + p[1] * q[2] + p[2] * q[1])
    out[5] += scale * (p[0] * q[5] + p[5] * q[0] + p[2] * q[2])


@njit(cache=True)
def _coast_kernel(sums, speed, second, dt, kind, wheelbase, offset, ahead, left, var0, var1, out):
    """One frame of `fastslam.core.kernels.predict_kernel`'s formulas with each particle's
    cosine and sine of its heading as linear forms in (c, s) of its anchor heading."""
    out[:] = sums[:]
    turn = sums[_TURN]
    dist = speed * dt
    lead = second if kind == 1 else 0.0  # the bicycle's (c, s) are those of heading + steer
    ca, sa = math.cos(turn + lead), math.sin(turn + lead)
    cos_f, sin_f = np.empty(_BASIS), np.empty(_BASIS)
    _lin(cos_f, ca, -sa, 0.0)
    _lin(sin_f, sa, ca, 0.0)
    g = np.zeros((3, 2, _BASIS))
    dx, dy = np.zeros(_BASIS), np.zeros(_BASIS)
    if kind == 2:
        tan = math.tan(second)
        sec2 = 1.0 / (math.cos(second) * math.cos(second))
        k = 1.0 - tan * offset / wheelbase
        v_c = speed / k
        w = v_c * tan / wheelbase
        dvc0, dvc1 = 1.0 / k, speed * (offset / wheelbase) * sec2 / (k * k)
        dw0, dw1 = dvc0 * tan / wheelbase, (dvc1 * tan + v_c * sec2) / wheelbase
        lever_x = ahead * sin_f + left * cos_f
        lever_y = ahead * cos_f - left * sin_f
        dx[:] = dt * (v_c * cos_f - w * lever_x)
        dy[:] = dt * (v_c * sin_f + w * lever_y)
        g[0, 0, :] = dt * (dvc0 * cos_f - dw0 * lever_x)
        g[0, 1, :] = dt * (dvc1 * cos_f - dw1 * lever_x)
        g[1, 0, :] = dt * (dvc0 * sin_f + dw0 * lever_y)
        g[1, 1, :] = dt * (dvc1 * sin_f + dw1 * lever_y)
        g[2, 0, 0], g[2, 1, 0] = dt * dw0, dt * dw1
        turned = dt * w
    elif kind == 1:
        dx[:] = dist * cos_f
        dy[:] = dist * sin_f
        g[0, 0, :], g[0, 1, :] = dt * cos_f, -dist * sin_f
        g[1, 0, :], g[1, 1, :] = dt * sin_f, dist * cos_f
        g[2, 0, 0] = dt * math.sin(second) / wheelbase
        g[2, 1, 0] = dist * math.cos(second) / wheelbase
        turned = dist * math.sin(second) / wheelbase
    else:
        dx[:] = dist * cos_f
        dy[:] = dist * sin_f
        g[0, 0, :], g[1, 0, :] = dt * cos_f, dt * sin_f
        g[2, 1, 0] = dt
        turned = second * dt
    # Pv' = Gv Pv Gv^T + Gu diag(var0, var1) Gu^T with Gv = I + a e0 e2^T + b e1 e2^T, as in
    # predict_kernel: rows, then columns, then the noise.
    a, b = -dy, dx
    pv = sums[_PV:].reshape((3, 3, _BASIS))
    m = np.zeros((3, 3, _BASIS))
    for k in range(3):
        m[0, k, :] = pv[0, k, :]
        _mul_add(m[0, k], a, pv[2, k], 1.0)
        m[1, k, :] = pv[1, k, :]
        _mul_add(m[1, k], b, pv[2, k], 1.0)
        m[2, k, :] = pv[2, k, :]
    for i in range(3):
        col = m[i, 2].copy()
        _mul_add(m[i, 0], a, col, 1.0)
        _mul_add(m[i, 1], b, col, 1.0)
    for i in range(3):
        for k in range(3):
            _mul_add(m[i, k], g[i, 0], g[k, 0], var0)
            _mul_add(m[i, k], g[i, 1], g[k, 1], var1)
    for i in range(3):
        for k in range(i + 1, 3):
            sym = 0.5 * (m[i, k] + m[k, i])
            m[i, k, :] = sym
            m[k, i, :] = sym
    out[_PV:] = m.reshape(9 * _BASIS)
    out[_X], out[_X + 1] = sums[_X] + dx[1], sums[_X + 1] + dx[2]
    out[_Y], out[_Y + 1] = sums[_Y] + dy[1], sums[_Y + 1] + dy[2]
    out[_TURN] = turn + turned


@njit(cache=True)
def _estimate_kernel(sums, first, central, raw, pv0, pv_c, pv_s, pv_2, mean, cov):
    xc, xs, yc, ys = sums[_X], sums[_X + 1], sums[_Y], sums[_Y + 1]
    turn = sums[_TURN]
    ec, es = first[2], first[3]
    mean[0] = first[0] + xc * ec + xs * es
    mean[1] = first[1] + yc * ec + ys * es
    ct, st = math.cos(turn), math.sin(turn)
    mean[2] = math.atan2(st * ec + ct * es, ct * ec - st * es)
    # The spread: the moved set's (x, y, e) are L (x, y, c, s, e) plus constants.
    lmap = np.zeros((3, 5))
    lmap[0, 0], lmap[0, 2], lmap[0, 3] = 1.0, xc, xs
    lmap[1, 1], lmap[1, 2], lmap[1, 3] = 1.0, yc, ys
    lmap[2, 4] = 1.0
    spread = np.zeros((3, 3))
    for i in range(3):
        for k in range(3):
            for j in range(5):
                for q in range(5):
                    spread[i, k] += lmap[i, j] * central[j, q] * lmap[k, q]
    # The particles' covariances: the noise's form at the raw moments, then Phi Pv0 Phi^T
    # with U_0 = -Y . (c, s), U_1 = X . (c, s), U_2 = 0.
    pv = sums[_PV:].reshape((3, 3, _BASIS))
    inner = np.empty((3, 3))
    for i in range(3):
        for k in range(3):
            acc = 0.0
            for j in range(_BASIS):
                acc += pv[i, k, j] * raw[j]
            inner[i, k] = acc + pv0[i, k]
    uc = np.array([-yc, xc, 0.0])
    us = np.array([-ys, xs, 0.0])
    for i in range(3):
        for k in range(3):
            inner[i, k] += uc[i] * pv_c[k] + us[i] * pv_s[k]  # U Pv0[2, :]
            inner[i, k] += uc[k] * pv_c[i] + us[k] * pv_s[i]  # Pv0[:, 2] U^T
            inner[i, k] += (
                uc[i] * uc[k] * pv_2[0]
                + (uc[i] * us[k] + us[i] * uc[k]) * pv_2[1]
                + us[i] * us[k] * pv_2[2]
            )
    for i in range(3):
        for k in range(i, 3):
            cov[i, k] = cov[k, i] = spread[i, k] + 0.5 * (inner[i, k] + inner[k, i])
