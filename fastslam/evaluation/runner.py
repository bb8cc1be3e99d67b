"""The offline run: a recording through the onboard filter, then metrics and output files.

`fastslam run` and the distributed services write the same files, so runs can be compared
line by line.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from fastslam.core.coast import shown_poses
from fastslam.core.config import FilterConfig
from fastslam.core.consider import MapError, applies, published, sighted_by
from fastslam.core.estimate import MapEstimate, state_map
from fastslam.core.filter import step
from fastslam.core.frames import FIX_MATCH_S, Recording
from fastslam.core.state import PriorMap, initial_state
from fastslam.evaluation import metrics
from fastslam.evaluation.innovations import frame_nis
from fastslam.evaluation.outputs import (
    write_bytes,
    write_json,
    write_map_json,
    write_pose_cov_csv,
    write_tum,
)
from fastslam.evaluation.plots import render_png, trajectory_plot

ASSIGNMENT_GATE_M = 5.0
nan = float("nan")


@dataclass(frozen=True, eq=False)
class RunResult:
    """One run: per frame `t_s (T,)`, `poses (T, 3)` and `pose_covs (T, 3, 3)` (the mean
    estimate), the final map, and the number of resampling events; `nis (N,)`, the NIS of
    each associated observation in frame order (`fastslam.evaluation.innovations`), or None
    where the run did not compute it (through the cloud: the innovations stay in the
    workers). `map_error`: the consider term's state after the last frame
    (`fastslam.core.consider.MapError`: the landmarks the run placed and their inherited
    covariances), and `sighted`: the same for every landmark the run observed, a prior map's
    included, fixed at its first sighting in this run (neither enters the estimates); both None
    where the term does not apply (unknown association, or not asked for)."""

    recording: Recording
    config: FilterConfig
    t_s: np.ndarray
    poses: np.ndarray
    pose_covs: np.ndarray
    landmarks: MapEstimate
    resamples: int
    wall_s: float
    nis: np.ndarray | None = None
    map_error: MapError | None = None
    sighted: MapError | None = None


def run_filter(
    recording: Recording,
    cfg: FilterConfig,
    progress: bool | None = None,
    viewer=None,
    prior: PriorMap | None = None,
    step_fn=step,
    innovations: bool = True,
) -> RunResult:
    """Run FastSLAM 2.0 over every frame of `recording`, from the map `prior` (or none);
    `viewer` (fastslam.apps.viz.Viewer), if given, is shown every frame (its time is not
    counted in `wall_s`). `step_fn` is the step (`fastslam.core.filter.step`; a benchmark
    may pass a variant with the same signature). `innovations`: compute each associated
    observation's NIS (`RunResult.nis`; its time is not counted in `wall_s` either)."""
    if progress is None:
        progress = sys.stderr.isatty()
    frames = recording.frames
    n = len(frames)
    poses = np.empty((n, 3))
    covs = np.empty((n, 3, 3))
    state = initial_state(recording.robot, cfg, prior)
    error = MapError.empty()  # the pose covariance's consider term (fastslam.core.consider)
    # Every landmark's first sighting in this run, a prior's too: what a site merge takes as
    # the run's own error floor for it (fastslam.core.consider.site_covs). Not published.
    sighted = MapError.empty() if applies(cfg) else None
    resamples = 0
    untimed_s = 0.0
    nis: list[np.ndarray] = []
    shown = None  # the poses the viewer last showed
    if viewer is not None:
        viewer.static(recording.truth_landmarks)
    start = time.perf_counter()
    for i, frame in enumerate(
        tqdm(frames, desc=recording.name, unit="frame", disable=not progress, mininterval=0.5)
    ):
        before = state
        state, info = step_fn(state, frame, recording.robot, cfg)
        if innovations and frame.z.shape[0]:
            began = time.perf_counter()
            nis.append(
                frame_nis(
                    before, frame, recording.robot, info.association, info.predicted, info.seen
                )
            )
            untimed_s += time.perf_counter() - began
        poses[i] = info.estimate.mean
        error, covs[i] = published(
            error, cfg, recording.robot.sensor, info.estimate, frame, info.held, info.record
        )
        if sighted is not None and frame.z.shape[0]:
            began = time.perf_counter()
            sighted = sighted_by(sighted, error.term, info.estimate.mean, covs[i], frame,
                                 recording.robot.sensor)  # fmt: skip
            untimed_s += time.perf_counter() - began
        resamples += info.ancestors is not None
        if viewer is not None:
            began = time.perf_counter()
            shown = shown_poses(
                shown, state.poses, state.pose_cov, state.coast, frame.control, frame.dt_s,
                recording.robot.motion,
            )  # fmt: skip
            landmarks = state_map(state, cfg.association) if frame.z.shape[0] else None
            viewer.frame(
                frame.seq,
                frame.t_s,
                shown,
                info.weights,
                info.estimate.mean,
                recording.truth_poses[i],
                frame.z,
                landmarks,
            )
            untimed_s += time.perf_counter() - began
    wall_s = time.perf_counter() - start - untimed_s
    landmarks = state_map(state, cfg.association)
    t_s = np.array([f.t_s for f in frames])
    all_nis = (np.concatenate(nis) if nis else np.zeros(0)) if innovations else None
    return RunResult(
        recording, cfg, t_s, poses, covs, landmarks, resamples, wall_s, all_nis,
        error if applies(cfg) else None, sighted,
    )  # fmt: skip


