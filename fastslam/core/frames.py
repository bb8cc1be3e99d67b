"""Sensor frames and the recorded runs that a filter consumes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fastslam.core.config import ID_LIMIT, RobotModel

# A position fix is matched to the frame nearest in time within this (PHD-SLAM 3.0's rule
# for Victoria Park's GPS).
FIX_MATCH_S = 0.025


@dataclass(frozen=True, eq=False)
class Frame:
    """One step of a robot's stream.

    The filter predicts over `dt_s` with `control (2,)` (the command held since the previous
    frame), then folds in the observations taken at `t_s`: `z (Z, 2)` as (range_m,
    bearing_rad) and `z_ids (Z,)` the landmark identities (used by known association only;
    -1 where unknown; below `ID_LIMIT`).
    """

    seq: int
    t_s: float
    dt_s: float
    control: np.ndarray
    z: np.ndarray
    z_ids: np.ndarray

    @staticmethod
    def make(seq: int, t_s: float, dt_s: float, control, z=None, z_ids=None) -> Frame:
        z_arr = np.zeros((0, 2)) if z is None else np.asarray(z, dtype=np.float64).reshape(-1, 2)
        ids = (
            np.full(len(z_arr), -1, dtype=np.int64)
            if z_ids is None
            else np.asarray(z_ids, dtype=np.int64).reshape(-1)
        )
        if len(ids) != len(z_arr):
            raise ValueError("z_ids must have one entry per observation")
        if ids.size and ids.max() >= ID_LIMIT:
            raise ValueError(f"landmark identities must be below {ID_LIMIT}")
        control_arr = np.asarray(control, dtype=np.float64)
        return Frame(int(seq), float(t_s), float(dt_s), control_arr, z_arr, ids)


@dataclass(frozen=True, eq=False)
class Recording:
    """A robot's whole stream with what is known to be true, for evaluation.

    truth_poses `(T, 3)`: the true pose at each frame's time (NaN rows where ground truth is
    missing). truth_landmark_ids `(L,)` and truth_landmarks `(L, 2)`: the true map.
    truth_fixes `(G, 3)`: t_s, x_m, y_m of position fixes at their own times (GPS), or None;
    an estimate is scored against a fix at the frame within FIX_MATCH_S of it.
    """

    name: str
    robot: RobotModel
    frames: list[Frame]
    truth_poses: np.ndarray
    truth_landmark_ids: np.ndarray
    truth_landmarks: np.ndarray
    truth_fixes: np.ndarray | None = None


def truncate(recording: Recording, max_time_s: float) -> Recording:
    """The first `max_time_s` seconds of a recording (from its first frame's time)."""
    frames = recording.frames
    if not frames:
        return recording
    t0 = frames[0].t_s
    n = sum(1 for f in frames if f.t_s - t0 <= max_time_s)
    fixes = recording.truth_fixes
    if fixes is not None:
        fixes = fixes[fixes[:, 0] <= frames[n - 1].t_s + FIX_MATCH_S]
    return Recording(
        recording.name,
        recording.robot,
        frames[:n],
        recording.truth_poses[:n],
        recording.truth_landmark_ids,
        recording.truth_landmarks,
        fixes,
    )
