"""Reader for the UTIAS MRCLAM Dataset 6 (Leung, Barfoot, Liu, IJRR 30(8):969-974, 2011).

Five iRobot Create robots (subjects 1-5) observe 15 barcoded landmarks (subjects 6-20) by range
and bearing; Vicon gives ground truth for both. A robot's odometry (commanded forward and
angular velocity) and measurements are merged into one time-ordered stream of `Frame`s.

Timing convention (see `load_mrclam`): a frame's control is the command in effect *during* the
interval that ends at the frame, i.e. the latest command at or before the previous frame's time.
Dead reckoning with this convention reproduces the dataset README's unaligned ATEs (2.62, 2.96,
4.16, 1.83, 1.77 m for robots 1-5); using the command at the frame's own time does not (7.2,
3.4, 5.7, 3.4, 2.0 m), because commands arrive irregularly with gaps of up to ~1 s.

Run `python -m fastslam.sources.mrclam DIR` to print the noise estimate behind `MRCLAM_ROBOT_MODEL`.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fastslam.core.angles import wrap_angle
from fastslam.core.config import MotionConfig, RobotModel, SensorConfig
from fastslam.core.frames import Frame, Recording

logger = logging.getLogger(__name__)

ROBOT_SUBJECTS = (1, 2, 3, 4, 5)
FIRST_LANDMARK_SUBJECT = 6
LAST_LANDMARK_SUBJECT = 20

# 1.4826 * MAD estimates the standard deviation of a normal distribution robustly (the data have
# heavy tails: occasional wrong ranges and Vicon glitches).
_MAD_TO_STD = 1.4826

# Obtained by `estimate_noise(DIR)` (`python -m fastslam.sources.mrclam
# /work/shared/datasets/mrclam/MRCLAM_Dataset6`) on 2026-12-14, robots 1-5 pooled, robust
# std = 1.4826 * MAD, ground-truth velocities from Vicon poses differenced over the 0.2 s after
# each odometry command (window_s=0.2; ground truth interpolated across gaps > 0.1 s excluded).
# It printed:
#   controls (n=287712, window 0.2 s): speed std 0.006739 m/s (median bias -0.000531),
#     yaw-rate std 0.025926 rad/s (median bias 0.001320)
#   measurements (n=15337): range std 0.13142 m (median bias 0.01215),
#     bearing std 0.008340 rad (median bias -0.001429)
#   largest range 8.632 m, largest |bearing| 0.591 rad
# Stds rounded to two significant figures; max range and field of view rounded up to cover
# every landmark observation (|bearing| <= fov/2 = 0.60 rad). The window matters for the
# controls: at 0.1 s Vicon jitter divided by the short window inflates them to 0.0117 m/s and
# 0.054 rad/s; 0.15 s gives 0.0080 and 0.028, 0.3 s gives 0.0060 and 0.021. Control errors are
# correlated in time, so white noise of these stds per frame understates dead-reckoning drift.
# Range error grows with range (robust std ~0.06 m at 1-2 m, ~0.2 m at 4-5 m); one std is a
# simplification.
# The controls' noise is NOT the per-command figure above: control errors are correlated in
# time, and per-frame white noise of those stds understates the drift by an order of
# magnitude. `estimate_control_noise(DIR, window_s=1.0)` (2026-12-14, robots 1-5 pooled)
# compares the time-averaged command over 1 s windows with the Vicon displacement over the same
# window and printed: speed std 0.01135 m/s (robust 0.00769), yaw-rate std 0.04207 rad/s
# (robust 0.01571), n=4301. The plain std is kept (the tails drive the drift), as the std of
# the control error averaged over noise_window_s = 1 s (see MotionConfig.noise_window_s).
MRCLAM_ROBOT_MODEL = RobotModel(
    motion=MotionConfig(kind="unicycle", control_std=(0.011, 0.042), noise_window_s=1.0),
    sensor=SensorConfig(
        range_std_m=0.13,
        bearing_std_rad=0.0083,
        max_range_m=9.0,
        fov_rad=1.2,
        # The consider term's placement noise: R inflated for the correlation of the errors
        # in time (MRCLAM_CORRELATED_ROBOT_MODEL's, below).
        map_range_std_m=0.32,
        map_bearing_std_rad=0.019,
    ),
)


# The same robots with R inflated for the correlation of their measurement errors in time
# (docs/accuracy.md, "Consistency of the pose covariance"), fitted on robots 1-3 only by
# `python -m benchmarks.mrclam_calibration` (2026-12-24): one landmark's range and bearing
# errors against Vicon, averaged over 10 s blocks, vary 6.10 and 5.43 times as much as
# independent errors would (median over the landmarks; errors clipped at 3 robust stds), so a
# run of observations carries that much less information than the filter's white-noise model
# claims, and its map and pose covariances shrink too fast. Stds times sqrt of those factors,
# rounded to two figures. Known association only: with unknown association R also sets the
# association gates, which are tuned separately.
MRCLAM_CORRELATED_ROBOT_MODEL = replace(
    MRCLAM_ROBOT_MODEL,
    sensor=replace(MRCLAM_ROBOT_MODEL.sensor, range_std_m=0.32, bearing_std_rad=0.019),
)


# Unknown association's settings for this data (FilterConfig;
# docs/accuracy.md, "MRCLAM Dataset 6, unknown association"): accept below the 99 % point of
# the chi-square distribution with 2 degrees of freedom (9.21), a new landmark only beyond
# NIS 50, and a landmark in view and not seen loses 0.15 of log-odds (one seen once goes
# after 7 such frames). The filter's defaults (4 / 25, no pruning) map 35-101 landmarks for
# the 15 there are at filter seed 0; these map 15-29 and halve the error of robots 3 and 5.
# Of everything tried since (wider gates, likelihood gates, p0 variants, negative
# information, multiple hypotheses, association sampling), nothing was better on every robot
# over five seeds.
MRCLAM_UNKNOWN_FILTER = {
    "gate_accept": 9.21,
    "gate_new": 50.0,
    "existence_miss": 0.15,
}


def _robot_files(directory: Path, robot: int) -> dict[str, Path]:
    if robot not in ROBOT_SUBJECTS:
        raise ValueError(f"MRCLAM robot must be one of {ROBOT_SUBJECTS}, got {robot!r}")
    return {
        "odometry": directory / f"Robot{robot}_Odometry.dat",
        "measurement": directory / f"Robot{robot}_Measurement.dat",
        "groundtruth": directory / f"Robot{robot}_Groundtruth.dat",
        "barcodes": directory / "Barcodes.dat",
        "landmarks": directory / "Landmark_Groundtruth.dat",
    }


def _read_table(path: Path, min_columns: int) -> np.ndarray:
    """The numeric rows `(N, C)` of an MRCLAM text file (`#` lines are comments)."""
    if not path.is_file():
        raise FileNotFoundError(f"MRCLAM file not found: {path}")
    try:
        table = np.loadtxt(path, comments="#", ndmin=2)
    except ValueError as exc:  # a truncated or garbled row
        raise ValueError(f"{path}: not a table of numbers ({exc})") from None
    if table.shape[1] < min_columns:
        raise ValueError(f"{path}: expected >= {min_columns} columns, got {table.shape[1]}")
    if not np.all(np.isfinite(table)):
        row = int(np.flatnonzero(~np.all(np.isfinite(table), axis=1))[0])
        raise ValueError(f"{path}: record {row + 1} has a value that is not finite")
    return table


def _in_time_order(path: Path, table: np.ndarray) -> np.ndarray:
    """`table`, whose first column (time) must not decrease: the dataset's files are in time
    order, and a file that is not is damaged, not to be sorted silently. Rows sharing a time
    keep file order, so "the latest" is the last one."""
    back = np.flatnonzero(np.diff(table[:, 0]) < 0)
    if back.size:
        i = int(back[0])
        raise ValueError(
            f"{path}: time goes back at record {i + 2} ({table[i, 0]:.3f} then "
            f"{table[i + 1, 0]:.3f} s)"
        )
    return table


@dataclass(frozen=True, eq=False)
class _RawRobot:
    """One robot's files as arrays, in time order. Times are Unix seconds."""

    odometry: np.ndarray  # (N_o, 3) time, forward velocity m/s, angular velocity rad/s
    measurement: np.ndarray  # (N_m, 4) time, barcode, range m, bearing rad
    subject: np.ndarray  # (N_m,) subject of each measurement's barcode, -1 if unknown
    groundtruth: np.ndarray  # (N_g, 4) time, x m, y m, heading rad
    landmark_ids: np.ndarray  # (L,) landmark subjects, ascending
    landmarks_m: np.ndarray  # (L, 2) landmark x, y


