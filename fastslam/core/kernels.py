"""Compiled per-particle kernels (numba) for the two hottest loops of a step: the FastSLAM 2.0
proposal (a sequential refinement through a particle's observations) and the landmark EKF
updates. Both are written as plain loops over particles, the 2x2 and 3x3 algebra spelled out,
in the same order of operations as the formulas in docs/ALGORITHM.md.

numpy evaluates these as a few hundred whole-array operations with a temporary each; at
P Z = 10^5 landmark-particle pairs that is memory traffic, not arithmetic. A loop compiled by
numba (`cache=True`: compiled once, then loaded from `__pycache__`) keeps each particle's
numbers in registers. Each particle's result depends only on its own inputs, so shards of
particles computed apart equal the whole set computed at once.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi
_LOG_TWO_PI = math.log(2.0 * math.pi)
_TINY = 1e-300


@njit(cache=True, inline="always")
def _wrap(a: float) -> float:
    """a wrapped to [-pi, pi) (a floor, not the slower floating modulo)."""
    return a - _TWO_PI * math.floor((a + math.pi) / _TWO_PI)


@njit(cache=True, inline="always")
def _recip(x: float) -> float:
    return 1.0 / x if x > _TINY else 0.0


@njit(cache=True)
def _chol3(a: np.ndarray, out: np.ndarray) -> None:
    """Lower Cholesky factor of a symmetric PSD 3x3 `a` into `out`; pivots that round-off
    drives to zero or below are clamped to zero with their column, so that a rank-deficient
    covariance (the prediction after one motion step has rank 2) gets a valid factor."""
    l00 = math.sqrt(max(a[0, 0], 0.0))
    r00 = _recip(l00)
    l10 = a[1, 0] * r00
    l20 = a[2, 0] * r00
    l11 = math.sqrt(max(a[1, 1] - l10 * l10, 0.0))
    l21 = (a[2, 1] - l20 * l10) * _recip(l11)
    l22 = math.sqrt(max(a[2, 2] - l20 * l20 - l21 * l21, 0.0))
    out[0, 0], out[0, 1], out[0, 2] = l00, 0.0, 0.0
    out[1, 0], out[1, 1], out[1, 2] = l10, l11, 0.0
    out[2, 0], out[2, 1], out[2, 2] = l20, l21, l22


@njit(cache=True, inline="always")
def _observe(x, y, phi, z, lm_mean, lm_cov, r, p, j):
    """Observation j of particle p's landmark from pose (x, y, phi): Hf = [[a, b], [c, e]]
    (Hv = [[-a, -b, 0], [-c, -e, -1]]), the innovation (v0, v1) with its bearing wrapped, and
    Sf = Hf Sigma Hf^T + R (sf00, sf01, sf11)."""
    dx = lm_mean[p, j, 0] - x
    dy = lm_mean[p, j, 1] - y
    d2 = dx * dx + dy * dy
    d = math.sqrt(d2)
    a, b = dx / d, dy / d
    c, e = -dy / d2, dx / d2
    v0 = z[j, 0] - d
    v1 = _wrap(z[j, 1] - _wrap(math.atan2(dy, dx) - phi))
    s00, s01, s11 = lm_cov[p, j, 0, 0], lm_cov[p, j, 0, 1], lm_cov[p, j, 1, 1]
    s10 = lm_cov[p, j, 1, 0]
    h00, h01 = a * s00 + b * s10, a * s01 + b * s11
    h10, h11 = c * s00 + e * s10, c * s01 + e * s11
    sf00 = h00 * a + h01 * b + r[j, 0, 0]
    sf01 = h00 * c + h01 * e + r[j, 0, 1]
    sf11 = h10 * c + h11 * e + r[j, 1, 1]
    return a, b, c, e, v0, v1, sf00, sf01, sf11


@njit(cache=True)
def proposal_kernel(
    poses, pose_cov, z, associated, lm_mean, lm_cov, r, mean, chol, log_weight,
    normals, sampled, sample_log_weight,
):  # fmt: skip
    """The proposal of every particle (fastslam.core.proposal.proposal), into `mean (P, 3)`,
    `chol (P, 3, 3)`, `log_weight (P,)`; in the whitened coordinates u of the prediction.
    `r (Z, 2, 2)`: each observation's noise covariance.

    With `normals (P, 3)` (else an empty `(0, 3)`), also the draw `sampled (P, 3)` =
    mean + chol normals and its importance weight `sample_log_weight (P,)`: likelihood x
    prior / proposal at the sample (Bailey's Version 2.0 `sample_proposal`), the likelihood
    of the associated observations with h and Hf at the sample, prior and proposal in u
    (`fastslam.core.proposal.sample_proposal`)."""
    n_obs = z.shape[0]
    draw = normals.shape[0] > 0
    l0 = np.empty((3, 3))
    su = np.empty((3, 3))
    ht = np.empty((2, 3))
    t = np.empty((2, 3))
    gain = np.empty((3, 2))
    dsu = np.empty((3, 3))
    su_chol = np.empty((3, 3))
    for p in range(poses.shape[0]):
        _chol3(pose_cov[p], l0)
        x0, x1, x2 = poses[p, 0], poses[p, 1], poses[p, 2]
        u0 = u1 = u2 = 0.0
        for i in range(3):
            for k in range(3):
                su[i, k] = 1.0 if i == k else 0.0
        lw = 0.0
        for j in range(n_obs):
            if not associated[p, j]:
                continue
            # x_m = x0 + L0 u (L0 lower triangular)
            xm0 = x0 + l0[0, 0] * u0
            xm1 = x1 + (l0[1, 0] * u0 + l0[1, 1] * u1)
            xm2 = x2 + (l0[2, 0] * u0 + l0[2, 1] * u1 + l0[2, 2] * u2)
            a, b, c, e, v0, v1, sf00, sf01, sf11 = _observe(
                xm0, xm1, xm2, z, lm_mean, lm_cov, r, p, j
            )
            # Ht = Hv L0, Hv = [[-a, -b, 0], [-c, -e, -1]]
            for k in range(3):
                ht[0, k] = -a * l0[0, k] + -b * l0[1, k]
                ht[1, k] = -c * l0[0, k] + -e * l0[1, k] + -l0[2, k]
            # T = Ht Su; S = T Ht^T + Sf
            for i in range(2):
                for k in range(3):
                    t[i, k] = ht[i, 0] * su[0, k] + ht[i, 1] * su[1, k] + ht[i, 2] * su[2, k]
            q00 = t[0, 0] * ht[0, 0] + t[0, 1] * ht[0, 1] + t[0, 2] * ht[0, 2] + sf00
            q01 = t[0, 0] * ht[1, 0] + t[0, 1] * ht[1, 1] + t[0, 2] * ht[1, 2] + sf01
            q11 = t[1, 0] * ht[1, 0] + t[1, 1] * ht[1, 1] + t[1, 2] * ht[1, 2] + sf11
            det = q00 * q11 - q01 * q01
            rd = 1.0 / det
            i00, i01, i11 = q11 * rd, -q01 * rd, q00 * rd
            # gain = Su Ht^T S^-1 = T^T S^-1 (3x2)
            for k in range(3):
                gain[k, 0] = t[0, k] * i00 + t[1, k] * i01
                gain[k, 1] = t[0, k] * i01 + t[1, k] * i11
            u0 += gain[0, 0] * v0 + gain[0, 1] * v1
            u1 += gain[1, 0] * v0 + gain[1, 1] * v1
            u2 += gain[2, 0] * v0 + gain[2, 1] * v1
            for i in range(3):
                for k in range(3):
                    dsu[i, k] = gain[i, 0] * t[0, k] + gain[i, 1] * t[1, k]
            for i in range(3):
                for k in range(3):
                    su[i, k] = su[i, k] - 0.5 * (dsu[i, k] + dsu[k, i])
            quad = v0 * v0 * i00 + 2.0 * v0 * v1 * i01 + v1 * v1 * i11
            lw += -0.5 * quad - _LOG_TWO_PI - 0.5 * math.log(det)
        mean[p, 0] = x0 + l0[0, 0] * u0
        mean[p, 1] = x1 + (l0[1, 0] * u0 + l0[1, 1] * u1)
        mean[p, 2] = x2 + (l0[2, 0] * u0 + l0[2, 1] * u1 + l0[2, 2] * u2)
        # chol(Pm) = L0 chol(Su)
        _chol3(su, su_chol)
        for i in range(3):
            for k in range(3):
                acc = 0.0
                for m in range(k, i + 1):
                    acc += l0[i, m] * su_chol[m, k]
                chol[p, i, k] = acc
        log_weight[p] = lw
        if draw:
            _sample_one(p, x0, x1, x2, l0, u0, u1, u2, su_chol, z, associated, lm_mean, lm_cov,
                        r, normals, sampled, sample_log_weight)  # fmt: skip


@njit(cache=True, inline="always")
def _sample_one(
    p, x0, x1, x2, l0, u0, u1, u2, su_chol, z, associated, lm_mean, lm_cov, r, normals,
    sampled, sample_log_weight,
):  # fmt: skip
    """Particle p's draw u_s = u + chol(Su) n, x_s = x_pred + L0 u_s, and log(likelihood x
    prior / proposal) at it. In u the prior is N(0, I) and the proposal N(u, Su), so their
    ratio is exp(-|u_s|^2 / 2 + |n|^2 / 2) det(chol(Su)) (the Jacobian L0 cancels, and a
    singular Pv needs no inverse)."""
    n0, n1, n2 = normals[p, 0], normals[p, 1], normals[p, 2]
    us0 = u0 + su_chol[0, 0] * n0
    us1 = u1 + (su_chol[1, 0] * n0 + su_chol[1, 1] * n1)
    us2 = u2 + (su_chol[2, 0] * n0 + su_chol[2, 1] * n1 + su_chol[2, 2] * n2)
    xs0 = x0 + l0[0, 0] * us0
    xs1 = x1 + (l0[1, 0] * us0 + l0[1, 1] * us1)
    xs2 = _wrap(x2 + (l0[2, 0] * us0 + l0[2, 1] * us1 + l0[2, 2] * us2))
    lw = -0.5 * (us0 * us0 + us1 * us1 + us2 * us2) + 0.5 * (n0 * n0 + n1 * n1 + n2 * n2)
    for i in range(3):
        lw += math.log(max(su_chol[i, i], _TINY))
    for j in range(z.shape[0]):
        if not associated[p, j]:
            continue
        _, _, _, _, v0, v1, q00, q01, q11 = _observe(xs0, xs1, xs2, z, lm_mean, lm_cov, r, p, j)
        det = q00 * q11 - q01 * q01
        quad = (v0 * v0 * q11 - 2.0 * v0 * v1 * q01 + v1 * v1 * q00) / det
        lw += -0.5 * quad - _LOG_TWO_PI - 0.5 * math.log(det)
    sampled[p, 0], sampled[p, 1], sampled[p, 2] = xs0, xs1, xs2
    sample_log_weight[p] = lw


@njit(cache=True, inline="always")
def _ekf_one(x, y, phi, z0, z1, m0, m1, s00, s01, s10, s11, r, out_mean, out_cov, i):
    """EKF update of one landmark (mean (m0, m1), cov [[s00, s01], [s10, s11]]) seen as
    (z0, z1) from (x, y, phi), Joseph form, into row i of `out_mean`, `out_cov`."""
    dx = m0 - x
    dy = m1 - y
    d2 = dx * dx + dy * dy
    d = math.sqrt(d2)
    a, b = dx / d, dy / d
    c, e = -dy / d2, dx / d2
    v0 = z0 - d
    v1 = _wrap(z1 - _wrap(math.atan2(dy, dx) - phi))
    # PHt = Sigma Hf^T, Hf = [[a, b], [c, e]]
    p00, p01 = s00 * a + s01 * b, s00 * c + s01 * e
    p10, p11 = s10 * a + s11 * b, s10 * c + s11 * e
    # S = Hf PHt + R, symmetrised
    q00 = a * p00 + b * p10 + r[0, 0]
    q01 = a * p01 + b * p11 + r[0, 1]
    q10 = c * p00 + e * p10 + r[1, 0]
    q11 = c * p01 + e * p11 + r[1, 1]
    q01 = 0.5 * (q01 + q10)
    det = q00 * q11 - q01 * q01
    rd = 1.0 / det
    i00, i01, i11 = q11 * rd, -q01 * rd, q00 * rd
    k00, k01 = p00 * i00 + p01 * i01, p00 * i01 + p01 * i11
    k10, k11 = p10 * i00 + p11 * i01, p10 * i01 + p11 * i11
    out_mean[i, 0] = m0 + (k00 * v0 + k01 * v1)
    out_mean[i, 1] = m1 + (k10 * v0 + k11 * v1)
    # A = I - K Hf
    a00 = 1.0 - (k00 * a + k01 * c)
    a01 = -(k00 * b + k01 * e)
    a10 = -(k10 * a + k11 * c)
    a11 = 1.0 - (k10 * b + k11 * e)
    # A Sigma A^T + K R K^T, upper triangle once
    t00, t01 = a00 * s00 + a01 * s10, a00 * s01 + a01 * s11
    t10, t11 = a10 * s00 + a11 * s10, a10 * s01 + a11 * s11
    g00, g01 = k00 * r[0, 0] + k01 * r[1, 0], k00 * r[0, 1] + k01 * r[1, 1]
    g10, g11 = k10 * r[0, 0] + k11 * r[1, 0], k10 * r[0, 1] + k11 * r[1, 1]
    c00 = (t00 * a00 + t01 * a01) + (g00 * k00 + g01 * k01)
    c01 = (t00 * a10 + t01 * a11) + (g00 * k10 + g01 * k11)
    c11 = (t10 * a10 + t11 * a11) + (g10 * k10 + g11 * k11)
    out_cov[i, 0, 0], out_cov[i, 0, 1] = c00, c01
    out_cov[i, 1, 0], out_cov[i, 1, 1] = c01, c11


@njit(cache=True, inline="always")
def _new_one(x, y, phi, z0, z1, r, out_mean, out_cov, i):
    """A new landmark from observation (z0, z1) at pose (x, y, phi) (Bailey's add_feature):
    mean the inverse observation, cov Gz R Gz^T, into row i."""
    angle = phi + z1
    c, s = math.cos(angle), math.sin(angle)
    out_mean[i, 0] = x + z0 * c
    out_mean[i, 1] = y + z0 * s
    g00, g01, g10, g11 = c, -z0 * s, s, z0 * c
    t00, t01 = g00 * r[0, 0] + g01 * r[1, 0], g00 * r[0, 1] + g01 * r[1, 1]
    t10, t11 = g10 * r[0, 0] + g11 * r[1, 0], g10 * r[0, 1] + g11 * r[1, 1]
    c00 = t00 * g00 + t01 * g01
    c01 = t00 * g10 + t01 * g11
    c10 = t10 * g00 + t11 * g01
    c11 = t10 * g10 + t11 * g11
    off = 0.5 * (c01 + c10)
    out_cov[i, 0, 0], out_cov[i, 0, 1] = c00, off
    out_cov[i, 1, 0], out_cov[i, 1, 1] = off, c11


@njit(cache=True)
def ekf_update_kernel(poses, z, lm_mean, lm_cov, r, out_mean, out_cov):
    """EKF update of landmark i seen as `z[i]` from `poses[i]`, Joseph form
    `(I - K Hf) Sigma (I - K Hf)^T + K R K^T` with `R = r[i]`
    (fastslam.core.landmarks.ekf_update)."""
    for i in range(poses.shape[0]):
        _ekf_one(
            poses[i, 0], poses[i, 1], poses[i, 2], z[i, 0], z[i, 1],
            lm_mean[i, 0], lm_mean[i, 1],
            lm_cov[i, 0, 0], lm_cov[i, 0, 1], lm_cov[i, 1, 0], lm_cov[i, 1, 1],
            r[i], out_mean, out_cov, i,
        )  # fmt: skip


@njit(cache=True)
def map_update_kernel(
    sampled,
    z,
    associated,
    new,
    slots,
    prior_mean,
    prior_cov,
    r,
    out_p,
    out_slot,
    out_mean,
    out_cov,
):
    """Step 7 for every particle p and observation j: the EKF update of the associated
    landmark (its values before the frame: `prior_mean[p, j]`, `prior_cov[p, j]`) or a new
    landmark, given the sampled pose, with observation j's noise `r[j]` `(2, 2)`; the results
    in (particle, slot) rows, updates and new landmarks interleaved in (p, j) order. Returns
    the number of rows."""
    k = 0
    for p in range(sampled.shape[0]):
        x, y, phi = sampled[p, 0], sampled[p, 1], sampled[p, 2]
        for j in range(z.shape[0]):
            if associated[p, j]:
                _ekf_one(
                    x, y, phi, z[j, 0], z[j, 1], prior_mean[p, j, 0], prior_mean[p, j, 1],
                    prior_cov[p, j, 0, 0], prior_cov[p, j, 0, 1],
                    prior_cov[p, j, 1, 0], prior_cov[p, j, 1, 1],
                    r[j], out_mean, out_cov, k,
                )  # fmt: skip
            elif new[p, j]:
                _new_one(x, y, phi, z[j, 0], z[j, 1], r[j], out_mean, out_cov, k)
            else:
                continue
            out_p[k] = p
            out_slot[k] = slots[p, j]
            k += 1
    return k


@njit(cache=True)
def predict_kernel(
    poses,
    pose_cov,
    controls,
    dts,
    kind,
    wheelbase,
    encoder_offset,
    ahead,
    left,
    var,
    out,
    out_cov,
):
    """Every particle moved through K frames, each by its control `controls[f]` (speed, then
    steer or yaw rate) over `dts[f]`, and its prediction covariance grown by each frame's
    Gv Pv Gv^T + Gu diag(var[f]) Gu^T, symmetrised (fastslam.core.motion.predict and
    motion_jacobians, whose formulas these are; `kind` 0 unicycle, 1 bicycle, 2 ackermann;
    Jacobians at the pose before each motion). Each particle goes through all K frames
    while its numbers are at hand: one pass over the set however many frames it catches up
    on (fastslam.core.coast.catch_up). Every particle turns by the same angle in a frame, so
    the cosine and sine of its heading are taken once and then turned by each frame's angle
    (angle addition): 44 % less time for 8 frames at P = 10,000, and equal to one frame at a
    time to rounding (1e-15), not to the bit; onboard and the cloud make the same passes."""
    nf = controls.shape[0]
    # Per frame, the same for every particle: the distance; ackermann's speed at the axle's
    # centre and yaw rate and their derivatives by (speed, steer); the bicycle's turn terms.
    # cst[f, 7:9]: the cosine and sine of the frame's turn; `lead`: of the bicycle's steer
    # (its (c, s) are those of heading + steer).
    cst = np.zeros((nf, 9))
    lead = np.zeros((nf, 2))
    for f in range(nf):
        speed, second, dt = controls[f, 0], controls[f, 1], dts[f]
        cst[f, 0] = speed * dt
        if kind == 2:
            tan = math.tan(second)
            sec2 = 1.0 / (math.cos(second) * math.cos(second))
            k = 1.0 - tan * encoder_offset / wheelbase
            v_c = speed / k
            dvc0, dvc1 = 1.0 / k, speed * (encoder_offset / wheelbase) * sec2 / (k * k)
            cst[f, 1], cst[f, 2] = v_c, v_c * tan / wheelbase
            cst[f, 3], cst[f, 4] = dvc0, dvc1
            cst[f, 5], cst[f, 6] = dvc0 * tan / wheelbase, (dvc1 * tan + v_c * sec2) / wheelbase
        elif kind == 1:
            cst[f, 1] = cst[f, 0] * math.sin(second) / wheelbase
            cst[f, 2] = dt * math.sin(second) / wheelbase
            cst[f, 3] = cst[f, 0] * math.cos(second) / wheelbase
            lead[f, 0], lead[f, 1] = math.cos(second), math.sin(second)
        turn = dt * cst[f, 2] if kind == 2 else cst[f, 1] if kind == 1 else second * dt
        cst[f, 7], cst[f, 8] = math.cos(turn), math.sin(turn)
    g = np.empty((3, 2))
    m = np.empty((3, 3))
    for p in range(poses.shape[0]):
        x, y, phi = poses[p, 0], poses[p, 1], poses[p, 2]
        ch, sh = math.cos(phi), math.sin(phi)  # of the heading, turned frame by frame
        for i in range(3):
            for k in range(3):
                m[i, k] = pose_cov[p, i, k]
        for f in range(nf):
            second, dt, dist = controls[f, 1], dts[f], cst[f, 0]
            if kind == 2:
                v_c, w, dvc0, dvc1, dw0, dw1 = (
                    cst[f, 1],
                    cst[f, 2],
                    cst[f, 3],
                    cst[f, 4],
                    cst[f, 5],
                    cst[f, 6],
                )
                c, s = ch, sh
                lever_x, lever_y = ahead * s + left * c, ahead * c - left * s
                dx = dt * (v_c * c - w * lever_x)
                dy = dt * (v_c * s + w * lever_y)
                turned = _wrap(phi + dt * w)
                g[0, 0], g[0, 1] = dt * (dvc0 * c - dw0 * lever_x), dt * (dvc1 * c - dw1 * lever_x)
                g[1, 0], g[1, 1] = dt * (dvc0 * s + dw0 * lever_y), dt * (dvc1 * s + dw1 * lever_y)
                g[2, 0], g[2, 1] = dt * dw0, dt * dw1
            elif kind == 1:
                c = ch * lead[f, 0] - sh * lead[f, 1]
                s = sh * lead[f, 0] + ch * lead[f, 1]
                dx, dy = dist * c, dist * s
                turned = _wrap(phi + cst[f, 1])
                g[0, 0], g[0, 1] = dt * c, -dist * s
                g[1, 0], g[1, 1] = dt * s, dist * c
                g[2, 0], g[2, 1] = cst[f, 2], cst[f, 3]
            else:
                c, s = ch, sh
                dx, dy = dist * c, dist * s
                turned = _wrap(phi + second * dt)
                g[0, 0], g[0, 1] = dt * c, 0.0
                g[1, 0], g[1, 1] = dt * s, 0.0
                g[2, 0], g[2, 1] = 0.0, dt
            x, y, phi = x + dx, y + dy, turned
            ch, sh = ch * cst[f, 7] - sh * cst[f, 8], sh * cst[f, 7] + ch * cst[f, 8]
            # Gv = I + a e0 e2^T + b e1 e2^T: two row updates, then two column updates.
            a, b = -dy, dx
            for k in range(3):
                m[0, k] = m[0, k] + a * m[2, k]
                m[1, k] = m[1, k] + b * m[2, k]
            for i in range(3):
                m[i, 0] = m[i, 0] + a * m[i, 2]
                m[i, 1] = m[i, 1] + b * m[i, 2]
            var0, var1 = var[f, 0], var[f, 1]
            for i in range(3):
                for k in range(3):
                    m[i, k] = m[i, k] + var0 * (g[i, 0] * g[k, 0])
            for i in range(3):
                for k in range(3):
                    m[i, k] = m[i, k] + var1 * (g[i, 1] * g[k, 1])
            for i in range(3):
                for k in range(i + 1, 3):
                    sym = 0.5 * (m[i, k] + m[k, i])
                    m[i, k] = sym
                    m[k, i] = sym
        out[p, 0], out[p, 1], out[p, 2] = x, y, phi
        for i in range(3):
            for k in range(3):
                out_cov[p, i, k] = m[i, k]


@njit(cache=True)
def associate_unknown_kernel(
    poses,
    pose_cov,
    z,
    cand_mean,
    cand_cov,
    cand_slots,
    lm_count,
    r,
    same_r,
    reach,
    gate_accept,
    gate_new,
    cols,
    slots,
    associated,
    new,
):
    """Per-particle maximum-likelihood association with an accept gate and a new-landmark gate
    (fastslam.core.association.associate_unknown), into `cols`, `slots`, `associated`, `new`
    `(P, Z)` (set to -1 / False beforehand). Per candidate c, once: z_hat and Hv Pv Hv^T +
    Hf Sigma Hf^T; with S = that + R_j (`r (Z, 2, 2)`, symmetrised), S^-1 and log det S, once
    per candidate when every observation has the same R (`same_r`), else per observation;
    per observation j in order: the candidate of least nis + log det S (the first on ties),
    associated if its nis is below gate_accept and it is not taken in this frame, new if
    every candidate's nis exceeds gate_new (or there is none), else ignored."""
    n_cand = cand_slots.shape[1]
    zr = np.empty(n_cand)
    zb = np.empty(n_cand)
    # Hv Pv Hv^T + Hf Sigma Hf^T per candidate (upper, lower off-diagonal separately: R is added
    # per observation, then the sum is symmetrised)
    w00 = np.empty(n_cand)
    w01 = np.empty(n_cand)
    w10 = np.empty(n_cand)
    w11 = np.empty(n_cand)
    i00 = np.empty(n_cand)
    i01 = np.empty(n_cand)
    i11 = np.empty(n_cand)
    log_det = np.empty(n_cand)
    ok = np.empty(n_cand, dtype=np.bool_)
    taken = np.empty(n_cand, dtype=np.bool_)
    for p in range(poses.shape[0]):
        x, y, phi = poses[p, 0], poses[p, 1], poses[p, 2]
        pv = pose_cov[p]
        for c in range(n_cand):
            taken[c] = False
            ok[c] = False
            if cand_slots[p, c] < 0:
                continue
            dx = cand_mean[p, c, 0] - x
            dy = cand_mean[p, c, 1] - y
            d2 = dx * dx + dy * dy
            d = math.sqrt(d2)
            if not d <= reach:
                continue
            ok[c] = True
            zr[c] = d
            zb[c] = _wrap(math.atan2(dy, dx) - phi)
            a, b = dx / d, dy / d
            cc, e = -dy / d2, dx / d2
            # Hv = [[-a, -b, 0], [-cc, -e, -1]]; Hv Pv Hv^T
            t00 = -a * pv[0, 0] - b * pv[1, 0]
            t01 = -a * pv[0, 1] - b * pv[1, 1]
            t02 = -a * pv[0, 2] - b * pv[1, 2]
            t10 = -cc * pv[0, 0] - e * pv[1, 0] - pv[2, 0]
            t11 = -cc * pv[0, 1] - e * pv[1, 1] - pv[2, 1]
            t12 = -cc * pv[0, 2] - e * pv[1, 2] - pv[2, 2]
            v00 = t00 * -a + t01 * -b
            v01 = t00 * -cc + t01 * -e + t02 * -1.0
            v10 = t10 * -a + t11 * -b
            v11 = t10 * -cc + t11 * -e + t12 * -1.0
            # Hf Sigma Hf^T, Hf = [[a, b], [cc, e]]
            s00, s01 = cand_cov[p, c, 0, 0], cand_cov[p, c, 0, 1]
            s10, s11 = cand_cov[p, c, 1, 0], cand_cov[p, c, 1, 1]
            h00, h01 = a * s00 + b * s10, a * s01 + b * s11
            h10, h11 = cc * s00 + e * s10, cc * s01 + e * s11
            f00 = h00 * a + h01 * b
            f01 = h00 * cc + h01 * e
            f10 = h10 * a + h11 * b
            f11 = h10 * cc + h11 * e
            w00[c] = v00 + f00
            w01[c] = v01 + f01
            w10[c] = v10 + f10
            w11[c] = v11 + f11
        n_new = 0
        for j in range(z.shape[0]):
            if j == 0 or not same_r:
                for c in range(n_cand):
                    if ok[c]:
                        q00 = w00[c] + r[j, 0, 0]
                        q11 = w11[c] + r[j, 1, 1]
                        q01 = 0.5 * ((w01[c] + r[j, 0, 1]) + (w10[c] + r[j, 1, 0]))
                        det = q00 * q11 - q01 * q01
                        i00[c] = q11 / det
                        i11[c] = q00 / det
                        i01[c] = -q01 / det
                        log_det[c] = math.log(det)
            best = -1
            best_cost = math.inf
            best_nis = math.inf
            far = True
            for c in range(n_cand):
                if not ok[c]:
                    continue
                v0 = z[j, 0] - zr[c]
                v1 = _wrap(z[j, 1] - zb[c])
                nis = v0 * v0 * i00[c] + 2.0 * v0 * v1 * i01[c] + v1 * v1 * i11[c]
                cost = nis + log_det[c]
                if cost < best_cost:
                    best_cost = cost
                    best = c
                    best_nis = nis
                if not nis > gate_new:
                    far = False
            if best >= 0 and best_nis < gate_accept:
                if not taken[best]:
                    taken[best] = True
                    cols[p, j] = best
                    slots[p, j] = cand_slots[p, best]
                    associated[p, j] = True
            elif far:
                slots[p, j] = lm_count[p] + n_new
                new[p, j] = True
                n_new += 1


@njit(cache=True)
def near_kernel(
    root,
    depth,
    nodes,
    node_box,
    leaf,
    leaf_box,
    centres,
    reach,
    leaf_bits,
    fanout_bits,
    out_p,
    out_slot,
    out_rec,
):
    """Every used landmark within `reach` of its particle's centre, by a depth-first descent of
    each particle's tree that enters only subtrees whose box can reach the centre; children
    in order, so each particle's slots come out ascending. Returns how many there are, and
    writes the first `out_p.shape[0]` of them: particle, slot and leaf record (`out_rec (K, F)`,
    read while the leaf is at hand, so that no second walk fetches it)."""
    fanout = nodes.shape[1]
    n_entries = leaf.shape[1]
    n_fields = leaf.shape[2]
    room = out_p.shape[0]
    r2 = reach * reach
    k = 0
    stack = np.empty((depth * fanout + 1, 3), dtype=np.int64)  # (node, level, position)
    for p in range(root.shape[0]):
        cx, cy = centres[p, 0], centres[p, 1]
        top = 0
        stack[0, 0], stack[0, 1], stack[0, 2] = root[p], depth, 0
        while top >= 0:
            node, lvl, pos = stack[top, 0], stack[top, 1], stack[top, 2]
            top -= 1
            if lvl == 0:
                for e in range(n_entries):
                    if leaf[node, e, 6] > 0.0:
                        dx = leaf[node, e, 0] - cx
                        dy = leaf[node, e, 1] - cy
                        if dx * dx + dy * dy <= r2:
                            if k < room:
                                out_p[k] = p
                                out_slot[k] = (pos << leaf_bits) + e
                                for f in range(n_fields):
                                    out_rec[k, f] = leaf[node, e, f]
                            k += 1
                continue
            # Push the children that can reach, last first, so they pop in order.
            for c in range(fanout - 1, -1, -1):
                child = nodes[node, c]
                if child == 0:
                    continue
                if lvl == 1:
                    lo_x, lo_y = leaf_box[child, 0, 0], leaf_box[child, 0, 1]
                    hi_x, hi_y = leaf_box[child, 1, 0], leaf_box[child, 1, 1]
                else:
                    lo_x, lo_y = node_box[child, 0, 0], node_box[child, 0, 1]
                    hi_x, hi_y = node_box[child, 1, 0], node_box[child, 1, 1]
                if (
                    lo_x <= cx + reach
                    and hi_x >= cx - reach
                    and lo_y <= cy + reach
                    and hi_y >= cy - reach
                ):
                    top += 1
                    stack[top, 0], stack[top, 1] = child, lvl - 1
                    stack[top, 2] = (pos << fanout_bits) + c
    return k


# Philox4x32-10 (Salmon et al., SC'11; fastslam.core.rng). uint64 constants throughout: numba
# turns uint64 mixed with a plain int into float64.
_PHILOX_M0 = np.uint64(0xD2511F53)
_PHILOX_M1 = np.uint64(0xCD9E8D57)
_PHILOX_W0 = np.uint64(0x9E3779B9)
_PHILOX_W1 = np.uint64(0xBB67AE85)
_MASK32 = np.uint64(0xFFFFFFFF)
_SHIFT32 = np.uint64(32)
_SHIFT5 = np.uint64(5)
_SHIFT6 = np.uint64(6)


@njit(cache=True, inline="always")
def _philox(c0, c1, c2, c3, k0, k1, rounds):
    """One Philox4x32 block: 4 counter words and 2 key words (uint64 below 2**32)."""
    for r in range(rounds):
        if r:
            k0 = (k0 + _PHILOX_W0) & _MASK32
            k1 = (k1 + _PHILOX_W1) & _MASK32
        p0 = _PHILOX_M0 * c0
        p1 = _PHILOX_M1 * c2
        c0, c1, c2, c3 = (
            (p1 >> _SHIFT32) ^ c1 ^ k0,
            p1 & _MASK32,
            (p0 >> _SHIFT32) ^ c3 ^ k1,
            p0 & _MASK32,
        )
    return c0, c1, c2, c3


@njit(cache=True)
def philox_kernel(ctr, key, rounds, out):
    """Philox4x32 of every row: `ctr (N, 4)`, `key (N, 2)` uint64 -> `out (N, 4)` uint64."""
    for i in range(ctr.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _philox(
            ctr[i, 0] & _MASK32, ctr[i, 1] & _MASK32, ctr[i, 2] & _MASK32, ctr[i, 3] & _MASK32,
            key[i, 0] & _MASK32, key[i, 1] & _MASK32, rounds,
        )  # fmt: skip


@njit(cache=True, inline="always")
def _res53(hi, lo):
    """A double in (0, 1) from two 32-bit words, as genrand_res53 (+0.5 keeps it off 0, 1)."""
    return (np.float64(hi >> _SHIFT5) * 67108864.0 + np.float64(lo >> _SHIFT6) + 0.5) / (
        9007199254740992.0
    )


@njit(cache=True)
def uniforms_kernel(k0, k1, stream, steps, index, out):
    """`out (N, n)` uniforms (fastslam.core.rng.uniforms): row i from the counters (index[i],
    steps[i], stream, block b), block b giving columns 2b and 2b + 1."""
    n = out.shape[1]
    for i in range(index.shape[0]):
        for b in range((n + 1) // 2):
            w0, w1, w2, w3 = _philox(index[i] & _MASK32, steps[i], stream, np.uint64(b), k0, k1, 10)
            out[i, 2 * b] = _res53(w0, w1)
            if 2 * b + 1 < n:
                out[i, 2 * b + 1] = _res53(w2, w3)


@njit(cache=True)
def normals_kernel(k0, k1, stream, steps, index, out):
    """`out (N, n)` standard normals (fastslam.core.rng.normals): Box-Muller on the pairs of
    uniforms of `uniforms_kernel` (pair b: columns 2b, 2b + 1), radius from the first, angle
    from the second, as the numpy formula and in its order of operations."""
    n = out.shape[1]
    for i in range(index.shape[0]):
        for b in range((n + 1) // 2):
            w0, w1, w2, w3 = _philox(index[i] & _MASK32, steps[i], stream, np.uint64(b), k0, k1, 10)
            radius = math.sqrt(-2.0 * math.log(_res53(w0, w1)))
            angle = 2.0 * math.pi * _res53(w2, w3)
            out[i, 2 * b] = radius * math.cos(angle)
            if 2 * b + 1 < n:
                out[i, 2 * b + 1] = radius * math.sin(angle)


@njit(cache=True)
def pose_estimate_kernel(poses, pose_cov, weights, within, mean, cov):
    """The moments of the weighted particle set (fastslam.core.estimate.pose_estimate) into
    `mean (3,)` and `cov (3, 3)`; returns the index of the heaviest particle (the first on
    ties). Two passes: the mean (circular in heading), then the spread about it plus the
    weighted particle covariances (made symmetric). `within`: 0, the particles have none
    (`pose_cov` is not read); 1, `pose_cov` holds them; 2, it holds their lower Cholesky
    factors L, each covariance L L^T."""
    sx = sy = ss = sc = 0.0
    best = 0
    for p in range(poses.shape[0]):
        w = weights[p]
        sx += w * poses[p, 0]
        sy += w * poses[p, 1]
        ss += w * math.sin(poses[p, 2])
        sc += w * math.cos(poses[p, 2])
        if w > weights[best]:
            best = p
    mean[0], mean[1], mean[2] = sx, sy, math.atan2(ss, sc)
    spread = np.zeros((3, 3))
    inner = np.zeros((3, 3))
    d = np.empty(3)
    for p in range(poses.shape[0]):
        w = weights[p]
        _add_spread(poses, weights, mean, p, d, spread)
        for i in range(3):
            for k in range(3):
                if within == 2:
                    c = 0.0
                    for m in range(min(i, k) + 1):
                        c += pose_cov[p, i, m] * pose_cov[p, k, m]
                    inner[i, k] += w * c
                elif within == 1:
                    inner[i, k] += w * pose_cov[p, i, k]
    _combine_moments(spread, inner, cov)
    return best


@njit(cache=True, inline="always")
def _add_spread(poses, weights, mean, p, d, spread):
    """Particle p's weighted outer product of its offset from `mean` (heading wrapped) into
    the upper triangle of `spread (3, 3)`; `d (3,)` is scratch."""
    w = weights[p]
    d[0] = poses[p, 0] - mean[0]
    d[1] = poses[p, 1] - mean[1]
    d[2] = _wrap(poses[p, 2] - mean[2])
    for i in range(3):
        for k in range(i, 3):
            spread[i, k] += w * d[i] * d[k]


@njit(cache=True, inline="always")
def _combine_moments(spread, inner, cov):
    """cov = the spread (upper triangle) plus the particles' summed covariances, symmetric."""
    for i in range(3):
        for k in range(i, 3):
            cov[i, k] = cov[k, i] = spread[i, k] + 0.5 * (inner[i, k] + inner[k, i])


@njit(cache=True)
def ancestors_kernel(weights, u, out):
    """Resampling ancestors `out (P,)` of normalised `weights (P,)`
    (fastslam.core.resampling): positions (i + u) / P with one uniform (`u (1,)`, systematic)
    or one per position (`u (P,)`, stratified); the ancestor of a position is the number of
    cumulative weights at or below it (numpy's `searchsorted(..., side="right")`), at most
    P - 1 against round-off. The cumulative sum is taken in order, as numpy's `cumsum`, so
    the result is numpy's to the bit."""
    p = weights.shape[0]
    cumulative = np.empty(p)
    total = 0.0
    for i in range(p):
        total += weights[i]
        cumulative[i] = total
    one = u.shape[0] == 1
    j = 0
    for i in range(p):
        position = (i + u[0 if one else i]) / p
        if one:  # the positions increase: walk on from the last
            while j < p and cumulative[j] <= position:
                j += 1
            out[i] = min(j, p - 1)
        else:  # stratified positions need not increase: search from the start
            lo, hi = 0, p
            while lo < hi:
                mid = (lo + hi) // 2
                if cumulative[mid] <= position:
                    lo = mid + 1
                else:
                    hi = mid
            out[i] = min(lo, p - 1)


@njit(cache=True)
def draw_kernel(mean, chol, rows, first, k0, k1, stream, step, out):
    """Poses `out (P, 3)`: row i drawn from N(mean[rows[i]], L L^T), L = chol[rows[i]] (lower),
    with the standard normals of `normals_kernel` for index first + i (`step`, `stream`); the
    heading wrapped as `fastslam.core.angles.wrap_angle` wraps it: the numbers of `normals`, a
    gather and `mean + einsum("pij,pj->pi", L, n)`, to the bit."""
    two_pi = 2.0 * math.pi
    n = np.empty(4)
    for i in range(out.shape[0]):
        for b in range(2):
            index = np.uint64(first + i)
            w0, w1, w2, w3 = _philox(index, step, stream, np.uint64(b), k0, k1, 10)
            radius = math.sqrt(-2.0 * math.log(_res53(w0, w1)))
            angle = 2.0 * math.pi * _res53(w2, w3)
            n[2 * b] = radius * math.cos(angle)
            n[2 * b + 1] = radius * math.sin(angle)
        r = rows[i]
        for k in range(3):
            # The order numpy's einsum summed L n in before this kernel (its pairs first), so
            # that the draws, and every run since, stay the same to the bit.
            acc = (chol[r, k, 0] * n[0] + chol[r, k, 2] * n[2]) + chol[r, k, 1] * n[1]
            out[i, k] = mean[r, k] + acc
        out[i, 2] = (out[i, 2] + math.pi) % two_pi - math.pi


@njit(cache=True, inline="always")
def _find(keys, slots, key):
    """The slot of `key` in sorted `keys` (with its `slots`), -1 if absent."""
    lo, hi = 0, keys.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return slots[lo] if lo < keys.shape[0] and keys[lo] == key else -1


@njit(cache=True)
def known_slots_kernel(base_keys, base_slots, tail_keys, tail_slots, size, ids, take, out):
    """The slot of each identity `ids (Z,)` taken (`take (Z,)`; -1 where not) in an identity
    table (fastslam.core.identities: a sorted base and a sorted tail), identities it lacks
    numbered size, size + 1, ... in frame order."""
    new = 0
    for j in range(ids.shape[0]):
        if not take[j]:
            out[j] = -1
            continue
        slot = _find(base_keys, base_slots, ids[j])
        if slot < 0:
            slot = _find(tail_keys, tail_slots, ids[j])
        if slot < 0:
            slot = size + new
            new += 1
        out[j] = slot


@njit(cache=True)
def held_moments_kernel(mean, cov, weights, centre, spread):
    """Over rows with normalised `weights (n,)`, each column's weighted mean of `mean (n, Z,
    2)` into `centre (Z, 2)` and weighted mean of tr(cov) + |mean - centre|^2 into `spread
    (Z,)` (fastslam.core.consider.held_moments); two passes a column, the spread about the
    centre (a column at a time measured faster than the rows in order, here)."""
    for j in range(mean.shape[1]):
        cx = cy = 0.0
        for p in range(mean.shape[0]):
            cx += weights[p] * mean[p, j, 0]
            cy += weights[p] * mean[p, j, 1]
        s = 0.0
        for p in range(mean.shape[0]):
            dx = mean[p, j, 0] - cx
            dy = mean[p, j, 1] - cy
            s += weights[p] * (cov[p, j, 0, 0] + cov[p, j, 1, 1] + dx * dx + dy * dy)
        centre[j, 0], centre[j, 1] = cx, cy
        spread[j] = s
