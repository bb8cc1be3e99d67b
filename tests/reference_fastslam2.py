"""Plainly written per-particle reference of one FastSLAM 2.0 step (docs/ALGORITHM.md).

This module is the independent oracle that the vectorised core in `fastslam/` is tested
against. It shares no code with the core: it is written from the equations of
docs/ALGORITHM.md (after T. Bailey's fastslam2_sim.m), one particle and one observation at a
time, with small numpy matrices and np.linalg.inv / det / cholesky. Speed does not matter.

Only the random draws (`fastslam.rng`), the parameter dataclasses (`fastslam.config`) and the
frame type (`fastslam.frames`) come from the project.

Reading of the specification where it leaves room (see also the notes in the functions):
- "a frame with observations" is a frame with `len(frame.z) > 0`, even if every observation
  ends up ignored: every particle then samples (from its prior) and resampling is considered.
- xm is not wrapped during the proposal updates; only the sample's heading is wrapped. Every
  heading difference (innovations, prior/proposal residuals, estimate spreads) is wrapped.
- With no associated observation the prior and proposal terms cancel exactly and are not
  evaluated (so a singular `Pv` there only has to admit a Cholesky factor).
- Unknown association: landmarks created earlier in the same frame are not candidates (the
  association is made against the map before the frame, with the predicted pose). The gate
  decision is made over all candidates first; an observation whose maximum-likelihood
  candidate is accepted but already taken in this frame is then ignored. Ties of
  `nis + log det S` go to the candidate created first. "below gate_accept" is `nis <
  gate_accept`, "exceeds gate_new" is `nis > gate_new`.
- Sampling uses np.linalg.cholesky(Pm) and the densities np.linalg.inv / det, literally. They
  need a positive definite Pm / Pv. NOTE: after sampling Pv = 0, and one prediction gives
  Pv = Gu Q Gu^T, which has rank <= 2. So on consecutive frames with observations Pm is singular,
  and this reference raises LinAlgError (or returns rounding noise) exactly where the spec is
  ill-posed. Tests must build positive definite covariances.
- After normalisation without resampling the log-weights are `l - logsumexp(l)` (equal to
  `log w` but without underflow to -inf).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from fastslam.config import FilterConfig, RobotModel
from fastslam.frames import Frame
from fastslam.rng import Stream, normals, uniforms

TWO_PI = 2.0 * math.pi

ASSOCIATED = "associated"
NEW = "new"
IGNORED = "ignored"
AMBIGUOUS = "ambiguous"


@dataclass
class RefParticle:
    pose: np.ndarray  # (3,)
    pose_cov: np.ndarray  # (3, 3)
    log_w: float
    # key -> (mean (2,), cov (2, 2)); key = identity (known) or creation order 0, 1, 2, ...
    landmarks: dict[int, tuple[np.ndarray, np.ndarray]]


@dataclass
class RefStepResult:
    particles: list[RefParticle]  # after the whole step (incl. resampling)
    weights: np.ndarray | None  # (P,) normalised weights before resampling
    ancestors: np.ndarray | None  # (P,) int, None when no resampling happened
    sampled_poses: np.ndarray | None  # (P, 3) the sampled poses xs before resampling
    mean_pose: np.ndarray  # (3,)
    mean_cov: np.ndarray  # (3, 3)
    best: int  # index of the best particle (before resampling)
    map_estimate: dict[int, tuple[np.ndarray, np.ndarray]]


@dataclass
class ParticleStepDetail:
    """Everything one particle went through in steps 1-5 of a frame (for tests)."""

    predicted_pose: np.ndarray  # x after step 1
    predicted_cov: np.ndarray  # Pv after step 1
    status: list[str]  # per observation: associated / new / ignored / ambiguous
    keys: list[int | None]  # per observation: the landmark key (associated or new) or None
    proposal_mean: np.ndarray  # xm
    proposal_cov: np.ndarray  # Pm
    normals: np.ndarray  # the (3,) standard normal draws
    sampled_pose: np.ndarray  # xs
    log_like: float
    log_prior: float
    log_proposal: float
    log_p0_total: float
    log_increment: float  # log_like + log_prior - log_proposal + log_p0_total
    particle: RefParticle  # after step 5, log_w = old log_w + log_increment (unnormalised)


# ---------------------------------------------------------------------------------------------
# small helpers


def wrap(a: float) -> float:
    """Map an angle to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi


