"""An EKF-SLAM baseline (known association) on the same data as FastSLAM.

    python -m benchmarks.ekf_slam_baseline [SEED ...]
    python -m benchmarks.ekf_slam_baseline --mrclam DIR [--robots 1 2 3 4 5]

Not part of the product: it tells how much of FastSLAM's error lies in the data (a run whose
noise makes the map hard is hard for EKF-SLAM too) and how much in the particle filter.
Textbook EKF-SLAM (Bailey's ekfslam: predict, sequential updates in Joseph form,
augmentation with the pose-landmark cross-covariance), reusing the core's motion and
observation models and its noise model (per-step control variance from
`MotionConfig.step_control_var`, so MRCLAM's irregular frames get the same drift as in the
particle filter).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.frames import Recording
from fastslam.core.motion import motion_jacobians
from fastslam.core.observation import landmark_from_observation, observe
from fastslam.evaluation.metrics import ate_rmse_aligned_m, ate_rmse_m
from fastslam.sources.mrclam import load_mrclam
from fastslam.sources.scenario import load_scenario
from fastslam.sources.simulator import simulate

ROOT = Path(__file__).parents[1]
SCENARIO = ROOT / "tests" / "data" / "example_webmap.json"


def ekf_slam_poses(recording: Recording) -> np.ndarray:
    """EKF-SLAM's pose estimate `(T, 3)` after each frame of `recording`."""
    robot = recording.robot
    r_cov = robot.sensor.obs_cov
    x, cov, slot = np.array(robot.initial_pose, dtype=float), np.zeros((3, 3)), {}
    poses = np.empty((len(recording.frames), 3))
    for i, frame in enumerate(recording.frames):
        moved, gv, gu = motion_jacobians(x[None, :3], frame.control, frame.dt_s, robot.motion)
        q_cov = np.diag(robot.motion.step_control_var(frame.dt_s))
        x = x.copy()
        x[:3] = moved[0]
        # F cov F^T with F = blockdiag(Gv, I): only the pose rows and columns change.
        cov[:3, :] = gv[0] @ cov[:3, :]
        cov[:, :3] = cov[:, :3] @ gv[0].T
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
        poses[i] = x[:3]
    return poses


def ekf_slam_ate(seed: int) -> float:
    """Unaligned ATE (m) of EKF-SLAM on the webmap world simulated with `seed`."""
    recording = simulate(load_scenario(SCENARIO), seed)
    return ate_rmse_m(ekf_slam_poses(recording), recording.truth_poses)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", nargs="*", type=int, help="webmap seeds (default 0-9)")
    parser.add_argument("--mrclam", type=Path, help="MRCLAM dataset directory instead")
    parser.add_argument("--robots", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    args = parser.parse_args()
    if args.mrclam is not None:
        for robot in args.robots:
            recording = load_mrclam(args.mrclam, robot)
            poses = ekf_slam_poses(recording)
            print(
                f"robot {robot}: EKF-SLAM ATE {ate_rmse_m(poses, recording.truth_poses):.3f} m,"
                f" aligned {ate_rmse_aligned_m(poses, recording.truth_poses):.3f} m",
                flush=True,
            )
        return
    ates = []
    for seed in args.seeds or range(10):
        ates.append(ekf_slam_ate(seed))
        print(f"seed {seed}: EKF-SLAM ATE {ates[-1]:.2f} m", flush=True)
    print(f"mean {np.mean(ates):.2f} m, median {np.median(ates):.2f} m")


if __name__ == "__main__":
    main()
