"""Simulation scenarios: a landmark map, a waypoint path and the simulated robot's parameters.

A scenario file is JSON with the units in the field names (see
`tests/data/example_webmap.json`). `landmarks` and `waypoints` are required; every other field
may be omitted and then takes the default of T. Bailey and J. Nieto's FastSLAM simulator
(`configfile.m`). Unknown fields are an error, so that a typo cannot silently fall back to a
default. Every error is a `ScenarioError` whose message starts with the dotted path of the
offending field, e.g. ``sensor.range_std_m: must be a finite number > 0, got -1``.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from fastslam.core.config import MotionConfig, RobotModel, SensorConfig


class ScenarioError(ValueError):
    """An invalid scenario. `field` is the dotted path of the offending field, if there is one."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


# A constraint on a number: (predicate on the float value, how to say it in a message).
_Rule = tuple[Callable[[float], bool], str]
_POSITIVE: _Rule = (lambda v: v > 0, "> 0")
_NON_NEGATIVE: _Rule = (lambda v: v >= 0, ">= 0")
_ANY: _Rule = (lambda v: True, "")


def _show(value: Any) -> str:
    """A value as it would appear in the JSON file, shortened for an error message."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _fail(path: str, what: str) -> ScenarioError:
    return ScenarioError(f"{path}: {what}", field=path)


def _is_number(value: Any) -> bool:
    # JSON true/false arrive as bool, which is an int in Python: not a number here. An integer
    # beyond the range of a double is not one either (math.isfinite would overflow on it).
    if not isinstance(value, numbers.Real) or isinstance(value, bool | np.bool_):
        return False
    return not isinstance(value, int) or abs(value) < 2**1023


def _number(value: Any, path: str, rule: _Rule = _ANY) -> float:
    """`value` as a float, or a ScenarioError naming `path` if it is not a finite number obeying
    `rule`."""
    check, wording = rule
    if not (_is_number(value) and math.isfinite(value) and check(float(value))):
        expected = f"a finite number {wording}" if wording else "a finite number"
        raise _fail(path, f"must be {expected}, got {_show(value)}")
    return float(value)


def _check_section(obj: Any) -> None:
    """Validate every field of a parameter section against its class's `_RULES`."""
    for f in fields(obj):
        _number(getattr(obj, f.name), f"{obj._SECTION}.{f.name}", obj._RULES[f.name])


@dataclass(frozen=True)
class VehicleParams:
    """The simulated vehicle and its path follower (Bailey's `configfile.m` defaults).

    Bailey's vehicle is a car-like (bicycle) model driven at constant speed, steered towards
    the current waypoint with a rate- and angle-limited front wheel (`compute_steering.m`).
    """

    speed_mps: float = 3.0
    wheelbase_m: float = 4.0
    max_steer_rad: float = math.radians(30.0)
    max_steer_rate_radps: float = math.radians(20.0)
    dt_controls_s: float = 0.025
    at_waypoint_m: float = 1.0

    _SECTION: ClassVar[str] = "vehicle"
    _RULES: ClassVar[dict[str, _Rule]] = {
        "speed_mps": _POSITIVE,
        "wheelbase_m": _POSITIVE,
        # Beyond pi/2 the steering geometry folds over; Bailey uses 30 degrees.
        "max_steer_rad": (lambda v: 0 < v < math.pi / 2, "in (0, pi/2)"),
        "max_steer_rate_radps": _POSITIVE,
        "dt_controls_s": _POSITIVE,
        "at_waypoint_m": _POSITIVE,
    }

    def __post_init__(self) -> None:
        _check_section(self)

    @property
    def min_turn_radius_m(self) -> float:
        """Radius of the tightest circle the vehicle can drive, `wheelbase / tan(max_steer)`."""
        return self.wheelbase_m / math.tan(self.max_steer_rad)


@dataclass(frozen=True)
class ControlNoise:
    """Standard deviations of the noise on the speed and steering commands (Bailey's `Q`)."""

    speed_std_mps: float = 0.3
    steer_std_rad: float = math.radians(3.0)

    _SECTION: ClassVar[str] = "control_noise"
    _RULES: ClassVar[dict[str, _Rule]] = {
        "speed_std_mps": _NON_NEGATIVE,
        "steer_std_rad": _NON_NEGATIVE,
    }

    def __post_init__(self) -> None:
        _check_section(self)


@dataclass(frozen=True)
class ScenarioSensor:
    """Range-bearing sensor: reach, field of view centred ahead, schedule and noise (Bailey's
    `R`). Observations are taken every `dt_observe_s` (see `Scenario.observe_every`)."""

    max_range_m: float = 30.0
    dt_observe_s: float = 0.2
    fov_rad: float = math.pi
    range_std_m: float = 0.1
    bearing_std_rad: float = math.radians(1.0)

    _SECTION: ClassVar[str] = "sensor"
    _RULES: ClassVar[dict[str, _Rule]] = {
        "max_range_m": _POSITIVE,
        "dt_observe_s": _POSITIVE,
        # A little above 2*pi is allowed so that a rounded 6.283185 still means "all round".
        "fov_rad": (lambda v: 0 < v <= 2 * math.pi + 1e-5, "in (0, 2*pi]"),
        "range_std_m": _POSITIVE,
        "bearing_std_rad": _POSITIVE,
    }

    def __post_init__(self) -> None:
        _check_section(self)


