"""A run's output files: trajectories (TUM), pose covariances (CSV), the map (JSON), metrics
(JSON), and the picture of the run (trajectory.png, `fastslam.evaluation.plots`).

Every write is atomic: the text goes to a temporary file in the destination directory, which
then replaces the destination with `os.replace`, so a reader (or a crashed run) never sees a
half-written file. Parent directories are created as needed. Floats are written with
`repr`, the shortest text that parses back to the identical double, so files round-trip
exactly.
"""

from __future__ import annotations

import json
import math
import os
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from fastslam.core.angles import wrap_angle

TUM_HEADER = "# timestamp x y z qx qy qz qw"
_TUM_ROW = "%r %r %r 0.0 0.0 0.0 %r %r\n"  # t x y z qx qy qz qw, z = qx = qy = 0


def write_bytes(path: str | os.PathLike, data: bytes, durable: bool = False) -> None:
    """Write `data` to `path` atomically (see the module); `durable`: its directory flushed
    too, so that the rename survives a power loss (a service's state, not a run's outputs)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    # os.open with mode 0o666 lets the umask decide the final permissions, like a plain
    # open() would; tempfile.mkstemp would leave the output readable by its owner only.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _atomic_write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_tum(path: str | os.PathLike, t_s: np.ndarray, poses: np.ndarray) -> None:
    """Write a planar trajectory in the TUM format.

    `t_s (T,)` finite timestamps in seconds, `poses (T, 3)` rows `(x_m, y_m, heading_rad)`.
    One line per row, `t x y z qx qy qz qw`, after the header comment `TUM_HEADER`, with
    z = 0 and the unit quaternion of the rotation about z by the heading (qx = qy = 0,
    qz = sin(phi/2), qw = cos(phi/2)). No row is skipped: a NaN pose component (a time with no
    ground truth) is written as `nan`, so an estimate and its ground truth written from the
    same frames have identical timestamp columns. Tools such as evo do not accept `nan`
    and need those lines filtered out first.
    """
    t_s = np.asarray(t_s, dtype=np.float64).reshape(-1)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(t_s), 3):
        raise ValueError(f"poses must have shape ({len(t_s)}, 3), got {poses.shape}")
    if not np.all(np.isfinite(t_s)):
        raise ValueError("timestamps must be finite")
    half = 0.5 * poses[:, 2]
    columns = np.column_stack([t_s, poses[:, :2], np.sin(half), np.cos(half)])
    # One format over the whole table; `%r` of a Python float is its `repr`, which round-trips.
    lines = _TUM_ROW * len(t_s) % tuple(columns.ravel().tolist())
    _atomic_write_text(path, TUM_HEADER + "\n" + lines)


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory written by `write_tum`.

    Returns `t (T,)` and `poses (T, 3)` with heading = 2 atan2(qz, qw) wrapped to [-pi, pi),
    which is the yaw for a rotation about z only (qx and qy are ignored). Comment lines
    (starting with '#') and blank lines are skipped; `nan` fields read back as NaN.
    """
    rows = []
    for lineno, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 8:
            raise ValueError(f"{path}:{lineno}: expected 8 fields, got {len(fields)}")
        rows.append([float(v) for v in fields])
    data = np.array(rows, dtype=np.float64).reshape(-1, 8)
    heading = wrap_angle(2.0 * np.arctan2(data[:, 6], data[:, 7]))
    return data[:, 0].copy(), np.column_stack([data[:, 1], data[:, 2], heading])


POSE_COV_HEADER = "t_s,xx,xy,xh,yy,yh,hh"
_UPPER = (np.array([0, 0, 0, 1, 1, 2]), np.array([0, 1, 2, 1, 2, 2]))  # row-major upper triangle


