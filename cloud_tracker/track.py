"""One robot's particle set as the tracker holds it."""

from __future__ import annotations

import uuid
from collections import OrderedDict, deque
from dataclasses import dataclass, field

import numpy as np

from fastslam.core.association import Association
from fastslam.core.coast import Coast, coast_estimate, next_coast
from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.consider import MapError
from fastslam.core.estimate import PoseEstimate
from fastslam.core.frames import Frame
from fastslam.core.mapping import StepRecord
from fastslam.core.proposal import Proposal, Sample
from fastslam.core.state import weights_from_log

# Poses kept to answer a frame sent again (its pose was lost); frames further back than this
# are not resent by a robot that waits `resend_s` for each.
RECENT_POSES = 4096
# Frames that arrived after a gap (a lost frame) are kept until the robot sends the lost one,
# if they are within this many of the next frame (the receive window; beyond it, refused).
EARLY_FRAMES = 4096


@dataclass
class Track:
    """poses `(P, 3)`, the prediction covariance since the last draw `(P, 3, 3)` (`drawn`:
    all zero), normalised log-weights `(P,)`, and the frames without observations since
    (`coast`, as `fastslam.core.filter.step` keeps them: the poses have not moved through
    them); `prior`: the session's prior map (file name, SHA-256; "" for none); `site`: the
    site it started from (name, version, its landmarks; "", -1, 0 for none);
    `record_seqs`: the newest K + 1 records (staleness K); `record`: the newest record and
    `record_base` the one before it (-1: none), which the workers that keep the maps bring
    theirs up to (from `tracked` and `assoc`); `epoch`: names the session for them (their
    maps of another are no use)."""

    robot: str
    model: RobotModel
    cfg: FilterConfig
    prior: tuple[str, str]
    poses: np.ndarray
    pose_cov: np.ndarray
    log_w: np.ndarray
    drawn: bool = True
    coast: Coast | None = None
    next_seq: int = 0
    record_seqs: deque[int] = field(default_factory=deque)
    recent_poses: OrderedDict[int, bytes] = field(default_factory=OrderedDict)
    early: dict[int, tuple] = field(default_factory=dict)  # seq: (Frame, its bytes, quiet)
    # The poses of quiet frames (the wire's `frame`) not put yet: they go with the next one.
    quiet_poses: list[bytes] = field(default_factory=list)
    site: tuple[str, int, int] = ("", -1, 0)
    record: StepRecord | None = None
    record_base: int = -1
    # The workers' tracking that made `record` (proposals or draws, association, every row),
    # which the workers' maps are brought up to it from; None after a recovery.
    tracked: Proposal | Sample | None = None
    assoc: Association | None = None
    epoch: str = field(default_factory=lambda: uuid.uuid4().hex)
    # The pose covariance's consider term (fastslam.core.consider).
    error: MapError = field(default_factory=MapError.empty)
    # The normalised weights of `log_w`, and the array they were computed from: the frames
    # between two records (7 in 8 in the example world) share them.
    _weights: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @staticmethod
    def start(
        robot: str,
        model: RobotModel,
        cfg: FilterConfig,
        prior: tuple[str, str],
        site: tuple[str, int, int] = ("", -1, 0),
    ) -> Track:
        p = cfg.particles
        return Track(
            robot,
            model,
            cfg,
            prior,
            np.tile(np.asarray(model.initial_pose, dtype=float), (p, 1)),
            np.zeros((p, 3, 3)),
            np.full(p, -np.log(p)),
            site=site,
        )

    @property
    def has_prior(self) -> bool:
        """Whether the session's maps start from landmarks (a prior map, or a site's)."""
        return bool(self.prior[0]) or self.site[2] > 0

    def weights(self) -> np.ndarray:
        """`weights_from_log(log_w)`, computed once for each new `log_w` (which is replaced,
        never written in place)."""
        if self._weights is None or self._weights[0] is not self.log_w:
            self._weights = (self.log_w, weights_from_log(self.log_w))
        return self._weights[1]

    def coast_frame(self, frame: Frame) -> PoseEstimate:
        """Take a frame without observations; its estimate (`fastslam.core.filter.step`'s)."""
        poses, pose_cov, self.coast = next_coast(
            self.poses, self.pose_cov, self.weights, self.coast, frame.control, frame.dt_s,
            self.model.motion,
        )  # fmt: skip
        self.drawn = self.drawn and poses is self.poses  # a long coast caught up: moved
        self.poses, self.pose_cov = poses, pose_cov
        return coast_estimate(self.coast)

    def take_record(self, record: StepRecord) -> None:
        """The particle set after a frame with observations: the record's draws (copies of
        its ancestors when it resamples after the draw, as the mapper does)."""
        self.record, self.record_base = record, self.last_record
        self.tracked = self.assoc = None
        self.poses, self.log_w = record.poses, record.log_w
        if record.resample_after and record.ancestors is not None:
            p = record.ancestors.shape[0]
            self.poses, self.log_w = record.poses[record.ancestors], np.full(p, -np.log(p))
        if not self.drawn:
            self.pose_cov = np.zeros_like(self.pose_cov)
        self.drawn, self.coast = True, None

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