def gauss_logpdf(v: np.ndarray, cov: np.ndarray) -> float:
    """log N(v; 0, cov) for a full-rank covariance, with np.linalg.inv and np.linalg.det."""
    v = np.asarray(v, dtype=float)
    n = v.shape[0]
    quad = float(v @ np.linalg.inv(cov) @ v)
    return -0.5 * quad - 0.5 * n * math.log(TWO_PI) - 0.5 * math.log(np.linalg.det(cov))


def pose_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b with the heading difference wrapped."""
    d = np.array([a[0] - b[0], a[1] - b[1], a[2] - b[2]], dtype=float)
    d[2] = wrap(d[2])
    return d


def logsumexp(values: list[float]) -> float:
    m = max(values)
    if m == -math.inf:
        return -math.inf
    total = 0.0
    for value in values:
        total += math.exp(value - m)
    return m + math.log(total)


# ---------------------------------------------------------------------------------------------
# step 1: prediction


def predict(
    pose: np.ndarray, pose_cov: np.ndarray, control: np.ndarray, dt: float, robot: RobotModel
) -> tuple[np.ndarray, np.ndarray]:
    """Motion model and covariance prediction, Jacobians at the pose before the prediction."""
    x, y, phi = float(pose[0]), float(pose[1]), float(pose[2])
    motion = robot.motion
    sv, sw = motion.control_std
    Q = np.array([[sv * sv, 0.0], [0.0, sw * sw]])
    if motion.kind == "bicycle":
        V, G = float(control[0]), float(control[1])
        wb = motion.wheelbase_m
        c = math.cos(G + phi)
        s = math.sin(G + phi)
        Gv = np.array(
            [
                [1.0, 0.0, -V * dt * s],
                [0.0, 1.0, V * dt * c],
                [0.0, 0.0, 1.0],
            ]
        )
        Gu = np.array(
            [
                [dt * c, -V * dt * s],
                [dt * s, V * dt * c],
                [dt * math.sin(G) / wb, V * dt * math.cos(G) / wb],
            ]
        )
        new_pose = np.array(
            [
                x + V * dt * c,
                y + V * dt * s,
                wrap(phi + V * dt * math.sin(G) / wb),
            ]
        )
    elif motion.kind == "unicycle":
        v, w = float(control[0]), float(control[1])
        c = math.cos(phi)
        s = math.sin(phi)
        Gv = np.array(
            [
                [1.0, 0.0, -v * dt * s],
                [0.0, 1.0, v * dt * c],
                [0.0, 0.0, 1.0],
            ]
        )
        Gu = np.array(
            [
                [dt * c, 0.0],
                [dt * s, 0.0],
                [0.0, dt],
            ]
        )
        new_pose = np.array([x + v * dt * c, y + v * dt * s, wrap(phi + w * dt)])
    else:  # pragma: no cover - config validates the kind
        raise ValueError(motion.kind)
    new_cov = Gv @ pose_cov @ Gv.T + Gu @ Q @ Gu.T
    return new_pose, new_cov


# ---------------------------------------------------------------------------------------------
# observation model


def observe(pose: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Predicted observation h, Jacobians Hv (2, 3), Hf (2, 2), and predicted range d."""
    dx = float(mu[0]) - float(pose[0])
    dy = float(mu[1]) - float(pose[1])
    d2 = dx * dx + dy * dy
    d = math.sqrt(d2)
    h = np.array([d, wrap(math.atan2(dy, dx) - float(pose[2]))])
    Hv = np.array(
        [
            [-dx / d, -dy / d, 0.0],
            [dy / d2, -dx / d2, -1.0],
        ]
    )
    Hf = np.array(
        [
            [dx / d, dy / d],
            [-dy / d2, dx / d2],
        ]
    )
    return h, Hv, Hf, d


def innovation(z: np.ndarray, h: np.ndarray) -> np.ndarray:
    v = np.array([float(z[0]) - float(h[0]), float(z[1]) - float(h[1])])
    v[1] = wrap(v[1])
    return v


def obs_cov(robot: RobotModel) -> np.ndarray:
    r = robot.sensor.range_std_m
    b = robot.sensor.bearing_std_rad
    return np.array([[r * r, 0.0], [0.0, b * b]])