def write_pose_cov_csv(path: str | os.PathLike, t_s: np.ndarray, covs: np.ndarray) -> None:
    """Write the published pose covariances, one line per frame: `POSE_COV_HEADER`, then the
    time and the upper triangle of each `covs (T, 3, 3)` in (x_m, y_m, heading_rad) at
    `t_s (T,)` (the times of estimate.tum), in square metres, metre radians and square
    radians. Floats as `repr`, so the file reads back to the identical doubles."""
    t_s = np.asarray(t_s, dtype=np.float64).reshape(-1)
    covs = np.asarray(covs, dtype=np.float64)
    if covs.shape != (len(t_s), 3, 3):
        raise ValueError(f"covs must have shape ({len(t_s)}, 3, 3), got {covs.shape}")
    if not np.all(np.isfinite(t_s)):
        raise ValueError("timestamps must be finite")
    rows = np.column_stack([t_s, covs[:, _UPPER[0], _UPPER[1]]])
    # `%r` of a Python float is its `repr`, which round-trips (as write_tum).
    lines = ",".join(["%r"] * 7) + "\n"
    _atomic_write_text(
        path, POSE_COV_HEADER + "\n" + lines * len(rows) % tuple(rows.ravel().tolist())
    )


def read_pose_cov_csv(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a file written by `write_pose_cov_csv`: `t (T,)` and the symmetric `covs (T, 3,
    3)`."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    if not lines or lines[0].strip() != POSE_COV_HEADER:
        raise ValueError(f"{path}: expected the header {POSE_COV_HEADER!r}")
    rows = []
    for lineno, line in enumerate(lines[1:], 2):
        fields = line.split(",")
        if len(fields) != 7:
            raise ValueError(f"{path}:{lineno}: expected 7 fields, got {len(fields)}")
        rows.append([float(v) for v in fields])
    data = np.array(rows, dtype=np.float64).reshape(-1, 7)
    covs = np.empty((data.shape[0], 3, 3))
    covs[:, _UPPER[0], _UPPER[1]] = data[:, 1:]
    covs[:, _UPPER[1], _UPPER[0]] = data[:, 1:]
    return data[:, 0].copy(), covs


def write_map_json(
    path: str | os.PathLike, ids: np.ndarray, means: np.ndarray, covs: np.ndarray
) -> None:
    """Write a landmark map as `{"landmarks": [{"id", "mean": [x, y], "cov": 2x2}, ...]}`.

    `ids (M,)` integers, `means (M, 2)` metres, `covs (M, 2, 2)` square metres, all finite
    (ValueError otherwise: a map with NaN in it is a bug, not a value to store). The
    covariances are written exactly as given, in row-major nested lists.
    """
    ids = np.asarray(ids).reshape(-1)
    means = np.asarray(means, dtype=np.float64)
    covs = np.asarray(covs, dtype=np.float64)
    m = len(ids)
    if means.shape != (m, 2) or covs.shape != (m, 2, 2):
        raise ValueError(
            f"expected means ({m}, 2), covs ({m}, 2, 2); got {means.shape}, {covs.shape}"
        )
    if not (np.all(np.isfinite(means)) and np.all(np.isfinite(covs))):
        raise ValueError("map means and covariances must be finite")
    landmarks = [
        {"id": int(i), "mean": mu.tolist(), "cov": c.tolist()}
        for i, mu, c in zip(ids, means, covs, strict=True)
    ]
    text = json.dumps({"landmarks": landmarks}, indent=2, allow_nan=False)
    _atomic_write_text(path, text + "\n")


def read_map_json(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a map written by `write_map_json`.

    Returns `ids (M,)` int64, `means (M, 2)` and `covs (M, 2, 2)`.
    """
    landmarks = json.loads(Path(path).read_text(encoding="utf-8"))["landmarks"]
    ids = np.array([lm["id"] for lm in landmarks], dtype=np.int64)
    means = np.array([lm["mean"] for lm in landmarks], dtype=np.float64).reshape(-1, 2)
    covs = np.array([lm["cov"] for lm in landmarks], dtype=np.float64).reshape(-1, 2, 2)
    return ids, means, covs


def to_jsonable(obj: Any) -> Any:
    """Plain-JSON copy of `obj`: numpy scalars and arrays become Python numbers and lists,
    tuples become lists, mapping keys become strings, and NaN or infinite floats become None
    (JSON has no such numbers, and a metric that could not be computed reads as null).
    Raises TypeError for anything else that JSON cannot hold.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    # bool is checked before int/float because it is a subclass of int.
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return float(obj) if math.isfinite(obj) else None
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write `obj` (e.g. a metrics dict) as pretty-printed JSON with sorted keys.

    Converted by `to_jsonable`: numpy types become plain JSON, and NaN or infinite values are
    written as null.
    """
    text = json.dumps(to_jsonable(obj), indent=2, sort_keys=True, allow_nan=False)
    _atomic_write_text(path, text + "\n")
