"""Reader for the Victoria Park dataset (J. Guivant, E. Nebot, IEEE Trans. Robotics and
Automation 17(3):242-257, 2001), the FastSLAM 2.0 paper's own real-data benchmark.

A utility car driven about 4 km through Victoria Park, Sydney, with a SICK laser ahead of its
rear axle; trees detected in each scan are the landmarks; GPS gives the ground truth (for
evaluation only: it fails at times). Three files (all readable with `scipy.io.loadmat`):

- `aa3_dr.mat`: odometry every 25 ms, `time` (ms), `speed` (m/s, the rear-left wheel's
  encoder), `steering` (rad);
- `VictoriaParkSinSincronizar.mat`: `TLsr` (scan times, s) and `zt` (one 3 x n array a scan:
  range m, bearing rad from 0 to pi across the scan, tree diameter m);
- `aa3_gpsx.mat`: `timeGps` (ms), `Lo_m`, `La_m` (local metres, x and y).

The stream: one frame at every odometry time and every scan time (a scan at an odometry time
shares its frame), from the first odometry sample; a frame's control is the latest odometry at
or before the previous frame's time (the command held over the interval, as for MRCLAM). The
pose is the laser's (ACFR's car model: `MotionConfig` kind "ackermann"), starting at the first
GPS fix with the heading published runs use. Bearings are turned into the vehicle frame
(minus pi/2); trees beyond the sensor's `max_range_m` are dropped. The tree diameters are not
used. Ground truth is the GPS fixes at their own times (`Recording.truth_fixes`); there is no
true map and no landmark identity (unknown association).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from fastslam.core.config import MotionConfig, RobotModel, SensorConfig
from fastslam.core.frames import FIX_MATCH_S, Frame, Recording

ODOMETRY_FILE = "aa3_dr.mat"
SCANS_FILE = "VictoriaParkSinSincronizar.mat"
GPS_FILE = "aa3_gpsx.mat"

# The car (the dataset's README and ACFR's info.txt): wheelbase L, the encoder wheel H from
# the axle's centre, the laser a ahead of the rear axle and b left of the centre line.
WHEELBASE_M = 2.83
ENCODER_OFFSET_M = 0.76
LASER_AHEAD_M = 3.78
LASER_LEFT_M = 0.5
# The first GPS fix and the heading that published runs start with (PHD-SLAM 3.0 and others).
START_HEADING_RAD = float(np.deg2rad(35.5))

# Noise: from ACFR's example values and PHD-SLAM 3.0's (the dataset's README), tuned on the
# whole run (docs/accuracy.md, "Victoria Park"): the controls as the error averaged over one
# 25 ms odometry period, 0.35 m/s and 3.5 degrees (half of ACFR's 0.7 m/s and 7 degrees; 0.2
# m/s or 2 degrees lose the track); range 1 m (0.3-0.5 m is worse), bearing 2 degrees.
VICTORIA_ROBOT_MODEL = RobotModel(
    motion=MotionConfig(
        kind="ackermann",
        wheelbase_m=WHEELBASE_M,
        control_std=(0.35, float(np.deg2rad(3.5))),
        noise_window_s=0.025,
        encoder_offset_m=ENCODER_OFFSET_M,
        sensor_ahead_m=LASER_AHEAD_M,
        sensor_left_m=LASER_LEFT_M,
    ),
    sensor=SensorConfig(
        range_std_m=1.0,
        bearing_std_rad=float(np.deg2rad(2.0)),
        max_range_m=50.0,
        fov_rad=np.pi,
    ),
)


# The association's gates for this data (FilterConfig, docs/accuracy.md "Victoria Park"):
# accept below the 99.9 % point of the chi-square distribution with 2 degrees of freedom
# (13.8; the default 4 is 86 %), a new tree only beyond NIS 50 (25 duplicates trees: 510-650
# mapped instead of about 390); an observation a particle does not associate weighs in at NIS
# 20, not at the new-landmark gate (there, e^-25 against e^-7 for an association at the
# accept gate, the particles that force marginal associations win); resample below half the
# particles' effective size. A tree in view and not seen loses 0.1 of log-odds
# (a tree seen once goes after 10 or 11 such scans: the laser misses trees behind others, and
# the detector reports things that are not trees).
VICTORIA_FILTER = {
    "gate_accept": 13.8,
    "gate_new": 50.0,
    "existence_miss": 0.1,
    "unmatched_nis": 20.0,
    "resample_threshold": 0.5,
}


class VictoriaError(ValueError):
    """A Victoria Park file that cannot be read as the dataset: the message names the file and
    the field."""


def _load(path: Path, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    from scipy.io import loadmat  # only this reader needs SciPy's MAT-file reader

    if not path.is_file():
        raise VictoriaError(f"Victoria Park file not found: {path}")
    try:
        data = loadmat(path)
    except (ValueError, OSError, TypeError) as exc:  # truncated or not a MAT file
        raise VictoriaError(f"{path}: not a readable MAT file ({exc})") from None
    missing = [f for f in fields if f not in data]
    if missing:
        raise VictoriaError(f"{path}: no variable {', '.join(missing)}")
    return {f: data[f] for f in fields}


def _vector(path: Path, name: str, value: np.ndarray, n: int | None = None) -> np.ndarray:
    """A variable that must be a finite vector (of length `n`), as float64 `(N,)`."""
    value = np.asarray(value)
    if value.ndim != 2 or 1 not in value.shape or value.dtype == object:
        raise VictoriaError(f"{path}: {name} must be a vector, got shape {value.shape}")
    out = value.reshape(-1).astype(np.float64)
    if n is not None and out.shape[0] != n:
        raise VictoriaError(f"{path}: {name} has {out.shape[0]} values where {n} were expected")
    if not np.all(np.isfinite(out)):
        raise VictoriaError(f"{path}: {name} has values that are not finite")
    return out


def _increasing(path: Path, name: str, t_s: np.ndarray, strict: bool = True) -> None:
    step = np.diff(t_s)
    bad = np.flatnonzero(step <= 0 if strict else step < 0)
    if t_s.size == 0:
        raise VictoriaError(f"{path}: {name} is empty")
    if bad.size:
        i = int(bad[0])
        raise VictoriaError(
            f"{path}: {name} is not increasing at index {i + 1} ({t_s[i]:.3f} then "
            f"{t_s[i + 1]:.3f} s)"
        )


def read_odometry(directory: Path) -> tuple[np.ndarray, np.ndarray]:
    """`t_s (N,)`, `controls (N, 2)` (encoder speed m/s, steering rad)."""
    path = directory / ODOMETRY_FILE
    raw = _load(path, ("time", "speed", "steering"))
    t_s = _vector(path, "time", raw["time"]) / 1e3
    n = t_s.shape[0]
    speed = _vector(path, "speed", raw["speed"], n)
    steering = _vector(path, "steering", raw["steering"], n)
    _increasing(path, "time", t_s)
    if np.any(np.abs(steering) >= np.pi / 2):
        raise VictoriaError(f"{path}: steering outside (-pi/2, pi/2)")
    return t_s, np.stack([speed, steering], axis=1)


def read_scans(directory: Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """`t_s (S,)` and, per scan, its trees `(n, 3)`: range m, bearing rad in the vehicle frame
    (ahead 0, left positive), diameter m."""
    path = directory / SCANS_FILE
    raw = _load(path, ("TLsr", "zt"))
    t_s = _vector(path, "TLsr", raw["TLsr"])
    cells = np.asarray(raw["zt"])
    if cells.dtype != object or cells.size != t_s.shape[0]:
        raise VictoriaError(
            f"{path}: zt must hold one cell per scan time ({t_s.shape[0]}), got "
            f"{cells.size} of {cells.dtype}"
        )
    _increasing(path, "TLsr", t_s)
    scans = []
    for k, cell in enumerate(cells.reshape(-1)):
        trees = np.asarray(cell, dtype=np.float64)
        if trees.size == 0:
            scans.append(np.zeros((0, 3)))
            continue
        if trees.ndim != 2 or trees.shape[0] != 3:
            raise VictoriaError(f"{path}: zt[{k}] must be 3 x n, got shape {trees.shape}")
        if not np.all(np.isfinite(trees)) or np.any(trees[0] <= 0):
            raise VictoriaError(f"{path}: zt[{k}] has a range that is not finite and > 0")
        out = trees.T.copy()
        out[:, 1] -= np.pi / 2  # the scan's 0 .. pi runs from the right to the left
        scans.append(out)
    return t_s, scans


def read_gps(directory: Path) -> np.ndarray:
    """The GPS fixes `(G, 3)`: t_s, x_m, y_m, in time order."""
    path = directory / GPS_FILE
    raw = _load(path, ("timeGps", "Lo_m", "La_m"))
    t_s = _vector(path, "timeGps", raw["timeGps"]) / 1e3
    n = t_s.shape[0]
    fixes = np.stack(
        [t_s, _vector(path, "Lo_m", raw["Lo_m"], n), _vector(path, "La_m", raw["La_m"], n)], 1
    )
    _increasing(path, "timeGps", t_s, strict=False)
    return fixes


def load_victoria(
    directory: str | Path,
    max_time_s: float | None = None,
    robot: RobotModel = VICTORIA_ROBOT_MODEL,
) -> Recording:
    """The Victoria Park run as frames (see the module), the first `max_time_s` seconds from
    the first odometry sample if given. Raises VictoriaError naming the file and the field of
    anything that is not the dataset's layout: a missing file or variable, wrong shapes,
    values that are not finite, times that do not increase."""
    directory = Path(directory)
    odo_t, controls = read_odometry(directory)
    scan_t, scans = read_scans(directory)
    gps = read_gps(directory)
    end = odo_t[-1] if max_time_s is None else min(odo_t[-1], odo_t[0] + max_time_s)
    keep = (scan_t >= odo_t[0]) & (scan_t <= end)
    scan_t, scans = scan_t[keep], [s for s, k in zip(scans, keep, strict=True) if k]
    odo_keep = odo_t <= end
    odo_t, controls = odo_t[odo_keep], controls[odo_keep]

    t_s = np.union1d(odo_t, scan_t)  # sorted, unique: a scan at an odometry time shares it
    # The control over (t_{i-1}, t_i]: the latest odometry at or before t_{i-1}.
    held = np.searchsorted(odo_t, t_s[:-1], side="right") - 1
    frame_controls = np.vstack([np.zeros((1, 2)), controls[held]])
    dt_s = np.concatenate([[0.0], np.diff(t_s)])
    scan_at = dict(zip(np.searchsorted(t_s, scan_t).tolist(), scans, strict=True))
    max_range = robot.sensor.max_range_m
    frames = []
    for i in range(t_s.shape[0]):
        trees = scan_at.get(i)
        z = None
        if trees is not None:
            z = trees[trees[:, 0] <= max_range, :2]
        frames.append(Frame.make(i, float(t_s[i]), float(dt_s[i]), frame_controls[i], z))

    in_run = (gps[:, 0] >= t_s[0] - FIX_MATCH_S) & (gps[:, 0] <= t_s[-1] + FIX_MATCH_S)
    first = gps[0]
    robot = replace(robot, initial_pose=(float(first[1]), float(first[2]), START_HEADING_RAD))
    return Recording(
        name="victoria_park",
        robot=robot,
        frames=frames,
        truth_poses=np.full((len(frames), 3), np.nan),
        truth_landmark_ids=np.zeros(0, dtype=np.int64),
        truth_landmarks=np.zeros((0, 2)),
        truth_fixes=gps[in_run],
    )