# ---------------------------------------------------------------------------------------------
# step 2: association


def associate(
    particle: RefParticle,
    pose: np.ndarray,
    pose_cov: np.ndarray,
    frame: Frame,
    robot: RobotModel,
    cfg: FilterConfig,
) -> tuple[list[str], list[int | None]]:
    """Per observation: status and landmark key (the new landmark's key for new ones)."""
    R = obs_cov(robot)
    status: list[str] = []
    keys: list[int | None] = []
    taken: set[int] = set()
    next_key = len(particle.landmarks)  # unknown mode: creation order, never deleted
    for j in range(len(frame.z)):
        if cfg.association == "known":
            ident = int(frame.z_ids[j])
            if ident < 0 or ident in taken:
                status.append(IGNORED)
                keys.append(None)
                continue
            taken.add(ident)
            status.append(ASSOCIATED if ident in particle.landmarks else NEW)
            keys.append(ident)
            continue

        # unknown association: gate on the landmarks as they were before this frame
        limit = robot.sensor.max_range_m + cfg.candidate_margin_m
        best_key = None
        best_cost = math.inf
        best_nis = math.inf
        all_exceed_new = True
        for key in sorted(particle.landmarks):
            mu, sigma = particle.landmarks[key]
            h, Hv, Hf, d = observe(pose, mu)
            if not d <= limit:
                continue
            S = Hv @ pose_cov @ Hv.T + Hf @ sigma @ Hf.T + R
            v = innovation(frame.z[j], h)
            nis = float(v @ np.linalg.inv(S) @ v)
            cost = nis + math.log(np.linalg.det(S))
            if cost < best_cost:  # strict: ties go to the earliest created landmark
                best_cost = cost
                best_key = key
                best_nis = nis
            if not nis > cfg.gate_new:
                all_exceed_new = False
        if best_key is not None and best_nis < cfg.gate_accept:
            if best_key in taken:
                status.append(IGNORED)
                keys.append(None)
            else:
                taken.add(best_key)
                status.append(ASSOCIATED)
                keys.append(best_key)
        elif all_exceed_new:  # also when there is no candidate
            status.append(NEW)
            keys.append(next_key)
            next_key += 1
        else:
            status.append(AMBIGUOUS)
            keys.append(None)
    return status, keys


# ---------------------------------------------------------------------------------------------
# steps 3-5 for one particle


