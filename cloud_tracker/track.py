"""One robot's particle set as the tracker holds it."""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass, field

import numpy as np

from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.state import weights_from_log

# Poses kept to answer a frame sent again (its pose was lost); frames further back than this
# are not resent by a robot that waits `resend_s` for each.
RECENT_POSES = 4096
# Frames that arrived after a gap (a lost frame) are kept until the robot sends the lost one,
# if they are within this many of the next frame (the receive window; beyond it, refused).
EARLY_FRAMES = 4096


@dataclass
class Track:
    """poses `(P, 3)`, the prediction covariance since the last draw `(P, 3, 3)`, normalised
    log-weights `(P,)`; `prior`: the session's prior map (file name, SHA-256; "" for none);
    `record_seqs`: the newest K + 1 records (staleness K)."""

    robot: str
    model: RobotModel
    cfg: FilterConfig
    prior: tuple[str, str]
    poses: np.ndarray
    pose_cov: np.ndarray
    log_w: np.ndarray
    next_seq: int = 0
    record_seqs: deque[int] = field(default_factory=deque)
    recent_poses: OrderedDict[int, bytes] = field(default_factory=OrderedDict)
    early: dict[int, tuple] = field(default_factory=dict)  # seq: (Frame, its bytes)
    # The normalised weights of `log_w`, and the array they were computed from: the frames
    # between two records (7 in 8 in the example world) share them.
    _weights: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @staticmethod
    def start(robot: str, model: RobotModel, cfg: FilterConfig, prior: tuple[str, str]) -> Track:
        p = cfg.particles
        return Track(
            robot,
            model,
            cfg,
            prior,
            np.tile(np.asarray(model.initial_pose, dtype=float), (p, 1)),
            np.zeros((p, 3, 3)),
            np.full(p, -np.log(p)),
        )

    def weights(self) -> np.ndarray:
        """`weights_from_log(log_w)`, computed once for each new `log_w` (which is replaced,
        never written in place)."""
        if self._weights is None or self._weights[0] is not self.log_w:
            self._weights = (self.log_w, weights_from_log(self.log_w))
        return self._weights[1]

    @property
    def last_record(self) -> int:
        return self.record_seqs[-1] if self.record_seqs else -1

    def note_record(self, seq: int, staleness: int) -> None:
        self.record_seqs.append(seq)
        while len(self.record_seqs) > staleness + 1:
            self.record_seqs.popleft()

    def remember_pose(self, seq: int, pose: bytes) -> None:
        self.recent_poses[seq] = pose
        while len(self.recent_poses) > RECENT_POSES:
            self.recent_poses.popitem(last=False)
