"""A plain, per-particle FastSLAM 2.0 in the step order of Bailey's `fastslam2_sim.m`, with
numpy's own random numbers, on the same simulated webmap runs as `benchmarks.accuracy`.

    python -m benchmarks.bailey_port [--particles 100] [--seeds 10] [--max-time-s T]

Not part of the product, and deliberately sharing no filter code with `fastslam` (only the
simulator and scenario reader): it answers whether the core's error distribution on
example_webmap (docs/accuracy.md) is the algorithm's or the implementation's. Where the core and
tests/reference_fastslam2.py agree to 1e-9 given the same draws, this one differs in every
choice that could hide a shared mistake: numpy's PCG64 instead of Philox; the proposal in
Bailey's information form (`inv(Hv' Sf^-1 Hv + inv(Pv))`) instead of whitened coordinates;
the weight as his `compute_weightr` (the joint Gaussian of all associated observations,
linearised once at the predicted pose) instead of the chain rule; his estimate (the weighted
mean of the sampled poses). Weights are kept in log space: with plain products, as in his
code, every weight underflows to zero at a poor loop closure and the run turns into NaN.

Per step (his order): predict every particle with the noisy control, growing Pv; on an
observation frame with known landmarks, weigh, resample (stratified, below 0.75 P effective),
then refine each particle's pose through the observed landmarks, draw it, and update those
landmarks' EKFs; new landmarks are initialised from the drawn pose (or from a pose drawn from
the prediction if no landmark was known).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


def wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def predict(pose, pose_cov, speed, steer, q, wheelbase, dt):
    phi = pose[2]
    gv = np.array(
        [
            [1, 0, -speed * dt * np.sin(steer + phi)],
            [0, 1, speed * dt * np.cos(steer + phi)],
            [0, 0, 1],
        ]
    )
    gu = np.array(
        [
            [dt * np.cos(steer + phi), -speed * dt * np.sin(steer + phi)],
            [dt * np.sin(steer + phi), speed * dt * np.cos(steer + phi)],
            [dt * np.sin(steer) / wheelbase, speed * dt * np.cos(steer) / wheelbase],
        ]
    )
    moved = np.array(
        [
            pose[0] + speed * dt * np.cos(steer + phi),
            pose[1] + speed * dt * np.sin(steer + phi),
            wrap(phi + speed * dt * np.sin(steer) / wheelbase),
        ]
    )
    return moved, gv @ pose_cov @ gv.T + gu @ q @ gu.T


def jacobians(pose, lm, lm_cov, r):
    """Predicted (range, bearing), Hv (2x3), Hf (2x2) and Sf = Hf Pf Hf' + R."""
    dx, dy = lm[0] - pose[0], lm[1] - pose[1]
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    z_hat = np.array([d, wrap(np.arctan2(dy, dx) - pose[2])])
    hv = np.array([[-dx / d, -dy / d, 0.0], [dy / d2, -dx / d2, -1.0]])
    hf = np.array([[dx / d, dy / d], [-dy / d2, dx / d2]])
    return z_hat, hv, hf, hf @ lm_cov @ hf.T + r


def innovation(z, z_hat):
    v = z - z_hat
    v[1] = wrap(v[1])
    return v


class Particle:
    def __init__(self, log_w, pose, pose_cov, lms, lm_covs):
        self.log_w, self.pose, self.pose_cov = log_w, pose, pose_cov
        self.lms, self.lm_covs = lms, lm_covs

    def copy(self, log_w):
        return Particle(
            log_w,
            self.pose.copy(),
            self.pose_cov.copy(),
            [m.copy() for m in self.lms],
            [c.copy() for c in self.lm_covs],
        )


def joint_log_likelihood(p, zs, slots, r):
    """Bailey's compute_weightr, in log space."""
    vs, hvs, sfs = [], [], []
    for z, j in zip(zs, slots, strict=True):
        z_hat, hv, _, sf = jacobians(p.pose, p.lms[j], p.lm_covs[j], r)
        vs.append(innovation(z, z_hat))
        hvs.append(hv)
        sfs.append(sf)
    v, hv = np.concatenate(vs), np.vstack(hvs)
    s = hv @ p.pose_cov @ hv.T
    for k, sf in enumerate(sfs):
        s[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] += sf
    return -0.5 * v @ np.linalg.solve(s, v) - 0.5 * np.log(np.linalg.det(2 * np.pi * s))


def resample(particles, rng):
    """Normalise; stratified resampling when the effective sample size is <= 0.75 P."""
    n = len(particles)
    log_w = np.array([p.log_w for p in particles])
    w = np.exp(log_w - log_w.max())
    w /= w.sum()
    for p, wi in zip(particles, w, strict=True):
        p.log_w = np.log(wi) if wi > 0 else -np.inf
    if 1.0 / np.sum(w**2) > 0.75 * n:
        return particles
    keep = np.minimum(np.searchsorted(np.cumsum(w), (np.arange(n) + rng.random(n)) / n), n - 1)
    return [particles[k].copy(-np.log(n)) for k in keep]