def proposal(
    pose: np.ndarray,
    pose_cov: np.ndarray,
    observations: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    R: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Step 3's proposal: observations = [(z, mu, Sigma)] of the associated ones, in order.

    Jacobians at the current xm, Kalman form.
    """
    xm = np.array(pose, dtype=float)
    Pm = np.array(pose_cov, dtype=float)
    for z, mu, sigma in observations:
        h, Hv, Hf, _ = observe(xm, mu)
        v = innovation(z, h)
        Sf = Hf @ sigma @ Hf.T + R
        S = Hv @ Pm @ Hv.T + Sf
        K = Pm @ Hv.T @ np.linalg.inv(S)
        xm = xm + K @ v
        Pm = Pm - K @ Hv @ Pm
    return xm, Pm


def new_landmark(pose: np.ndarray, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r, b = float(z[0]), float(z[1])
    angle = float(pose[2]) + b
    c = math.cos(angle)
    s = math.sin(angle)
    mu = np.array([float(pose[0]) + r * c, float(pose[1]) + r * s])
    Gz = np.array([[c, -r * s], [s, r * c]])
    return mu, Gz @ R @ Gz.T


def landmark_update(
    pose: np.ndarray, mu: np.ndarray, sigma: np.ndarray, z: np.ndarray, R: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    h, _, Hf, _ = observe(pose, mu)
    v = innovation(z, h)
    S = Hf @ sigma @ Hf.T + R
    K = sigma @ Hf.T @ np.linalg.inv(S)
    return mu + K @ v, sigma - K @ S @ K.T


def log_p0(robot: RobotModel, cfg: FilterConfig) -> float:
    R = obs_cov(robot)
    return -cfg.gate_new / 2.0 - math.log(TWO_PI) - math.log(np.linalg.det(R)) / 2.0


def step_particle(
    particle: RefParticle, index: int, frame: Frame, robot: RobotModel, cfg: FilterConfig
) -> ParticleStepDetail:
    """Steps 1-5 for one particle on a frame with observations. Does not mutate `particle`."""
    R = obs_cov(robot)
    x, Pv = predict(particle.pose, particle.pose_cov, frame.control, frame.dt_s, robot)
    status, keys = associate(particle, x, Pv, frame, robot, cfg)

    # 3. proposal, over the associated observations in frame order
    assoc = [j for j in range(len(frame.z)) if status[j] == ASSOCIATED]
    obs = [
        (frame.z[j], particle.landmarks[keys[j]][0], particle.landmarks[keys[j]][1]) for j in assoc
    ]
    xm, Pm = proposal(x, Pv, obs, R)
    n = normals(cfg.seed, Stream.PROPOSAL, frame.seq, np.array([index]), 3)[0]
    L = np.linalg.cholesky(Pm)
    xs = xm + L @ n
    xs[2] = wrap(xs[2])

    # 4. importance weight
    log_like = 0.0
    for z, mu, sigma in obs:
        h, _, Hf, _ = observe(xs, mu)
        v = innovation(z, h)
        log_like += gauss_logpdf(v, Hf @ sigma @ Hf.T + R)
    if assoc:
        log_prior = gauss_logpdf(pose_difference(xs, x), Pv)
        log_prop = gauss_logpdf(pose_difference(xs, xm), Pm)
    else:  # xm = x, Pm = Pv: the two terms cancel
        log_prior = 0.0
        log_prop = 0.0
    log_p0_total = 0.0
    if cfg.association == "unknown":
        lp0 = log_p0(robot, cfg)
        for j in range(len(frame.z)):
            if status[j] != ASSOCIATED:
                log_p0_total += lp0
    increment = log_like + log_prior - log_prop + log_p0_total

    # 5. map update with the sampled pose; landmarks as before this frame
    landmarks = {k: (m.copy(), s.copy()) for k, (m, s) in particle.landmarks.items()}
    for j in assoc:
        mu, sigma = particle.landmarks[keys[j]]
        landmarks[keys[j]] = landmark_update(xs, mu, sigma, frame.z[j], R)
    for j in range(len(frame.z)):
        if status[j] == NEW:
            landmarks[keys[j]] = new_landmark(xs, frame.z[j], R)

    updated = RefParticle(
        pose=xs.copy(),
        pose_cov=np.zeros((3, 3)),
        log_w=float(particle.log_w) + increment,
        landmarks=landmarks,
    )
    return ParticleStepDetail(
        predicted_pose=x,
        predicted_cov=Pv,
        status=status,
        keys=keys,
        proposal_mean=xm,
        proposal_cov=Pm,
        normals=n,
        sampled_pose=xs,
        log_like=log_like,
        log_prior=log_prior,
        log_proposal=log_prop,
        log_p0_total=log_p0_total,
        log_increment=increment,
        particle=updated,
    )


# ---------------------------------------------------------------------------------------------
# step 6 and the estimates


def resample_ancestors(weights: np.ndarray, cfg: FilterConfig, seq: int) -> np.ndarray:
    P = len(weights)
    cumulative = []
    total = 0.0
    for w in weights:
        total += float(w)
        cumulative.append(total)
    ancestors = np.zeros(P, dtype=np.int64)
    u0 = float(uniforms(cfg.seed, Stream.RESAMPLE, seq, np.array([0]), 1)[0, 0])
    for i in range(P):
        if cfg.resampler == "systematic":
            u = u0
        else:
            u = float(uniforms(cfg.seed, Stream.RESAMPLE, seq, np.array([i]), 1)[0, 0])
        pos = (i + u) / P
        # searchsorted(cumulative, pos, side="right"): how many entries are <= pos
        count = 0
        for c in cumulative:
            if c <= pos:
                count += 1
        ancestors[i] = min(count, P - 1)
    return ancestors


def best_index(weights: np.ndarray) -> int:
    best = 0
    for p in range(1, len(weights)):
        if weights[p] > weights[best]:
            best = p
    return best


def pose_estimate(
    particles: list[RefParticle], weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    sx = sy = ss = sc = 0.0
    for p, part in enumerate(particles):
        w = float(weights[p])
        sx += w * float(part.pose[0])
        sy += w * float(part.pose[1])
        ss += w * math.sin(float(part.pose[2]))
        sc += w * math.cos(float(part.pose[2]))
    mean = np.array([sx, sy, math.atan2(ss, sc)])
    cov = np.zeros((3, 3))
    for p, part in enumerate(particles):
        d = pose_difference(part.pose, mean)
        cov += float(weights[p]) * (np.outer(d, d) + part.pose_cov)
    return mean, cov


def reference_map(
    particles_before_resampling: list[RefParticle], weights: np.ndarray, cfg: FilterConfig
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Map estimate: known -> per-identity weighted mixture; unknown -> best particle's map."""
    if cfg.association == "unknown":
        best = particles_before_resampling[best_index(weights)]
        return {k: (m.copy(), s.copy()) for k, (m, s) in best.landmarks.items()}
    identities: set[int] = set()
    for part in particles_before_resampling:
        identities.update(part.landmarks)
    result: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for ident in sorted(identities):
        having = [
            (float(weights[p]), part.landmarks[ident])
            for p, part in enumerate(particles_before_resampling)
            if ident in part.landmarks
        ]
        total = sum(w for w, _ in having)
        mean = np.zeros(2)
        for w, (mu, _) in having:
            mean += (w / total) * mu
        cov = np.zeros((2, 2))
        for w, (mu, sigma) in having:
            d = mu - mean
            cov += (w / total) * (sigma + np.outer(d, d))
        result[ident] = (mean, cov)
    return result


# ---------------------------------------------------------------------------------------------
# the public interface


def initial_particles(robot: RobotModel, cfg: FilterConfig) -> list[RefParticle]:
    P = cfg.particles
    return [
        RefParticle(
            pose=np.array(robot.initial_pose, dtype=float),
            pose_cov=np.zeros((3, 3)),
            log_w=-math.log(P),
            landmarks={},
        )
        for _ in range(P)
    ]


def normalised_weights(log_ws: list[float]) -> tuple[np.ndarray, float]:
    lse = logsumexp(log_ws)
    return np.array([math.exp(lw - lse) for lw in log_ws]), lse


def reference_step(
    particles: list[RefParticle], frame: Frame, robot: RobotModel, cfg: FilterConfig
) -> RefStepResult:
    P = len(particles)
    if len(frame.z) == 0:
        # 1. predict only: no sampling, no weight change, no resampling
        predicted = []
        for part in particles:
            x, Pv = predict(part.pose, part.pose_cov, frame.control, frame.dt_s, robot)
            predicted.append(
                RefParticle(
                    pose=x,
                    pose_cov=Pv,
                    log_w=float(part.log_w),
                    landmarks=copy.deepcopy(part.landmarks),
                )
            )
        w, _ = normalised_weights([p.log_w for p in predicted])
        mean, cov = pose_estimate(predicted, w)
        return RefStepResult(
            particles=predicted,
            weights=None,
            ancestors=None,
            sampled_poses=None,
            mean_pose=mean,
            mean_cov=cov,
            best=best_index(w),
            map_estimate=reference_map(predicted, w, cfg),
        )

    # 1-5 per particle
    updated = [
        step_particle(part, p, frame, robot, cfg).particle for p, part in enumerate(particles)
    ]
    sampled = np.array([part.pose for part in updated])

    # 6. normalise
    log_ws = [part.log_w for part in updated]
    w, lse = normalised_weights(log_ws)
    for part, lw in zip(updated, log_ws, strict=True):
        part.log_w = lw - lse
    mean, cov = pose_estimate(updated, w)
    best = best_index(w)
    map_estimate = reference_map(updated, w, cfg)

    # 6. resample
    ess = 1.0 / float(sum(wi * wi for wi in w))
    ancestors = None
    result_particles = updated
    if ess < cfg.resample_threshold * P:
        ancestors = resample_ancestors(w, cfg, frame.seq)
        result_particles = []
        for i in range(P):
            src = updated[int(ancestors[i])]
            result_particles.append(
                RefParticle(
                    pose=src.pose.copy(),
                    pose_cov=src.pose_cov.copy(),
                    log_w=-math.log(P),
                    landmarks=copy.deepcopy(src.landmarks),
                )
            )
    return RefStepResult(
        particles=result_particles,
        weights=w,
        ancestors=ancestors,
        sampled_poses=sampled,
        mean_pose=mean,
        mean_cov=cov,
        best=best,
        map_estimate=map_estimate,
    )
