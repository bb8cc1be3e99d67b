"""The `deadline` policy: ask the cloud, and when its pose is not back in time, answer from
an onboard fallback filter instead.

- Which estimate wins: for frame k, the cloud's pose if it arrives within the deadline D of
  sending the frame (decision `cloud`); otherwise the fallback's estimate, computed so that it
  is ready by D (decision `onboard`). A cloud pose that arrives later is kept (its latency is
  logged) but does not replace the estimate already used for its frame.
- The fallback sleeps while the cloud keeps its deadlines. At the first miss it is seeded from
  the cloud: `Q` particles drawn from the newest cloud pose N(mean, cov) (frame j; cov less
  its consider term, which the fallback's estimates then carry: fastslam.core.consider), each with
  the newest map the robot has fetched from the mapper (landmark means and covariances; fetched
  in the background every few seconds while the link is up), equal weights; it then replays the
  frames j+1 .. k and goes on, frame by frame, while the cloud stays late. When a cloud pose is
  back in time again the robot resyncs: the cloud's estimate is used and the fallback sleeps
  until the next miss, when it is seeded afresh.
- The fallback starts computing at D minus its expected time (the cpu factor times the median
  of its recent steps), so its estimate is ready by the deadline.
"""

from __future__ import annotations

import logging
import statistics
import threading
import time
from collections import deque
from dataclasses import replace

import numpy as np

from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.estimate import MapEstimate, PoseEstimate
from fastslam.core.filter import step
from fastslam.core.rng import Stream, normals
from fastslam.core.state import ParticleState, PriorMap, initial_state

log = logging.getLogger("robot_agent.deadline")


def seeded_state(
    robot: RobotModel,
    cfg: FilterConfig,
    mean: np.ndarray,
    cov: np.ndarray,
    landmarks,
    seq: int,
) -> ParticleState:
    """Q particles drawn from N(mean, cov), each holding the map `landmarks` (MapEstimate or
    None, stored once and shared); draws from Philox keyed by (seed, FALLBACK stream, frame
    seq, particle)."""
    prior = None if landmarks is None else PriorMap(landmarks.ids, landmarks.means, landmarks.covs)
    state = initial_state(robot, cfg, prior)
    chol = np.linalg.cholesky(0.5 * (cov + cov.T) + 1e-12 * np.eye(3))
    n = normals(cfg.seed, Stream.FALLBACK, seq, np.arange(cfg.particles), 3)
    poses = mean[None, :] + n @ chol.T
    poses[:, 2] = np.arctan2(np.sin(poses[:, 2]), np.cos(poses[:, 2]))
    return replace(state, poses=poses)


class Fallback:
    """The onboard fallback filter (see the module docstring)."""

    def __init__(self, robot: RobotModel, cfg: FilterConfig, cpu_factor: float) -> None:
        self.robot = robot
        self.cfg = cfg
        self.cpu_factor = cpu_factor
        self.state: ParticleState | None = None
        self.at = -1  # the last frame the fallback has taken in
        # Recent step times, apart for frames with and without observations (the first cost
        # several times the second).
        self.recent_s = {True: deque(maxlen=20), False: deque(maxlen=20)}
        self._medians: dict[bool, float] | None = None  # of recent_s, until the next step
        self.cpu_s = 0.0
        self.seedings = 0
        self.map_term = np.zeros((3, 3))  # the seed pose's consider term, kept
        self._map: MapEstimate | None = None
        self._lock = threading.Lock()

    def set_map(self, landmarks: MapEstimate) -> None:
        with self._lock:
            self._map = landmarks

    @property
    def live(self) -> bool:
        return self.state is not None

    def sleep(self) -> None:
        self.state = None

    def expected_s(self, frames) -> float:
        """How long taking in `frames` should take, on the robot's computer."""
        if self._medians is None:  # asked every frame, changed only by a step: kept till then
            recent = self.recent_s.items()
            self._medians = {k: statistics.median(v) if v else 0.0 for k, v in recent}
        median = dict(self._medians)
        if not median[True]:
            median[True] = 4.0 * median[False]  # a guess until an observation frame is timed
        return self.cpu_factor * sum(median[f.z.shape[0] > 0] for f in frames)

    def seed(
        self, seq: int, mean: np.ndarray, cov: np.ndarray, map_term: np.ndarray | None = None
    ) -> None:
        """Seed from a pose, `cov (3, 3)` with its consider term `map_term` (None: none)."""
        with self._lock:
            landmarks = self._map
        self.map_term = np.zeros((3, 3)) if map_term is None else map_term
        self.state = seeded_state(self.robot, self.cfg, mean, cov - self.map_term, landmarks, seq)
        self.at = seq
        self.seedings += 1

    def catch_up(self, frames) -> PoseEstimate:
        """Take in `frames` (those after `self.at`, in order); the last one's estimate."""
        est = None
        for frame in frames:
            wall0, cpu0 = time.perf_counter(), time.thread_time()
            self.state, info = step(self.state, frame, self.robot, self.cfg)
            wall = time.perf_counter() - wall0
            self.recent_s[frame.z.shape[0] > 0].append(wall)
            self._medians = None
            self.cpu_s += self.cpu_factor * (time.thread_time() - cpu0)
            if self.cpu_factor > 1:
                time.sleep((self.cpu_factor - 1) * wall)
            self.at = frame.seq
            est = info.estimate
        return est if est is None else replace(est, cov=est.cov + self.map_term)