def _read_robot(directory: str | Path, robot: int) -> _RawRobot:
    files = _robot_files(Path(directory), robot)
    odometry = _in_time_order(files["odometry"], _read_table(files["odometry"], 3)[:, :3])
    measurement = _in_time_order(files["measurement"], _read_table(files["measurement"], 4)[:, :4])
    groundtruth = _in_time_order(files["groundtruth"], _read_table(files["groundtruth"], 4)[:, :4])
    if len(groundtruth) < 2:
        raise ValueError(f"{files['groundtruth']}: need at least two ground-truth rows")
    barcodes = np.rint(_read_table(files["barcodes"], 2)[:, :2]).astype(np.int64)
    landmark_table = _read_table(files["landmarks"], 3)
    landmark_subject = np.rint(landmark_table[:, 0]).astype(np.int64)
    is_landmark = (landmark_subject >= FIRST_LANDMARK_SUBJECT) & (
        landmark_subject <= LAST_LANDMARK_SUBJECT
    )
    order = np.argsort(landmark_subject[is_landmark], kind="stable")
    return _RawRobot(
        odometry=odometry,
        measurement=measurement,
        subject=subjects_of_barcodes(barcodes, measurement[:, 1]),
        groundtruth=groundtruth,
        landmark_ids=landmark_subject[is_landmark][order],
        landmarks_m=landmark_table[is_landmark][order, 1:3],
    )