def _float_array(value: Any, path: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(path, f"must be an array of numbers, got {_show(value)}") from None


def _readonly(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False, repr=False)
class Scenario:
    """A simulated world and robot.

    landmarks `(L, 2)` and waypoints `(W, 2)` in metres, start_pose `(3,)` as (x_m, y_m,
    phi_rad); all read-only float64. The vehicle drives from start_pose through the waypoints
    in order, `loops` times. `eq=False`: scenarios compare by identity (they hold arrays); the
    repr summarises the arrays by their lengths.
    """

    name: str
    landmarks: np.ndarray
    waypoints: np.ndarray
    start_pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    loops: int = 1
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    control_noise: ControlNoise = field(default_factory=ControlNoise)
    sensor: ScenarioSensor = field(default_factory=ScenarioSensor)
    source: str = ""

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name):
            raise _fail("name", f"must be a non-empty string, got {_show(self.name)}")
        if not isinstance(self.source, str):
            raise _fail("source", f"must be a string, got {_show(self.source)}")
        for name, width, minimum in (("landmarks", 2, 1), ("waypoints", 2, 1)):
            value = _float_array(getattr(self, name), name)
            if value.ndim != 2 or value.shape[1] != width or len(value) < minimum:
                raise _fail(name, f"must be a non-empty (N, {width}) array, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise _fail(name, "must hold finite numbers only")
            object.__setattr__(self, name, _readonly(value))
        pose = _float_array(self.start_pose, "start_pose")
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise _fail("start_pose", f"must be [x, y, phi] of finite numbers, got {pose.shape}")
        object.__setattr__(self, "start_pose", _readonly(pose))
        if not (isinstance(self.loops, numbers.Integral) and not isinstance(self.loops, bool)):
            raise _fail("loops", f"must be an integer >= 1, got {_show(self.loops)}")
        if self.loops < 1:
            raise _fail("loops", f"must be an integer >= 1, got {_show(self.loops)}")
        object.__setattr__(self, "loops", int(self.loops))
        for name, cls in (
            ("vehicle", VehicleParams),
            ("control_noise", ControlNoise),
            ("sensor", ScenarioSensor),
        ):
            if not isinstance(getattr(self, name), cls):
                raise _fail(name, f"must be a {cls.__name__}")

    def __repr__(self) -> str:
        return (
            f"Scenario(name={self.name!r}, landmarks={len(self.landmarks)}, "
            f"waypoints={len(self.waypoints)}, start_pose={self.start_pose.tolist()}, "
            f"loops={self.loops}, vehicle={self.vehicle}, control_noise={self.control_noise}, "
            f"sensor={self.sensor})"
        )

    @property
    def observe_every(self) -> int:
        """Control steps between observations: round(dt_observe_s / dt_controls_s), >= 1.

        An integer schedule on purpose: Bailey's `fastslam2_sim.m` accumulates `dtsum += dt` in
        floating point and observes when `dtsum >= DT_OBSERVE`; eight additions of 0.025 give
        0.19999999999999998 < 0.2, so his 0.2 s schedule actually observes every 9th step. We
        observe every 8th (exactly 0.2 s). A dt_observe_s below one control step observes on
        every step, as Bailey's test would.
        """
        return max(1, round(self.sensor.dt_observe_s / self.vehicle.dt_controls_s))

    def robot_model(self) -> RobotModel:
        """What a filter is told about this robot: bicycle motion with the scenario's wheelbase
        and control noise, its sensor, and the (known) start pose."""
        return RobotModel(
            motion=MotionConfig(
                kind="bicycle",
                wheelbase_m=self.vehicle.wheelbase_m,
                control_std=(self.control_noise.speed_std_mps, self.control_noise.steer_std_rad),
            ),
            sensor=SensorConfig(
                range_std_m=self.sensor.range_std_m,
                bearing_std_rad=self.sensor.bearing_std_rad,
                max_range_m=self.sensor.max_range_m,
                fov_rad=self.sensor.fov_rad,
            ),
            initial_pose=(
                float(self.start_pose[0]),
                float(self.start_pose[1]),
                float(self.start_pose[2]),
            ),
        )


_TOP_LEVEL = (
    "name",
    "source",
    "landmarks",
    "waypoints",
    "start_pose",
    "loops",
    "vehicle",
    "control_noise",
    "sensor",
)


def _check_known(data: Mapping[str, Any], known: tuple[str, ...], prefix: str) -> None:
    for key in data:
        if key not in known:
            path = f"{prefix}{key}"
            raise _fail(path, f"unknown field (known fields: {', '.join(known)})")


def _points(value: Any, path: str) -> np.ndarray:
    """A non-empty JSON list of [x, y] as a `(N, 2)` array."""
    if not isinstance(value, list | tuple | np.ndarray) or len(value) == 0:
        raise _fail(path, f"must be a non-empty list of [x, y], got {_show(value)}")
    # Fast path for a well-formed list (a world of 10^5 landmarks): one pass of type checks,
    # one conversion; anything else is checked item by item to name the offending one.
    if all(
        type(item) is list and len(item) == 2 and all(type(c) in (int, float) for c in item)
        for item in value
    ):
        try:
            points = np.array(value, dtype=np.float64)
        except OverflowError:  # an integer beyond a double: named below
            points = np.full((1, 2), np.nan)
        if np.all(np.isfinite(points)):
            return points
    rows = []
    for i, item in enumerate(value):
        item_path = f"{path}[{i}]"
        if not isinstance(item, list | tuple | np.ndarray) or len(item) != 2:
            raise _fail(item_path, f"must be [x, y], got {_show(item)}")
        rows.append([_number(c, f"{item_path}[{j}]") for j, c in enumerate(item)])
    return np.array(rows, dtype=np.float64)


# Marks an omitted section (an explicit JSON null is an error, not "use the defaults").
_OMITTED = object()


def _section(cls: type, raw: Any) -> Any:
    """Build a parameter section (VehicleParams, ...) from its JSON object, defaults for what
    is omitted."""
    name = cls._SECTION
    if raw is _OMITTED:
        return cls()
    if not isinstance(raw, Mapping):
        raise _fail(name, f"must be an object, got {_show(raw)}")
    known = tuple(f.name for f in fields(cls))
    _check_known(raw, known, f"{name}.")
    return cls(**{k: _number(v, f"{name}.{k}", cls._RULES[k]) for k, v in raw.items()})


def parse_scenario(data: Mapping[str, Any], name: str) -> Scenario:
    """Build a Scenario from a decoded scenario document; `name` is used if it has no "name".

    Raises ScenarioError naming the offending field.
    """
    if not isinstance(data, Mapping):
        raise ScenarioError(f"a scenario must be a JSON object, got {_show(data)}")
    _check_known(data, _TOP_LEVEL, "")
    for required in ("landmarks", "waypoints"):
        if required not in data:
            raise _fail(required, "required field is missing")
    if "start_pose" in data:
        raw_pose = data["start_pose"]
        if not isinstance(raw_pose, list | tuple | np.ndarray) or len(raw_pose) != 3:
            raise _fail("start_pose", f"must be [x, y, phi], got {_show(raw_pose)}")
        start_pose = np.array([_number(c, f"start_pose[{j}]") for j, c in enumerate(raw_pose)])
    else:
        start_pose = np.zeros(3)
    loops = data.get("loops", 1)
    if _is_number(loops) and float(loops).is_integer():
        # 2.0 from a JSON writer that only knows floats still means 2 loops.
        loops = int(loops)
    for text_field in ("name", "source"):
        if text_field in data and not isinstance(data[text_field], str):
            raise _fail(text_field, f"must be a string, got {_show(data[text_field])}")
    return Scenario(
        name=data.get("name", name),
        landmarks=_points(data["landmarks"], "landmarks"),
        waypoints=_points(data["waypoints"], "waypoints"),
        start_pose=start_pose,
        loops=loops,
        vehicle=_section(VehicleParams, data.get("vehicle", _OMITTED)),
        control_noise=_section(ControlNoise, data.get("control_noise", _OMITTED)),
        sensor=_section(ScenarioSensor, data.get("sensor", _OMITTED)),
        source=data.get("source", ""),
    )


def scenario_document(scenario: Scenario) -> dict[str, Any]:
    """The JSON document of a scenario, every field written (`parse_scenario` reads it back)."""

    def section(obj: Any) -> dict[str, float]:
        return {f.name: getattr(obj, f.name) for f in fields(obj)}

    return {
        "name": scenario.name,
        "source": scenario.source,
        "landmarks": scenario.landmarks.tolist(),
        "waypoints": scenario.waypoints.tolist(),
        "start_pose": scenario.start_pose.tolist(),
        "loops": scenario.loops,
        "vehicle": section(scenario.vehicle),
        "control_noise": section(scenario.control_noise),
        "sensor": section(scenario.sensor),
    }


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    # json.loads would silently keep the last of two equal keys: a typo-class error.
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ScenarioError(f"duplicate field {key!r}", field=key)
        out[key] = value
    return out


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario JSON file; its name defaults to the file's stem.

    Raises ScenarioError (prefixed with the file name) for a missing or unreadable file, bad
    JSON, and any invalid field.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read scenario file: {err}") from None
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicate_keys)
        return parse_scenario(data, name=path.stem)
    except json.JSONDecodeError as err:
        raise ScenarioError(
            f"{path}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}"
        ) from None
    except ScenarioError as err:
        raise ScenarioError(f"{path}: {err}", field=err.field) from None
