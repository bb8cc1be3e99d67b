"""Prior maps: a map to start from, in the `map.json` format that every run writes
(`{"landmarks": [{"id": int, "mean": [x, y], "cov": [[xx, xy], [yx, yy]]}, ...]}`).

A robot continues mapping from an earlier session's map this way, and `fastslam scenario`
writes a world's true map in it. Every error is a `PriorMapError` whose message starts with
the file and the offending field, e.g. ``map.json: landmarks[12].cov: must be symmetric
positive definite, got [[1, 0], [0, -1]]``.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from fastslam.core.config import ID_LIMIT
from fastslam.core.state import PriorMap

_FIELDS = ("id", "mean", "cov")


class PriorMapError(ValueError):
    """An invalid prior map. `field` is the offending field's path, if there is one."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


def _fail(path: str, what: str) -> PriorMapError:
    return PriorMapError(f"{path}: {what}", field=path)


def _show(value: Any) -> str:
    text = json.dumps(value) if _jsonable(value) else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def _is_number(value: Any) -> bool:
    return (type(value) is float and math.isfinite(value)) or (
        type(value) is int and abs(value) < 2**1023
    )


def _vector(value: Any, path: str) -> list[float]:
    if not (type(value) is list and len(value) == 2 and all(_is_number(c) for c in value)):
        raise _fail(path, f"must be [x, y] of finite numbers, got {_show(value)}")
    return [float(c) for c in value]


def _matrix(value: Any, path: str) -> list[list[float]]:
    if not (type(value) is list and len(value) == 2):
        raise _fail(path, f"must be a 2x2 matrix [[xx, xy], [yx, yy]], got {_show(value)}")
    rows = [_vector(row, f"{path}[{i}]") for i, row in enumerate(value)]
    (a, b), (c, d) = rows
    scale = max(abs(a), abs(d), 1e-300)
    if abs(b - c) > 1e-9 * scale or not (a > 0 and d > 0 and a * d - b * c > 0):
        raise _fail(path, f"must be symmetric positive definite, got {_show(value)}")
    return rows


def parse_prior_map(data: Any) -> PriorMap:
    """A PriorMap from a decoded map document; raises PriorMapError naming the field."""
    if not isinstance(data, dict):
        raise PriorMapError(
            f'a map must be a JSON object {{"landmarks": [...]}}, got {_show(data)}'
        )
    unknown = sorted(set(data) - {"landmarks"})
    if unknown:
        raise _fail(unknown[0], "unknown field (known fields: landmarks)")
    if "landmarks" not in data:
        raise _fail("landmarks", "required field is missing")
    items = data["landmarks"]
    if type(items) is not list:
        raise _fail("landmarks", f"must be a list of landmarks, got {_show(items)}")
    ids = np.empty(len(items), dtype=np.int64)
    means = np.empty((len(items), 2))
    covs = np.empty((len(items), 2, 2))
    seen: dict[int, int] = {}
    for i, item in enumerate(items):
        where = f"landmarks[{i}]"
        if type(item) is not dict:
            raise _fail(where, f'must be {{"id", "mean", "cov"}}, got {_show(item)}')
        for name in _FIELDS:
            if name not in item:
                raise _fail(f"{where}.{name}", "required field is missing")
        extra = sorted(set(item) - set(_FIELDS))
        if extra:
            raise _fail(f"{where}.{extra[0]}", "unknown field (known fields: id, mean, cov)")
        ident = item["id"]
        if type(ident) is not int or not 0 <= ident < ID_LIMIT:
            raise _fail(f"{where}.id", f"must be an integer in [0, 2**40), got {_show(ident)}")
        if ident in seen:
            raise _fail(f"{where}.id", f"duplicate id {ident} (also landmarks[{seen[ident]}])")
        seen[ident] = i
        ids[i] = ident
        means[i] = _vector(item["mean"], f"{where}.mean")
        covs[i] = _matrix(item["cov"], f"{where}.cov")
    return PriorMap(ids, means, 0.5 * (covs + np.swapaxes(covs, 1, 2)))


def load_prior_map(path: str | Path) -> PriorMap:
    """Read and check a prior map file. Raises PriorMapError, prefixed with the file name,
    for a missing or unreadable file, bad JSON, and any invalid field."""
    return read_prior_map(path)[0]


def read_prior_map(path: str | Path) -> tuple[PriorMap, str]:
    """`load_prior_map`, and the SHA-256 of the file's bytes (hex): what a robot's hello names
    its map by, so that the cloud starts from exactly the file the robot means."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise PriorMapError(f"{path}: no such prior map file") from None
    except OSError as err:
        raise PriorMapError(f"{path}: cannot read prior map file: {err}") from None
    digest = hashlib.sha256(data).hexdigest()
    try:
        return parse_prior_map(json.loads(data.decode("utf-8"))), digest
    except UnicodeDecodeError as err:
        raise PriorMapError(f"{path}: cannot read prior map file: {err}") from None
    except json.JSONDecodeError as err:
        raise PriorMapError(
            f"{path}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}"
        ) from None
    except PriorMapError as err:
        raise PriorMapError(f"{path}: {err}", field=err.field) from None