def subjects_of_barcodes(barcode_table: np.ndarray, barcodes: np.ndarray) -> np.ndarray:
    """Subject numbers `(M,)` of `barcodes (M,)`, -1 where the barcode is unknown.

    `barcode_table (B, 2)` holds (subject, barcode) rows as in Barcodes.dat.
    """
    table = np.asarray(barcode_table, dtype=np.int64).reshape(-1, 2)
    codes = np.rint(np.asarray(barcodes, dtype=np.float64)).astype(np.int64)
    if len(table) == 0:
        return np.full(codes.shape, -1, dtype=np.int64)
    order = np.argsort(table[:, 1], kind="stable")
    known_codes, known_subjects = table[order, 1], table[order, 0]
    j = np.minimum(np.searchsorted(known_codes, codes), len(known_codes) - 1)
    return np.where(known_codes[j] == codes, known_subjects[j], -1)


def interpolate_poses(time_s: np.ndarray, poses: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """Poses `(T, 3)` at `query_s (T,)` from samples `poses (N, 3)` at ascending `time_s (N,)`.

    Linear in x and y, heading along the shorter arc, wrapped to [-pi, pi). NaN rows outside
    [time_s[0], time_s[-1]]. At a sample time the sample itself is returned (bit-exact when its
    heading is already in [-pi, pi)). Gaps between samples are interpolated across.
    """
    time_s = np.asarray(time_s, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    query_s = np.asarray(query_s, dtype=np.float64).reshape(-1)
    if len(time_s) < 2 or len(time_s) != len(poses):
        raise ValueError("need at least two pose samples, one per time")
    out = np.full((len(query_s), 3), np.nan)
    inside = (query_s >= time_s[0]) & (query_s <= time_s[-1])
    q = query_s[inside]
    i = np.clip(np.searchsorted(time_s, q, side="right") - 1, 0, len(time_s) - 2)
    frac = (q - time_s[i]) / (time_s[i + 1] - time_s[i])
    p0, p1 = poses[i], poses[i + 1]
    pose = np.empty((len(q), 3))
    pose[:, :2] = p0[:, :2] + frac[:, None] * (p1[:, :2] - p0[:, :2])
    pose[:, 2] = p0[:, 2] + frac * wrap_angle(p1[:, 2] - p0[:, 2])
    # Sample times (including the last one, where frac == 1) return the sample unchanged.
    at_next = q == time_s[i + 1]
    pose[at_next] = p1[at_next]
    # Wrap only what is out of range, so in-range headings are not perturbed by the wrap.
    heading = pose[:, 2]
    out_of_range = ~((heading >= -np.pi) & (heading < np.pi))
    heading[out_of_range] = wrap_angle(heading[out_of_range])
    heading[heading >= np.pi] -= 2.0 * np.pi  # wrap_angle can round up to pi itself
    out[inside] = pose
    return out


def load_mrclam(
    directory: str | Path, robot: int, robot_model: RobotModel | None = None
) -> Recording:
    """One MRCLAM robot's run as a `Recording` of time-ordered frames.

    There is a frame at every odometry timestamp and every distinct measurement timestamp at
    or after the first ground-truth time `t_gt0` (earlier records are dropped); timestamps
    shared by odometry and measurements give one frame. `t_s` is Unix seconds; frame 0's
    `dt_s` is measured from `t_gt0`. `control (2,)` = (forward velocity m/s, angular velocity
    rad/s) of the latest command at or before the previous frame's time (`t_gt0` for frame 0),
    zeros before the first command: the command in effect during the interval. `z (Z, 2)` =
    (range m, bearing rad) of the measurements at the frame's time whose barcode is a
    landmark (subjects 6-20), `z_ids (Z,)` the subject. Measurements of robots (subjects 1-5)
    and unknown barcodes are dropped and counted in an INFO log.

    `truth_poses (T, 3)` is ground truth interpolated at frame times (NaN after it ends, which
    for robot 1 is ~128 s before the odometry does). The robot model is `MRCLAM_ROBOT_MODEL`
    unless `robot_model` is given; either way its `initial_pose` is set to the first
    ground-truth pose, which is the only start pose the data offer.
    """
    raw = _read_robot(directory, robot)
    name = f"mrclam6-robot{robot}"
    t_gt0 = float(raw.groundtruth[0, 0])

    odometry = raw.odometry[raw.odometry[:, 0] >= t_gt0]
    late = raw.measurement[:, 0] >= t_gt0
    is_landmark = (raw.subject >= FIRST_LANDMARK_SUBJECT) & (raw.subject <= LAST_LANDMARK_SUBJECT)
    is_robot = np.isin(raw.subject, ROBOT_SUBJECTS)
    unknown = late & ~is_landmark & ~is_robot
    keep = late & is_landmark
    measurement, z_ids = raw.measurement[keep], raw.subject[keep]
    logger.info(
        "%s: %d landmark observations kept; dropped %d of other robots, %d with unknown "
        "barcodes %s, %d odometry and %d measurement records before the first ground truth",
        name,
        len(measurement),
        int(np.count_nonzero(late & is_robot)),
        int(np.count_nonzero(unknown)),
        np.unique(raw.measurement[unknown, 1]).astype(np.int64).tolist(),
        len(raw.odometry) - len(odometry),
        int(np.count_nonzero(~late)),
    )

    # Measurements whose barcodes are dropped still make frames; their controls are valid.
    times_s = np.unique(np.concatenate([odometry[:, 0], raw.measurement[late, 0]]))
    previous_s = np.concatenate([[t_gt0], times_s[:-1]])
    dts_s = times_s - previous_s
    command = np.searchsorted(odometry[:, 0], previous_s, side="right") - 1
    controls = np.where(
        (command >= 0)[:, None], odometry[np.maximum(command, 0), 1:3], 0.0
    ).reshape(-1, 2)
    # Measurements are time-sorted, so each frame's observations are one contiguous slice.
    frame_of_measurement = np.searchsorted(times_s, measurement[:, 0])
    bounds = np.searchsorted(frame_of_measurement, np.arange(len(times_s) + 1))

    frames = [
        Frame.make(
            k,
            times_s[k],
            dts_s[k],
            controls[k],
            measurement[bounds[k] : bounds[k + 1], 2:4],
            z_ids[bounds[k] : bounds[k + 1]],
        )
        for k in range(len(times_s))
    ]
    truth_poses = interpolate_poses(raw.groundtruth[:, 0], raw.groundtruth[:, 1:4], times_s)
    initial = interpolate_poses(raw.groundtruth[:, 0], raw.groundtruth[:, 1:4], [t_gt0])[0]
    model = MRCLAM_ROBOT_MODEL if robot_model is None else robot_model
    return Recording(
        name=name,
        robot=replace(model, initial_pose=tuple(float(v) for v in initial)),
        frames=frames,
        truth_poses=truth_poses,
        truth_landmark_ids=raw.landmark_ids,
        truth_landmarks=raw.landmarks_m,
    )


@dataclass(frozen=True)
class NoiseEstimate:
    """Noise of the MRCLAM robots measured against ground truth (robust std = 1.4826 * MAD).

    Controls: command minus the velocity from Vicon poses differenced over the `window_s`
    after each command. Measurements: measured minus the range and bearing of the landmark
    ground truth seen from the interpolated ground-truth pose. Biases are medians of the same
    errors. Largest range and |bearing| are over all landmark observations.
    """

    window_s: float
    speed_std_mps: float
    yaw_rate_std_radps: float
    speed_bias_mps: float
    yaw_rate_bias_radps: float
    range_std_m: float
    bearing_std_rad: float
    range_bias_m: float
    bearing_bias_rad: float
    max_range_m: float
    max_abs_bearing_rad: float
    n_controls: int
    n_measurements: int

    def __str__(self) -> str:
        return (
            f"controls (n={self.n_controls}, window {self.window_s} s): "
            f"speed std {self.speed_std_mps:.6f} m/s (median bias {self.speed_bias_mps:.6f}), "
            f"yaw-rate std {self.yaw_rate_std_radps:.6f} rad/s "
            f"(median bias {self.yaw_rate_bias_radps:.6f})\n"
            f"measurements (n={self.n_measurements}): range std {self.range_std_m:.5f} m "
            f"(median bias {self.range_bias_m:.5f}), bearing std {self.bearing_std_rad:.6f} rad "
            f"(median bias {self.bearing_bias_rad:.6f})\n"
            f"largest range {self.max_range_m:.3f} m, "
            f"largest |bearing| {self.max_abs_bearing_rad:.3f} rad"
        )


def robust_std(errors: np.ndarray) -> float:
    """1.4826 * median absolute deviation of `errors (N,)` from their median."""
    errors = np.asarray(errors, dtype=np.float64)
    return float(_MAD_TO_STD * np.median(np.abs(errors - np.median(errors))))


def _bracketing_gap_s(time_s: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """Length `(T,)` of the ground-truth interval containing each query time."""
    i = np.clip(np.searchsorted(time_s, query_s, side="right") - 1, 0, len(time_s) - 2)
    return time_s[i + 1] - time_s[i]


def _control_errors(
    raw: _RawRobot, window_s: float, max_gt_gap_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Command minus ground-truth (speed `(N,)` m/s, yaw rate `(N,)` rad/s) per command."""
    gt_t, gt_pose = raw.groundtruth[:, 0], raw.groundtruth[:, 1:4]
    start_s = raw.odometry[:, 0]
    end_s = start_s + window_s
    valid = (
        (start_s >= gt_t[0])
        & (end_s <= gt_t[-1])
        # Interpolating across a Vicon dropout would invent the motion in between.
        & (_bracketing_gap_s(gt_t, start_s) <= max_gt_gap_s)
        & (_bracketing_gap_s(gt_t, end_s) <= max_gt_gap_s)
    )
    a = interpolate_poses(gt_t, gt_pose, start_s[valid])
    b = interpolate_poses(gt_t, gt_pose, end_s[valid])
    turn = wrap_angle(b[:, 2] - a[:, 2])
    mid_heading = a[:, 2] + 0.5 * turn
    # Forward speed: the displacement along the mean heading (sideways slip is not speed).
    speed = (
        (b[:, 0] - a[:, 0]) * np.cos(mid_heading) + (b[:, 1] - a[:, 1]) * np.sin(mid_heading)
    ) / window_s
    yaw_rate = turn / window_s
    command = raw.odometry[valid]
    return command[:, 1] - speed, command[:, 2] - yaw_rate


def _measurement_errors(
    raw: _RawRobot, max_gt_gap_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured minus true (range `(N,)` m, bearing `(N,)` rad), and the valid mask `(M,)`."""
    gt_t = raw.groundtruth[:, 0]
    t = raw.measurement[:, 0]
    landmark_row = np.searchsorted(raw.landmark_ids, raw.subject)
    is_landmark = raw.subject >= FIRST_LANDMARK_SUBJECT
    is_landmark &= raw.landmark_ids[np.minimum(landmark_row, len(raw.landmark_ids) - 1)] == (
        raw.subject
    )
    valid = (
        is_landmark
        & (t >= gt_t[0])
        & (t <= gt_t[-1])
        & (_bracketing_gap_s(gt_t, t) <= max_gt_gap_s)
    )
    pose = interpolate_poses(gt_t, raw.groundtruth[:, 1:4], t[valid])
    landmark = raw.landmarks_m[landmark_row[valid]]
    dx, dy = landmark[:, 0] - pose[:, 0], landmark[:, 1] - pose[:, 1]
    range_error = raw.measurement[valid, 2] - np.hypot(dx, dy)
    bearing_error = wrap_angle(raw.measurement[valid, 3] - (np.arctan2(dy, dx) - pose[:, 2]))
    return range_error, bearing_error, is_landmark


def estimate_noise(
    directory: str | Path,
    robots: tuple[int, ...] = ROBOT_SUBJECTS,
    window_s: float = 0.2,
    max_gt_gap_s: float = 0.1,
) -> NoiseEstimate:
    """Control and measurement noise of `robots`, pooled, measured against Vicon ground truth.

    Ground-truth velocities difference the interpolated Vicon poses over the `window_s` after
    each odometry command (the filter applies a command over the time after it). Commands and
    measurements whose ground truth is interpolated across a gap longer than `max_gt_gap_s`,
    or lies outside the ground-truth span, are left out. Stds are 1.4826 * MAD.
    """
    if not window_s > 0:
        raise ValueError(f"window_s must be > 0, got {window_s}")
    speed, yaw_rate, ranges, bearings, observed = [], [], [], [], []
    for robot in robots:
        raw = _read_robot(directory, robot)
        speed_error, yaw_rate_error = _control_errors(raw, window_s, max_gt_gap_s)
        range_error, bearing_error, is_landmark = _measurement_errors(raw, max_gt_gap_s)
        speed.append(speed_error)
        yaw_rate.append(yaw_rate_error)
        ranges.append(range_error)
        bearings.append(bearing_error)
        observed.append(raw.measurement[is_landmark, 2:4])
    speed_all, yaw_all = np.concatenate(speed), np.concatenate(yaw_rate)
    range_all, bearing_all = np.concatenate(ranges), np.concatenate(bearings)
    observed_all = np.concatenate(observed)
    if len(speed_all) == 0 or len(range_all) == 0:
        raise ValueError("no command or measurement overlaps the ground truth")
    return NoiseEstimate(
        window_s=float(window_s),
        speed_std_mps=robust_std(speed_all),
        yaw_rate_std_radps=robust_std(yaw_all),
        speed_bias_mps=float(np.median(speed_all)),
        yaw_rate_bias_radps=float(np.median(yaw_all)),
        range_std_m=robust_std(range_all),
        bearing_std_rad=robust_std(bearing_all),
        range_bias_m=float(np.median(range_all)),
        bearing_bias_rad=float(np.median(bearing_all)),
        max_range_m=float(observed_all[:, 0].max()),
        max_abs_bearing_rad=float(np.abs(observed_all[:, 1]).max()),
        n_controls=len(speed_all),
        n_measurements=len(range_all),
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m fastslam.sources.mrclam",
        description="Estimate the MRCLAM robots' noise against ground truth.",
    )
    parser.add_argument("directory", help="an MRCLAM dataset directory, e.g. MRCLAM_Dataset6")
    parser.add_argument("--robots", type=int, nargs="+", default=list(ROBOT_SUBJECTS))
    parser.add_argument("--window-s", type=float, default=0.2)
    parser.add_argument("--max-gt-gap-s", type=float, default=0.1)
    args = parser.parse_args(argv)
    print(estimate_noise(args.directory, tuple(args.robots), args.window_s, args.max_gt_gap_s))


def estimate_control_noise(
    directory: str | Path, robots: tuple[int, ...] = ROBOT_SUBJECTS, window_s: float = 1.0
) -> dict[str, float]:
    """Std of the control error averaged over `window_s`, robots pooled.

    The commanded (v, w), held piecewise constant and averaged over consecutive windows, is
    compared with the Vicon motion over the same window: forward displacement along the mid
    heading over window_s, and the wrapped heading change over window_s. Returns plain and
    robust (1.4826 MAD) stds and the sample count.
    """
    directory = Path(directory)
    err_v, err_w = [], []
    for robot in robots:
        files = _robot_files(directory, robot)
        odo = _in_time_order(files["odometry"], _read_table(files["odometry"], 3))
        gt = _in_time_order(files["groundtruth"], _read_table(files["groundtruth"], 4))
        t = odo[:, 0]
        start, end = max(t[0], gt[0, 0]), min(t[-1], gt[-1, 0]) - window_s
        q0 = np.arange(start, end, window_s)

        def integral(col: int, query: np.ndarray, odo=odo, t=t) -> np.ndarray:
            # Integral of the piecewise-constant command from t[0] to each query time.
            area = np.concatenate([[0.0], np.cumsum(odo[:-1, col] * np.diff(t))])
            i = np.clip(np.searchsorted(t, query, side="right") - 1, 0, len(t) - 1)
            return area[i] + odo[i, col] * (query - t[i])

        v_cmd = (integral(1, q0 + window_s) - integral(1, q0)) / window_s
        w_cmd = (integral(2, q0 + window_s) - integral(2, q0)) / window_s
        p0 = interpolate_poses(gt[:, 0], gt[:, 1:4], q0)
        p1 = interpolate_poses(gt[:, 0], gt[:, 1:4], q0 + window_s)
        turn = wrap_angle(p1[:, 2] - p0[:, 2])
        mid = p0[:, 2] + 0.5 * turn
        d = p1[:, :2] - p0[:, :2]
        v_true = (d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid)) / window_s
        ok = np.isfinite(v_true) & np.isfinite(turn)
        err_v.append((v_cmd - v_true)[ok])
        err_w.append((w_cmd - turn / window_s)[ok])
    ev, ew = np.concatenate(err_v), np.concatenate(err_w)
    return {
        "window_s": window_s,
        "speed_std_mps": float(np.std(ev)),
        "speed_robust_std_mps": robust_std(ev),
        "yaw_rate_std_radps": float(np.std(ew)),
        "yaw_rate_robust_std_radps": robust_std(ew),
        "n": int(ev.size),
    }


if __name__ == "__main__":
    main()