def evaluate(result: RunResult) -> dict:
    """The metrics of a run (metrics.json), against the recording's ground truth."""
    rec, cfg = result.recording, result.config
    truth = rec.truth_poses
    if cfg.association == "known":
        lm_rmse = (
            metrics.landmark_rmse_known_m(
                result.landmarks.ids,
                result.landmarks.means,
                rec.truth_landmark_ids,
                rec.truth_landmarks,
            )
            if len(result.landmarks.ids)
            else float("nan")
        )
        matched = int(np.isin(result.landmarks.ids, rec.truth_landmark_ids).sum())
    else:
        # Pairs farther apart than this are a duplicate or a landmark never seen, not an
        # estimate of it.
        lm_rmse, matched = metrics.landmark_rmse_assigned_m(
            result.landmarks.means, rec.truth_landmarks, max_distance_m=ASSIGNMENT_GATE_M
        )
    nees = metrics.pose_nees(result.poses, result.pose_covs, truth)
    # The covariance's calibration: 3 dof against ground-truth poses, 2 dof (position) against
    # position fixes (GPS) where those are the truth.
    calibration = metrics.nees_summary(nees, dof=3)
    if rec.truth_fixes is not None:
        at_fixes = metrics.position_nees_at_fixes(
            result.t_s, result.poses, result.pose_covs, rec.truth_fixes, FIX_MATCH_S
        )
        calibration = metrics.nees_summary(at_fixes, dof=2)
    nis = result.nis
    calibration["mean_nis"] = (
        float(np.nanmean(nis)) if nis is not None and np.isfinite(nis).any() else nan
    )
    calibration["nis_observations"] = None if nis is None else int(np.isfinite(nis).sum())
    trajectory = dict.fromkeys(
        ("ate_rmse_m", "ate_rmse_aligned_m", "heading_rmse_rad", "final_error_m"), nan
    )
    if np.all(np.isfinite(truth), axis=1).any():
        trajectory = {
            "ate_rmse_m": metrics.ate_rmse_m(result.poses, truth),
            "ate_rmse_aligned_m": metrics.ate_rmse_aligned_m(result.poses, truth),
            "heading_rmse_rad": metrics.heading_rmse_rad(result.poses, truth),
            "final_error_m": metrics.final_error_m(result.poses, truth),
        }
    if rec.truth_fixes is not None:  # position fixes (GPS) at their own times
        errors = metrics.fix_errors_m(result.t_s, result.poses, rec.truth_fixes, FIX_MATCH_S)
        trajectory["fix_rmse_m"] = float(np.sqrt(np.mean(errors**2))) if errors.size else nan
        trajectory["fixes_matched"] = int(errors.size)
        # PHD-SLAM 3.0's code scores at the scans (the frames with observations) instead.
        scans = np.array([i for i, f in enumerate(rec.frames) if len(f.z)], dtype=np.int64)
        at_scans = metrics.scan_fix_errors_m(
            result.t_s, result.poses, rec.truth_fixes, FIX_MATCH_S, scans
        )
        trajectory["scan_fix_rmse_m"] = (
            float(np.sqrt(np.mean(at_scans**2))) if at_scans.size else nan
        )
        trajectory["scans_matched"] = int(at_scans.size)
    return {
        "source": rec.name,
        **trajectory,
        "landmark_rmse_m": lm_rmse,
        "landmarks_mapped": len(result.landmarks.ids),
        "landmarks_matched": matched,
        "mean_pose_nees": float(np.nanmean(nees)) if np.isfinite(nees).any() else float("nan"),
        **calibration,
        "steps": len(rec.frames),
        "observation_steps": sum(1 for f in rec.frames if len(f.z)),
        "particles": cfg.particles,
        "seed": cfg.seed,
        "association": cfg.association,
        "resamples": result.resamples,
        "wall_s": result.wall_s,
    }


def write_outputs(out_dir: str | Path, result: RunResult, extra: dict | None = None) -> dict:
    """estimate.tum, pose_cov.csv, groundtruth.tum, map.json, metrics.json and
    trajectory.png (the picture of the run, `fastslam.evaluation.plots`) in `out_dir`;
    returns the metrics. groundtruth.tum has a line per frame, or with position fixes (GPS)
    a line per fix at its own time, its heading unknown (nan)."""
    out = Path(out_dir)
    rec = result.recording
    write_tum(out / "estimate.tum", result.t_s, result.poses)
    write_pose_cov_csv(out / "pose_cov.csv", result.t_s, result.pose_covs)
    if rec.truth_fixes is None:
        write_tum(out / "groundtruth.tum", result.t_s, rec.truth_poses)
    else:
        fixes = rec.truth_fixes
        unknown_heading = np.full((fixes.shape[0], 1), np.nan)
        write_tum(out / "groundtruth.tum", fixes[:, 0], np.hstack([fixes[:, 1:], unknown_heading]))
    lm = result.landmarks
    write_map_json(out / "map.json", lm.ids, lm.means, lm.covs)
    summary = evaluate(result) | (extra or {})
    write_json(out / "metrics.json", summary)
    write_bytes(out / "trajectory.png", render_png(trajectory_plot(result, summary)))
    return summary
