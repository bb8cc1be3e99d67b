"""Scenario files: loading, defaults, and an error naming the field for every invalid input."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fastslam.core.config import MotionConfig, RobotModel, SensorConfig
from fastslam.sources.scenario import (
    ControlNoise,
    Scenario,
    ScenarioError,
    ScenarioSensor,
    VehicleParams,
    load_scenario,
    parse_scenario,
)

SHARED_EXAMPLE = (
    Path(__file__).parents[1] / ".." / "shared" / "scenarios" / "example_webmap.json"
).resolve()
OWN_EXAMPLE = Path(__file__).parent / "data" / "example_webmap.json"


def minimal() -> dict:
    return {"landmarks": [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]], "waypoints": [[9, 9]]}


@pytest.mark.skipif(not SHARED_EXAMPLE.exists(), reason=f"{SHARED_EXAMPLE} is not present")
def test_shared_example_loads_and_matches_own_copy():
    shared = load_scenario(SHARED_EXAMPLE)
    own = load_scenario(OWN_EXAMPLE)
    assert shared.name == "example_webmap"
    assert shared.landmarks.shape == (35, 2)
    assert shared.waypoints.shape == (17, 2)
    for field in ("landmarks", "waypoints", "start_pose"):
        np.testing.assert_array_equal(getattr(shared, field), getattr(own, field))
    for field in ("name", "loops", "vehicle", "control_noise", "sensor", "source"):
        assert getattr(shared, field) == getattr(own, field)


def test_own_example_copy():
    s = load_scenario(OWN_EXAMPLE)
    assert "Bailey" in s.source and "Nieto" in s.source
    assert s.name == "example_webmap"
    assert s.loops == 2
    assert s.landmarks.shape == (35, 2) and s.waypoints.shape == (17, 2)
    np.testing.assert_array_equal(s.landmarks[0], [2.9922, -25.7009])
    np.testing.assert_array_equal(s.waypoints[-1], [-17.5685, -51.5576])
    assert s.vehicle.max_steer_rad == 0.523599
    assert s.sensor.bearing_std_rad == 0.017453
    assert s.observe_every == 8


def test_defaults_are_baileys_configfile(tmp_path):
    path = tmp_path / "my_world.json"
    path.write_text(json.dumps(minimal()))
    s = load_scenario(path)
    assert s.name == "my_world"
    assert s.source == ""
    assert s.loops == 1
    np.testing.assert_array_equal(s.start_pose, [0.0, 0.0, 0.0])
    v, n, z = s.vehicle, s.control_noise, s.sensor
    assert (v.speed_mps, v.wheelbase_m, v.dt_controls_s, v.at_waypoint_m) == (3.0, 4.0, 0.025, 1.0)
    assert v.max_steer_rad == pytest.approx(30 * math.pi / 180, rel=1e-15)
    assert v.max_steer_rate_radps == pytest.approx(20 * math.pi / 180, rel=1e-15)
    assert n.speed_std_mps == 0.3
    assert n.steer_std_rad == pytest.approx(3 * math.pi / 180, rel=1e-15)
    assert (z.max_range_m, z.dt_observe_s, z.range_std_m) == (30.0, 0.2, 0.1)
    assert z.fov_rad == math.pi
    assert z.bearing_std_rad == pytest.approx(math.pi / 180, rel=1e-15)
    assert s.observe_every == 8


def test_partial_section_keeps_other_defaults():
    data = minimal() | {"sensor": {"range_std_m": 0.5}, "vehicle": {}, "loops": 3}
    s = parse_scenario(data, name="partial")
    assert s.sensor == ScenarioSensor(range_std_m=0.5)
    assert s.vehicle == VehicleParams()
    assert s.control_noise == ControlNoise()
    assert s.loops == 3
    assert s.name == "partial"


def test_name_field_overrides_file_name(tmp_path):
    path = tmp_path / "file_name.json"
    path.write_text(json.dumps(minimal() | {"name": "in_the_file"}))
    assert load_scenario(path).name == "in_the_file"


def test_integral_float_loops_accepted():
    assert parse_scenario(minimal() | {"loops": 2.0}, "x").loops == 2


def _set(data: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for key in parents:
        data = data.setdefault(key, {})
    data[last] = value


def _delete(key):
    return lambda d: d.pop(key)


def _setter(dotted, value):
    return lambda d: _set(d, dotted, value)


def _set_item(key, index, value):
    return lambda d: d[key].__setitem__(index, value)


# (mutation of a valid document, the field the error must name, the start of its message)
INVALID = {
    "missing landmarks": (_delete("landmarks"), "landmarks", "required field is missing"),
    "missing waypoints": (_delete("waypoints"), "waypoints", "required field is missing"),
    "negative range std": (
        _setter("sensor.range_std_m", -1),
        "sensor.range_std_m",
        "must be a finite number > 0, got -1",
    ),
    "zero bearing std": (
        _setter("sensor.bearing_std_rad", 0),
        "sensor.bearing_std_rad",
        "must be a finite number > 0, got 0",
    ),
    "negative speed std": (
        _setter("control_noise.speed_std_mps", -0.1),
        "control_noise.speed_std_mps",
        "must be a finite number >= 0, got -0.1",
    ),
    "string wheelbase": (
        _setter("vehicle.wheelbase_m", "4"),
        "vehicle.wheelbase_m",
        'must be a finite number > 0, got "4"',
    ),
    "bool speed": (
        _setter("vehicle.speed_mps", True),
        "vehicle.speed_mps",
        "must be a finite number > 0, got true",
    ),
    "steer beyond 90 deg": (
        _setter("vehicle.max_steer_rad", 2.0),
        "vehicle.max_steer_rad",
        "must be a finite number in (0, pi/2)",
    ),
    "fov beyond 2 pi": (
        _setter("sensor.fov_rad", 7),
        "sensor.fov_rad",
        "must be a finite number in (0, 2*pi]",
    ),
    "landmark with 3 coordinates": (
        _set_item("landmarks", 3, [1, 2, 3]),
        "landmarks[3]",
        "must be [x, y], got [1, 2, 3]",
    ),
    "landmark not a list": (_set_item("landmarks", 1, 5), "landmarks[1]", "must be [x, y]"),
    "landmark coordinate not a number": (
        _set_item("landmarks", 2, [1, "a"]),
        "landmarks[2][1]",
        'must be a finite number, got "a"',
    ),
    "no landmarks": (_setter("landmarks", []), "landmarks", "must be a non-empty list of [x, y]"),
    "landmarks an object": (_setter("landmarks", {"a": 1}), "landmarks", "must be a non-empty"),
    "waypoint with 1 coordinate": (
        _set_item("waypoints", 0, [1]),
        "waypoints[0]",
        "must be [x, y]",
    ),
    "short start pose": (_setter("start_pose", [0, 0]), "start_pose", "must be [x, y, phi]"),
    "start heading not a number": (
        _setter("start_pose", [0, 0, None]),
        "start_pose[2]",
        "must be a finite number, got null",
    ),
    "unknown top-level field": (_setter("landmark", []), "landmark", "unknown field"),
    "unknown sensor field": (
        _setter("sensor.range_sd_m", 0.1),
        "sensor.range_sd_m",
        "unknown field",
    ),
    "unknown vehicle field": (_setter("vehicle.speed", 3), "vehicle.speed", "unknown field"),
    "section not an object": (_setter("vehicle", 3), "vehicle", "must be an object"),
    "section null": (_setter("sensor", None), "sensor", "must be an object"),
    "zero loops": (_setter("loops", 0), "loops", "must be an integer >= 1, got 0"),
    "fractional loops": (_setter("loops", 1.5), "loops", "must be an integer >= 1, got 1.5"),
    "bool loops": (_setter("loops", True), "loops", "must be an integer >= 1, got true"),
    "name not a string": (_setter("name", 5), "name", "must be a string, got 5"),
    "empty name": (_setter("name", ""), "name", "must be a non-empty string"),
}


@pytest.mark.parametrize("case", list(INVALID), ids=list(INVALID))
def test_invalid_document_names_the_field(case):
    mutate, field, message = INVALID[case]
    data = minimal()
    mutate(data)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, name="bad")
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: {message}")


@pytest.mark.parametrize(
    "case", ["negative range std", "unknown sensor field", "missing landmarks"]
)
def test_invalid_file_names_file_and_field(tmp_path, case):
    mutate, field, message = INVALID[case]
    data = minimal()
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: {field}: {message}")
    assert info.value.field == field


def test_non_finite_number_in_file(tmp_path):
    # Python's json module accepts the non-standard NaN / Infinity literals.
    path = tmp_path / "nan.json"
    path.write_text(
        '{"landmarks": [[1, 2]], "waypoints": [[3, 4]], "sensor": {"max_range_m": NaN}}'
    )
    with pytest.raises(ScenarioError, match=r"sensor\.max_range_m: must be a finite number > 0"):
        load_scenario(path)
    path.write_text('{"landmarks": [[1, Infinity]], "waypoints": [[3, 4]]}')
    with pytest.raises(ScenarioError, match=r"landmarks\[0\]\[1\]: must be a finite number"):
        load_scenario(path)


def test_bad_json_names_file_and_position(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"landmarks": [[1, 2]],\n "waypoints": [[3, 4]],\n}')
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    assert "invalid JSON at line 3" in str(info.value)


def test_duplicate_field_is_an_error(tmp_path):
    path = tmp_path / "dup.json"
    path.write_text('{"landmarks": [[1, 2]], "waypoints": [[3, 4]], "loops": 1, "loops": 2}')
    with pytest.raises(ScenarioError, match="duplicate field 'loops'"):
        load_scenario(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.json"
    with pytest.raises(ScenarioError, match="no such scenario file") as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)


def test_top_level_must_be_an_object(tmp_path):
    path = tmp_path / "list.json"
    path.write_text("[1, 2]")
    with pytest.raises(ScenarioError, match="must be a JSON object"):
        load_scenario(path)


def test_arrays_are_read_only_copies_and_scenario_is_frozen():
    data = minimal()
    s = parse_scenario(data, "ro")
    for array in (s.landmarks, s.waypoints, s.start_pose):
        assert array.dtype == np.float64
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 1.0
    data["landmarks"][0][0] = 99.0  # the scenario holds its own copy
    assert s.landmarks[0, 0] == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.loops = 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.sensor.range_std_m = 1.0


def test_direct_construction_is_validated_too():
    with pytest.raises(ScenarioError) as info:
        ScenarioSensor(range_std_m=0.0)
    assert info.value.field == "sensor.range_std_m"
    with pytest.raises(ScenarioError) as info:
        Scenario(name="x", landmarks=np.zeros((3, 3)), waypoints=np.zeros((1, 2)))
    assert info.value.field == "landmarks"
    with pytest.raises(ScenarioError) as info:
        Scenario(name="x", landmarks=np.zeros((3, 2)), waypoints=np.zeros((1, 2)), loops=0)
    assert info.value.field == "loops"
    with pytest.raises(ScenarioError) as info:
        Scenario(name="x", landmarks=np.zeros((3, 2)), waypoints=[["a", 1]])
    assert info.value.field == "waypoints"


def test_robot_model():
    data = minimal() | {
        "start_pose": [1.0, -2.0, 0.5],
        "vehicle": {"wheelbase_m": 2.5},
        "control_noise": {"speed_std_mps": 0.2, "steer_std_rad": 0.01},
        "sensor": {"range_std_m": 0.3, "bearing_std_rad": 0.02, "max_range_m": 12, "fov_rad": 2},
    }
    model = parse_scenario(data, "m").robot_model()
    assert model == RobotModel(
        motion=MotionConfig(kind="bicycle", wheelbase_m=2.5, control_std=(0.2, 0.01)),
        sensor=SensorConfig(range_std_m=0.3, bearing_std_rad=0.02, max_range_m=12.0, fov_rad=2.0),
        initial_pose=(1.0, -2.0, 0.5),
    )
    assert all(type(c) is float for c in model.initial_pose)


@pytest.mark.parametrize(
    ("dt_observe_s", "dt_controls_s", "expected"),
    [(0.2, 0.025, 8), (0.01, 0.025, 1), (0.1, 0.03, 3), (0.025, 0.025, 1), (1.0, 0.1, 10)],
)
def test_observe_every(dt_observe_s, dt_controls_s, expected):
    data = minimal() | {
        "sensor": {"dt_observe_s": dt_observe_s},
        "vehicle": {"dt_controls_s": dt_controls_s},
    }
    assert parse_scenario(data, "o").observe_every == expected


def test_parse_does_not_modify_its_input():
    data = json.loads(OWN_EXAMPLE.read_text())
    before = copy.deepcopy(data)
    parse_scenario(data, "x")
    assert data == before
