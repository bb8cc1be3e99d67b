"""FastSLAM 2.0 on the robot itself: the `onboard` policy's filter (and, later, the
`deadline` policy's fallback), on a computer `cpu_factor` times slower than this one.

The slower computer is emulated by time, not by work: a step that took t seconds here is
followed by a wait of (cpu_factor - 1) t, so the pose is ready cpu_factor x t after the frame,
and the robot's CPU time is counted as cpu_factor x the CPU time measured here (the wait
itself uses no CPU). Busy-waiting instead would burn a core of this 2-core machine that the
cloud's processes need when both run here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

from fastslam.core.config import FilterConfig, RobotModel
from fastslam.core.consider import MapError, published
from fastslam.core.estimate import PoseEstimate
from fastslam.core.filter import step
from fastslam.core.frames import Frame
from fastslam.core.state import ParticleState, PriorMap, initial_state


@dataclass(frozen=True)
class OnboardStep:
    """One onboard step: the estimate (its covariance as published: with the consider
    term, fastslam.core.consider), the emulated time it took and the CPU it used."""

    estimate: PoseEstimate
    resampled: bool
    latency_s: float
    cpu_s: float


class OnboardFilter:
    def __init__(
        self,
        robot: RobotModel,
        cfg: FilterConfig,
        cpu_factor: float = 1.0,
        prior: PriorMap | None = None,
    ) -> None:
        if not cpu_factor >= 1.0:
            raise ValueError(f"cpu factor must be >= 1, got {cpu_factor}")
        self.robot = robot
        self.cfg = cfg
        self.cpu_factor = cpu_factor
        self.state: ParticleState = initial_state(robot, cfg, prior)
        self.error = MapError.empty()

    def step(self, frame: Frame, wait: bool = True) -> OnboardStep:
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        self.state, info = step(self.state, frame, self.robot, self.cfg)
        self.error, cov = published(
            self.error, self.cfg, self.robot.sensor, info.estimate, frame, info.held, info.record
        )
        wall, cpu = time.perf_counter() - wall0, time.thread_time() - cpu0
        if wait and self.cpu_factor > 1.0:
            time.sleep((self.cpu_factor - 1.0) * wall)
        return OnboardStep(
            replace(info.estimate, cov=cov),
            info.ancestors is not None,
            self.cpu_factor * wall,
            self.cpu_factor * cpu,
        )
