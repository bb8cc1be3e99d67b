"""Frozen configuration passed explicitly to every numerical function."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

# Landmark identities are slots of the landmark store with known association: below 2**40.
ID_LIMIT = 1 << 40
# Logical shards of a particle set (FilterConfig.shards): at most this many.
MAX_SHARDS = 4096

MotionKind = Literal["bicycle", "unicycle", "ackermann"]
MOTION_KINDS: tuple[str, ...] = get_args(MotionKind)
AssociationMode = Literal["known", "unknown"]
ResamplerKind = Literal["systematic", "stratified"]
StepOrder = Literal["resample_first", "draw_first"]


@dataclass(frozen=True)
class MotionConfig:
    """The vehicle's motion model and the noise on its controls.

    bicycle: controls (speed_mps, steer_rad), Bailey's front-wheel-steered vehicle.
    unicycle: controls (speed_mps, yaw_rate_radps), the MRCLAM iRobot Create.
    ackermann: controls (speed_mps measured at a rear wheel, steer_rad), a car whose pose is
    that of a sensor mounted off its rear axle (ACFR's model of the Victoria Park car, see
    `fastslam.sources.victoria`): `wheelbase_m` L, `encoder_offset_m` H from the measuring
    wheel to the axle's centre, the sensor `sensor_ahead_m` a ahead of the rear axle and
    `sensor_left_m` b left of the centre line.
    `control_std` holds the standard deviation of each control, in the controls' units: per
    step when `noise_window_s` is None (Bailey's simulator, fixed dt), else of the control
    error averaged over `noise_window_s`. The latter models the error as white noise of
    spectral density `control_std^2 * noise_window_s`, so the drift over a stretch of time does
    not depend on how a stream with irregular dt (MRCLAM) is cut into frames.
    """

    kind: MotionKind = "bicycle"
    wheelbase_m: float = 4.0
    control_std: tuple[float, float] = (0.3, 0.05236)
    noise_window_s: float | None = None
    encoder_offset_m: float = 0.0
    sensor_ahead_m: float = 0.0
    sensor_left_m: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in MOTION_KINDS:
            raise ValueError(f"motion kind must be one of {MOTION_KINDS}, got {self.kind!r}")
        if self.kind != "unicycle" and not self.wheelbase_m > 0:
            raise ValueError(f"wheelbase_m must be > 0, got {self.wheelbase_m}")
        if len(self.control_std) != 2 or not all(s >= 0 for s in self.control_std):
            raise ValueError(f"control_std must be two values >= 0, got {self.control_std}")
        if self.noise_window_s is not None and not self.noise_window_s > 0:
            raise ValueError(f"noise_window_s must be > 0 or None, got {self.noise_window_s}")
        offsets = (self.encoder_offset_m, self.sensor_ahead_m, self.sensor_left_m)
        if not all(np.isfinite(offsets)):
            raise ValueError(f"the sensor and encoder offsets must be finite, got {offsets}")
        if self.kind != "ackermann" and any(offsets):
            raise ValueError("encoder and sensor offsets belong to the ackermann model only")
        if self.kind == "ackermann" and not abs(self.encoder_offset_m) < self.wheelbase_m:
            raise ValueError("encoder_offset_m must be shorter than the wheelbase")

    @property
    def control_cov(self) -> np.ndarray:
        """Control noise covariance `(2, 2)` (per step, or over `noise_window_s`)."""
        return np.diag(np.square(np.asarray(self.control_std, dtype=float)))

    def step_control_var(self, dt_s: float) -> np.ndarray:
        """Per-step variance `(2,)` of each control over a step of `dt_s`."""
        var = np.square(np.asarray(self.control_std, dtype=float))
        if self.noise_window_s is None or dt_s <= 0:
            return var
        return var * (self.noise_window_s / dt_s)

    def step_control_vars(self, dt_s: np.ndarray) -> np.ndarray:
        """`step_control_var` of each of steps `dt_s (K,)`, `(K, 2)`, the same numbers."""
        var = np.square(np.asarray(self.control_std, dtype=float))
        dt_s = np.asarray(dt_s, dtype=float).reshape(-1, 1)
        if self.noise_window_s is None:
            return np.broadcast_to(var, (dt_s.shape[0], 2))
        scale = np.where(dt_s > 0, self.noise_window_s / np.where(dt_s > 0, dt_s, 1.0), 1.0)
        return var * scale


@dataclass(frozen=True)
class SensorConfig:
    """Range-bearing sensor: noise, maximum range and field of view (centred ahead).

    The range noise may grow with range: its std is `range_std_m + range_std_per_m * r` at
    measured range r (real range finders and detectors err more on far objects: MRCLAM's
    range error is ~0.06 m at 1-2 m and ~0.2 m at 4-5 m, docs/accuracy.md). It is evaluated at
    the measured range, so every particle uses the same R for an observation.

    `map_range_std_m` and `map_bearing_std_rad` (0: the filter's own R): the noise of the
    measurements that placed the landmarks, as the pose covariance's consider term takes it
    (fastslam.core.consider), larger than the filter's where the errors are correlated in
    time (a run of observations of one landmark then carries less information than white
    noise would)."""

    range_std_m: float = 0.1
    bearing_std_rad: float = 0.017453
    max_range_m: float = 30.0
    fov_rad: float = np.pi
    range_std_per_m: float = 0.0
    map_range_std_m: float = 0.0
    map_bearing_std_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("range_std_m", "bearing_std_rad", "max_range_m", "fov_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("range_std_per_m", "map_range_std_m", "map_bearing_std_rad"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")

    @property
    def obs_cov(self) -> np.ndarray:
        """Observation noise covariance R `(2, 2)` of (range, bearing) at range 0."""
        return np.diag([self.range_std_m**2, self.bearing_std_rad**2])

    def obs_covs(self, z: np.ndarray) -> np.ndarray:
        """R `(Z, 2, 2)` of each observation `z (Z, 2)` (range m, bearing rad)."""
        range_std = self.range_std_m + self.range_std_per_m * np.asarray(z, dtype=float)[:, 0]
        r = np.zeros((range_std.shape[0], 2, 2))
        r[:, 0, 0] = range_std**2
        r[:, 1, 1] = self.bearing_std_rad**2
        return r

    def map_obs_covs(self, z: np.ndarray) -> np.ndarray:
        """R `(Z, 2, 2)` of observations `z (Z, 2)` as the consider term places landmarks
        with them (`map_range_std_m`, `map_bearing_std_rad`; `obs_covs` where those are 0)."""
        r = self.obs_covs(z)
        if self.map_range_std_m > 0:
            r[:, 0, 0] = self.map_range_std_m**2
        if self.map_bearing_std_rad > 0:
            r[:, 1, 1] = self.map_bearing_std_rad**2
        return r


@dataclass(frozen=True)
class RobotModel:
    """What a filter must know about a robot: motion, sensor and where it starts."""

    motion: MotionConfig = field(default_factory=MotionConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    initial_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class FilterConfig:
    """FastSLAM 2.0 settings.

    Gates are on the normalised innovation squared (chi-square, 2 degrees of freedom), as in
    Bailey's EKF-SLAM data association: below `gate_accept` an observation is associated with
    its maximum-likelihood landmark, above `gate_new` (for every landmark) it creates one, and
    in between it is ambiguous and ignored. Candidates for unknown association are the
    landmarks predicted within `max_range_m + candidate_margin_m`.

    An observation a particle does not associate (new or ignored) weighs in with the density
    of a Gaussian innovation at NIS `unmatched_nis` (Montemerlo's p0; None: `gate_new`, p0 both
    the new-landmark threshold and this weight, as in the FastSLAM 2.0 paper). Below
    `gate_new`, a particle that leaves an observation unassociated loses less against the
    particles that force it onto a landmark near the accept gate (docs/accuracy.md, Victoria
    Park).

    Landmark existence (unknown association, when `existence_miss` > 0; Montemerlo et al.,
    IJCAI 2003, and Thrun et al., Probabilistic Robotics 13.7): each landmark of a particle
    keeps a log-odds score of its existence, `existence_hit` when it is created and
    `existence_hit` more each time an observation is associated with it; a landmark in the
    sensor's field of view from the particle's pose that no observation of the frame was
    associated with loses `existence_miss`, and is removed from that particle's map when its
    score falls below 0. A landmark seen once is thus provisional: it goes after
    floor(hit / miss) + 1 frames in view without being seen again.

    `order` (docs/ALGORITHM.md): "resample_first" weighs each particle by its proposal's
    marginal likelihood, resamples, then draws each copy from its ancestor's proposal (Bailey's
    `compute_weightr` order); "draw_first" draws each particle from its own proposal, weighs it
    at the draw (likelihood x prior / proposal, Bailey's Version 2.0 `sample_proposal`),
    updates its map, then resamples: a particle's whole step before the one global decision,
    so the cloud's workers draw and weigh their own shards.

    `consider_map_error` (known association): the published pose covariance adds the map's
    inherited error as a consider term (fastslam.core.consider; the estimates are the same).

    `shards`: the number of logical shards the set is cut into (`fastslam.core.shards`),
    fixed for a run whatever the number of workers; resampling places each copy in its
    ancestor's shard where there is room, so that few maps move between workers.
    """

    particles: int = 100
    seed: int = 0
    association: AssociationMode = "known"
    resample_threshold: float = 0.75
    resampler: ResamplerKind = "systematic"
    gate_accept: float = 4.0
    gate_new: float = 25.0
    candidate_margin_m: float = 5.0
    existence_hit: float = 1.0
    existence_miss: float = 0.0
    order: StepOrder = "resample_first"
    unmatched_nis: float | None = None
    shards: int = 64
    consider_map_error: bool = True

    def __post_init__(self) -> None:
        if self.particles < 1:
            raise ValueError(f"particles must be >= 1, got {self.particles}")
        if not 0 <= self.seed < 2**64:
            raise ValueError(f"seed must be in [0, 2**64), got {self.seed}")
        if self.association not in ("known", "unknown"):
            raise ValueError(f"association must be 'known' or 'unknown', got {self.association!r}")
        if self.resampler not in ("systematic", "stratified"):
            raise ValueError(
                f"resampler must be 'systematic' or 'stratified', got {self.resampler!r}"
            )
        if self.order not in ("resample_first", "draw_first"):
            raise ValueError(f"order must be 'resample_first' or 'draw_first', got {self.order!r}")
        if not 0 <= self.resample_threshold <= 1:
            raise ValueError(f"resample_threshold must be in [0, 1], got {self.resample_threshold}")
        if not 0 < self.gate_accept <= self.gate_new:
            raise ValueError("gates must satisfy 0 < gate_accept <= gate_new")
        if not self.candidate_margin_m >= 0:
            raise ValueError(f"candidate_margin_m must be >= 0, got {self.candidate_margin_m}")
        if not (np.isfinite(self.existence_hit) and self.existence_hit > 0):
            raise ValueError(f"existence_hit must be finite and > 0, got {self.existence_hit}")
        if not (np.isfinite(self.existence_miss) and self.existence_miss >= 0):
            raise ValueError(f"existence_miss must be finite and >= 0, got {self.existence_miss}")
        if not 1 <= self.shards <= MAX_SHARDS:
            raise ValueError(f"shards must be in [1, {MAX_SHARDS}], got {self.shards}")
        if self.unmatched_nis is not None and not (
            np.isfinite(self.unmatched_nis) and self.unmatched_nis > 0
        ):
            raise ValueError(f"unmatched_nis must be finite and > 0, got {self.unmatched_nis}")

    @property
    def unmatched_weight_nis(self) -> float:
        """The NIS at which an unassociated observation is weighed (`unmatched_nis`)."""
        return self.gate_new if self.unmatched_nis is None else self.unmatched_nis
