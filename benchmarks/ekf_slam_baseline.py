"""An EKF-SLAM baseline (known association) on the same simulated data as FastSLAM.

    python -m benchmarks.ekf_slam_baseline [SEED ...]

Not part of the product: it tells how much of the spread of FastSLAM's error over seeds lies
in the data (a run whose noise makes the map hard is hard for EKF-SLAM too). Textbook EKF-SLAM
(Bailey's ekfslam: predict, sequential updates in Joseph form, augmentation with the
pose-landmark cross-covariance), reusing the core's motion and observation models.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from fastslam.angles import wrap_angle
from fastslam.motion import motion_jacobians
from fastslam.observation import landmark_from_observation, observe
from fastslam.scenario import load_scenario
from fastslam.simulator import simulate

SCENARIO = Path(__file__).parents[1] / "tests" / "data" / "example_webmap.json"


def ekf_slam_ate(seed: int) -> float:
    recording = simulate(load_scenario(SCENARIO), seed)
    robot = recording.robot
    r_cov, q_cov = robot.sensor.obs_cov, robot.motion.control_cov
    x, cov, slot = np.zeros(3), np.zeros((3, 3)), {}
    errors = []
    for i, frame in enumerate(recording.frames):
        moved, gv, gu = motion_jacobians(x[None, :3], frame.control, frame.dt_s, robot.motion)
        f = np.eye(len(x))
        f[:3, :3] = gv[0]
        x = x.copy()
        x[:3] = moved[0]
        cov = f @ cov @ f.T
        cov[:3, :3] += gu[0] @ q_cov @ gu[0].T
        for z, ident in zip(frame.z, frame.z_ids, strict=True):
            if int(ident) in slot:
                k = slot[int(ident)]
                z_hat, hv, hf = observe(x[:3], x[k : k + 2])
                h = np.zeros((2, len(x)))
                h[:, :3], h[:, k : k + 2] = hv, hf
                gain = cov @ h.T @ np.linalg.inv(h @ cov @ h.T + r_cov)
                v = z - z_hat
                v[1] = wrap_angle(v[1])
                x = x + gain @ v
                x[2] = wrap_angle(x[2])
                a = np.eye(len(x)) - gain @ h
                cov = a @ cov @ a.T + gain @ r_cov @ gain.T
            else:
                mean, _ = landmark_from_observation(x[:3], z, r_cov)
                rng, b = z
                s, c = np.sin(x[2] + b), np.cos(x[2] + b)
                g_pose = np.array([[1, 0, -rng * s], [0, 1, rng * c]])
                g_z = np.array([[c, -rng * s], [s, rng * c]])
                n = len(x)
                grown = np.zeros((n + 2, n + 2))
                grown[:n, :n] = cov
                grown[n:, :n] = g_pose @ cov[:3, :n]
                grown[:n, n:] = grown[n:, :n].T
                grown[n:, n:] = g_pose @ cov[:3, :3] @ g_pose.T + g_z @ r_cov @ g_z.T
                x, cov, slot[int(ident)] = np.concatenate([x, mean]), grown, n
        errors.append(np.hypot(*(x[:2] - recording.truth_poses[i, :2])))
    return float(np.sqrt(np.mean(np.square(errors))))


def main() -> None:
    seeds = [int(a) for a in sys.argv[1:]] or list(range(10))
    ates = []
    for seed in seeds:
        ates.append(ekf_slam_ate(seed))
        print(f"seed {seed}: EKF-SLAM ATE {ates[-1]:.2f} m", flush=True)
    print(f"mean {np.mean(ates):.2f} m, median {np.median(ates):.2f} m")


if __name__ == "__main__":
    main()