def sample_and_update(p, zs, slots, r, rng):
    """Refine the pose through each observed landmark, draw it, update those landmarks."""
    pose, pose_cov = p.pose, p.pose_cov
    for z, j in zip(zs, slots, strict=True):
        z_hat, hv, _, sf = jacobians(pose, p.lms[j], p.lm_covs[j], r)
        sf_inv = np.linalg.inv(sf)
        pose_cov = np.linalg.inv(hv.T @ sf_inv @ hv + np.linalg.inv(pose_cov))
        pose = pose + pose_cov @ hv.T @ sf_inv @ innovation(z, z_hat)
    p.pose = pose + np.linalg.cholesky(0.5 * (pose_cov + pose_cov.T)) @ rng.standard_normal(3)
    p.pose_cov = np.zeros((3, 3))
    for z, j in zip(zs, slots, strict=True):
        z_hat, _, hf, sf = jacobians(p.pose, p.lms[j], p.lm_covs[j], r)
        gain = p.lm_covs[j] @ hf.T @ np.linalg.inv(sf)
        p.lms[j] = p.lms[j] + gain @ innovation(z, z_hat)
        p.lm_covs[j] = (np.eye(2) - gain @ hf) @ p.lm_covs[j]


def add_landmarks(p, zs, r):
    for rng_m, bearing in zs:
        s, c = np.sin(p.pose[2] + bearing), np.cos(p.pose[2] + bearing)
        p.lms.append(np.array([p.pose[0] + rng_m * c, p.pose[1] + rng_m * s]))
        gz = np.array([[c, -rng_m * s], [s, rng_m * c]])
        p.lm_covs.append(gz @ r @ gz.T)


def run(recording, particles: int, seed: int) -> np.ndarray:
    """Weighted-mean positions `(T, 2)`, one per frame."""
    rng = np.random.default_rng(seed)
    robot = recording.robot
    r, q = robot.sensor.obs_cov, robot.motion.control_cov
    wheelbase = robot.motion.wheelbase_m
    parts = [
        Particle(-np.log(particles), np.zeros(3), np.zeros((3, 3)), [], [])
        for _ in range(particles)
    ]
    slot_of: dict[int, int] = {}
    estimate = []
    for frame in recording.frames:
        speed, steer = frame.control
        for p in parts:
            p.pose, p.pose_cov = predict(p.pose, p.pose_cov, speed, steer, q, wheelbase, frame.dt_s)
        if frame.z.shape[0]:
            known = [
                (z, slot_of[int(i)])
                for z, i in zip(frame.z, frame.z_ids, strict=True)
                if int(i) in slot_of
            ]
            new = [z for z, i in zip(frame.z, frame.z_ids, strict=True) if int(i) not in slot_of]
            if known:
                zs, slots = [z for z, _ in known], [j for _, j in known]
                for p in parts:
                    p.log_w += joint_log_likelihood(p, zs, slots, r)
                parts = resample(parts, rng)
                for p in parts:
                    sample_and_update(p, zs, slots, r, rng)
            if new:
                for p in parts:
                    if not known:
                        chol = np.linalg.cholesky(p.pose_cov + 1e-12 * np.eye(3))
                        p.pose = p.pose + chol @ rng.standard_normal(3)
                        p.pose_cov = np.zeros((3, 3))
                    add_landmarks(p, new, r)
                for i in frame.z_ids:
                    slot_of.setdefault(int(i), len(slot_of))
        log_w = np.array([p.log_w for p in parts])
        w = np.exp(log_w - log_w.max())
        w /= w.sum()
        estimate.append(w @ np.array([p.pose[:2] for p in parts]))
    return np.array(estimate)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=100)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--max-time-s", type=float, default=None)
    args = parser.parse_args()
    scenario = load_scenario(SCENARIO)
    ates = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        recording = simulate(scenario, seed, max_time_s=args.max_time_s)
        est = run(recording, args.particles, seed)
        err = np.hypot(*(est - recording.truth_poses[:, :2]).T)
        ates.append(float(np.sqrt(np.mean(err**2))))
        print(f"seed {seed}: ATE {ates[-1]:.2f} m", flush=True)
    if len(ates) > 1:
        print(
            f"P={args.particles}: mean {statistics.mean(ates):.2f} m, "
            f"median {statistics.median(ates):.2f} m, sd {statistics.pstdev(ates):.2f} m"
        )


if __name__ == "__main__":
    main()
